"""``prospective-analyze BAG...``: what a recorded run learned, from its bag alone, without ROS.

It reads three topics of each bag (``bag.reader``: ``mcap`` and ``mcap_ros2`` only):
``episode_stats`` (the simulator's per-episode steps, reward, success and stage),
``learner_events`` (failures, trees, contingencies) and ``curriculum_status`` (the teacher's
stages), and prints per bag: the stages with their episodes, reward, steps and success; the
dips in reward where a stage begins (``core.prospective.find_dips``, Figure 4's measure); the
contingencies the learner added; the final performance (the last 10% of the episodes, SPEC
section 5). It then draws the learning curve (``core.plots.learning_curve``), the bags
overlaid when there are several, and writes it through a temporary file, so a failure leaves
no partial PNG.

Each bag is checked for completeness (``bag.completeness``): every observation ``seq``, an
action for each observation that does not end an episode, one command, one ``episode_stats``
and one ``learner_events`` per episode; what is missing is printed per topic as counts and
ranges, with the reported fault (``NAME.faults.json``, written by ``run_stack.sh``) that
explains it, if one does. ``--strict`` exits with 1 when anything is missing.

A run recorded in several files (its recorder was restarted: ``NAME.mcap``,
``NAME.part1.mcap``, ...) is read as one run from any of its files (``reader.open_run``).

A bag that is not a readable recording of this project (missing, empty, not MCAP, cut before
its first complete chunk, without ``episode_stats``, a topic of the wrong type, a message that
is not the JSON the nodes send, a part of a run missing or of another run) gets one line on
stderr and exit code 2, and nothing is written. An unfinished bag (its recorder was killed) is
read up to its last complete chunk, with a note saying so.

    prospective-analyze bags/sample_small.mcap
    prospective-analyze run_a.mcap run_b.mcap --out both.png --json both.json
    prospective-analyze --strict bags/run_x.mcap     # exit 1 if the bag misses anything
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass, field
import json
import math
import os
from pathlib import Path
import sys

import numpy as np

from ..cli import quiet_on_closed_stdout
from ..core.results import write_json
from . import BagError, PROJECT_TOPICS
from .completeness import check_run, format_report
from .reader import Bag, open_run, RunBags

PROG = 'prospective-analyze'
READ_TOPICS = ('episode_stats', 'learner_events', 'curriculum_status')
_STATS_KEYS = ('episode', 'stage', 'steps', 'reward', 'success')


@dataclass
class Run:
    """What one bag says about its run."""

    path: Path
    complete: bool
    notes: list[str]
    episode: np.ndarray  # episode numbers, in order
    stage: np.ndarray
    steps: np.ndarray
    reward: np.ndarray
    success: np.ndarray
    stage_names: dict[int, str]
    events: list[dict]
    status: dict | None  # the last curriculum_status
    other_topics: list[str] = field(default_factory=list)
    parts: list[Path] = field(default_factory=list)
    completeness: dict | None = None  # bag.completeness.check_run
    faults: list[dict] = field(default_factory=list)

    @property
    def label(self) -> str:
        return self.path.stem


def _json(bag: Bag, topic: str, n: int, text: str) -> dict:
    try:
        doc = json.loads(text)
    except ValueError as exc:
        raise BagError(f'{bag.path}: message {n} on /{topic} is not JSON ({exc})') from None
    if not isinstance(doc, dict):
        raise BagError(f'{bag.path}: message {n} on /{topic} is not a JSON object')
    return doc


def _check_topics(bag: Bag) -> list[str]:
    """BagError for a project topic of another type; the topics this project does not
    publish."""
    for name in READ_TOPICS:
        bag.topic(name, PROJECT_TOPICS[name])  # wrong type: BagError
    for name, t in bag.topics.items():
        rel = name.lstrip('/')
        if rel in PROJECT_TOPICS and t.type_name != PROJECT_TOPICS[rel]:
            raise BagError(f'{bag.path}: topic {name} has type {t.type_name}, but this project '
                           f'publishes {PROJECT_TOPICS[rel]} there')
    known = {'/' + t for t in PROJECT_TOPICS}
    return [f'{t.name} ({t.type_name})' for t in bag.topics.values() if t.name not in known]


def read_run(path: str | os.PathLike, check: bool = True) -> Run:
    """Read one run's episodes, events and stages (every file of it, ``reader.open_run``) and,
    with ``check``, what its bags miss; BagError when it is not usable."""
    rb: RunBags = open_run(path)
    other: list[str] = []
    for bag in rb.parts:
        other += [t for t in _check_topics(bag) if t not in other]
    if all(b.topic('episode_stats') is None for b in rb.parts):
        bag = rb.parts[0]
        if not bag.complete:
            raise BagError(f'{bag.path}: no complete episode in the readable part of the bag '
                           f'({bag.notes[0].split(": ", 1)[1]})')
        have = ', '.join(f'{t.name} ({t.type_name})' for t in bag.topics.values()) or 'none'
        raise BagError(f'{bag.path}: no /episode_stats topic, so not a recording of this '
                       f"project's nodes (its topics: {have})")
    by_episode: dict[int, dict] = {}
    events: list[dict] = []
    seen_reports: set[int] = set()
    status = None
    for bag in rb.parts:
        status = _read_json_topics(bag, by_episode, events, seen_reports) or status
    bag = rb.parts[0]
    if not by_episode:
        raise BagError(f'{bag.path}: no complete episode in the readable part of the bag'
                       + (f' ({rb.notes[0].split(": ", 1)[1]})' if rb.notes else ''))
    rows = [by_episode[e] for e in sorted(by_episode)]
    names = {int(r['stage']): str(r['stage_name']) for r in rows if r.get('stage_name')}
    if status and isinstance(status.get('stage'), int) and status.get('stage_name'):
        names.setdefault(status['stage'], str(status['stage_name']))
    return Run(path=bag.path, complete=rb.complete, notes=list(rb.notes),
               episode=np.array([int(r['episode']) for r in rows]),
               stage=np.array([int(r['stage']) for r in rows]),
               steps=np.array([int(r['steps']) for r in rows]),
               reward=np.array([float(r['reward']) for r in rows]),
               success=np.array([bool(r['success']) for r in rows]),
               stage_names=names, events=events, status=status, other_topics=other,
               parts=[b.path for b in rb.parts], completeness=check_run(rb) if check else None,
               faults=rb.faults)


def _read_json_topics(bag: Bag, by_episode: dict, events: list, seen_reports: set):
    """Add one file's episode_stats and learner_events; the last curriculum_status in it."""
    status = None
    counts = dict.fromkeys(READ_TOPICS, 0)
    for m, obj in bag.decoded(READ_TOPICS):
        topic = m.topic.lstrip('/')
        counts[topic] += 1
        doc = _json(bag, topic, counts[topic], obj.data)
        if topic == 'episode_stats':
            missing = [k for k in _STATS_KEYS if k not in doc]
            bad = [k for k in _STATS_KEYS if k not in missing and not _number(doc[k])]
            if missing or bad:
                what = f'lacks {", ".join(missing)}' if missing else f'has a bad {bad[0]}'
                raise BagError(f'{bag.path}: message {counts[topic]} on /episode_stats {what}')
            by_episode.setdefault(int(doc['episode']), doc)  # a re-sent one is a repeat
        elif topic == 'learner_events':
            ep = doc.get('episode')
            if isinstance(ep, int) and ep not in seen_reports:
                seen_reports.add(ep)
                events += [e for e in doc.get('events', []) if isinstance(e, dict)]
        else:
            status = doc
    return status


