"""What a complete recording of a run holds, and what a run's bag(s) miss of it.

A run of the stack publishes, in lock step, observations numbered by ``seq`` from 0 without a
gap and one action per observation that does not end an episode (the action carries the
``seq`` it answers); and per episode one ``command`` (teacher), one ``episode_stats``
(simulator) and one ``learner_events`` report (learner). Re-sent copies are allowed (a
lock-step re-send, a latched history received again by a restarted recorder) and counted as
repeats. ``check_run`` compares a run's messages (every part of it, ``reader.open_run``) with
that and returns, per topic, how many are expected, present and missing, and the missing ones
as ranges of ``seq`` or episode numbers.

A missing range can be explained by a fault the supervisor reported (``run_stack.sh`` writes
``NAME.faults.json`` beside the bag): a recorder restart loses what was published between the
last chunk of one part and the first message of the next (a range between two parts); a
simulator killed after it took a ``seq`` and before it published that observation leaves that
one number unused (its successor restarts the cut episode at the next ``seq``); a learner
killed between an episode's last step and its report leaves that report missing (the teacher
records the episode without events after ``report_timeout``). Each such range is marked with
the fault that explains it; ``complete`` is true only when nothing at all is missing.

How many episodes the run had is the last episode seen, or more if a ``curriculum_status``
message (latched: a late or restarted recorder receives the last one) says more had ended: a
recording that lost the end of a run (a restarted recorder that never caught up, say) misses
those episodes' messages, it is not a complete recording of fewer episodes.

The observation and action fields are read from the CDR bytes by the label of their layout
(``seq,episode,step,...``), so any layout the nodes send is read, without ROS.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
import json
import struct

from . import BagError
from .reader import RunBags

CHECKED = ('observation', 'action', 'command', 'episode_stats', 'learner_events')
STATUS = 'curriculum_status'  # read for how many episodes had ended, not checked
# How far outside a fault's reported time a loss still counts as its cost: the supervisor
# notices a death within its 0.5 s poll; a learner's missing report shows after the
# teacher's report_timeout (10 s) plus the new learner's start.
FAULT_SLACK_BEFORE_NS = 2_000_000_000
FAULT_SLACK_AFTER_NS = 30_000_000_000


def ranges(numbers: Iterable[int]) -> list[list[int]]:
    """Sorted integers as ``[first, last]`` runs."""
    out: list[list[int]] = []
    for n in sorted(numbers):
        if out and n == out[-1][1] + 1:
            out[-1][1] = n
        else:
            out.append([n, n])
    return out


def format_ranges(rs: list[list[int]], limit: int = 6) -> str:
    parts = [str(a) if a == b else f'{a}..{b}' for a, b in rs[:limit]]
    if len(rs) > limit:
        parts.append(f'... ({len(rs) - limit} more ranges)')
    return ', '.join(parts)


class _MultiArray:
    """The values of a serialized ``Float64MultiArray`` / ``Int32MultiArray`` by field name
    (the label of its one layout dimension), read with ``struct`` only."""

    def __init__(self, typecode: str, fields: tuple[str, ...]) -> None:
        self.typecode, self.size = typecode, (8 if typecode == 'd' else 4)
        self.fields = fields
        self._layouts: dict[bytes, tuple[int, struct.Struct, tuple[int, ...]] | None] = {}

    def __call__(self, buf: bytes) -> tuple | None:
        """The named fields' values, or None when the message is not such an array."""
        try:
            if buf[0] != 0 or buf[1] not in (0, 1):
                return None
            endian = '<' if buf[1] == 1 else '>'
            ndim, n_chars = struct.unpack_from(endian + '2I', buf, 4)
            if ndim != 1:
                return None
            key = buf[1:2] + buf[12:12 + n_chars]
            layout = self._layouts.get(key, False)
            if layout is False:
                layout = self._layouts[key] = self._layout(buf, endian, n_chars)
            if layout is None:
                return None
            start, values, idx = layout
            v = values.unpack_from(buf, start)
            return tuple(v[i] for i in idx)
        except (IndexError, struct.error):
            return None

    def _layout(self, buf: bytes, endian: str, n_chars: int):
        label = buf[12:12 + n_chars].rstrip(b'\0').decode('ascii', 'replace').split(',')
        if not all(f in label for f in self.fields):
            return None
        pos = 4 + (12 + n_chars - 4 + 3) // 4 * 4 + 8  # past the label, size and stride
        (n,) = struct.unpack_from(endian + 'I', buf, pos + 4)  # after data_offset
        start = 4 + (pos + 8 - 4 + self.size - 1) // self.size * self.size
        if n < len(label) or start + n * self.size > len(buf):
            return None
        return (start, struct.Struct(f'{endian}{len(label)}{self.typecode}'),
                tuple(label.index(f) for f in self.fields))


_OBS = _MultiArray('d', ('seq', 'episode', 'step', 'episode_start', 'episode_end'))
_ACT = _MultiArray('i', ('seq',))
_CMD = _MultiArray('i', ())


