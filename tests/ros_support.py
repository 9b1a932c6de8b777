"""Plain helpers of the tests that run the ROS 2 nodes: processes stopped by their pid, the
launch scripts' environment, ``run_stack.sh``'s arguments and outputs, and an in-process stack on
a private Context. The fixtures built on them (``procs``, ``domain``, ``ros``, ``small_inputs``)
are in conftest.py."""

from __future__ import annotations

from collections.abc import Callable
import json
import os
from pathlib import Path
import signal
import socket
import subprocess
import time

import rclpy
from rclpy.context import Context
from rclpy.parameter import Parameter

from prospective_repair.cli import bench_ros, domains
from prospective_repair.nodes import runtime

from conftest import PYTHON, REPO_ROOT


SCRIPTS = REPO_ROOT / 'launch_scripts'


# The channels the live Foxglove view advertises.
VIEW_CHANNELS = {'/map', '/world_markers', '/policy_markers', '/curriculum_status',
                 '/observation', '/learning_curve'}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]

# The Fast DDS profile the launch scripts use.
PROFILE = REPO_ROOT / 'config' / 'fastdds_profile.xml'


def ros_env(domain: int, profile: Path | None) -> dict[str, str]:
    """The bench's environment for a pair: this domain, localhost discovery, the profile."""
    return bench_ros.ros_env(domain, None if profile is None else str(profile))

class Processes:
    """Processes started by a test; ``stop_all`` ends each by its pid (TERM, then KILL)."""

    def __init__(self):
        self.procs: list[subprocess.Popen] = []
        self.extra_pids: list[int] = []

    def start(self, args: list[str], log: Path, env: dict | None = None) -> subprocess.Popen:
        fh = log.open('w')
        p = subprocess.Popen(args, stdout=fh, stderr=subprocess.STDOUT, env=env,
                             cwd=REPO_ROOT, stdin=subprocess.DEVNULL)
        fh.close()
        self.procs.append(p)
        return p

    def stop(self, p: subprocess.Popen, sig: int = signal.SIGTERM, timeout: float = 15.0) -> int:
        if p.poll() is None:
            p.send_signal(sig)
            try:
                p.wait(timeout)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        return p.returncode

    def stop_all(self) -> None:
        for p in reversed(self.procs):
            self.stop(p)
        for pid in self.extra_pids:  # children of a script that was killed itself
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie (exited, not yet reaped by its parent) counts as gone.
    try:
        state = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]
    except OSError:
        return False
    return state != 'Z'


def wait_for(cond, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, f'timed out after {timeout} s waiting for {what}'
        time.sleep(0.1)


def script_env() -> dict:
    env = dict(os.environ)
    env['PROSPECTIVE_REPAIR_SETUP_DONE'] = '1'  # the suite runs after setup.sh
    return env


def stack_args(inputs: dict, domain_id: int, *extra: str) -> list[str]:
    return [str(SCRIPTS / 'run_stack.sh'), '--map', str(inputs['map']),
            '--curriculum', str(inputs['curriculum']), '--learning', str(inputs['learning']),
            '--seed', '1', '--out', str(inputs['out']), '--domain-id', str(domain_id), *extra]


def node_pids(out: Path) -> dict[str, int]:
    path = out / 'pids'
    if not path.exists():
        return {}
    words = path.read_text().split()
    return {name: int(pid) for name, pid in zip(words[0::2], words[1::2])}


def finish(stack: subprocess.Popen, ps, out: Path, timeout: float) -> dict[str, int]:
    try:
        stack.wait(timeout)
    except subprocess.TimeoutExpired:
        pass
    pids = node_pids(out)
    ps.extra_pids = list(pids.values())  # SIGKILLed by the fixture if the script was not done
    return pids


def analyze(bag: Path, tmp: Path) -> dict:
    res = subprocess.run([PYTHON, '-m', 'prospective_repair.bag.analyze', str(bag), '--no-plot',
                          '--json', str(tmp / 'analysis.json')], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 0, res.stdout + res.stderr
    return json.loads((tmp / 'analysis.json').read_text())


class Ros:
    """A private Context on a reserved domain, one executor, and the nodes added to it."""

    def __init__(self):
        self.domain, self._fd = domains.reserve_domain_id()
        self.context = Context()
        rclpy.init(context=self.context, domain_id=self.domain)
        self.executor = runtime.make_executor(self.context)
        self.nodes = []

    def add(self, node):
        self.executor.add_node(node)
        self.nodes.append(node)
        return node

    def remove(self, node) -> None:
        """Stop spinning a node, let events already queued for it drain, then destroy it."""
        self.executor.remove_node(node)
        self.nodes.remove(node)
        self.spin_for(0.1)
        node.destroy_node()

    def spin_until(self, done: Callable[[], bool], timeout: float = 20.0) -> None:
        deadline = time.monotonic() + timeout
        while not done():
            assert time.monotonic() < deadline, f'timed out after {timeout} s'
            self.executor.spin_once(timeout_sec=0.02)

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.02)

    def close(self) -> None:
        for node in list(self.nodes):
            self.remove(node)
        rclpy.try_shutdown(context=self.context)
        os.close(self._fd)


def params(**kw) -> list[Parameter]:
    """Parameter overrides; ``world__step_cap`` stands for ``world.step_cap``."""
    return [Parameter(k.replace('__', '.'), value=v) for k, v in kw.items()]


# The bad-input tests: a tiny curriculum on the two-door map, and the bad messages each node gets.
CURRICULUM = ('name: tiny\nepisodes: 1000\nadvance: {window: 5}\n'
              'defaults: {min_episodes: 5, max_episodes: 10}\n'
              'stages: [{name: all_open, buttons_live: false}, {name: close_door_1, closed: [1]},'
              ' {name: random, p_closed: 0.5}]\n')
N_BAD = 300


def send(ros: Ros, pub, msg, received: Callable[[], int]) -> None:
    """Publish one message and spin until the node has taken it (so none is dropped)."""
    n = received()
    pub.publish(msg)
    ros.spin_until(lambda: received() > n, timeout=5.0)


class Log:
    """The node's logger and BadInputLog, as lists."""

    def __init__(self):
        self.lines: list[tuple[str, str]] = []
        self.bad: list[tuple[str, str]] = []

    def info(self, text: str) -> None:
        self.lines.append(('info', text))

    def warning(self, text: str) -> None:
        self.lines.append(('warning', text))

    def __call__(self, topic: str, reason: str) -> None:
        self.bad.append((topic, reason))
