"""Reading bags without a ROS runtime: the ``mcap`` reader and the ``mcap_ros2`` CDR decoder.

``open_bag(path)`` checks the file and returns a ``Bag``: its topics (type, QoS, count), the
``rosbag2`` metadata, and its messages, raw or decoded. A finished bag is read through its
summary section. A bag without one (its recorder was killed, or the file was cut) is read
record by record up to the last complete chunk; ``Bag.complete`` is False and ``Bag.notes``
says what was lost. Anything that is not a readable ROS 2 bag raises ``BagError`` with one
clear line: a missing, empty or non-MCAP file, a header cut short, a profile other than
``ros2``, a channel that is not CDR with a ``ros2msg`` schema, a message that does not decode.
``open_run(path)`` reads the files of one run as one: a run whose recorder was restarted is
recorded in parts (``NAME.mcap``, ``NAME.part1.mcap``, ...), each naming its run and part in
its ``prospective_repair_recording`` metadata. A part that is missing, that belongs to another
run or that cannot be read is a ``BagError`` naming the file; an unfinished part (its recorder
was killed) is read up to its last complete chunk, with a note.
This module does not import rclpy.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
import contextlib
from dataclasses import dataclass, field
import io
import os
from pathlib import Path
import struct
from typing import BinaryIO

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk
from mcap_ros2.decoder import DecoderFactory
import yaml

from . import BagError, RECORDING_METADATA
from .writer import MESSAGE_ENCODING, PROFILE, SCHEMA_ENCODING, split_type

MAGIC = bytes((137, 77, 67, 65, 80, 48, 13, 10))
_RECORD_HEAD = struct.Struct('<BQ')
_MAX_RECORD = 1 << 31  # a longer record is damage, not data


@dataclass
class Topic:
    """A channel of the bag."""

    name: str
    type_name: str
    channel_id: int
    offered_qos: list[dict]
    qos_yaml: str
    type_hash: str
    count: int = 0


@dataclass(frozen=True, slots=True)
class BagMessage:
    """One recorded message: its topic, times (ns since the epoch) and CDR bytes."""

    topic: str
    type_name: str
    log_time: int
    publish_time: int
    sequence: int
    data: bytes


@dataclass
class Bag:
    """An opened bag. ``messages`` and ``decoded`` read the file again on each call."""

    path: Path
    size: int
    profile: str
    library: str
    complete: bool
    topics: dict[str, Topic]
    metadata: dict = field(default_factory=dict)  # the last rosbag2 serialized_metadata
    ros_distro: str = ''
    chunks: int = 0
    readable_bytes: int = 0  # where the last complete record ends
    notes: list[str] = field(default_factory=list)
    recording: dict = field(default_factory=dict)  # the last prospective_repair_recording record
    _schemas: dict[int, Schema] = field(default_factory=dict, repr=False)
    _channels: dict[int, Channel] = field(default_factory=dict, repr=False)

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.topics.values())

    def topic(self, name: str, type_name: str | None = None) -> Topic | None:
        """The topic by name (``/x`` or ``x``); BagError if it has another type."""
        t = self.topics.get(name if name.startswith('/') else '/' + name)
        if t is not None and type_name is not None and t.type_name != type_name:
            raise BagError(f'{self.path}: topic {t.name} has type {t.type_name}, expected '
                           f'{type_name}')
        return t

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """The messages in the order they were recorded, optionally of some topics only."""
        names = None if topics is None else {n if n.startswith('/') else '/' + n for n in topics}
        try:
            with open(self.path, 'rb') as fh:
                if self.complete:
                    reader = SeekingReader(fh)
                    for _, channel, msg in reader.iter_messages(
                            topics=None if names is None else sorted(names),
                            log_time_order=False):
                        yield self._message(channel, msg)
                else:
                    for _, _, rec in _records(fh, self.readable_bytes):
                        if isinstance(rec, Message):
                            channel = self._channels.get(rec.channel_id)
                            if channel is None:
                                raise BagError(f'{self.path}: a message on channel '
                                               f'{rec.channel_id}, which was never defined')
                            if names is None or channel.topic in names:
                                yield self._message(channel, rec)
        except OSError as exc:
            raise BagError(f'{self.path}: {exc.strerror}') from None
        except _Truncated as exc:
            raise BagError(f'{self.path}: changed while it was read ({exc.reason})') from None
        except (McapError, struct.error, ValueError, EOFError) as exc:
            raise BagError(f'{self.path}: damaged: {exc}') from None

    def _message(self, channel: Channel, msg: Message) -> BagMessage:
        return BagMessage(channel.topic, self._schemas[channel.schema_id].name, msg.log_time,
                          msg.publish_time, msg.sequence, msg.data)

    def decoded(self, topics: Iterable[str] | None = None) -> Iterator[tuple[BagMessage, object]]:
        """``(message, decoded)`` pairs; the decoded objects have the message's fields as
        attributes (``mcap_ros2``'s dynamic types)."""
        factory = DecoderFactory()
        decoders = {}
        index: dict[str, int] = {}
        for m in self.messages(topics):
            dec = decoders.get(m.topic)
            if dec is None:
                t = self.topics[m.topic]
                schema = self._schemas[self._channels[t.channel_id].schema_id]
                try:
                    # The vendored msg parser prints its complaint too: the BagError says it.
                    with contextlib.redirect_stderr(io.StringIO()):
                        dec = factory.decoder_for(MESSAGE_ENCODING, schema)
                except Exception as exc:  # noqa: BLE001 - the schema text is the bag's
                    raise BagError(f'{self.path}: the schema of {m.topic} ({t.type_name}) does '
                                   f'not parse: {exc}') from None
                decoders[m.topic] = dec
            n = index[m.topic] = index.get(m.topic, 0) + 1
            try:
                obj = dec(m.data)
            except Exception as exc:  # noqa: BLE001 - any failure is a bad message
                raise BagError(f'{self.path}: message {n} on {m.topic} does not decode as '
                               f'{m.type_name}: {exc or type(exc).__name__}') from None
            yield m, obj


def open_bag(path: str | os.PathLike) -> Bag:
    """Open and check a bag (a ``.mcap`` file, or a rosbag2 folder holding one)."""
    p = Path(path)
    if p.is_dir():
        found = sorted(p.glob('*.mcap'))
        if len(found) != 1:
            raise BagError(f'{p}: a folder with {len(found)} .mcap files; name the file')
        p = found[0]
    try:
        size = p.stat().st_size
        fh = open(p, 'rb')
    except FileNotFoundError:
        raise BagError(f'{p}: no such file') from None
    except OSError as exc:
        raise BagError(f'{p}: {exc.strerror}') from None
    with fh:
        if size == 0:
            raise BagError(f'{p}: empty file (0 bytes), nothing was recorded')
        head = fh.read(len(MAGIC))
        if head != MAGIC[:len(head)]:
            raise BagError(f'{p}: not an MCAP file (it starts with {head!r})')
        if size <= len(MAGIC):
            raise BagError(f'{p}: truncated at {size} bytes, before the MCAP header')
        try:
            first = next(_records(fh, size, start=len(MAGIC)), None)
        except _Truncated as exc:
            raise BagError(f'{p}: truncated inside the MCAP header ({exc.reason})') from None
        if first is None or not isinstance(first[2], Header):
            raise BagError(f'{p}: not an MCAP file (no header record after the magic)')
        header: Header = first[2]
        if header.profile != PROFILE:
            raise BagError(f'{p}: MCAP profile {header.profile!r}, not {PROFILE!r}: not a ROS 2 '
                           'bag')
        bag = Bag(path=p, size=size, profile=header.profile, library=header.library,
                  complete=False, topics={})
        if not _read_summary(fh, bag):
            _scan(fh, bag)
    _check_channels(bag)
    return bag


# -- finished bags: the summary section ----------------------------------------------------------
def _read_summary(fh: BinaryIO, bag: Bag) -> bool:
    """Fill ``bag`` from the summary section; False when the file has none (not finished)."""
    if bag.size < 2 * len(MAGIC) + 30:
        return False
    fh.seek(bag.size - len(MAGIC))
    if fh.read(len(MAGIC)) != MAGIC:
        return False
    try:
        fh.seek(0)
        reader = SeekingReader(fh)
        summary = reader.get_summary()
        if summary is None or summary.statistics is None:
            return False
        metadata = list(reader.iter_metadata())
    except (McapError, struct.error, ValueError, EOFError, StopIteration):
        return False
    bag.complete = True
    bag.readable_bytes = bag.size
    bag._schemas = dict(summary.schemas)
    bag._channels = dict(summary.channels)
    bag.chunks = len(summary.chunk_indexes)
    counts = summary.statistics.channel_message_counts
    for cid, channel in summary.channels.items():
        _add_topic(bag, channel, counts.get(cid, 0))
    for rec in metadata:
        _take_metadata(bag, rec)
    return True


# -- unfinished bags: record by record up to the last complete one -------------------------------
class _Truncated(Exception):
    def __init__(self, offset: int, reason: str) -> None:
        super().__init__(reason)
        self.offset, self.reason = offset, reason


def _records(fh: BinaryIO, end: int,
             start: int | None = None) -> Iterator[tuple[int, int, object]]:
    """``(offset, end offset, record)`` of the data section from ``start`` (default: after the
    magic) to ``end``; a chunk's records come before the chunk itself, and a record not needed
    here (an index) comes as None. Stops at the DataEnd record; raises _Truncated at the first
    record that is cut short or damaged."""
    pos = len(MAGIC) if start is None else start
    fh.seek(pos)
    while pos < end:
        head = fh.read(_RECORD_HEAD.size)
        if len(head) < _RECORD_HEAD.size:
            raise _Truncated(pos, 'a record header is cut short')
        opcode, length = _RECORD_HEAD.unpack(head)
        if length > _MAX_RECORD:
            raise _Truncated(pos, f'a record claims {length} bytes')
        body = fh.read(length)
        stop = pos + _RECORD_HEAD.size + length
        if len(body) < length or stop > end:
            raise _Truncated(pos, f'a record of {length} bytes is cut short '
                             f'({len(body)} present)')
        try:
            rec = _parse(opcode, body)
            if isinstance(rec, Chunk):
                inner = breakup_chunk(rec, validate_crc=True)
        except Exception as exc:  # noqa: BLE001 - whatever fails to parse is damage
            raise _Truncated(pos, f'a damaged record ({type(exc).__name__}: {exc})') from None
        if isinstance(rec, Chunk):
            for r in inner:
                yield pos, stop, r
        yield pos, stop, rec  # None for a record this reader skips (an index)
        if isinstance(rec, (DataEnd, Footer)):
            return
        pos = stop


_PARSERS = {Opcode.HEADER: Header.read, Opcode.SCHEMA: Schema.read, Opcode.CHANNEL: Channel.read,
            Opcode.CHUNK: Chunk.read, Opcode.METADATA: Metadata.read,
            Opcode.DATA_END: DataEnd.read, Opcode.FOOTER: Footer.read}


def _parse(opcode: int, body: bytes):
    stream = ReadDataStream(io.BytesIO(body))
    if opcode == Opcode.MESSAGE:
        return Message.read(stream, len(body))
    parser = _PARSERS.get(opcode)
    return None if parser is None else parser(stream)  # indexes are not needed here


def _scan(fh: BinaryIO, bag: Bag) -> None:
    """One pass over an unfinished bag: channels, schemas, counts, metadata, the last complete
    record."""
    counts: dict[int, int] = {}
    good = len(MAGIC)
    last_chunk_end = None
    reason = 'the file ends without a summary section'
    try:
        for _, stop, rec in _records(fh, bag.size):
            good = stop
            if isinstance(rec, Schema):
                bag._schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                bag._channels[rec.id] = rec
            elif isinstance(rec, Message):
                counts[rec.channel_id] = counts.get(rec.channel_id, 0) + 1
            elif isinstance(rec, Chunk):
                bag.chunks += 1
                last_chunk_end = stop
            elif isinstance(rec, Metadata):
                _take_metadata(bag, rec)
            elif isinstance(rec, DataEnd):
                reason = 'the summary section is missing or damaged'
    except _Truncated as exc:
        reason = f'{exc.reason} at byte {exc.offset}'
    bag.readable_bytes = good
    for cid, channel in bag._channels.items():
        _add_topic(bag, channel, counts.get(cid, 0))
    lost = bag.size - good
    where = ('no complete chunk' if last_chunk_end is None
             else f'{bag.chunks} complete chunks, up to byte {good}')
    bag.notes.append(f'{bag.path}: unfinished bag ({reason}); read {where} of {bag.size}'
                     f'{f", {lost} bytes after it lost" if lost else ""}')


# -- both -----------------------------------------------------------------------------------------
def _add_topic(bag: Bag, channel: Channel, count: int) -> None:
    schema = bag._schemas.get(channel.schema_id)
    if schema is None:
        raise BagError(f'{bag.path}: topic {channel.topic} has no schema (schema id '
                       f'{channel.schema_id})')
    qos_text = channel.metadata.get('offered_qos_profiles', '')
    try:
        qos = yaml.safe_load(qos_text) if qos_text else []
    except yaml.YAMLError:
        qos = None
    if not isinstance(qos, list) or not all(isinstance(q, dict) for q in qos):
        raise BagError(f'{bag.path}: topic {channel.topic}: offered_qos_profiles is not a YAML '
                       'list of QoS profiles')
    bag.topics[channel.topic] = Topic(channel.topic, schema.name, channel.id, qos, qos_text,
                                      channel.metadata.get('topic_type_hash', ''), count)


def _take_metadata(bag: Bag, rec: Metadata) -> None:
    if rec.name == RECORDING_METADATA:
        bag.recording = dict(rec.metadata)  # the last one counts (the one written at the end)
        return
    if rec.name != 'rosbag2':
        return
    text = rec.metadata.get('serialized_metadata', '')
    try:
        doc = yaml.safe_load(text) if text else {}
    except yaml.YAMLError:
        doc = None
    if not isinstance(doc, dict):
        bag.notes.append(f'{bag.path}: the rosbag2 metadata record does not parse; ignored')
        return
    bag.metadata = doc  # the last one counts, as for rosbag2
    bag.ros_distro = str(doc.get('ros_distro') or rec.metadata.get('ROS_DISTRO', ''))


def _check_channels(bag: Bag) -> None:
    for cid, channel in bag._channels.items():
        schema = bag._schemas[channel.schema_id]
        if channel.message_encoding != MESSAGE_ENCODING:
            raise BagError(f'{bag.path}: topic {channel.topic} is encoded as '
                           f'{channel.message_encoding!r}, not {MESSAGE_ENCODING!r}')
        if schema.encoding != SCHEMA_ENCODING:
            raise BagError(f'{bag.path}: topic {channel.topic} has a {schema.encoding!r} '
                           f'schema, not {SCHEMA_ENCODING!r}')
        try:
            split_type(schema.name)
        except BagError:
            raise BagError(f'{bag.path}: topic {channel.topic} has the type {schema.name!r}, '
                           'not pkg/msg/Type') from None


# -- runs in several files -----------------------------------------------------------------------
PART_SUFFIX = '.part'


@dataclass
class RunBags:
    """The files of one run, in part order."""

    run_id: str
    parts: list[Bag]
    faults: list[dict] = field(default_factory=list)  # the supervisor's fault log, if any
    notes: list[str] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        return all(b.complete for b in self.parts)

    @property
    def path(self) -> Path:
        return self.parts[0].path

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[tuple[int, BagMessage]]:
        """``(part index, message)`` of every part in turn."""
        for i, bag in enumerate(self.parts):
            for m in bag.messages(topics):
                yield i, m


def part_path(first: Path, part: int) -> Path:
    """``NAME.mcap`` for part 0, ``NAME.partN.mcap`` for part N."""
    if part == 0:
        return first
    return first.with_name(f'{first.stem}{PART_SUFFIX}{part}{first.suffix}')


def faults_path(first: Path) -> Path:
    """Where ``run_stack.sh`` writes the fault log of the run recorded in ``first``."""
    return first.with_name(f'{first.stem}.faults.json')


def _part_of(bag: Bag) -> tuple[str | None, int]:
    rec = bag.recording
    try:
        part = int(rec.get('part', 0))
    except ValueError:
        raise BagError(f'{bag.path}: its recording metadata has a bad part number '
                       f'{rec.get("part")!r}') from None
    return rec.get('run_id'), part


def open_run(path: str | os.PathLike) -> RunBags:
    """The run recorded in ``path`` (its first file, ``NAME.mcap``) and the parts beside it
    (``NAME.part1.mcap``, ...). A later part given as ``path`` opens the whole run too."""
    import json
    p = Path(path)
    if p.is_dir():
        p = Path(open_bag(p).path)
    stem = p.stem
    if PART_SUFFIX in stem and stem.rsplit(PART_SUFFIX, 1)[1].isdigit():
        p = p.with_name(stem.rsplit(PART_SUFFIX, 1)[0] + p.suffix)  # a later part: the first
    first = open_bag(p)
    run_id, part = _part_of(first)
    if part != 0:
        raise BagError(f'{first.path}: holds part {part} of run {run_id}, not its first part')
    parts = [first]
    n = 1
    while True:
        q = part_path(first.path, n)
        if not q.exists():
            break
        bag = open_bag(q)
        rid, k = _part_of(bag)
        if rid != run_id or k != n:
            raise BagError(f'{q}: expected part {n} of run {run_id}, but it holds part {k} of '
                           f'run {rid}')
        parts.append(bag)
        n += 1
    later = sorted(x.name for x in first.path.parent.glob(f'{first.path.stem}{PART_SUFFIX}*'
                                                             f'{first.path.suffix}')
                   if x.name not in {b.path.name for b in parts})
    if later:
        raise BagError(f'{first.path.parent / later[0]}: a part of run {run_id} after a missing '
                       f'one ({part_path(first.path, n).name} is not there)')
    run = RunBags(run_id or first.path.stem, parts)
    fp = faults_path(first.path)
    if fp.exists():
        try:
            doc = json.loads(fp.read_text(encoding='utf-8'))
            faults = doc['faults']
            if not isinstance(faults, list) or not all(isinstance(f, dict) for f in faults):
                raise TypeError
        except (OSError, ValueError, KeyError, TypeError):
            raise BagError(f'{fp}: not a fault log of run_stack.sh (expected JSON with a list '
                           '"faults")') from None
        run.faults = faults
    for b in parts:
        run.notes += b.notes
    return run
