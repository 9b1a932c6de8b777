"""Packaging (issue 4 item 4): ``colcon build`` of ``src/`` into a temporary folder gives what
``ros2 run`` looks for (an executable per node under ``lib/<package>``, the ament index marker,
``share/<package>/package.xml``), and an installed executable runs from there."""

from __future__ import annotations

import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import time

import pytest

from conftest import REPO_ROOT

PACKAGE = 'prospective_repair'
EXECUTABLES = ('gridworld_sim', 'teacher', 'learner', 'send_command', 'bench_ros')


def find_colcon() -> str | None:
    beside = Path(sys.executable).parent / 'colcon'
    return str(beside) if beside.exists() else shutil.which('colcon')


@pytest.fixture(scope='module')
def install(tmp_path_factory) -> Path:
    colcon = find_colcon()
    if colcon is None:
        pytest.skip('colcon is not installed (pip install colcon-common-extensions)')
    base = tmp_path_factory.mktemp('colcon')
    r = subprocess.run([colcon, '--log-base', str(base / 'log'), 'build',
                        '--base-paths', str(REPO_ROOT / 'src'),
                        '--build-base', str(base / 'build'),
                        '--install-base', str(base / 'install')],
                       cwd=base, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return base / 'install' / PACKAGE


def installed_env(install: Path) -> dict[str, str]:
    """What sourcing install/setup.bash would give the package: its Python path first and its
    prefix in AMENT_PREFIX_PATH (so the share folder is found through the ament index)."""
    site = sorted(install.glob('lib/python3*/site-packages'))
    assert site, f'no site-packages under {install}/lib'
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join([str(site[0]), env.get('PYTHONPATH', '')]).rstrip(
        os.pathsep)
    env['AMENT_PREFIX_PATH'] = str(install)
    env.pop('PROSPECTIVE_REPAIR_CONFIG', None)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    return env


def test_install_has_what_ros2_run_needs(install):
    for exe in EXECUTABLES:
        path = install / 'lib' / PACKAGE / exe
        assert path.is_file(), f'{path} missing: add it to console_scripts in setup.py'
        assert os.access(path, os.X_OK), f'{path} is not executable'
    marker = install / 'share' / 'ament_index' / 'resource_index' / 'packages' / PACKAGE
    assert marker.is_file()
    package_xml = install / 'share' / PACKAGE / 'package.xml'
    assert f'<name>{PACKAGE}</name>' in package_xml.read_text()
    for name in ('gridworld_sim', 'teacher', 'learner'):
        assert (install / 'share' / PACKAGE / 'config' / f'{name}.yaml').is_file()
    assert (install / 'share' / PACKAGE / 'config' / 'maps' / 'paper_30x30.txt').is_file()


def test_installed_executables_run(install):
    for exe in ('gridworld_sim', 'teacher'):
        path = install / 'lib' / PACKAGE / exe
        assert path.is_file(), f'{path} missing: add it to console_scripts in setup.py'
    env = installed_env(install)
    where = subprocess.run([sys.executable, '-c', 'import prospective_repair.nodes.messages as m; '
                            'print(m.__file__)'], env=env, capture_output=True, text=True,
                           timeout=60)
    assert where.returncode == 0 and where.stdout.startswith(str(install)), where
    exe = str(install / 'lib' / PACKAGE / 'gridworld_sim')
    r = subprocess.run([exe, '--help'], env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert 'map_file' in r.stdout and 'world.step_cap' in r.stdout

    from prospective_repair.cli.domains import reserve_domain_id
    domain, fd = reserve_domain_id()
    env['ROS_DOMAIN_ID'] = str(domain)
    try:
        teacher = str(install / 'lib' / PACKAGE / 'teacher')
        bad = subprocess.run([teacher, '--ros-args', '-p', 'seed:=-1'], env=env,
                             capture_output=True, text=True, timeout=60)
        assert bad.returncode == 2 and 'parameter seed' in bad.stderr, bad.stderr
        # A short run: the installed teacher finds the shipped paper curriculum through the
        # ament index, starts, and stops cleanly on SIGTERM.
        p = subprocess.Popen([teacher, '--ros-args', '-p', 'log_period:=0.0'], env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            deadline = time.monotonic() + 30
            lines = []
            while time.monotonic() < deadline:
                line = p.stderr.readline()
                lines.append(line)
                if 'curriculum derived' in line or not line:
                    break
            assert any('curriculum derived' in ln for ln in lines), ''.join(lines)
        finally:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        assert p.returncode == 0
    finally:
        os.close(fd)


def test_numba_caches_one_directory_per_version_of_the_source(tmp_path):
    """numba checks a cached function against its own file only, so a compiled caller kept its
    old copy of a rule from a module that changed. The package's cache directory changes with
    any module's bytes, and importing the package points numba there, imported first or not."""
    from prospective_repair import numba_cache_dir
    src, cache = tmp_path / 'pkg', tmp_path / 'cache'
    (src / 'core').mkdir(parents=True)
    (src / '__init__.py').write_text('')
    (src / 'core' / 'rules.py').write_text('A = 1\n')
    first = numba_cache_dir(src, cache)
    assert first == numba_cache_dir(src, cache) and first.parent == cache
    (src / 'core' / 'rules.py').write_text('A = 2\n')
    assert numba_cache_dir(src, cache) != first
    env = {k: v for k, v in os.environ.items() if k != 'NUMBA_CACHE_DIR'}
    env['XDG_CACHE_HOME'] = str(tmp_path / 'xdg')
    for code in ('import prospective_repair, numba', 'import numba, prospective_repair'):
        out = subprocess.run([sys.executable, '-c', f'{code}; print(numba.config.CACHE_DIR)'],
                             env=env, capture_output=True, text=True, check=True).stdout
        assert Path(out.strip()).parent == tmp_path / 'xdg' / 'prospective_repair'
        assert Path(out.strip()).name.startswith('numba-') and Path(out.strip()).is_dir()
