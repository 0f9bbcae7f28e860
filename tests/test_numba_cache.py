"""Every numba kernel of the robot is compiled to numba's on-disk cache (``cache=True``): a robot
process (re)started after the first run of an install loads its kernels in milliseconds instead of
compiling them for half a minute. A kernel added without ``cache=True`` fails this test."""

from __future__ import annotations

import importlib
import os
import pkgutil

import numba
import pytest
from numba.core.caching import NullCache

import robot


def robot_kernels() -> list[tuple[str, numba.core.dispatcher.Dispatcher]]:
    """(module.name, dispatcher) of every numba function defined in a module of ``robot``."""
    out = []
    for info in pkgutil.walk_packages(robot.__path__, "robot."):
        try:
            module = importlib.import_module(info.name)
        except ImportError:  # an optional extra's module (e.g. a benchmark's peer) is not installed
            continue
        for name, obj in vars(module).items():
            if isinstance(obj, numba.core.dispatcher.Dispatcher) and obj.py_func.__module__ == info.name:
                out.append((f"{info.name}.{name}", obj))
    return out


KERNELS = robot_kernels()


def test_the_robot_has_numba_kernels():
    assert len(KERNELS) >= 10  # the search found them (collision, planners, controllers, laser)


@pytest.mark.parametrize("name,dispatcher", KERNELS, ids=[k for k, _ in KERNELS])
def test_every_numba_kernel_is_cached_on_disk(name, dispatcher):
    assert not isinstance(dispatcher._cache, NullCache), f"{name} is not declared with cache=True"


def test_the_cache_is_kept_per_version_of_the_sources():
    """numba would keep a kernel whose callee in another module changed: the cache directory is
    keyed by a hash of the robot's sources, and numba (loaded after ``robot``) uses it."""
    assert numba.config.CACHE_DIR == os.environ["NUMBA_CACHE_DIR"] == str(robot.numba_cache_dir())
    assert robot.numba_cache_dir().name == robot.source_fingerprint()
    assert len(robot.source_fingerprint()) == 16
