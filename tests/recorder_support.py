"""Helpers of the recorder and bag-player tests: a ROS_DOMAIN_ID in 150-199, the nodes'
environment, the recorder's command line and a private Context on a given domain."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
import time

import rclpy
from rclpy.context import Context

from prospective_repair.cli import domains
from prospective_repair.nodes import runtime

from conftest import PYTHON, REPO_ROOT


# -- shared with the other bag tests ------------------------------------------------------------
@contextlib.contextmanager
def reserved_domain(offset: int):
    """A ROS_DOMAIN_ID in 150-199, from 150 + offset on, held with ``domains.reserve_domain_id``'s
    lock files so that concurrent runs never share one."""
    i, fd = domains.reserve_domain_id([150 + (offset + k) % 50 for k in range(50)])
    try:
        yield i
    finally:
        os.close(fd)


def ros_env(domain: int) -> dict:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PROSPECTIVE_REPAIR_SETUP_DONE='1')
    return env


def recorder_cmd(out: Path, *params: str) -> list[str]:
    args = [PYTHON, '-m', 'prospective_repair.nodes.recorder', '--ros-args', '--params-file',
            str(REPO_ROOT / 'config' / 'recorder.yaml'), '-p', f'output:={out}']
    for p in params:
        args += ['-p', p]
    return args


class Ros:
    """A private Context on a domain, one executor and its nodes; ``close`` tears it down."""

    def __init__(self, domain: int):
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.executor = runtime.make_executor(self.context)
        self.nodes = []

    def add(self, node):
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def spin_until(self, cond, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not cond():
            assert time.monotonic() < deadline, f'timed out after {timeout} s waiting for {what}'
            self.executor.spin_once(timeout_sec=0.01)

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)

    def close(self) -> None:
        self.executor.shutdown()
        for n in self.nodes:
            n.destroy_node()
        rclpy.try_shutdown(context=self.context)
