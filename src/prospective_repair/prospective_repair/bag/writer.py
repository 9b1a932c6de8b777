"""The rosbag2 MCAP layout, written with the ``mcap`` package (rosbag2 is not installable here).

What ``rosbag2_storage_mcap`` (Jazzy) writes, and so what this writer writes:

- the header's profile is ``ros2``; messages are pre-serialized CDR (``cdr``), one channel per
  topic under its fully qualified name;
- one schema per type, named ``pkg/msg/Type``, encoding ``ros2msg``, whose text is the type's
  ``.msg`` file followed by each dependency once, depth first in sorted order, after a line of
  80 ``=`` and a ``MSG: pkg/Type`` line (``message_definition``, as rosbag2's
  ``MessageDefinitionCache`` builds it from the packages' share folders);
- each channel's metadata holds ``offered_qos_profiles`` (the publishers' QoS, a YAML list as
  rosbag2 metadata version 9 dumps it) and ``topic_type_hash`` (the ``RIHS01_`` hash);
- each message has its log time (when it was received) and publish time, nanoseconds since the
  epoch;
- a metadata record named ``rosbag2`` with ``serialized_metadata`` (the bag's ``BagMetadata``
  as YAML, version 9, with ``ros_distro``), written at the start and again, with the counts, at
  the end, where rosbag2 readers take the last one;
- chunks with message indexes, and the summary section (schemas, channels, statistics, chunk and
  metadata indexes, summary offsets) when the bag is closed.

Chunks are written to the file (``os.write``, no user-space buffer) as soon as they are full or
``flush`` is called, so a process killed without warning loses at most the open chunk: at most
``chunk_size`` bytes of uncompressed messages. This module does not import rclpy.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
import functools
import json
import os
from pathlib import Path
import re
import sys
import time

from mcap.writer import CompressionType, IndexType, Writer
import yaml

from . import BagError

ROS_DISTRO = 'jazzy'
METADATA_VERSION = 9  # rosbag2's BagMetadata version on Jazzy
PROFILE = 'ros2'
MESSAGE_ENCODING = 'cdr'
SCHEMA_ENCODING = 'ros2msg'
DEFAULT_CHUNK_SIZE = 256 * 1024
COMPRESSIONS = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                'none': CompressionType.NONE}
LIBRARY = 'prospective_repair.bag.writer (rosbag2_storage_mcap layout)'

# RMW_DURATION_INFINITE as rosbag2 writes it.
INFINITE = {'sec': 9223372036, 'nsec': 854775807}
QOS_KEYS = ('history', 'depth', 'reliability', 'durability', 'deadline', 'lifespan',
            'liveliness', 'liveliness_lease_duration', 'avoid_ros_namespace_conventions')


# -- message definitions ----------------------------------------------------------------------
_TYPE_NAME = re.compile(r'^([a-zA-Z][a-zA-Z0-9_]*)/((?:msg|srv)/)?([a-zA-Z][a-zA-Z0-9_]*)$')
# A field's type at the start of a line of a .msg file ("pkg/Type" in "pkg/Type[] name").
_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_PRIMITIVES = frozenset({'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16',
                         'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string'})
_DELIMITER = '=' * 80 + '\n'


def split_type(type_name: str) -> tuple[str, str, str]:
    """``pkg/msg/Type`` or ``pkg/Type`` -> (package, 'msg', Type); BagError otherwise."""
    m = _TYPE_NAME.match(type_name)
    if not m:
        raise BagError(f'type name {type_name!r} is not pkg/msg/Type')
    return m.group(1), (m.group(2) or 'msg/').rstrip('/'), m.group(3)


def share_dir(package: str) -> Path:
    """The share folder of an installed interface package (the ament index, else the
    interpreter's ``share/``)."""
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory(package))
    except Exception:  # noqa: BLE001 - not in the ament index: try the prefix below
        pass
    for prefix in (sys.prefix, os.path.dirname(os.path.dirname(sys.executable))):
        candidate = Path(prefix) / 'share' / package
        if candidate.is_dir():
            return candidate
    raise BagError(f'interface package {package!r} is not installed (no share/{package})')


@functools.lru_cache(maxsize=None)
def _msg_file(type_name: str) -> str:
    package, kind, name = split_type(type_name)
    path = share_dir(package) / kind / f'{name}.msg'
    try:
        return path.read_text(encoding='utf-8')
    except OSError:
        raise BagError(f'no message definition for {type_name} ({path} is missing)') from None


