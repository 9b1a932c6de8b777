"""``prospective-analyze`` on real MCAP files, without a ROS runtime: the sample bag's stages,
episodes, dips, contingencies and final performance; the learning-curve PNG, several bags
overlaid; an unfinished bag read up to its last complete chunk; every bad bag answered with one
line and exit code 2, leaving no output behind; rclpy never imported."""

from __future__ import annotations

import json
from pathlib import Path
import shutil
import subprocess
import sys

from mcap.writer import Writer
import pytest
from rclpy.serialization import serialize_message
from std_msgs.msg import Int32MultiArray, String

from prospective_repair.bag import analyze
from prospective_repair.bag.writer import BagWriter
from bag_support import bad_bag, fake_run, SAMPLE_BAG, T0, write_bag

PNG_MAGIC = b'\x89PNG\r\n\x1a\n'


def run_cli(capsys, *args: str) -> tuple[int, str, str]:
    code = analyze.main(list(args))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_sample_bag_summary_and_curve(tmp_path, capsys):
    png, js = tmp_path / 'curve.png', tmp_path / 'summary.json'
    code, out, err = run_cli(capsys, str(SAMPLE_BAG), '--out', str(png), '--json', str(js))
    assert code == 0 and err == ''
    s = json.loads(js.read_text())
    assert s['complete'] and s['episodes'] == 200 and s['missing_episodes'] == 0
    assert [st['name'] for st in s['stages']] == ['all_open', 'close_door_1', 'close_door_2',
                                                  'random']
    assert sum(st['episodes'] for st in s['stages']) == 200
    assert s['curriculum_finished'] is True
    assert len(s['contingencies']) == s['events']['contingency_added'] >= 1
    assert {d['stage'] for d in s['dips']} <= {'close_door_1', 'close_door_2', 'random'}
    assert s['dips'] and all(d['mean_depth'] > 1.0 for d in s['dips'])
    assert 0.0 <= s['final']['success_rate'] <= 1.0 and s['final']['episodes'] == 20
    for text in ('finished bag, 200 episodes', 'all_open', 'dips:', 'contingencies:',
                 'final performance (last 20 episodes)', f'learning curve: {png}'):
        assert text in out
    assert png.read_bytes()[:8] == PNG_MAGIC
    assert sorted(p.name for p in tmp_path.iterdir()) == ['curve.png', 'summary.json']


def test_summary_agrees_with_the_episode_stats(tmp_path):
    """The per-stage numbers are those of the recorded episode_stats."""
    run = analyze.read_run(SAMPLE_BAG)
    s = analyze.summarize(run)
    for st in s['stages']:
        sel = run.stage == st['stage']
        assert st['episodes'] == int(sel.sum())
        assert st['mean_reward'] == pytest.approx(float(run.reward[sel].mean()))
        assert st['success_rate'] == pytest.approx(float(run.success[sel].mean()))
    assert s['agent_steps'] == int(run.steps.sum())
    assert s['final']['mean_reward'] == pytest.approx(float(run.reward[-20:].mean()))


def test_several_bags_are_overlaid(tmp_path, capsys):
    other = tmp_path / 'synthetic.mcap'
    write_bag(other, fake_run(episodes=30, stages=(10, 10, 10)))
    png = tmp_path / 'both.png'
    code, out, _ = run_cli(capsys, str(SAMPLE_BAG), str(other), '--out', str(png), '--json',
                           str(tmp_path / 'both.json'))
    assert code == 0 and png.read_bytes()[:8] == PNG_MAGIC
    both = json.loads((tmp_path / 'both.json').read_text())
    assert [b['episodes'] for b in both] == [200, 30]
    assert out.count('finished bag') == 2
    assert [c['episode'] for c in both[1]['contingencies']] == [12]
    assert both[1]['dips'][0]['stage'] == 'close_door_1'


def test_default_png_goes_beside_the_bag(tmp_path, capsys):
    bag = tmp_path / 'run_x.mcap'
    shutil.copy(SAMPLE_BAG, bag)
    code, out, _ = run_cli(capsys, str(bag))
    assert code == 0 and (tmp_path / 'run_x_learning_curve.png').is_file()


