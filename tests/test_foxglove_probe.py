"""``cli/foxglove_probe.py``: the probe CLI reports a server it cannot reach."""

from __future__ import annotations

import subprocess

from conftest import PYTHON
from ros_support import free_port


def test_the_probe_cli_reports_an_unreachable_server():
    r = subprocess.run([PYTHON, '-m', 'prospective_repair.cli.foxglove_probe',
                        f'ws://127.0.0.1:{free_port()}', '--seconds', '1'], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 1 and 'ConnectionRefusedError' in r.stderr