def _dependencies(text: str, package: str) -> list[str]:
    deps = set()
    for m in _FIELD_TYPE.finditer(text):
        t = m.group(1)
        if t in _PRIMITIVES:
            continue
        deps.add(t if '/' in t else f'{package}/{t}')
    return sorted(deps)


@functools.lru_cache(maxsize=None)
def message_definition(type_name: str) -> str:
    """The full ``ros2msg`` text of a type, dependencies included, as rosbag2 writes it."""
    seen: set[str] = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise BagError(f'message definition of {type_name} nests too deeply')
        text = _msg_file(name)
        out = text
        for dep in _dependencies(text, split_type(name)[0]):
            if dep not in seen:
                seen.add(dep)
                out += '\n' + _DELIMITER + f'MSG: {dep}\n' + append(dep, depth - 1)
        return out

    return append(type_name, 50)


@functools.lru_cache(maxsize=None)
def type_hash(type_name: str) -> str:
    """The type's ``RIHS01_`` hash from its type description file, '' when there is none."""
    package, kind, name = split_type(type_name)
    try:
        doc = json.loads((share_dir(package) / kind / f'{name}.json').read_text('utf-8'))
    except (OSError, ValueError, BagError):
        return ''
    full = f'{package}/{kind}/{name}'
    for entry in doc.get('type_hashes', []):
        if entry.get('type_name') == full:
            return str(entry.get('hash_string', ''))
    return ''


# -- YAML as yaml-cpp dumps it ------------------------------------------------------------------
_PLAIN = re.compile(r'^[A-Za-z0-9_/.][A-Za-z0-9_/.\-]*$')


def _scalar(v: object) -> str:
    if v is None:
        return '~'
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, int):
        return str(v)
    s = str(v)
    if _PLAIN.match(s) and yaml.safe_load(s) == s:
        return s
    return json.dumps(s)


def _yaml_lines(obj: object, indent: int) -> list[str]:
    pad = ' ' * indent
    lines: list[str] = []
    if isinstance(obj, Mapping):
        for k, v in obj.items():
            if isinstance(v, Mapping) and v:
                lines.append(f'{pad}{k}:')
                lines += _yaml_lines(v, indent + 2)
            elif isinstance(v, (list, tuple)) and v:
                lines.append(f'{pad}{k}:')
                lines += _yaml_lines(v, indent + 2)
            elif isinstance(v, (list, tuple)):
                lines.append(f'{pad}{k}: []')
            elif isinstance(v, Mapping):
                lines.append(f'{pad}{k}: ~')
            else:
                lines.append(f'{pad}{k}: {_scalar(v)}')
    else:
        for item in obj:
            if isinstance(item, (Mapping, list, tuple)) and item:
                sub = _yaml_lines(item, indent + 2)
                sub[0] = f'{pad}- ' + sub[0][indent + 2:]
                lines += sub
            else:
                lines.append(f'{pad}- {_scalar(item)}')
    return lines


def to_yaml(obj: object) -> str:
    """Block-style YAML in yaml-cpp's layout (what ``YAML::Dump`` gives rosbag2), no final
    newline. Empty lists are ``[]``, empty mappings and None ``~``."""
    if isinstance(obj, (list, tuple)) and not obj:
        return '[]'
    return '\n'.join(_yaml_lines(obj, 0))


def qos_profile(history: str = 'unknown', depth: int = 0, reliability: str = 'reliable',
                durability: str = 'volatile', deadline: Mapping[str, int] | None = None,
                lifespan: Mapping[str, int] | None = None, liveliness: str = 'automatic',
                liveliness_lease_duration: Mapping[str, int] | None = None,
                avoid_ros_namespace_conventions: bool = False) -> dict:
    """One offered QoS profile as rosbag2 records it (policies as rmw's strings; durations as
    ``{'sec', 'nsec'}``, infinite by default). What discovery reports of a publisher is history
    ``unknown`` and depth 0: DDS does not announce them."""
    return {'history': history, 'depth': int(depth), 'reliability': reliability,
            'durability': durability, 'deadline': dict(deadline or INFINITE),
            'lifespan': dict(lifespan or INFINITE), 'liveliness': liveliness,
            'liveliness_lease_duration': dict(liveliness_lease_duration or INFINITE),
            'avoid_ros_namespace_conventions': bool(avoid_ros_namespace_conventions)}


