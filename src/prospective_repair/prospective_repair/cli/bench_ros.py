"""``python -m prospective_repair.cli.bench_ros``: speed of the ROS 2 stack across processes.

Two measurements, each in up to four configurations, all alternated ``--repeats`` times in one
run so that every number sees the same machine:

- ``pingpong``: a bare rclpy ping-pong between two processes: one publishes an observation-sized
  ``Float64MultiArray`` (the same labelled layout and length), the other answers each with an
  action-sized ``Int32MultiArray``; round trips per second. Same QoS, EventsExecutor, spin loop
  and pre-serialized bytes as the nodes (``nodes.wire``): the fastest way found here.
- ``sim_learner``: ``gridworld_sim`` and ``learner`` as two processes on the paper map in the
  first, all-open context (the learner acquiring pi), no teacher (``wait_for_command`` false):
  agent steps per second, from the simulator's own clock after a 1,000-step warm-up.
- ``later_stage``: the same two nodes and the ``teacher``, in the curriculum's last stage (every
  door closed with probability 0.5, buttons live), the learner resumed from a checkpoint of a
  batch trial that finished the curriculum (its contingencies arm, fire and restore): agent
  steps per second the same way. Episode ends (the teacher's command, the statistics and the
  learner's report) are part of it.

Configurations (``--configs``): ``pinned`` puts both processes of a pair on one core
(``--cpu``) and uses ``config/fastdds_profile.xml``, as ``run.sh`` does; ``os`` lets the OS place
them, with the profile; ``pinned_fastdds_defaults`` and ``os_fastdds_defaults`` are the same
without the profile; ``pinned_python_steps`` is ``pinned`` with the nodes' compiled lanes off
(``compiled_steps`` false: every step on the Python path). Each ratio compares the stack with
the ping-pong of its own configuration.

Each pair runs on its own ROS_DOMAIN_ID (reserved, see ``cli.domains.reserve_domain_id``) with
localhost discovery. Prints one JSON object on stdout (medians, every repeat, the targets of
issue 4 and whether the ``pinned`` configuration meets them); progress goes to stderr.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
import json
import os
from pathlib import Path
import platform
import signal
import statistics
import subprocess
import sys
import tempfile
import time

from . import quiet_on_closed_stdout

TARGETS = {'steps_per_s_min': 5000.0, 'ratio_to_pingpong_min': 0.8}
WARMUP = 1000


def log(msg: str) -> None:
    sys.stderr.write(f'bench_ros: {msg}\n')
    sys.stderr.flush()


def ros_env(domain: int, profile: str | None) -> dict[str, str]:
    """The environment of one pair: its domain, localhost discovery, and the Fast DDS profile
    (None: Fast DDS's defaults)."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.pop('FASTRTPS_DEFAULT_PROFILES_FILE', None)
    if profile is not None:
        env['FASTRTPS_DEFAULT_PROFILES_FILE'] = profile
    return env


def on_cpu(cpu: int | None) -> Callable[[], None] | None:
    """A ``preexec_fn`` that pins the child (and every thread it starts) to ``cpu``."""
    if cpu is None:
        return None
    return lambda: os.sched_setaffinity(0, {cpu})


def stop(procs: list[subprocess.Popen]) -> None:
    """Terminate the given processes (by pid), then kill what is left after 10 s."""
    for p in procs:
        if p.poll() is None:
            p.terminate()
    deadline = time.monotonic() + 10
    for p in procs:
        try:
            p.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


# -- the bare ping-pong ---------------------------------------------------------------------------
def run_role(role: str, count: int, raw: bool) -> int:
    """One side of the ping-pong, in this process: ``ping`` measures, ``pong`` answers. With
    ``raw``, both publish pre-serialized bytes and take raw bytes, as the nodes do; without, they
    use message objects (rclpy's usual way)."""
    from array import array

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node
    from rclpy.task import Future
    from std_msgs.msg import Float64MultiArray, Int32MultiArray

    from ..nodes.messages import (ACTION_FIELDS, labelled_layout, multiarray_values,
                                  observation_fields)
    from ..nodes.qos import LOCKSTEP_QOS
    from ..nodes.runtime import make_executor, spin_until
    from ..nodes.wire import WireFormat

    rclpy.init()
    node = Node(f'bench_{role}')
    done = Future()
    qos = LOCKSTEP_QOS
    fields = observation_fields(3)
    obs = Float64MultiArray(layout=labelled_layout(fields))
    act = Int32MultiArray(layout=labelled_layout(ACTION_FIELDS))
    obs_wire = WireFormat(Float64MultiArray, fields)
    act_wire = WireFormat(Int32MultiArray, ACTION_FIELDS)
    state = {'n': 0, 't0': 0.0, 'cpu0': 0.0, 'main0': 0.0}

    def mark() -> None:
        state['cpu0'], state['main0'] = time.process_time(), time.thread_time()

    def cpu_report() -> dict:
        return {'cpu_us': (time.process_time() - state['cpu0']) / count * 1e6,
                'main_thread_cpu_us': (time.thread_time() - state['main0']) / count * 1e6}

    def observation(n: int):
        values = (n, 0, 1, 0, 30, 30, 5, 6, -0.01, 0, 0, 0, 0, -1, 0, 1, 0)
        if raw:
            return obs_wire.encode(values)
        obs.data = array('d', values)
        return obs

    try:
        if role == 'ping':
            pub = node.create_publisher(Float64MultiArray, 'observation', qos)

            def on_action(msg: Int32MultiArray | bytes) -> None:
                n = state['n'] = state['n'] + 1
                if n == WARMUP:
                    state['t0'] = time.perf_counter()
                    mark()
                if n == WARMUP + count:
                    rate = count / (time.perf_counter() - state['t0'])
                    print(json.dumps({'round_trips_per_s': rate, **cpu_report()}), flush=True)
                    done.set_result(True)
                    return
                pub.publish(observation(n))

            sub = node.create_subscription(Int32MultiArray, 'action', on_action, qos, raw=raw)
            t_end = time.monotonic() + 30
            while (pub.get_subscription_count() == 0 or sub.get_publisher_count() == 0) \
                    and time.monotonic() < t_end:
                time.sleep(0.05)
            time.sleep(0.2)
            pub.publish(observation(0))
        else:
            pub = node.create_publisher(Int32MultiArray, 'action', qos)

            def on_observation(msg: Float64MultiArray | bytes) -> None:
                n = state['n'] = state['n'] + 1
                if raw:
                    values = obs_wire.decode(msg) or multiarray_values(
                        msg, Float64MultiArray)
                    pub.publish(act_wire.encode((int(values[0]), 0, 1, 2, -1, -1, -1)))
                else:
                    act.data = array('i', (int(msg.data[0]), 0, 1, 2, -1, -1, -1))
                    pub.publish(act)
                if n == WARMUP:
                    mark()
                elif n == WARMUP + count:  # the last one: the same span as the ping side's
                    print(json.dumps(cpu_report()), flush=True)  # and on until stopped

            node.create_subscription(Float64MultiArray, 'observation', on_observation, qos,
                                     raw=raw)
        executor = make_executor()
        executor.add_node(node)
        spin_until(executor, done)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def pingpong(count: int, timeout: float, cpu: int | None, profile: str | None) -> dict | None:
    from .domains import reserve_domain_id
    domain, fd = reserve_domain_id()
    env = ros_env(domain, profile)
    cmd = [sys.executable, '-m', 'prospective_repair.cli.bench_ros', '--count', str(count),
           '--raw', '--role']
    procs = []
    with tempfile.TemporaryDirectory(prefix='bench_ros_') as out:
        logs = {role: Path(out) / f'{role}.log' for role in ('ping', 'pong')}
        try:
            for role in ('pong', 'ping'):
                with logs[role].open('w') as err:
                    procs.append(subprocess.Popen(
                        [*cmd, role], env=env, preexec_fn=on_cpu(cpu), stdout=subprocess.PIPE,
                        stderr=err, text=True))
            pong, ping = procs
            ping_report = _last_json(ping.communicate(timeout=timeout)[0])
            pong.terminate()  # it answers until stopped: its last answer must reach the ping
            try:
                pong_report = _last_json(pong.communicate(timeout=15)[0])
            except subprocess.TimeoutExpired:
                pong_report = None  # the ping side's numbers stand; stop() kills it
            if ping_report is None:
                log(f'ping-pong failed (ping exit {ping.returncode}): {_tail(logs["ping"])}')
                return None
            return {**ping_report, 'pong': pong_report}
        except subprocess.TimeoutExpired:
            log(f'ping-pong timed out; ping: {_tail(logs["ping"])} pong: {_tail(logs["pong"])}')
            return None
        finally:
            stop(procs)
            os.close(fd)


def _tail(path: Path, n: int = 400) -> str:
    try:
        return path.read_text(errors='replace')[-n:].strip() or '(no output)'
    except OSError:
        return '(no log)'


# -- simulator and learner ------------------------------------------------------------------------
def compile_lanes() -> float:
    """Compile the nodes' lanes here first, untimed: numba caches them, and each node then loads
    them at its start, so that no measurement's timeout holds a cold compile (about 20 s of one
    core on a fresh clone). Returns the seconds it took."""
    from ..nodes import learner_lane, sim_lane
    t = time.perf_counter()
    learner_lane.warm_up()
    sim_lane.warm_up()
    log(f'compiled the lanes (or loaded them from the cache) in {time.perf_counter() - t:.1f} s')
    return time.perf_counter() - t


def sim_learner(steps: int, timeout: float, map_file: str, cpu: int | None,
                profile: str | None, compiled: bool = True) -> dict | None:
    """The two nodes; with ``cpu``, pinned there by their own ``cpus`` parameter; without
    ``compiled``, both make every step on their Python path (``compiled_steps`` false)."""
    from .domains import reserve_domain_id
    domain, fd = reserve_domain_id()
    env = ros_env(domain, profile)
    pin = [] if cpu is None else ['-p', f'cpus:={cpu}']
    if not compiled:
        pin += ['-p', 'compiled_steps:=false']
    procs = []
    with tempfile.TemporaryDirectory(prefix='bench_ros_') as out:
        try:
            sim_args = ['-p', 'wait_for_command:=false', '-p', f'stop_after_steps:={steps}',
                        '-p', f'out_dir:={out}', '-p', 'log_period:=0.0', *pin]
            if map_file:
                sim_args += ['-p', f'map_file:={map_file}']
            learner_log = Path(out) / 'learner.log'
            with learner_log.open('w') as err:
                learner = subprocess.Popen(
                    [sys.executable, '-m', 'prospective_repair.nodes.learner', '--ros-args',
                     '-p', 'log_period:=0.0', '-p', f'out_dir:={out}', *pin], env=env,
                    stdout=subprocess.DEVNULL, stderr=err)
            procs.append(learner)
            sim = subprocess.Popen(
                [sys.executable, '-m', 'prospective_repair.nodes.gridworld_sim', '--ros-args',
                 *sim_args], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                text=True)
            procs.append(sim)
            _, err = sim.communicate(timeout=timeout)
            stop([learner])  # it writes learner.json as it stops
            return _stack_results(Path(out), sim.returncode, f'gridworld_sim failed '
                                  f'({sim.returncode}): {err[-500:]}; learner: '
                                  f'{_tail(learner_log)}')
        except subprocess.TimeoutExpired:
            log(f'sim_learner timed out; learner: {_tail(learner_log)}')
            return None
        finally:
            stop(procs)
            os.close(fd)


def later_stage_inputs(out: Path, map_file: str) -> tuple[Path, Path]:
    """A learner checkpoint of a batch trial (seed 0, trial 0) that finished the map's
    curriculum, and a curriculum of its last stage alone, for ``later_stage``."""
    from ..core import paths
    from ..core.checkpoint import save_checkpoint
    from ..core.config import load_learning_config
    from ..core.curriculum import load_curriculum, Teacher
    from ..core.gridmap import load_map
    from ..core.prospective import Executor, run_episode
    from ..core.repair import ProspectiveLearner
    from ..core.seeding import TrialStreams
    from ..core.world import draw_indicators, GridWorld
    gmap = load_map(map_file or paths.default_map())
    cfg = load_learning_config(paths.default_learning_config())
    cur = load_curriculum(paths.default_curriculum(), gmap)
    streams = TrialStreams.make(0, 0)
    world = GridWorld(gmap, draw_indicators(gmap, streams.layout,
                                            cfg.world.indicators_per_cell), cfg.world)
    learner = ProspectiveLearner(gmap.width, gmap.height, world.n_indicators, cfg,
                                 streams.agent)
    teacher = Teacher(cur, gmap.n_doors, streams.doors)
    learner.set_stage(0)
    executor = Executor(world)
    seen = 0
    while not teacher.finished and learner.episode < cur.total_episode_cap():
        mask, live = teacher.episode_config()
        _, steps, ok = run_episode(world, learner, mask, live, executor)
        new = [e['event'] for e in learner.events[seen:]]
        seen = len(learner.events)
        if teacher.record(steps, ok, new):
            learner.set_stage(teacher.stage_index)
    ckpt = out / 'learner.ckpt'
    save_checkpoint(learner, ckpt)
    last = cur.stages[-1]  # (a derived curriculum ends with the random stage)
    p_closed = 0.5 if last.p_closed is None else last.p_closed
    curriculum = out / 'last_stage.yaml'
    curriculum.write_text(f'name: bench_last_stage\nepisodes: 1000000\nstages:\n'
                          f'  - {{name: {last.name}, p_closed: {p_closed}, '
                          f'min_episodes: 1000000, max_episodes: 1000000}}\n', encoding='utf-8')
    return ckpt, curriculum


def later_stage(steps: int, timeout: float, map_file: str, cpu: int | None,
                profile: str | None, compiled: bool = True) -> dict | None:
    """gridworld_sim, learner (resumed) and teacher in the curriculum's last stage."""
    from .domains import reserve_domain_id
    domain, fd = reserve_domain_id()
    env = ros_env(domain, profile)
    pin = [] if cpu is None else ['-p', f'cpus:={cpu}']
    if not compiled:
        pin += ['-p', 'compiled_steps:=false']
    maps = ['-p', f'map_file:={map_file}'] if map_file else []
    procs = []
    with tempfile.TemporaryDirectory(prefix='bench_ros_') as out:
        logs = {name: Path(out) / f'{name}.log' for name in ('learner', 'teacher')}
        try:
            ckpt, curriculum = later_stage_inputs(Path(out), map_file)
            node = [sys.executable, '-m']
            with logs['learner'].open('w') as err:
                procs.append(subprocess.Popen(
                    [*node, 'prospective_repair.nodes.learner', '--ros-args', '-p',
                     'log_period:=0.0', '-p', f'out_dir:={out}', '-p', f'checkpoint_path:={ckpt}',
                     '-p', 'resume:=true', *pin], env=env, stdout=subprocess.DEVNULL,
                    stderr=err))
            with logs['teacher'].open('w') as err:
                procs.append(subprocess.Popen(
                    [*node, 'prospective_repair.nodes.teacher', '--ros-args', '-p',
                     'log_period:=0.0', '-p', f'curriculum_file:={curriculum}', *maps],
                    env=env, stdout=subprocess.DEVNULL, stderr=err))
            sim = subprocess.Popen(
                [*node, 'prospective_repair.nodes.gridworld_sim', '--ros-args',
                 '-p', f'stop_after_steps:={steps}', '-p', f'out_dir:={out}',
                 '-p', 'log_period:=0.0', *maps, *pin], env=env, stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE, text=True)
            procs.append(sim)
            _, err = sim.communicate(timeout=timeout)
            stop(procs[:2])
            return _stack_results(Path(out), sim.returncode, f'later_stage: gridworld_sim '
                                  f'failed ({sim.returncode}): {err[-500:]}; learner: '
                                  f'{_tail(logs["learner"])}; teacher: {_tail(logs["teacher"])}')
        except subprocess.TimeoutExpired:
            log(f'later_stage timed out; learner: {_tail(logs["learner"])}; teacher: '
                f'{_tail(logs["teacher"])}')
            return None
        finally:
            stop(procs)
            os.close(fd)


def _stack_results(out: Path, returncode: int, failure: str) -> dict | None:
    """The simulator's sim.json with the learner's learner.json under 'learner', or None (and
    ``failure`` logged) when the simulator failed."""
    path = out / 'sim.json'
    if returncode != 0 or not path.exists():
        log(failure)
        return None
    res = json.loads(path.read_text())
    lpath = out / 'learner.json'
    res['learner'] = json.loads(lpath.read_text()) if lpath.exists() else {}
    return res


def _last_json(text: str) -> dict | None:
    lines = [ln for ln in text.splitlines() if ln.startswith('{')]
    return json.loads(lines[-1]) if lines else None


def median(xs: list[float | None]) -> float | None:
    xs = [x for x in xs if x is not None]
    return statistics.median(xs) if xs else None


def best(xs: list[float | None]) -> float | None:
    """The fastest repeat: on a shared machine, the one least slowed by other work."""
    xs = [x for x in xs if x is not None]
    return max(xs) if xs else None


def sig(x: float | None, digits: int = 4) -> float | None:
    return None if x is None else float(f'{x:.{digits}g}')


def measure_pingpong(args: argparse.Namespace, cpu: int | None, profile: str | None,
                     compiled: bool = True) -> tuple[float | None, dict | None]:
    """Round trips per second and the CPU split (us per round trip), or (None, None)."""
    res = pingpong(args.steps, args.timeout, cpu, profile)
    if res is None:
        return None, None
    pong = res.get('pong') or {}
    return res['round_trips_per_s'], {
        'ping_process': res.get('cpu_us'), 'ping_main_thread': res.get('main_thread_cpu_us'),
        'pong_process': pong.get('cpu_us'), 'pong_main_thread': pong.get('main_thread_cpu_us')}


def measure_sim_learner(args: argparse.Namespace, cpu: int | None, profile: str | None,
                        compiled: bool = True) -> tuple[float | None, dict | None]:
    """Agent steps per second and the CPU split (us per step), or (None, None)."""
    res = sim_learner(WARMUP + args.steps, args.timeout, args.map, cpu, profile, compiled)
    if res is None:
        return None, None
    lrn = res.get('learner') or {}
    return res.get('steps_per_s_after_warmup'), {
        'sim_process': res.get('cpu_us_per_step_after_warmup'),
        'sim_main_thread': res.get('main_thread_cpu_us_per_step_after_warmup'),
        'learner_process': lrn.get('cpu_us_per_observation_after_warmup'),
        'learner_main_thread': lrn.get('main_thread_cpu_us_per_observation_after_warmup')}


def measure_later_stage(args: argparse.Namespace, cpu: int | None, profile: str | None,
                        compiled: bool = True) -> tuple[float | None, dict | None]:
    """Agent steps per second and the CPU split in the last stage, or (None, None)."""
    res = later_stage(WARMUP + args.steps, args.timeout, args.map, cpu, profile, compiled)
    if res is None:
        return None, None
    lrn = res.get('learner') or {}
    return res.get('steps_per_s_after_warmup'), {
        'sim_process': res.get('cpu_us_per_step_after_warmup'),
        'learner_process': lrn.get('cpu_us_per_observation_after_warmup'),
        'learner_compiled_share': (lrn['compiled_steps'] / lrn['observations']
                                   if lrn.get('observations') else None)}


MEASURES = {'pingpong': (measure_pingpong, 'round trips'),
            'sim_learner': (measure_sim_learner, 'steps'),
            'later_stage': (measure_later_stage, 'steps')}
CONFIGS = {  # name: (pinned to one core, with config/fastdds_profile.xml, compiled lanes)
    'pinned': (True, True, True),
    'os': (False, True, True),
    'pinned_fastdds_defaults': (True, False, True),
    'os_fastdds_defaults': (False, False, True),
    'pinned_python_steps': (True, True, False),
}
HEADLINE = 'pinned'  # what run.sh does


@quiet_on_closed_stdout
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog='bench_ros', description='Steps per second of gridworld_sim + learner across '
        'processes, beside a bare rclpy ping-pong; prints one JSON object.')
    p.add_argument('--steps', type=int, default=20000,
                   help='agent steps (and round trips) timed per repeat after the warm-up '
                        '(default 20000)')
    p.add_argument('--repeats', type=int, default=3, help='alternated repeats (default 3)')
    p.add_argument('--configs', default=','.join(CONFIGS),
                   help=f'comma-separated, from {", ".join(CONFIGS)} (default: all)')
    p.add_argument('--cpu', type=int, default=None,
                   help='the core of the pinned configurations (default: the first allowed)')
    p.add_argument('--map', default='', help='map for sim_learner (default: the paper map)')
    p.add_argument('--timeout', type=float, default=120.0, help='seconds per measurement')
    p.add_argument('--role', choices=('ping', 'pong'), help=argparse.SUPPRESS)
    p.add_argument('--raw', action='store_true', help=argparse.SUPPRESS)
    p.add_argument('--count', type=int, default=0, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.role:
        return run_role(args.role, args.count, args.raw)
    if args.steps < 1 or args.repeats < 1:
        p.error('--steps and --repeats must be at least 1')
    configs = [c.strip() for c in args.configs.split(',') if c.strip()]
    unknown = [c for c in configs if c not in CONFIGS]
    if unknown or not configs:
        p.error(f'--configs: unknown {", ".join(unknown) or "(none given)"}; '
                f'choose from {", ".join(CONFIGS)}')
    allowed = sorted(os.sched_getaffinity(0))
    cpu = allowed[0] if args.cpu is None else args.cpu
    if cpu not in allowed:
        p.error(f'--cpu {cpu} is not a CPU this process may use ({allowed})')
    from ..core import paths
    profile = str(paths.config_dir() / 'fastdds_profile.xml')
    if any(CONFIGS[c][1] for c in configs) and not os.path.isfile(profile):
        p.error(f'no Fast DDS profile at {profile}')
    # A SIGTERM (a wrapper giving up) still runs the finally blocks that stop the children.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    import rclpy
    executor = 'EventsExecutor'
    try:
        from rclpy.experimental import EventsExecutor  # noqa: F401
    except ImportError:
        executor = 'SingleThreadedExecutor'
    runs = {c: {name: [] for name in MEASURES} for c in configs}
    cpu_us = {c: {name: [] for name in MEASURES} for c in configs}
    load0 = os.getloadavg()[0]
    compile_s = compile_lanes()
    t0 = time.perf_counter()
    for r in range(args.repeats):
        for c in configs:
            pinned, with_profile, compiled = CONFIGS[c]
            where = cpu if pinned else None
            prof = profile if with_profile else None
            for name, (measure, unit) in MEASURES.items():
                log(f'repeat {r + 1}/{args.repeats}, {c}: {name}, {args.steps} {unit}')
                rate, cpu_split = measure(args, where, prof, compiled)
                runs[c][name].append(rate)
                cpu_us[c][name].append(cpu_split)
                log(f'  {_round(rate)} {unit}/s')
    results = {}
    for c in configs:
        ping_m, stack_m = median(runs[c]['pingpong']), median(runs[c]['sim_learner'])
        ratio = None if not ping_m or stack_m is None else stack_m / ping_m
        later_m = median(runs[c]['later_stage'])
        later_ratio = None if not ping_m or later_m is None else later_m / ping_m
        ping_best, stack_best = best(runs[c]['pingpong']), best(runs[c]['sim_learner'])
        best_ratio = None if not ping_best or stack_best is None else stack_best / ping_best
        results[c] = {
            'pinned_to_cpu': cpu if CONFIGS[c][0] else None,
            'fastdds_profile': profile if CONFIGS[c][1] else None,
            'compiled_steps': CONFIGS[c][2],
            'sim_learner_steps_per_s': sig(stack_m),
            'pingpong_round_trips_per_s': sig(ping_m),
            'ratio_to_pingpong': sig(ratio, 3),
            'ratio_of_best_repeats': sig(best_ratio, 3),
            'later_stage_steps_per_s': sig(later_m),
            'later_stage_ratio_to_pingpong': sig(later_ratio, 3),
            'all': {k: [sig(x) for x in v] for k, v in runs[c].items()},
            'cpu_us_per_step': {k: _median_fields(cpu_us[c][k]) for k in cpu_us[c]},
            'failed_repeats': {k: sum(x is None for x in v) for k, v in runs[c].items()},
            'met': _met(stack_m, ratio),
        }
    head = results.get(HEADLINE, results[configs[0]])
    out = {
        'bench': 'ros',
        'executor': executor,
        'rmw_implementation': os.environ.get('RMW_IMPLEMENTATION') or 'rmw_fastrtps_cpp',
        'rclpy': getattr(rclpy, '__version__', None) or _dist_version('ros-jazzy-rclpy'),
        'python': platform.python_version(),
        'cpus': len(allowed),
        'load_average_1min': {'start': sig(load0, 3), 'end': sig(os.getloadavg()[0], 3)},
        'lanes_compile_s': sig(compile_s, 3),
        'steps_per_repeat': args.steps,
        'repeats': args.repeats,
        'headline_config': HEADLINE if HEADLINE in results else configs[0],
        'sim_learner_steps_per_s': head['sim_learner_steps_per_s'],
        'pingpong_round_trips_per_s': head['pingpong_round_trips_per_s'],
        'ratio_to_pingpong': head['ratio_to_pingpong'],
        'later_stage_steps_per_s': head['later_stage_steps_per_s'],
        'later_stage_ratio_to_pingpong': head['later_stage_ratio_to_pingpong'],
        'configs': results,
        'notes': 'pingpong: pre-serialized bytes both ways, as the nodes publish (the fastest '
                 'way found); sim_learner: the paper map, all doors open, the learner acquiring '
                 'pi, no teacher, the compiled lanes on (but in pinned_python_steps); '
                 "later_stage: the three nodes in the curriculum's last stage, the learner "
                 'resumed with its contingencies; each ratio is against the ping-pong of the '
                 'same configuration (ratio_to_pingpong: '
                 'of the medians; ratio_of_best_repeats: of the fastest repeats, less moved by '
                 'other load on a shared machine); '
                 'cpu_us_per_step: CPU time per round trip (one agent step) of each '
                 'process (all its threads) and of its main thread alone (the Python callbacks '
                 "and what they call; the rest is the middleware's threads)",
        'targets': TARGETS,
        'met': head['met'],
        'wall_s': round(time.perf_counter() - t0, 1),
    }
    print(json.dumps(out, indent=1))
    failed = sum(n for r in results.values() for n in r['failed_repeats'].values())
    if failed:
        log(f'{failed} measurement(s) failed (see above); their medians leave them out')
    return 1 if failed else 0


def _median_fields(rows: list[dict | None]) -> dict[str, float | None]:
    """Field by field, the median over the repeats of CPU microseconds per round trip."""
    keys = [k for row in rows if row for k in row]
    return {k: sig(median([row.get(k) for row in rows if row]), 3) for k in dict.fromkeys(keys)}


def _met(steps: float | None, ratio: float | None) -> dict[str, bool]:
    return {'steps_per_s': steps is not None and steps >= TARGETS['steps_per_s_min'],
            'ratio_to_pingpong': ratio is not None
            and ratio >= TARGETS['ratio_to_pingpong_min']}


def _round(x: float | None) -> int | None:
    return None if x is None else round(x)


def _dist_version(name: str) -> str | None:
    try:
        from importlib.metadata import version
        return version(name)
    except Exception:  # noqa: BLE001 - the version is only a label
        return None


if __name__ == '__main__':
    sys.exit(main())