def test_unfinished_bag_is_read_up_to_its_last_complete_chunk(tmp_path, capsys):
    blob = SAMPLE_BAG.read_bytes()
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(blob[:len(blob) * 2 // 3])
    code, out, err = run_cli(capsys, str(cut), '--no-plot', '--json', str(tmp_path / 'c.json'))
    assert code == 0
    assert 'note:' in err and 'unfinished bag' in err and 'complete chunks' in err
    s = json.loads((tmp_path / 'c.json').read_text())
    assert not s['complete'] and 50 < s['episodes'] < 200 and s['first_episode'] == 0
    assert s['missing_episodes'] == 0


def other_type_bag(path: Path) -> Path:
    with BagWriter(path) as w:
        w.add_topic('/episode_stats', 'std_msgs/msg/Int32MultiArray')
        w.write('/episode_stats', serialize_message(Int32MultiArray()), T0)
    return path


def strings_bag(path: Path, topic: str, texts: list[str]) -> Path:
    with BagWriter(path) as w:
        w.add_topic(topic, 'std_msgs/msg/String')
        for i, t in enumerate(texts):
            w.write(topic, serialize_message(String(data=t)), T0 + i)
    return path


def make_bad(tmp_path: Path, kind: str) -> Path:
    if kind in ('missing', 'empty', 'text', 'cut_header', 'profile', 'json_encoding'):
        return bad_bag(tmp_path, kind)
    p = tmp_path / f'{kind}.mcap'
    if kind == 'before_first_chunk':
        p.write_bytes(SAMPLE_BAG.read_bytes()[:3000])
    elif kind == 'wrong_type':
        other_type_bag(p)
    elif kind == 'no_stats':
        strings_bag(p, '/chatter', ['hello'])
    elif kind == 'not_json':
        strings_bag(p, '/episode_stats', ['{"episode": 0, "stage": 0, "steps": 3, '
                                          '"reward": 1.0, "success": true}', 'not json'])
    elif kind == 'stats_lack_fields':
        strings_bag(p, '/episode_stats', ['{"episode": 0}'])
    elif kind == 'nan_reward':
        strings_bag(p, '/episode_stats', ['{"episode": 0, "stage": 0, "steps": 3, '
                                          '"reward": NaN, "success": true}'])
    elif kind == 'no_schema_decoder':
        with open(p, 'wb') as fh:
            w = Writer(fh)
            w.start(profile='ros2', library='test')
            sid = w.register_schema('std_msgs/msg/String', 'ros2msg', b'this is not a msg')
            cid = w.register_channel('/episode_stats', 'cdr', sid,
                                     {'offered_qos_profiles': ''})
            w.add_message(cid, T0, serialize_message(String(data='{}')), T0)
            w.finish()
    return p


BAD = {'missing': 'no such file', 'empty': 'empty file', 'text': 'not an MCAP file',
       'cut_header': 'truncated inside the MCAP header', 'profile': 'not a ROS 2 bag',
       'json_encoding': "not 'cdr'", 'before_first_chunk': 'no complete episode',
       'wrong_type': 'has type std_msgs/msg/Int32MultiArray, expected std_msgs/msg/String',
       'no_stats': 'no /episode_stats topic', 'not_json': 'message 2 on /episode_stats is not '
       'JSON', 'stats_lack_fields': 'lacks stage, steps, reward, success',
       'nan_reward': 'has a bad reward', 'no_schema_decoder': 'does not parse'}


@pytest.mark.parametrize('kind', sorted(BAD))
def test_bad_bag_one_line_exit_2_nothing_written(tmp_path, capsys, kind):
    bag = make_bad(tmp_path, kind)
    out_dir = tmp_path / 'out'
    out_dir.mkdir()
    code, out, err = run_cli(capsys, str(SAMPLE_BAG), str(bag), '--out',
                             str(out_dir / 'c.png'), '--json', str(out_dir / 'c.json'))
    assert code == 2 and out == ''
    assert err.count('\n') == 1 and err.startswith('prospective-analyze: ')
    assert BAD[kind] in err and 'Traceback' not in err
    assert list(out_dir.iterdir()) == []  # no partial PNG, JSON or temporary file


def test_unknown_topics_are_named_and_ignored(tmp_path, capsys):
    bag = tmp_path / 'extra.mcap'
    run = fake_run(episodes=6, stages=(2, 2, 2))
    w = BagWriter(bag)
    w.add_topic('/chatter', 'std_msgs/msg/String')
    w.write('/chatter', serialize_message(String(data='hi')), T0)
    for i, (topic, _, data) in enumerate(run):
        if '/' + topic not in w.topics:
            w.add_topic('/' + topic, analyze.PROJECT_TOPICS[topic])
        w.write('/' + topic, data, T0 + 1 + i)
    w.close()
    code, out, err = run_cli(capsys, str(bag), '--no-plot')
    assert code == 0 and '6 episodes' in out
    assert 'ignored topics this project does not publish: /chatter (std_msgs/msg/String)' in err


def test_unwritable_output_is_one_line(tmp_path, capsys):
    code, _, err = run_cli(capsys, str(SAMPLE_BAG), '--out', str(tmp_path / 'no' / 'c.png'))
    assert code == 2 and err.startswith('prospective-analyze: cannot write')
    assert not (tmp_path / 'no').exists()


def test_the_command_runs_without_rclpy(tmp_path):
    code = ('import sys\n'
            'from prospective_repair.bag import analyze\n'
            f'rc = analyze.main([{str(SAMPLE_BAG)!r}, "--out", {str(tmp_path / "c.png")!r}])\n'
            "sys.exit(rc if rc else (3 if 'rclpy' in sys.modules else 0))\n")
    r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / 'c.png').is_file() and 'final performance' in r.stdout


# -- completeness ---------------------------------------------------------------------------------
def copy_bag(src: Path, dst: Path, keep=lambda m: True, run_id: str | None = None,
             part: int | None = None, start: int = 0, stop: int | None = None) -> Path:
    """``src``'s messages ``start:stop`` that ``keep`` accepts, written to ``dst`` as the
    recorder writes them (with its recording metadata when ``run_id`` is given)."""
    from prospective_repair.bag import RECORDING_METADATA
    from prospective_repair.bag.reader import open_bag
    bag = open_bag(src)
    w = BagWriter(dst, chunk_size=16384)
    if run_id is not None:
        w.add_metadata(RECORDING_METADATA, {'run_id': run_id, 'part': str(part or 0),
                                            'finished': 'false'})
    for i, m in enumerate(bag.messages()):
        if i < start or (stop is not None and i >= stop) or not keep(m):
            continue
        if m.topic not in w.topics:
            t = bag.topics[m.topic]
            w.add_topic(m.topic, t.type_name, t.offered_qos)
        w.write(m.topic, m.data, m.log_time, m.publish_time)
    w.close()
    return dst


def obs_seq(m) -> int:
    from prospective_repair.bag.completeness import _OBS
    return int(_OBS(m.data)[0])


def test_cut_messages_are_named_by_topic_and_range(tmp_path, capsys):
    """50 observations (seq 1000..1049) and one episode's statistics cut out of the sample:
    the summary names both, with counts and ranges, and --strict exits 1 naming them."""
    cut = copy_bag(SAMPLE_BAG, tmp_path / 'cut.mcap', keep=lambda m: not (
        (m.topic == '/observation' and 1000 <= obs_seq(m) < 1050)
        or (m.topic == '/episode_stats' and b'"episode":150,' in m.data)))
    code, out, err = run_cli(capsys, str(cut), '--no-plot', '--json', str(tmp_path / 'c.json'))
    assert code == 0 and err == ''  # without --strict a report, not a failure
    assert 'INCOMPLETE: 51 messages missing' in out
    assert '/observation: 50 of 7796 missing, seq 1000..1049' in out
    assert '/episode_stats: 1 of 200 missing, episode 150' in out
    rep = json.loads((tmp_path / 'c.json').read_text())['completeness']
    assert rep['topics']['observation']['missing_ranges'] == [[1000, 1049]]
    assert rep['topics']['action']['missing'] == 0  # the actions were all kept
    code, out, err = run_cli(capsys, str(cut), '--no-plot', '--strict')
    assert code == 1
    assert err.strip() == (f'prospective-analyze: {cut}: incomplete: /observation seq '
                           '1000..1049; /episode_stats episode 150')
    # the untouched sample is complete: --strict exits 0
    code, out, _ = run_cli(capsys, str(SAMPLE_BAG), '--no-plot', '--strict')
    assert code == 0 and 'complete: every observation (seq 0..7795)' in out


def test_a_lost_action_and_a_lost_report_are_found(tmp_path, capsys):
    cut = copy_bag(SAMPLE_BAG, tmp_path / 'cut2.mcap', keep=lambda m: not (
        (m.topic == '/action' and m.data[-28:-24] == (77).to_bytes(4, 'little'))
        or (m.topic == '/learner_events' and b'"episode":3,' in m.data)
        or (m.topic == '/command' and m.data[-12:-8] == (7).to_bytes(4, 'little'))))
    code, out, err = run_cli(capsys, str(cut), '--no-plot', '--strict')
    assert code == 1
    assert '/action: 1 of 7596 missing, seq 77' in out
    assert '/learner_events: 1 of 200 missing, episode 3' in out
    assert '/command: 1 of 200 missing, episode 7' in out


def test_a_lost_end_of_the_run_is_missing_not_a_shorter_run(tmp_path, capsys):
    """The recording stops at message 12,000 of 16,039 (a restarted recorder that never caught
    up, say), but the teacher's last curriculum_status (latched: such a recorder still gets
    it) says 200 episodes ended: the episodes after the cut are missing, the bag is not a
    complete recording of fewer episodes."""
    count = iter(range(10 ** 6))
    cut = copy_bag(SAMPLE_BAG, tmp_path / 'tail.mcap', keep=lambda m: (
        next(count) < 12000 or m.topic == '/curriculum_status'))
    code, out, err = run_cli(capsys, str(cut), '--no-plot', '--json', str(tmp_path / 't.json'))
    assert code == 0 and err == ''
    rep = json.loads((tmp_path / 't.json').read_text())['completeness']
    assert rep['episodes'] == 200 and not rep['complete']
    for topic in ('command', 'episode_stats', 'learner_events'):
        t = rep['topics'][topic]
        assert t['expected'] == 200 and t['missing'] == 200 - t['present'] > 0
        assert t['missing_ranges'][-1][1] == 199 and t['unexplained'] == t['missing']
    assert 'INCOMPLETE' in out and 'not explained by a reported fault' in out


def split_run(tmp_path: Path, gap: tuple[int, int] = (6000, 6400)) -> list[Path]:
    """The sample as a run in two files, as run_stack.sh leaves it after a recorder restart:
    part 0 ends at message ``gap[0]``, part 1 starts at ``gap[1]`` (what was between is lost)."""
    first = copy_bag(SAMPLE_BAG, tmp_path / 'run.mcap', run_id='run', part=0, stop=gap[0])
    second = copy_bag(SAMPLE_BAG, tmp_path / 'run.part1.mcap', run_id='run', part=1,
                      start=gap[1])
    return [first, second]


def test_a_run_in_two_files_is_one_run_and_its_window_is_reported(tmp_path, capsys):
    first, second = split_run(tmp_path)
    for given in (first, second):  # either file opens the whole run
        code, out, err = run_cli(capsys, str(given), '--no-plot', '--json',
                                 str(tmp_path / 's.json'))
        assert code == 0, err
        s = json.loads((tmp_path / 's.json').read_text())
        assert s['parts'] == [str(first), str(second)] and s['episodes'] >= 190
        assert '(2 files)' in out
    rep = s['completeness']
    obs = rep['topics']['observation']
    assert obs['missing'] > 0 and obs['unexplained'] == 0  # between the parts: a restart
    assert obs['explained'][0]['fault'] == 'recorder restart between run.mcap and run.part1.mcap'
    assert 'all in reported fault windows' in out
    code, _, err = run_cli(capsys, str(first), '--no-plot', '--strict')
    assert code == 1 and '/observation seq' in err  # missing is missing, explained or not


@pytest.mark.parametrize('damage', ['part_missing', 'other_run', 'cut_header', 'cut_short',
                                    'bad_faults'])
def test_a_damaged_run_in_files(tmp_path, capsys, damage):
    """A file of the run missing, of another run, cut inside its header or in the middle, or a
    bad fault log: one line naming the file and what is wrong (exit 2), except a file cut in
    the middle, which is read up to its last complete chunk with a note, and whose loss the
    completeness check reports (--strict: exit 1)."""
    first, second = split_run(tmp_path, gap=(6000, 6000))
    if damage == 'part_missing':
        second.rename(tmp_path / 'run.part2.mcap')
        want = 'run.part2.mcap: a part of run run after a missing one (run.part1.mcap'
    elif damage == 'other_run':
        copy_bag(SAMPLE_BAG, second.with_name('x.mcap'), run_id='other', part=1, start=6000)
        second.with_name('x.mcap').replace(second)
        want = 'run.part1.mcap: expected part 1 of run run, but it holds part 1 of run other'
    elif damage == 'cut_header':
        second.write_bytes(second.read_bytes()[:12])
        want = 'run.part1.mcap: truncated inside the MCAP header'
    elif damage == 'bad_faults':
        (tmp_path / 'run.faults.json').write_text('{"faults": 3}')
        want = 'run.faults.json: not a fault log of run_stack.sh'
    else:
        blob = first.read_bytes()
        first.write_bytes(blob[:len(blob) // 2])
        want = None
    code, out, err = run_cli(capsys, str(first), '--no-plot', '--strict')
    if want is not None:
        assert code == 2 and out == '' and err.count('\n') == 1, err
        assert err.startswith('prospective-analyze: ') and want in err, err
        return
    assert code == 1
    assert 'note:' in err and 'run.mcap: unfinished bag' in err
    assert 'INCOMPLETE' in out and '/observation:' in out