def _command_episode(buf: bytes) -> int | None:
    """A command's episode: the first value (its fields are positional, not labelled)."""
    try:
        if buf[0] != 0 or buf[1] not in (0, 1):
            return None
        endian = '<' if buf[1] == 1 else '>'
        (ndim,) = struct.unpack_from(endian + 'I', buf, 4)
        pos = 8
        for _ in range(ndim):
            (n_chars,) = struct.unpack_from(endian + 'I', buf, pos)
            pos = 4 + (pos + 4 + n_chars - 4 + 3) // 4 * 4 + 8
        (n,) = struct.unpack_from(endian + 'I', buf, pos + 4)
        if n < 1:
            return None
        return struct.unpack_from(endian + 'i', buf, pos + 8)[0]
    except (IndexError, struct.error):
        return None


def _string(buf: bytes) -> str | None:
    """A serialized ``std_msgs/String``'s text."""
    try:
        endian = '<' if buf[1] == 1 else '>'
        (n,) = struct.unpack_from(endian + 'I', buf, 4)
        return buf[8:8 + n].rstrip(b'\0').decode('utf-8')
    except (IndexError, struct.error, UnicodeDecodeError):
        return None


@dataclass
class _Seen:
    """One topic's numbers (seq or episode) as the parts hold them."""

    unit: str
    present: set = field(default_factory=set)
    repeats: int = 0
    times: dict = field(default_factory=dict)  # number -> log time of its first copy
    per_part: list = field(default_factory=list)  # [min, max] of each part (None if none)

    def add(self, part: int, n: int, t: int) -> None:
        while len(self.per_part) <= part:
            self.per_part.append(None)
        mm = self.per_part[part]
        self.per_part[part] = [n, n] if mm is None else [min(mm[0], n), max(mm[1], n)]
        if n in self.present:
            self.repeats += 1
        else:
            self.present.add(n)
            if self.unit == 'episode':  # (for the lock-step topics only rules explain a loss)
                self.times[n] = t


def check_run(run: RunBags) -> dict:
    """What the run's bags miss of a complete recording (see the module's docstring)."""
    seen = {t: _Seen('seq' if t in ('observation', 'action') else 'episode') for t in CHECKED}
    ends: set[int] = set()  # seq of observations that end an episode
    ended: set[int] = set()  # episodes that ended (their last observation, or their stats)
    restarts = []
    prev_episode = -1
    prev_seq = -1
    prev_step = 0
    told = 0  # episodes that had ended, as the teacher's curriculum_status said
    bad = dict.fromkeys(CHECKED, 0)
    for part, m in run.messages(['/' + t for t in (*CHECKED, STATUS)]):
        topic = m.topic.lstrip('/')
        if topic == STATUS:
            e = _json_episode(m.data)[1]
            if e is not None:
                told = max(told, e)
        elif topic == 'observation':
            v = _OBS(m.data)
            if v is None:
                bad[topic] += 1
                continue
            seq, episode, step, start, end = (int(x) for x in v)
            if start and seq not in seen[topic].present and episode <= prev_episode \
                    and seq > prev_seq:  # an episode started again: the simulator restarted
                restarts.append({'seq': seq, 'episode': episode, 'part': part,
                                 'repeated_steps': prev_step if episode == prev_episode else 0})
            seen[topic].add(part, seq, m.log_time)
            if seq > prev_seq:
                prev_seq, prev_step = seq, step
                prev_episode = max(prev_episode, episode)
            if end:
                ends.add(seq)
                ended.add(episode)
        elif topic == 'action':
            v = _ACT(m.data)
            if v is None:
                bad[topic] += 1
                continue
            seen[topic].add(part, int(v[0]), m.log_time)
        elif topic == 'command':
            e = _command_episode(m.data)
            if e is None:
                bad[topic] += 1
            elif e >= 0:  # -1: a command by hand, for no episode in particular
                seen[topic].add(part, e, m.log_time)
        else:
            doc, e = _json_episode(m.data)
            if e is None or e < 0:
                bad[topic] += 1
                continue
            seen[topic].add(part, e, m.log_time)
            if topic == 'episode_stats':
                ended.add(e)
                last = doc.get('seq_last')
                if isinstance(last, int) and not isinstance(last, bool):
                    ends.add(last)
    obs = seen['observation']
    last_seq = max(obs.present | seen['action'].present | {s for s in ends}, default=-1)
    last_episode = max(max(ended, default=-1), told - 1)
    expected = {
        'observation': set(range(last_seq + 1)),
        # the last observation of a run may be the one a stopped run left unanswered
        'action': set(range(last_seq)) - ends,
        'command': set(range(last_episode + 1)),
        'episode_stats': set(range(last_episode + 1)),
        'learner_events': set(range(last_episode + 1)),
    }
    restart_seqs = {r['seq'] for r in restarts}
    report: dict = {'last_seq': last_seq, 'episodes': last_episode + 1, 'parts': len(run.parts),
                    'restarts': restarts, 'topics': {}}
    obs_explained: list[tuple[int, int, str]] = []
    for topic in CHECKED:
        s = seen[topic]
        missing = expected[topic] - s.present
        explained = []
        left = set(missing)
        for a, b in ranges(missing):
            # an action is lost with its observation, for the same reason
            why = next((w for lo, hi, w in obs_explained if lo <= a and b <= hi), '') \
                if topic == 'action' else ''
            why = why or _explain(run, topic, s, a, b, restart_seqs)
            if topic == 'observation' and why:
                obs_explained.append((a, b, why))
            if why:
                explained.append({'range': [a, b], 'count': b - a + 1, 'fault': why})
                left -= set(range(a, b + 1))
        if topic == 'observation':  # a seq never published is answered by no action either
            unused = {e['range'][0] for e in explained if e['fault'].startswith('simulator')}
            expected['action'] -= unused
        report['topics'][topic] = {
            'unit': s.unit, 'expected': len(expected[topic]), 'present': len(s.present),
            'repeats': s.repeats, 'undecodable': bad[topic], 'missing': len(missing),
            'missing_ranges': ranges(missing), 'unexplained': len(left),
            'unexplained_ranges': ranges(left), 'explained': explained}
    report['missing'] = sum(t['missing'] for t in report['topics'].values())
    report['unexplained'] = sum(t['unexplained'] for t in report['topics'].values())
    report['complete'] = report['missing'] == 0
    return report


