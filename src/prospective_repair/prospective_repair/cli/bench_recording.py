"""``python -m prospective_repair.cli.bench_recording``: what lossless recording costs the lock
step.

``gridworld_sim`` and ``learner`` on the paper map (first context, no teacher, both pinned to
one core as ``run.sh`` does, ``config/fastdds_profile.xml``), steps per second from the
simulator's clock after a 1,000-step warm-up, in four configurations alternated ``--repeats``
times in one run, so that every ratio compares numbers taken on the same machine at the same
time:

- ``bare``: no recorder, the lock-step publishers' default history (``LOCKSTEP_DEPTH``);
- ``recorded``: the same with the recorder (all topics, on the other core; the simulator waits
  for the recorder's subscriptions before its first step): what ``run.sh`` does;
- ``bare_depth100`` / ``recorded_depth100``: the same two with ``lockstep_depth:=100``, the
  history the publishers kept before (with which a recorder that fell behind lost messages).

Prints one JSON object: per configuration the median and every repeat, the ratios
``recorded / bare`` (the cost of recording as run.sh records) and ``*_depth100 / *`` (what the
deep history costs), each of the medians and of the fastest repeats, the messages each
recorded run's bag holds against what the simulator and learner sent, and the load average.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time

from .bench_ros import _tail, best, log, median, ros_env, sig, stop, WARMUP

CONFIGS = {'bare': (False, None), 'recorded': (True, None),
           'bare_depth100': (False, 100), 'recorded_depth100': (True, 100)}


def run_once(steps: int, timeout: float, map_file: str, cpu: int, other: str, profile: str,
             record: bool, depth: int | None) -> dict | None:
    from .domains import reserve_domain_id
    domain, fd = reserve_domain_id()
    env = ros_env(domain, profile)
    py = sys.executable
    depth_args = [] if depth is None else ['-p', f'lockstep_depth:={depth}']
    procs = []
    with tempfile.TemporaryDirectory(prefix='bench_recording_') as out:
        try:
            rec_log = Path(out) / 'recorder.log'
            if record:
                with rec_log.open('w') as fh:
                    procs.append(subprocess.Popen(
                        [py, '-m', 'prospective_repair.nodes.recorder', '--ros-args',
                         '-p', f'output:={out}/bag.mcap', '-p', f'cpus:={other}',
                         '-p', 'log_period:=0.0'], env=env, stdout=fh,
                        stderr=subprocess.STDOUT))
            # (with a recorder, neither node starts before the recorder subscribes to it)
            wait = ['-p', 'wait_for_subscriber:=recorder_tap'] if record else []
            learner_log = Path(out) / 'learner.log'
            with learner_log.open('w') as err:
                learner = subprocess.Popen(
                    [py, '-m', 'prospective_repair.nodes.learner', '--ros-args',
                     '-p', 'log_period:=0.0', '-p', f'out_dir:={out}', '-p', f'cpus:={cpu}',
                     *depth_args, *wait], env=env, stdout=subprocess.DEVNULL, stderr=err)
            procs.append(learner)
            sim_args = ['-p', 'wait_for_command:=false', '-p', f'stop_after_steps:={steps}',
                        '-p', f'out_dir:={out}', '-p', 'log_period:=0.0', '-p', f'cpus:={cpu}',
                        '-p', 'marker_rate:=10.0', *depth_args]
            if map_file:
                sim_args += ['-p', f'map_file:={map_file}']
            sim_args += wait
            sim = subprocess.Popen([py, '-m', 'prospective_repair.nodes.gridworld_sim',
                                    '--ros-args', *sim_args], env=env,
                                   stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
            procs.append(sim)
            _, err = sim.communicate(timeout=timeout)
            stop([learner])
            res_path = Path(out) / 'sim.json'
            if sim.returncode != 0 or not res_path.exists():
                log(f'gridworld_sim failed ({sim.returncode}): {err[-400:]}; learner: '
                    f'{_tail(learner_log)}')
                return None
            res = json.loads(res_path.read_text())
            row = {'steps_per_s': res.get('steps_per_s_after_warmup'), 'steps': res['steps']}
            if record:
                stop(procs[:1])  # SIGTERM: the recorder finishes the bag
                from ..bag.reader import open_bag
                topics = open_bag(Path(out) / 'bag.mcap').topics
                lr = json.loads((Path(out) / 'learner.json').read_text())
                count = {t: (topics[t].count if t in topics else 0) for t in ('/observation',
                                                                               '/action')}
                row['bag_observations'] = count['/observation']
                row['sent_observations'] = res['last_seq'] + 1 + res['resent_observations']
                row['bag_actions'] = count['/action']
                row['sent_actions'] = lr['actions'] + lr['duplicates']
            return row
        except subprocess.TimeoutExpired:
            log(f'timed out; learner: {_tail(learner_log)}; recorder: {_tail(rec_log)}')
            return None
        finally:
            stop(procs)
            os.close(fd)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog='bench_recording', description=__doc__.split('\n\n')[0])
    p.add_argument('--steps', type=int, default=30000, help='steps after the warm-up')
    p.add_argument('--repeats', type=int, default=3)
    p.add_argument('--map', default='', help="map file ('' = the paper map)")
    p.add_argument('--cpu', type=int, default=None, help='core of the pair (default: the '
                   'first allowed); the recorder gets the others')
    p.add_argument('--timeout', type=float, default=300.0)
    args = p.parse_args(argv)
    allowed = sorted(os.sched_getaffinity(0))
    cpu = allowed[0] if args.cpu is None else args.cpu
    other = ','.join(str(c) for c in allowed if c != cpu) or str(cpu)
    from ..core import paths
    profile = str(paths.config_dir() / 'fastdds_profile.xml')
    load0 = os.getloadavg()
    rows: dict[str, list] = {c: [] for c in CONFIGS}
    t0 = time.monotonic()
    for r in range(args.repeats):
        for name, (record, depth) in CONFIGS.items():
            log(f'repeat {r + 1}/{args.repeats}: {name}')
            rows[name].append(run_once(WARMUP + args.steps, args.timeout, args.map, cpu, other,
                                       profile, record, depth))
    rate = {c: [x['steps_per_s'] if x else None for x in rows[c]] for c in CONFIGS}

    def ratio(a: str, b: str) -> dict:
        ma, mb = median(rate[a]), median(rate[b])
        ba, bb = best(rate[a]), best(rate[b])
        return {'of_medians': sig(ma / mb) if ma and mb else None,
                'of_fastest': sig(ba / bb) if ba and bb else None}

    out = {
        'steps': args.steps, 'repeats': args.repeats, 'cpu': cpu, 'recorder_cpus': other,
        'configs': {c: {'median_steps_per_s': sig(median(rate[c])), 'runs': rows[c]}
                    for c in CONFIGS},
        'ratios': {'recorded / bare': ratio('recorded', 'bare'),
                   'recorded_depth100 / bare_depth100': ratio('recorded_depth100',
                                                              'bare_depth100'),
                   'bare / bare_depth100': ratio('bare', 'bare_depth100'),
                   'recorded / recorded_depth100': ratio('recorded', 'recorded_depth100')},
        'lost_in_recorded_runs': {c: [None if x is None else
                                      (x['sent_observations'] - x['bag_observations'])
                                      + (x['sent_actions'] - x['bag_actions'])
                                      for x in rows[c]] for c in ('recorded',
                                                                  'recorded_depth100')},
        'load_average_before': load0, 'load_average_after': os.getloadavg(),
        'wall_s': round(time.monotonic() - t0, 1),
    }
    print(json.dumps(out, indent=1))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
