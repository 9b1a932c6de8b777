"""``python -m prospective_repair.cli.bench_foxglove``: what the live Foxglove view costs the
lock step.

``gridworld_sim`` and ``learner`` run as in ``bench_ros``'s ``sim_learner`` (the paper map, all
doors open, the learner acquiring pi, both pinned to one core with ``config/
fastdds_profile.xml``, as ``run.sh`` places them), alternately without and with the view:
``foxglove_view`` on the other cores plus a WebSocket viewer (``foxglove_probe``, a thread of
this process, also on the other cores) subscribed to every channel it advertises, so the server
really encodes and sends. Each repeat measures agent steps per second from the simulator's own
clock after a 1,000-step warm-up, and the simulator's CPU time per step (all its threads; less
moved by other load than the rate); the repeats alternate (off, on, off, on, ...), so both
arms see the same machine. Prints one JSON object: the medians, every repeat, the ratio on / off
(of the medians, of the fastest repeats, and the median of each repeat's on/off pair), what the
viewer received, and whether the ratio of the medians meets the target of issue 14 (at least
0.95).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import re
import signal
import subprocess
import sys
import tempfile
import time

from . import quiet_on_closed_stdout
from .bench_ros import best, median, ros_env, sig, stop, WARMUP
from .foxglove_probe import FoxgloveProbe

TARGET_RATIO = 0.95


def log(msg: str) -> None:
    sys.stderr.write(f'bench_foxglove: {msg}\n')
    sys.stderr.flush()


_SERVING = re.compile(r'serving the Foxglove WebSocket protocol on (ws://\S+)')


def _wait_for_url(proc: subprocess.Popen, log_path: Path, timeout: float) -> str | None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = _SERVING.search(log_path.read_text(errors='replace'))
        if m:
            return m.group(1)
        if proc.poll() is not None:
            return None
        time.sleep(0.05)
    return None


def one_run(steps: int, timeout: float, map_file: str, cpu: int, other: str, profile: str,
            view: bool, viewer: bool = True, view_params: tuple[str, ...] = ()) -> dict | None:
    """One measurement (with ``view``: foxglove_view, given ``view_params``, and with
    ``viewer`` a connected client); None when a process failed (logged)."""
    from .domains import reserve_domain_id
    domain, fd = reserve_domain_id()
    env = ros_env(domain, profile)
    procs: list[subprocess.Popen] = []
    probe = None
    with tempfile.TemporaryDirectory(prefix='bench_foxglove_') as out:
        try:
            if view:
                fox_log = Path(out) / 'foxglove_view.log'
                with fox_log.open('w') as fh:
                    fox = subprocess.Popen(
                        [sys.executable, '-m', 'prospective_repair.nodes.foxglove_view',
                         '--ros-args', '-p', 'port:=0', '-p', f'cpus:={other}',
                         *(a for prm in view_params for a in ('-p', prm))], env=env,
                        stdout=fh, stderr=subprocess.STDOUT)
                procs.append(fox)
                url = _wait_for_url(fox, fox_log, 30)
                if url is None:
                    log(f'foxglove_view did not start: {fox_log.read_text()[-500:]}')
                    return None
                if viewer:
                    probe = FoxgloveProbe(url)
                    probe.start(cpus={int(c) for c in other.split(',')})
                    probe.connected.wait(10)
            pin = ['-p', f'cpus:={cpu}']
            learner = subprocess.Popen(
                [sys.executable, '-m', 'prospective_repair.nodes.learner', '--ros-args',
                 '-p', 'log_period:=0.0', *pin], env=env, stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL)
            procs.append(learner)
            sim_args = ['-p', 'wait_for_command:=false', '-p', f'stop_after_steps:={steps}',
                        '-p', f'out_dir:={out}', '-p', 'log_period:=0.0', *pin]
            if map_file:
                sim_args += ['-p', f'map_file:={map_file}']
            sim = subprocess.Popen(
                [sys.executable, '-m', 'prospective_repair.nodes.gridworld_sim', '--ros-args',
                 *sim_args], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                text=True)
            procs.append(sim)
            _, err = sim.communicate(timeout=timeout)
            path = Path(out) / 'sim.json'
            if sim.returncode != 0 or not path.exists():
                log(f'gridworld_sim failed ({sim.returncode}): {err[-500:]}')
                return None
            sim_res = json.loads(path.read_text())
            res = {'steps_per_s': sim_res['steps_per_s_after_warmup'],
                   'sim_cpu_us_per_step': sim_res['cpu_us_per_step_after_warmup']}
            if probe is not None:
                probe.stop()
                res['viewer'] = {c.topic: {'messages': c.messages, 'undecodable': len(c.errors)}
                                 for c in probe.channels.values()}
                res['viewer_error'] = probe.error
            return res
        except subprocess.TimeoutExpired:
            log('a measurement timed out')
            return None
        finally:
            if probe is not None:
                probe.stop()
            stop(procs)
            os.close(fd)


@quiet_on_closed_stdout
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog='bench_foxglove', description=__doc__.splitlines()[0])
    p.add_argument('--steps', type=int, default=30000,
                   help='agent steps timed per repeat after the warm-up (default 30000)')
    p.add_argument('--repeats', type=int, default=5,
                   help='alternated repeats of each arm (default 5)')
    p.add_argument('--cpu', type=int, default=None,
                   help='the lock-step core (default: the first allowed)')
    p.add_argument('--map', default='', help='map (default: the paper map)')
    p.add_argument('--timeout', type=float, default=120.0, help='seconds per measurement')
    args = p.parse_args(argv)
    if args.steps < 1 or args.repeats < 1:
        p.error('--steps and --repeats must be at least 1')
    allowed = sorted(os.sched_getaffinity(0))
    cpu = allowed[0] if args.cpu is None else args.cpu
    if cpu not in allowed:
        p.error(f'--cpu {cpu} is not a CPU this process may use ({allowed})')
    others = [c for c in allowed if c != cpu] or [cpu]
    from ..core import paths
    profile = str(paths.config_dir() / 'fastdds_profile.xml')
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    runs: dict[str, list] = {'off': [], 'on': []}
    cpu_us: dict[str, list] = {'off': [], 'on': []}
    viewer = []
    for r in range(args.repeats):
        for arm in ('off', 'on'):
            log(f'repeat {r + 1}/{args.repeats}: view {arm}, {args.steps} steps')
            res = one_run(WARMUP + args.steps, args.timeout, args.map, cpu,
                          ','.join(map(str, others)), profile, arm == 'on')
            runs[arm].append(None if res is None else res['steps_per_s'])
            cpu_us[arm].append(None if res is None else res['sim_cpu_us_per_step'])
            if res is not None and 'viewer' in res:
                viewer.append(res['viewer'])
            log(f'  {None if res is None else round(res["steps_per_s"])} steps/s')
    off_m, on_m = median(runs['off']), median(runs['on'])
    ratio = on_m / off_m if on_m and off_m else None
    off_b, on_b = best(runs['off']), best(runs['on'])
    pairs = [b / a for a, b in zip(runs['off'], runs['on']) if a and b]
    cpu_off, cpu_on = median(cpu_us['off']), median(cpu_us['on'])
    out = {
        'bench': 'foxglove',
        'lockstep_cpu': cpu, 'view_cpus': others, 'steps_per_repeat': args.steps,
        'repeats': args.repeats,
        'load_average_1min': {'start': sig(load0, 3), 'end': sig(os.getloadavg()[0], 3)},
        'steps_per_s_view_off': sig(off_m), 'steps_per_s_view_on': sig(on_m),
        'ratio_on_off': sig(ratio, 3),
        'ratio_of_best_repeats': sig(on_b / off_b if on_b and off_b else None, 3),
        'median_of_paired_ratios': sig(median(pairs), 3),
        'all': {k: [sig(x) for x in v] for k, v in runs.items()},
        'sim_cpu_us_per_step': {'off': sig(cpu_off, 3), 'on': sig(cpu_on, 3),
                                'ratio_on_off': sig(cpu_on / cpu_off if cpu_on and cpu_off
                                                    else None, 3)},
        'viewer_messages_last_repeat': viewer[-1] if viewer else None,
        'target_ratio_min': TARGET_RATIO,
        'met': ratio is not None and ratio >= TARGET_RATIO,
        'wall_s': round(time.perf_counter() - t0, 1),
    }
    print(json.dumps(out, indent=1))
    failed = sum(x is None for v in runs.values() for x in v)
    return 1 if failed else 0


if __name__ == '__main__':
    raise SystemExit(main())
