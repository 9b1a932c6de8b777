"""``bag/reader.py`` without a ROS runtime: a bag cut anywhere read up to its last complete chunk;
each bad bag refused with one clear line; the shipped sample bag."""

from __future__ import annotations

from mcap.reader import make_reader
import pytest

from prospective_repair.bag import BagError, PROJECT_TOPICS
from prospective_repair.bag.reader import open_bag
from prospective_repair.bag.writer import BagWriter
from bag_support import bad_bag, check_rosbag2_layout, fake_run, SAMPLE_BAG, T0, write_bag


@pytest.mark.parametrize('cut', [0.3, 0.6, 0.9, 'summary'])
def test_a_cut_bag_reads_up_to_its_last_complete_chunk(tmp_path, cut):
    run = fake_run()
    whole = tmp_path / 'whole.mcap'
    w = write_bag(whole, run, chunk_size=2048)
    blob = whole.read_bytes()
    size = w.bytes_written - 40 if cut == 'summary' else int(len(blob) * cut)
    part = tmp_path / 'part.mcap'
    part.write_bytes(blob[:size])
    bag = open_bag(part)
    assert not bag.complete and len(bag.notes) == 1 and 'unfinished bag' in bag.notes[0]
    got = [(m.topic, m.data) for m in bag.messages()]
    expected = [('/' + t, d) for t, _, d in run]
    assert got == expected[:len(got)]  # a prefix: nothing reordered, nothing invented
    assert bag.message_count == len(got) and bag.chunks >= 1
    # Every chunk that ends before the cut is read whole, and nothing after it.
    with open(whole, 'rb') as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    done = [c for c in chunks if c.chunk_start_offset + c.chunk_length <= size]
    last_time = max(c.message_end_time for c in done)
    assert len(got) == sum(1 for i in range(len(run)) if T0 + i * 1_000_000 <= last_time)
    if cut == 'summary':
        assert len(got) == len(run)


BAD = {'missing': 'no such file', 'empty': 'empty file', 'text': 'not an MCAP file',
       'magic_only': 'before the MCAP header', 'cut_header': 'truncated inside the MCAP header',
       'profile': "profile '', not 'ros2'", 'json_encoding': "encoded as 'json', not 'cdr'",
       'jsonschema': "'jsonschema' schema", 'bad_type_name': 'not pkg/msg/Type',
       'bad_qos': 'offered_qos_profiles is not a YAML list', 'folder': '2 .mcap files'}


@pytest.mark.parametrize('kind', sorted(BAD))
def test_bad_bags_are_refused_with_one_clear_line(tmp_path, kind):
    path = bad_bag(tmp_path, kind)
    with pytest.raises(BagError) as exc:
        open_bag(path)
    msg = str(exc.value)
    assert BAD[kind] in msg and str(path.name) in msg and '\n' not in msg


def test_a_message_that_does_not_decode_is_a_bag_error(tmp_path):
    p = tmp_path / 'garbage.mcap'
    w = BagWriter(p)
    w.add_topic('/episode_stats', 'std_msgs/msg/String')
    w.write('/episode_stats', b'\x00\x01\x00\x00', T0)  # a header and no string
    w.close()
    with pytest.raises(BagError, match='message 1 on /episode_stats does not decode as '
                                       'std_msgs/msg/String'):
        list(open_bag(p).decoded())


def test_sample_bag_is_a_small_complete_rosbag2_bag():
    assert SAMPLE_BAG.stat().st_size < 2 * 1024 * 1024
    counts = check_rosbag2_layout(SAMPLE_BAG)
    assert set(counts) == {'/' + t for t in PROJECT_TOPICS}
    assert counts['/episode_stats'] > 100 and counts['/observation'] > 1000
    bag = open_bag(SAMPLE_BAG)
    seqs = [int(obj.data[0]) for _, obj in bag.decoded(['observation'])]
    assert seqs == list(range(len(seqs)))  # every observation, none twice