def _number(v: object) -> bool:
    return isinstance(v, (int, float)) and (not isinstance(v, float) or math.isfinite(v))


# -- the summary ------------------------------------------------------------------------------
def stage_segments(run: Run) -> list[tuple[int, int, int]]:
    """(stage, first index, end index) of each run of episodes in one stage, in order."""
    out = []
    start = 0
    for i in range(1, len(run.stage) + 1):
        if i == len(run.stage) or run.stage[i] != run.stage[start]:
            out.append((int(run.stage[start]), start, i))
            start = i
    return out


def stage_name(run: Run, stage: int) -> str:
    return run.stage_names.get(stage, f'stage {stage}')


def summarize(run: Run) -> dict:
    """The summary of one run as plain data (what is printed, and ``--json``)."""
    from ..core.measures import final_value
    from ..core.prospective import find_dips
    segs = stage_segments(run)
    stages = []
    for stage, lo, hi in segs:
        sl = slice(lo, hi)
        stages.append({'stage': stage, 'name': stage_name(run, stage),
                       'first_episode': int(run.episode[lo]), 'episodes': hi - lo,
                       'mean_reward': float(run.reward[sl].mean()),
                       'mean_steps': float(run.steps[sl].mean()),
                       'success_rate': float(run.success[sl].mean())})
    names = [s['name'] for s in stages]
    dips = find_dips(run.reward[None, :], [[lo for _, lo, _ in segs]], names)
    for d in dips:  # find_dips counts episodes by index; report the recorded numbers
        d['median_episode'] = int(run.episode[d['median_episode']])
    kinds: dict[str, int] = {}
    for e in run.events:
        kinds[e.get('event', '?')] = kinds.get(e.get('event', '?'), 0) + 1
    contingencies = [{k: e.get(k) for k in ('contingency', 'episode', 'stage', 'trigger',
                                             'measured_steps', 'measured_length', 'zone_cells')}
                     for e in run.events if e.get('event') == 'contingency_added']
    n_final = max(1, int(round(len(run.reward) * 0.1)))
    gaps = int(np.sum(np.diff(run.episode) != 1)) if len(run.episode) > 1 else 0
    status = run.status or {}
    return {
        'bag': str(run.path), 'complete': run.complete, 'notes': run.notes,
        'episodes': int(len(run.episode)), 'first_episode': int(run.episode[0]),
        'last_episode': int(run.episode[-1]), 'missing_episodes': gaps,
        'agent_steps': int(run.steps.sum()), 'stages': stages,
        'curriculum_finished': status.get('finished_curriculum'),
        'budget': status.get('budget'), 'dips': dips, 'events': kinds,
        'contingencies': contingencies,
        'final': {'episodes': n_final, 'mean_reward': final_value(run.reward),
                  'success_rate': final_value(run.success.astype(float)),
                  'mean_steps': final_value(run.steps.astype(float))},
        'other_topics': run.other_topics, 'parts': [str(p) for p in run.parts],
        'completeness': run.completeness, 'faults': run.faults,
    }


