"""Compiled kernels of the vehicle package: numba's on-disk cache keyed by the kernel sources.

numba's cache only notices changes to the file that defines a function, not to the compiled
functions it calls from other modules (`flight_core` calls `control` and `dynamics`); a kernel
could then run stale code after an update. Keying the cache folder by a hash of every vehicle
module with compiled code avoids that (the same idea as `ground_station._jit`, which the
vehicle package may not import).

`kernel` is `numba.njit(cache=True, error_model="numpy")` with the cache folder set only while
the decorator runs
(numba picks its cache locator at decoration time), so the vehicle and ground-station kernels
each keep their own folder even when one process imports both packages. A NUMBA_CACHE_DIR in
the environment wins, as numba documents. error_model="numpy" drops the per-division zero
checks (a division by zero gives inf/nan instead of raising); every division in the kernels
is by a validated positive gain or behind a guard, and it makes the flight core ~1.6x faster.
No fastmath: it would let LLVM assume away the NaN checks of the kernels.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar, cast

import numba

_HERE = Path(__file__).resolve().parent
_SOURCES = ("dynamics.py", "control.py", "flight_core.py", "airframe.py")

F = TypeVar("F", bound=Callable[..., object])


def _cache_dir() -> Path:
    digest = hashlib.sha256()
    for name in _SOURCES:
        path = _HERE / name
        digest.update(path.read_bytes() if path.exists() else b"")
    tag = f"numba-{digest.hexdigest()[:16]}"
    preferred = _HERE / "__pycache__" / tag
    try:
        preferred.mkdir(parents=True, exist_ok=True)
        if os.access(preferred, os.W_OK):
            return preferred
    except OSError:
        pass
    fallback = Path(tempfile.gettempdir()) / "cdflight-vehicle" / tag
    fallback.mkdir(parents=True, exist_ok=True)
    return fallback


_CACHE_DIR = None if os.environ.get("NUMBA_CACHE_DIR") else str(_cache_dir())


def kernel(fn: F) -> F:
    """`numba.njit(cache=True, error_model="numpy")` in the vehicle's source-keyed folder."""
    if _CACHE_DIR is None:
        return cast(F, numba.njit(cache=True, error_model="numpy")(fn))
    previous = numba.config.CACHE_DIR  # type: ignore[attr-defined]
    numba.config.CACHE_DIR = _CACHE_DIR  # type: ignore[attr-defined]
    try:
        return cast(F, numba.njit(cache=True, error_model="numpy")(fn))
    finally:
        numba.config.CACHE_DIR = previous  # type: ignore[attr-defined]
