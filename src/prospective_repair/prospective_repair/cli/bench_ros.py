"""``python -m prospective_repair.cli.bench_ros``: speed of the ROS 2 stack across processes.

Three measurements, alternated ``--repeats`` times in one run so that all see the same machine:

- ``pingpong``: a bare rclpy ping-pong between two processes: one publishes an observation-sized
  ``Float64MultiArray`` (the same labelled layout and length), the other answers each with an
  action-sized ``Int32MultiArray``; round trips per second. Same QoS, executor, spin loop and
  pre-serialized bytes as the nodes (``nodes.common``): the fastest way found here.
- ``pingpong_objects``: the same with rclpy message objects, for reference.
- ``sim_learner``: ``gridworld_sim`` and ``learner`` as two processes on the paper map in the
  first, all-open context (the learner acquiring pi), no teacher (``wait_for_command`` false):
  agent steps per second, from the simulator's own clock after a 1,000-step warm-up.

Each pair runs on its own ROS_DOMAIN_ID (reserved, see ``nodes.common.reserve_domain_id``) with
localhost discovery. Prints one JSON object on stdout (medians, every repeat, the targets of
issue 4 and whether they are met); progress goes to stderr.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import platform
import statistics
import subprocess
import sys
import tempfile
import time

TARGETS = {'steps_per_s_min': 5000.0, 'ratio_to_pingpong_min': 0.8}
WARMUP = 1000


def log(msg: str) -> None:
    sys.stderr.write(f'bench_ros: {msg}\n')
    sys.stderr.flush()


def ros_env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    return env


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

    from ..nodes import common

    rclpy.init()
    node = Node(f'bench_{role}')
    done = Future()
    qos = common.LOCKSTEP_QOS
    fields = common.observation_fields(3)
    obs = Float64MultiArray(layout=common.labelled_layout(fields))
    act = Int32MultiArray(layout=common.labelled_layout(common.ACTION_FIELDS))
    obs_wire = common.WireFormat(Float64MultiArray, fields)
    act_wire = common.WireFormat(Int32MultiArray, common.ACTION_FIELDS)
    state = {'n': 0, 't0': 0.0}

    def observation(n: int):
        values = (n, 0, 1, 0, 30, 30, 5, 6, -0.01, 0, 0, 0, 0, -1, 0, 1, 0)
        if raw:
            return obs_wire.encode(values)
        obs.data = array('d', values)
        return obs

    try:
        if role == 'ping':
            pub = node.create_publisher(Float64MultiArray, 'observation', qos)

            def on_action(msg) -> None:
                n = state['n'] = state['n'] + 1
                if n == WARMUP:
                    state['t0'], state['cpu0'] = time.perf_counter(), time.process_time()
                if n == WARMUP + count:
                    rate = count / (time.perf_counter() - state['t0'])
                    cpu = (time.process_time() - state['cpu0']) / count * 1e6
                    print(json.dumps({'round_trips_per_s': rate, 'cpu_us': cpu}), flush=True)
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

            def on_observation(msg) -> None:
                if raw:
                    seq = int(common.multiarray_values(msg, Float64MultiArray)[0])
                    pub.publish(act_wire.encode((seq, 0, 1, 2, -1, -1, -1)))
                else:
                    act.data = array('i', (int(msg.data[0]), 0, 1, 2, -1, -1, -1))
                    pub.publish(act)

            node.create_subscription(Float64MultiArray, 'observation', on_observation, qos,
                                     raw=raw)
        executor = common.make_executor()
        executor.add_node(node)
        common.spin_until(executor, done)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def pingpong(count: int, timeout: float, raw: bool) -> dict | None:
    from ..nodes.common import reserve_domain_id
    domain, fd = reserve_domain_id()
    cmd = [sys.executable, '-m', 'prospective_repair.cli.bench_ros', '--count', str(count),
           *(['--raw'] if raw else []), '--role']
    procs = []
    try:
        procs.append(subprocess.Popen([*cmd, 'pong'], env=ros_env(domain),
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        ping = subprocess.Popen([*cmd, 'ping'], env=ros_env(domain), stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL, text=True)
        procs.append(ping)
        out, _ = ping.communicate(timeout=timeout)
        lines = [ln for ln in out.splitlines() if ln.startswith('{')]
        return json.loads(lines[-1]) if lines else None
    except subprocess.TimeoutExpired:
        log('ping-pong timed out')
        return None
    finally:
        stop(procs)
        os.close(fd)


# -- simulator and learner ------------------------------------------------------------------------
def sim_learner(steps: int, timeout: float, map_file: str) -> dict | None:
    from ..nodes.common import reserve_domain_id
    domain, fd = reserve_domain_id()
    procs = []
    with tempfile.TemporaryDirectory(prefix='bench_ros_') as out:
        try:
            sim_args = ['-p', 'wait_for_command:=false', '-p', f'stop_after_steps:={steps}',
                        '-p', f'out_dir:={out}', '-p', 'log_period:=0.0']
            if map_file:
                sim_args += ['-p', f'map_file:={map_file}']
            learner = subprocess.Popen(
                [sys.executable, '-m', 'prospective_repair.nodes.learner', '--ros-args',
                 '-p', 'log_period:=0.0'], env=ros_env(domain), stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL)
            procs.append(learner)
            sim = subprocess.Popen(
                [sys.executable, '-m', 'prospective_repair.nodes.gridworld_sim', '--ros-args',
                 *sim_args], env=ros_env(domain), stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE, text=True)
            procs.append(sim)
            _, err = sim.communicate(timeout=timeout)
            path = Path(out) / 'sim.json'
            if sim.returncode != 0 or not path.exists():
                log(f'gridworld_sim failed ({sim.returncode}): {err[-500:]}')
                return None
            return json.loads(path.read_text())
        except subprocess.TimeoutExpired:
            log('sim_learner timed out')
            return None
        finally:
            stop(procs)
            os.close(fd)


def median(xs: list[float | None]) -> float | None:
    xs = [x for x in xs if x is not None]
    return statistics.median(xs) if xs else None


def sig(x: float | None, digits: int = 4) -> float | None:
    return None if x is None else float(f'{x:.{digits}g}')


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog='bench_ros', description='Steps per second of gridworld_sim + learner across '
        'processes, beside a bare rclpy ping-pong; prints one JSON object.')
    p.add_argument('--steps', type=int, default=20000,
                   help='agent steps (and round trips) timed per repeat after the warm-up '
                        '(default 20000)')
    p.add_argument('--repeats', type=int, default=3, help='alternated repeats (default 3)')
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
    import rclpy
    executor = 'EventsExecutor'
    try:
        from rclpy.experimental import EventsExecutor  # noqa: F401
    except ImportError:
        executor = 'SingleThreadedExecutor'
    runs: dict[str, list] = {'pingpong': [], 'pingpong_objects': [], 'sim_learner': []}
    cpu: dict[str, list] = {k: [] for k in runs}
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    for r in range(args.repeats):
        for name, raw in (('pingpong', True), ('pingpong_objects', False)):
            log(f'repeat {r + 1}/{args.repeats}: {name}, {args.steps} round trips')
            res = pingpong(args.steps, args.timeout, raw)
            runs[name].append(None if res is None else res['round_trips_per_s'])
            cpu[name].append(None if res is None else res['cpu_us'])
            log(f'  {runs[name][-1] and round(runs[name][-1])} round trips/s')
        log(f'repeat {r + 1}/{args.repeats}: sim_learner, {args.steps} steps')
        res = sim_learner(WARMUP + args.steps, args.timeout, args.map)
        runs['sim_learner'].append(None if res is None else res.get('steps_per_s_after_warmup'))
        cpu['sim_learner'].append(None if res is None
                                  else res.get('cpu_us_per_step_after_warmup'))
        log(f'  {runs["sim_learner"][-1] and round(runs["sim_learner"][-1])} steps/s')
    ping_m, obj_m, stack_m = (median(runs[k]) for k in runs)
    ratio = None if not ping_m or stack_m is None else stack_m / ping_m
    out = {
        'bench': 'ros',
        'executor': executor,
        'rclpy': getattr(rclpy, '__version__', None) or _dist_version('ros-rclpy'),
        'python': platform.python_version(),
        'cpus': os.cpu_count(),
        'load_average_1min': {'start': sig(load0, 3), 'end': sig(os.getloadavg()[0], 3)},
        'steps_per_repeat': args.steps,
        'repeats': args.repeats,
        'sim_learner_steps_per_s': sig(stack_m),
        'pingpong_round_trips_per_s': sig(ping_m),
        'ratio_to_pingpong': sig(ratio, 3),
        'pingpong_objects_round_trips_per_s': sig(obj_m),
        'all': {k: [sig(x) for x in v] for k, v in runs.items()},
        'cpu_us': {'per_round_trip_ping_side': sig(median(cpu['pingpong']), 3),
                   'per_round_trip_ping_side_objects': sig(median(cpu['pingpong_objects']), 3),
                   'per_step_sim_side': sig(median(cpu['sim_learner']), 3)},
        'notes': 'pingpong: pre-serialized bytes both ways, as the nodes publish (the fastest '
                 'way found); pingpong_objects: rclpy message objects; sim_learner: the paper '
                 'map, all doors open, the learner acquiring pi, no teacher',
        'targets': TARGETS,
        'met': {
            'steps_per_s': stack_m is not None and stack_m >= TARGETS['steps_per_s_min'],
            'ratio_to_pingpong': ratio is not None
            and ratio >= TARGETS['ratio_to_pingpong_min'],
        },
        'wall_s': round(time.perf_counter() - t0, 1),
    }
    print(json.dumps(out, indent=1))
    return 0 if ping_m is not None and stack_m is not None else 1


def _dist_version(name: str) -> str | None:
    try:
        from importlib.metadata import version
        return version(name)
    except Exception:  # noqa: BLE001 - the version is only a label
        return None


if __name__ == '__main__':
    sys.exit(main())
