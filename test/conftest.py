"""Shared test fixtures.

Every test process that may start ROS 2 keeps discovery on loopback: the variables are set
here, before any test imports rclpy, and inherited by the node processes tests start.
"""

import os
import sys
from pathlib import Path

import pytest

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('MPLBACKEND', 'Agg')

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / 'config'


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path, monkeypatch):
    """Keep certificate caches of tests out of the user's cache directory."""
    monkeypatch.setenv('MATI_CACHE_DIR', str(tmp_path / 'cache'))


@pytest.fixture
def config_dir() -> Path:
    """The shipped config/ directory."""
    return CONFIG


def ros_env(domain_id: int) -> dict[str, str]:
    """Environment for a ROS 2 subprocess: loopback discovery and its own domain."""
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['PYTHONUNBUFFERED'] = '1'
    return env


PYTHON = sys.executable
