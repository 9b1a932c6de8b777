"""Where the shipped configuration lives: the checkout's ``config/`` or the installed share dir."""

from __future__ import annotations

import os
from pathlib import Path

PACKAGE = 'prospective_repair'


def config_dir() -> Path:
    """``$PROSPECTIVE_REPAIR_CONFIG``, else the checkout's ``config/``, else the installed
    ``share/<pkg>/config``."""
    env = os.environ.get('PROSPECTIVE_REPAIR_CONFIG')
    if env:
        return Path(env)
    here = Path(__file__).resolve()
    for parent in here.parents:
        candidate = parent / 'config' / 'learning.yaml'
        if candidate.is_file():
            return candidate.parent
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory(PACKAGE)) / 'config'
    except Exception:  # noqa: BLE001 - any failure means: not installed with ament
        return Path.cwd() / 'config'


def default_map() -> Path:
    return config_dir() / 'maps' / 'paper_30x30.txt'


def default_learning_config() -> Path:
    return config_dir() / 'learning.yaml'


def default_curriculum() -> Path:
    """The curriculum derived from the map (``stages: from_map``), whatever the map."""
    return config_dir() / 'curriculum' / 'derived.yaml'
