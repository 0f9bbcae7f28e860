"""The robot: drives, simulation, odometry, localization, planning and control.

Layering (bottom up): base modules in this package (geometry, params, grid, messages, footprint)
-> ``robot.can`` and ``robot.sim`` -> executive (kinematics, odometry) -> ``robot.nav`` ->
``robot.runtime``. ``robot`` never imports ``server``.
"""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

NUMBA_CACHE_ROOT_ENV = "FORKLIFT_NUMBA_CACHE_ROOT"


def source_fingerprint() -> str:
    """A hash of every module of this package (paths and contents)."""
    h = hashlib.sha256()
    root = Path(__file__).resolve().parent
    for path in sorted(root.rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def numba_cache_dir() -> Path:
    """Where numba keeps this code's compiled kernels: a directory per version of the sources.

    numba invalidates a kernel's on-disk cache by the kernel's own file only, so a kernel whose
    callee in another module changed would keep its old machine code (seen: a merged tree whose
    exploration behaved differently from a clean clone until the cache files were deleted). The
    root is ``NUMBA_CACHE_DIR`` as first given (kept in ``FORKLIFT_NUMBA_CACHE_ROOT`` for the
    processes started from this one), else the user's cache directory."""
    user_cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    root = (os.environ.get(NUMBA_CACHE_ROOT_ENV) or os.environ.get("NUMBA_CACHE_DIR")
            or str(user_cache / "forklift-station" / "numba"))
    os.environ[NUMBA_CACHE_ROOT_ENV] = root
    return Path(root) / source_fingerprint()


if "numba" not in sys.modules:  # numba reads NUMBA_CACHE_DIR once, when it is first imported
    os.environ["NUMBA_CACHE_DIR"] = str(numba_cache_dir())
