"""Where numba keeps the compiled kernels: a cache keyed by all of their source.

numba checks a cached function against its *own* file only. Our kernels call
each other across modules (the world kernel inlines flow, sensor, reward and
ORCA code), so after an edit to, say, ``sensors.py`` numba would keep loading a
world kernel compiled from the old sensors: stale numbers with no warning.
Every module with ``@numba.njit(cache=True)`` imports this module first; it
points ``numba.config.CACHE_DIR`` at a directory named after a hash of all
those modules and the numba version, so any edit compiles afresh.

The base directory is ``$NUMBA_CACHE_DIR`` if set, else
``$XDG_CACHE_HOME/marineformer/numba`` (``~/.cache/...``). Where it cannot be
created numba falls back to its default locators.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numba

__all__ = ["KERNEL_MODULES", "cache_dir"]

# every module of the package that defines cached numba functions (relative to the package)
KERNEL_MODULES = (
    "sim/flow.py",
    "sim/sensors.py",
    "sim/orca.py",
    "sim/reward.py",
    "sim/world.py",
    "baselines/orca_policy.py",
    "baselines/oracle.py",
    "mapping/current.py",
    "mapping/tracks.py",
    "mapping/statics.py",
)


def cache_dir() -> str:
    here = Path(__file__).resolve().parents[1]  # the marineformer package
    h = hashlib.sha256(numba.__version__.encode())
    for name in KERNEL_MODULES:
        h.update(name.encode())
        h.update((here / name).read_bytes())
    base = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(Path.home(), ".cache"), "marineformer", "numba"
    )
    return os.path.join(base, h.hexdigest()[:16])


numba.config.CACHE_DIR = cache_dir()  # type: ignore[attr-defined]
