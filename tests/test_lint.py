"""Lint (issue 11): ``ruff check`` with the repository's pyproject.toml (pep8 at 99 columns and
pyflakes, as ament_flake8, and single quotes, as ament's flake8-quotes) finds nothing in the
Python files of src/, tests/ and launch_scripts/, nor a missing type hint in core/, cli/, bag/
and gym/; and pyproject.toml configures tools only, so pip and colcon still build
src/prospective_repair from its own setup.py."""

from __future__ import annotations

from pathlib import Path
import subprocess
import sys
import tomllib

from conftest import REPO_ROOT

PYPROJECT = REPO_ROOT / 'pyproject.toml'
LINTED = ('src', 'tests', 'launch_scripts')


def ruff() -> str:
    """The venv's ruff, beside the interpreter running the tests (pinned in requirements.txt)."""
    path = Path(sys.executable).parent / 'ruff'
    assert path.is_file(), f'{path} missing: run launch_scripts/setup.sh (it pins ruff)'
    return str(path)


def test_ruff_finds_nothing():
    paths = [name for name in LINTED if (REPO_ROOT / name).is_dir()]
    r = subprocess.run([ruff(), 'check', '--no-cache', '--config', str(PYPROJECT),
                        '--output-format', 'concise', *paths],
                       cwd=REPO_ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, ('ruff check found problems (`.venv/bin/ruff check --fix` mends '
                               'the safe ones):\n' + r.stdout + r.stderr)


def test_the_lint_rules_are_the_agreed_ones():
    ruff_conf = tomllib.loads(PYPROJECT.read_text(encoding='utf-8'))['tool']['ruff']
    assert ruff_conf['line-length'] == 99
    assert {'E', 'W', 'F', 'Q'} <= set(ruff_conf['lint']['select'])
    assert ruff_conf['lint']['flake8-quotes']['inline-quotes'] == 'single'
    # type hints on parameters and public functions' returns in core/, cli/, bag/ and gym/
    assert {'ANN001', 'ANN201'} <= set(ruff_conf['lint']['select'])


def test_the_excluded_files_exist():
    """A temporary exclusion names a file or folder that is there (not one renamed away)."""
    ruff_conf = tomllib.loads(PYPROJECT.read_text(encoding='utf-8'))['tool']['ruff']
    for entry in ruff_conf['extend-exclude']:
        if entry.startswith(LINTED):
            assert (REPO_ROOT / entry).exists(), f'pyproject.toml excludes {entry}: not there'


def test_pyproject_configures_tools_only():
    """No [project] or [build-system]: the repository root is not a Python package, so
    ``pip install -e src/prospective_repair`` and colcon read only the package's setup.py."""
    conf = tomllib.loads(PYPROJECT.read_text(encoding='utf-8'))
    assert set(conf) == {'tool'}
    assert not (REPO_ROOT / 'src' / 'prospective_repair' / 'pyproject.toml').exists()