def qos_profiles_yaml(profiles: Iterable[Mapping]) -> str:
    """The ``offered_qos_profiles`` channel metadata: ``serialize_rclcpp_qos_vector``'s text."""
    return to_yaml([{k: p[k] for k in QOS_KEYS} for p in profiles])


# -- the writer ---------------------------------------------------------------------------------
class _FileSink:
    """A file written with ``os.write`` and no user-space buffer: what the mcap writer hands
    over is in the kernel at once and survives the process being killed."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.pos = 0

    def write(self, data: bytes | bytearray | memoryview) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self.fd, view)
            view = view[n:]
        self.pos += len(data)
        return len(data)

    def tell(self) -> int:
        return self.pos

    def flush(self) -> None:
        pass


@dataclass
class TopicRecord:
    """A topic of the bag being written, with what it has received so far."""

    name: str
    type_name: str
    channel_id: int
    offered_qos: list[dict]
    type_hash: str
    count: int = 0
    size: int = 0  # bytes of messages
    first_log_time: int | None = None
    last_log_time: int | None = None
    extra: dict = field(default_factory=dict)


class BagWriter:
    """Writes one rosbag2-layout MCAP file. ``add_topic`` each topic, ``write`` serialized
    messages, ``close`` to write the summary section (a bag that is not closed is readable up
    to its last complete chunk, see ``reader``)."""

    def __init__(self, path: str | os.PathLike, chunk_size: int = DEFAULT_CHUNK_SIZE,
                 compression: str = 'zstd', overwrite: bool = False,
                 ros_distro: str = ROS_DISTRO) -> None:
        if compression not in COMPRESSIONS:
            raise BagError(f'compression {compression!r}: expected one of '
                           f'{", ".join(COMPRESSIONS)}')
        if chunk_size < 1:
            raise BagError(f'chunk_size {chunk_size}: expected a positive number of bytes')
        self.path = Path(path)
        self.chunk_size = int(chunk_size)
        self.compression = compression
        self.ros_distro = ros_distro
        flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, flags, 0o644)
        except FileExistsError:
            raise BagError(f'{self.path} exists already (choose another name, or overwrite)') \
                from None
        except OSError as exc:
            raise BagError(f'cannot create {self.path}: {exc.strerror}') from None
        self._sink = _FileSink(fd)
        self._mcap = Writer(self._sink, chunk_size=self.chunk_size,
                            compression=COMPRESSIONS[compression], index_types=IndexType.ALL,
                            repeat_channels=True, repeat_schemas=True, use_chunking=True,
                            use_statistics=True, use_summary_offsets=True, enable_crcs=True)
        self._mcap.start(profile=PROFILE, library=LIBRARY)
        self.topics: dict[str, TopicRecord] = {}
        self._schemas: dict[str, int] = {}
        self.message_count = 0
        self.pending = 0  # messages in the open chunk (lost if the process is killed now)
        self.chunks = 0
        self._t_chunk = time.monotonic()
        self.closed = False
        self._write_bag_metadata()  # rosbag2 writes it at the start too

    # -- topics and messages ------------------------------------------------------------------
    def add_topic(self, name: str, type_name: str, offered_qos: Iterable[Mapping] = (),
                  definition: str | None = None) -> TopicRecord:
        """Register a topic (fully qualified name) once, with its publishers' QoS profiles."""
        if name in self.topics:
            return self.topics[name]
        split_type(type_name)
        if not name.startswith('/'):
            raise BagError(f'topic {name!r}: a bag holds fully qualified names (/name)')
        pos = self._sink.pos
        schema_id = self._schemas.get(type_name)
        if schema_id is None:
            text = message_definition(type_name) if definition is None else definition
            schema_id = self._mcap.register_schema(name=type_name, encoding=SCHEMA_ENCODING,
                                                   data=text.encode('utf-8'))
            self._schemas[type_name] = schema_id
        profiles = [dict(p) for p in offered_qos]
        thash = type_hash(type_name)
        channel_id = self._mcap.register_channel(
            topic=name, message_encoding=MESSAGE_ENCODING, schema_id=schema_id,
            metadata={'offered_qos_profiles': qos_profiles_yaml(profiles),
                      'topic_type_hash': thash})
        if self._sink.pos != pos:  # registering closed a full chunk
            self._chunk_written()
        rec = TopicRecord(name, type_name, channel_id, profiles, thash)
        self.topics[name] = rec
        return rec

    def write(self, topic: str, data: bytes, log_time: int, publish_time: int | None = None
              ) -> None:
        """Append one serialized message; times in nanoseconds since the epoch."""
        rec = self.topics.get(topic)
        if rec is None:
            raise BagError(f'topic {topic!r} was not added to the bag')
        pos = self._sink.pos
        rec.count += 1
        self._mcap.add_message(channel_id=rec.channel_id, log_time=log_time, data=data,
                               publish_time=log_time if publish_time is None else publish_time,
                               sequence=rec.count)
        rec.size += len(data)
        if rec.first_log_time is None:
            rec.first_log_time = log_time
        rec.last_log_time = log_time
        self.message_count += 1
        if self._sink.pos != pos:  # the message closed a chunk, which is on disk now
            self._chunk_written()
        else:
            self.pending += 1

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """An MCAP metadata record (written to the file at once, outside the chunks)."""
        self._mcap.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def _chunk_written(self) -> None:
        self.chunks += 1
        self.pending = 0
        self._t_chunk = time.monotonic()

    def flush(self) -> None:
        """Close the open chunk now (when it holds messages) and hand it to the kernel."""
        if self.pending:
            self._mcap.flush()
            self._chunk_written()

    def flush_if_older(self, seconds: float) -> bool:
        """``flush`` if the open chunk has messages and the last chunk is ``seconds`` old."""
        if self.pending and time.monotonic() - self._t_chunk >= seconds:
            self.flush()
            return True
        return False

    @property
    def bytes_written(self) -> int:
        return self._sink.pos

    # -- the end --------------------------------------------------------------------------------
    def close(self) -> None:
        """Write the last chunk, the final ``rosbag2`` metadata and the summary section; fsync."""
        if self.closed:
            return
        self.closed = True
        try:
            self.flush()
            self._write_bag_metadata()
            self._mcap.finish()
            os.fsync(self._sink.fd)
        except OSError as exc:
            raise BagError(f'writing {self.path} failed: {exc.strerror}') from None
        finally:
            os.close(self._sink.fd)
        try:
            dirfd = os.open(self.path.parent, os.O_RDONLY)
            try:
                os.fsync(dirfd)
            finally:
                os.close(dirfd)
        except OSError:
            pass

    def abandon(self) -> None:
        """Close the file without a summary (what a crash leaves; for tests)."""
        if not self.closed:
            self.closed = True
            os.close(self._sink.fd)

    def bag_metadata(self) -> dict:
        """The bag's rosbag2 ``BagMetadata`` (version 9) as a mapping."""
        times = [t for r in self.topics.values() for t in (r.first_log_time, r.last_log_time)
                 if t is not None]
        start = min(times) if times else 0
        duration = (max(times) - start) if times else 0
        topics = [{'topic_metadata': {'name': r.name, 'type': r.type_name,
                                      'serialization_format': MESSAGE_ENCODING,
                                      'offered_qos_profiles': [
                                          {k: p[k] for k in QOS_KEYS} for p in r.offered_qos],
                                      'type_description_hash': r.type_hash},
                   'message_count': r.count} for r in self.topics.values()]
        name = self.path.name
        return {
            'version': METADATA_VERSION, 'storage_identifier': 'mcap',
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': self.message_count, 'topics_with_message_count': topics,
            'compression_format': '', 'compression_mode': '',
            'relative_file_paths': [name],
            'files': [{'path': name, 'starting_time': {'nanoseconds_since_epoch': start},
                       'duration': {'nanoseconds': duration},
                       'message_count': self.message_count}],
            'custom_data': None, 'ros_distro': self.ros_distro,
        }

    def _write_bag_metadata(self) -> None:
        # The ROS_DISTRO key is what Humble and Iron wrote; Jazzy keeps the distro in
        # serialized_metadata and reads either.
        self._mcap.add_metadata('rosbag2', {'serialized_metadata': to_yaml(self.bag_metadata()),
                                            'ROS_DISTRO': self.ros_distro})

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
