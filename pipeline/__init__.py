"""Reproducible DEM pipeline for the periodic biaxial test and its void-cell slip fields."""
import os
from pathlib import Path

__version__ = "0.1.0"

#: where ``python -m pipeline``, the tests, ``pipeline sweep`` and CI keep numba's compiled engine builds
#: (pipeline/dem/cache.py files them by the sources' hash inside it) unless NUMBA_CACHE_DIR says otherwise
SHARED_NUMBA_CACHE = Path(__file__).resolve().parent.parent / ".numba_cache"


def share_numba_cache() -> str:
    """Set NUMBA_CACHE_DIR to SHARED_NUMBA_CACHE unless it is set already; returns the value in force.

    numba reads the variable once, on import: call this first (an earlier import of numba keeps its own cache
    folder for this process; child processes still get the variable)."""
    return os.environ.setdefault("NUMBA_CACHE_DIR", str(SHARED_NUMBA_CACHE))