def format_summary(s: dict) -> str:
    files = f' ({len(s["parts"])} files)' if len(s.get('parts', ())) > 1 else ''
    lines = [f'{s["bag"]}: {"finished" if s["complete"] else "unfinished"} bag{files}, '
             f'{s["episodes"]} episodes ({s["first_episode"]}..{s["last_episode"]}'
             + (f', {s["missing_episodes"]} gaps' if s['missing_episodes'] else '')
             + f'), {s["agent_steps"]} agent steps']
    if s.get('completeness') is not None:
        lines += format_report(s['completeness'])
    lines.append(f'  {"stage":<16}{"first":>7}{"episodes":>9}{"reward":>9}{"steps":>9}'
                 f'{"success":>9}')
    for st in s['stages']:
        lines.append(f'  {st["name"]:<16}{st["first_episode"]:>7}{st["episodes"]:>9}'
                     f'{st["mean_reward"]:>9.3f}{st["mean_steps"]:>9.1f}'
                     f'{st["success_rate"]:>9.2f}')
    if s['curriculum_finished'] is not None:
        lines.append(f'  curriculum {"finished" if s["curriculum_finished"] else "not finished"}'
                     + (f' (budget {s["budget"]} episodes)' if s['budget'] else ''))
    if s['dips']:
        lines.append('  dips: ' + '; '.join(
            f'{d["stage"]} at episode {d["median_episode"]} (reward down {d["mean_depth"]:.2f})'
            for d in s['dips']))
    else:
        lines.append('  dips: none')
    lines.append(f'  contingencies: {len(s["contingencies"])}' + ''.join(
        f'\n    #{c["contingency"]}: added at episode {c["episode"]}, trigger {c["trigger"]}, '
        f'{c["measured_steps"]} steps to restore' for c in s['contingencies']))
    if s['events']:
        lines.append('  learner events: ' + ', '.join(f'{k} {v}' for k, v in s['events'].items()))
    f = s['final']
    lines.append(f'  final performance (last {f["episodes"]} episodes): reward '
                 f'{f["mean_reward"]:.3f}, success {f["success_rate"]:.2f}, steps '
                 f'{f["mean_steps"]:.1f}')
    return '\n'.join(lines)


