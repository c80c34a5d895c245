"""Where numba keeps the compiled kernels: a cache folder keyed by the kernels' sources.

numba's on-disk cache only notices changes to the file that defines a function, not to the
compiled functions it calls from other modules; a kernel could then run stale code after an
update. Keying the folder by a hash of every module with compiled code avoids that. Imported
by `ground_station/__init__.py` before any of those modules is.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

import numba

_HERE = Path(__file__).resolve().parent
_SOURCES = ("deformation.py", "geometry.py", "presence.py", "planner/kernel.py")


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
    fallback = Path(tempfile.gettempdir()) / "cdflight" / tag
    fallback.mkdir(parents=True, exist_ok=True)
    return fallback


if not os.environ.get("NUMBA_CACHE_DIR"):
    numba.config.CACHE_DIR = str(_cache_dir())  # type: ignore[attr-defined]
