"""Reproducible DEM pipeline for the periodic biaxial test and its void-cell slip fields."""
import os
from pathlib import Path

__version__ = "0.1.0"

_CHECKOUT = Path(__file__).resolve().parent.parent
#: where ``python -m pipeline``, the bench, the tests, ``pipeline sweep`` and CI keep numba's compiled engine builds
#: (pipeline/dem/cache.py files them by the sources' hash inside it) unless NUMBA_CACHE_DIR says otherwise
SHARED_NUMBA_CACHE = _CHECKOUT / ".numba_cache"


def share_numba_cache() -> str | None:
    """Set NUMBA_CACHE_DIR to SHARED_NUMBA_CACHE unless it is set already, in a checkout of the project (an
    installed copy, without pyproject.toml beside the package, leaves numba's own default); returns the value in
    force, or None.

    numba reads the variable once, on import: call this first (an earlier import of numba keeps its own cache
    folder for this process; child processes still get the variable)."""
    if "NUMBA_CACHE_DIR" not in os.environ and (_CHECKOUT / "pyproject.toml").is_file():
        os.environ["NUMBA_CACHE_DIR"] = str(SHARED_NUMBA_CACHE)
    return os.environ.get("NUMBA_CACHE_DIR")
