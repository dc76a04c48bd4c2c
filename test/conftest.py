"""Shared test fixtures.

Every test process that may start ROS 2 keeps discovery on loopback: the variables are set
here, before any test imports rclpy, and inherited by the node processes tests start.
"""

import os
import shutil
import sys
from pathlib import Path

import pytest

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('MPLBACKEND', 'Agg')

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / 'config'


@pytest.fixture(scope='session')
def _session_cache(tmp_path_factory) -> Path:
    """Certificates computed by earlier tests of the session (the cache files they left)."""
    return tmp_path_factory.mktemp('session_cache')


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path, monkeypatch, _session_cache):
    """Keep certificate caches of tests out of the user's cache directory.

    Each test gets its own cache (``tmp_path / 'cache'``, also what the node tests pass to
    their processes), filled with the certificates earlier tests of the session computed: a
    cached certificate is rechecked on load, so this only saves the cold searches (minutes
    over the suite). The tests of the cache itself use directories of their own.
    """
    cache = tmp_path / 'cache'
    cache.mkdir(exist_ok=True)
    for path in _session_cache.glob('*.json'):
        shutil.copyfile(path, cache / path.name)
    monkeypatch.setenv('MATI_CACHE_DIR', str(cache))
    yield
    for path in cache.glob('*.json'):
        target = _session_cache / path.name
        if not target.exists():
            shutil.copyfile(path, target)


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