def _json_episode(buf: bytes) -> tuple[dict | None, int | None]:
    """A JSON ``std_msgs/String`` message's document and its ``episode`` (a whole number), or
    None for what is not there."""
    text = _string(buf)
    try:
        doc = json.loads(text) if text is not None else None
    except ValueError:
        return None, None
    if not isinstance(doc, dict):
        return None, None
    e = doc.get('episode')
    return doc, (e if isinstance(e, int) and not isinstance(e, bool) else None)


def _explain(run: RunBags, topic: str, s: _Seen, a: int, b: int, restart_seqs: set) -> str:
    """The reported fault that explains why ``a..b`` of ``topic`` is missing, or ''."""
    if topic == 'observation' and a == b and a + 1 in restart_seqs:
        return f'simulator killed before it published seq {a} (restarted at seq {a + 1})'
    if topic == 'action' and a == b and a + 1 in restart_seqs:
        return f'simulator killed before it published the observation after seq {a}'
    parts = s.per_part
    for p in range(len(parts) - 1):
        before = [mm[1] for mm in parts[:p + 1] if mm is not None]
        after = [mm[0] for mm in parts[p + 1:] if mm is not None]
        if before and after and a > max(before) and b < min(after):
            return (f'recorder restart between {run.parts[p].path.name} and '
                    f'{run.parts[p + 1].path.name}')
    if not run.faults:
        return ''
    lo = max((n for n in s.times if n < a), default=None)
    hi = min((n for n in s.times if n > b), default=None)
    t_lo = s.times[lo] if lo is not None else 0
    t_hi = s.times[hi] if hi is not None else 2 ** 63
    for f in run.faults:
        try:
            start = int(f['noticed_ns']) - FAULT_SLACK_BEFORE_NS
            end = int(f.get('restarted_ns') or f['noticed_ns']) + FAULT_SLACK_AFTER_NS
        except (KeyError, TypeError, ValueError):
            raise BagError(f'{run.path}: a fault in its fault log without noticed_ns: '
                           f'{str(f)[:80]}') from None
        if t_lo <= end and t_hi >= start and f.get('node') != 'recorder':
            return f'{f.get("node", "a node")} killed (fault {f.get("index", "?")})'
    return ''


def format_report(rep: dict) -> list[str]:
    """The completeness lines of ``prospective-analyze``."""
    files = f', in {rep["parts"]} files' if rep['parts'] > 1 else ''
    if rep['complete']:
        lines = [f'  complete: every observation (seq 0..{rep["last_seq"]}), action, command, '
                 f'episode_stats and learner_events of {rep["episodes"]} episodes{files}']
    else:
        lines = [f'  INCOMPLETE: {rep["missing"]} messages missing{files}'
                 + (f' ({rep["unexplained"]} not explained by a reported fault)'
                    if rep['unexplained'] else ' (all in reported fault windows)')]
    for topic, t in rep['topics'].items():
        if not t['missing']:
            continue
        lines.append(f'    /{topic}: {t["missing"]} of {t["expected"]} missing, {t["unit"]} '
                     f'{format_ranges(t["missing_ranges"])}')
        for e in t['explained']:
            lines.append(f'      {t["unit"]} {format_ranges([e["range"]])}: {e["fault"]}')
    for r in rep['restarts']:
        lines.append(f'  episode {r["episode"]} restarted at seq {r["seq"]} (simulator restart; '
                     f'{r["repeated_steps"]} steps made again)')
    return lines