# -- the figure ---------------------------------------------------------------------------------
def write_curve(runs: Sequence[Run], png: Path) -> None:
    """The learning curve of each run (reward per episode), overlaid; stage starts of a
    single run marked. Written atomically."""
    from ..core.plots import learning_curve
    marks = []
    if len(runs) == 1:
        run = runs[0]
        marks = [(lo + 1, stage_name(run, st)) for st, lo, _ in stage_segments(run)]
    curves = [(run.label, run.reward[None, :]) for run in runs]
    title = (f'learning curve of {runs[0].label}' if len(runs) == 1
             else f'learning curves of {len(runs)} recorded runs')
    learning_curve(curves, png, title, stage_starts=marks)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG, description='Summarize recorded runs (MCAP bags) and draw their learning '
        'curve, without a ROS runtime.')
    p.add_argument('bags', nargs='+', metavar='BAG', help='bag files (.mcap) to analyse')
    p.add_argument('--out', default=None, metavar='PNG',
                   help='learning-curve figure (default: <first bag>_learning_curve.png beside '
                        'it)')
    p.add_argument('--json', default=None, metavar='FILE', help='also write the summary as JSON')
    p.add_argument('--no-plot', action='store_true', help='print the summary only')
    p.add_argument('--strict', action='store_true',
                   help='exit with 1 when a bag misses anything of a complete run (per topic: '
                        'counts and ranges are printed either way)')
    return p


@quiet_on_closed_stdout
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        runs = []
        for b in args.bags:
            run = read_run(b)
            if all(r.path != run.path for r in runs):  # two files of one run: read once
                runs.append(run)
    except BagError as exc:
        print(f'{PROG}: {exc}', file=sys.stderr)
        return 2
    summaries = [summarize(r) for r in runs]
    for r, s in zip(runs, summaries):
        for note in r.notes:
            print(f'{PROG}: note: {note}', file=sys.stderr)
        if r.other_topics:
            print(f'{PROG}: note: {r.path}: ignored topics this project does not publish: '
                  + ', '.join(r.other_topics), file=sys.stderr)
        print(format_summary(s))
    try:
        if not args.no_plot:
            first = runs[0].path
            png = Path(args.out) if args.out else first.with_name(
                f'{first.stem}_learning_curve.png')
            write_curve(runs, png)
            print(f'learning curve: {png}')
        if args.json:
            write_json(args.json, summaries if len(summaries) > 1 else summaries[0],
                       allow_nan=True)
    except BrokenPipeError:
        raise  # stdout's reader has gone (| head): quiet_on_closed_stdout ends the run
    except OSError as exc:
        print(f'{PROG}: cannot write {exc.filename}: {exc.strerror}', file=sys.stderr)
        return 2
    if args.strict:
        bad = [s for s in summaries if not s['completeness']['complete']]
        for s in bad:
            worst = [f'/{t} {v["unit"]} {_short(v["missing_ranges"])}'
                     for t, v in s['completeness']['topics'].items() if v['missing']]
            print(f'{PROG}: {s["bag"]}: incomplete: ' + '; '.join(worst), file=sys.stderr)
        return 1 if bad else 0
    return 0


def _short(rs: list[list[int]]) -> str:
    from .completeness import format_ranges
    return format_ranges(rs, limit=3)


if __name__ == '__main__':
    raise SystemExit(main())
