"""Where numba keeps the engine's compiled code: one folder per version of the engine's numba sources.

numba files a cached function under a folder named after the absolute path of its source folder, so two
copies of this repository (a second clone, or the temporary copy in which ``dvc exp run --queue`` runs each
experiment) never reuse each other's compiled code and each pays the whole compile (~30 s per build); and it
checks only the function's own file for changes, not the files of the functions compiled into it. So every
cached function of this package is filed under

    <root>/<package>-<hash>/      root: $NUMBA_CACHE_DIR if set, else this package's __pycache__

where <package> is this package's import name and <hash> a hash of the contents of all its numba sources
(SOURCES). The same sources at any path share one folder, and a change to any of them starts a new one, so a
stale callee can never be loaded. prune() deletes the folders of this package's other versions. Where numba's
list of locators (internal) is not there, install() does nothing and numba's own scheme applies: correct, only
bound to the path.
"""
from __future__ import annotations

import hashlib
import os
import pathlib
import re
import shutil

import numba

PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__))
PACKAGE = __name__.rpartition(".")[0]  # "pipeline.dem" (another name where bench --against imports a revision)
#: every module of the package with numba code (tests/dem/test_cache.py checks that none is missing)
SOURCES = ("contact.py", "integrate.py", "kernels.py", "measure.py", "memory.py", "neighbours.py", "space.py")


def _sources_hash() -> str:
    h = hashlib.sha256()
    for name in SOURCES:
        h.update(name.encode() + b"\0" + (pathlib.Path(PACKAGE_DIR) / name).read_bytes())
    return h.hexdigest()[:10]


#: names this version of the numba sources (its cache folder, and the cache entries of kernels.py's builds)
SOURCES_HASH = _sources_hash()
_FOLDER = re.compile(re.escape(PACKAGE) + r"-[0-9a-f]{10}")


def cache_root() -> pathlib.Path:
    """$NUMBA_CACHE_DIR (numba.config.CACHE_DIR) if set, else this package's __pycache__."""
    return pathlib.Path(numba.config.CACHE_DIR) if numba.config.CACHE_DIR else pathlib.Path(PACKAGE_DIR) / "__pycache__"


def cache_folder() -> pathlib.Path:
    """The folder of this version's compiled code: <root>/<package>-<hash>."""
    return cache_root() / f"{PACKAGE}-{SOURCES_HASH}"


def prune() -> int:
    """Delete the cache folders of this package's other versions under cache_root() (numba would never load
    them again: every engine edit leaves ~10 MB behind). Two versions that run in turn with one root (two
    clones at different commits, one NUMBA_CACHE_DIR) delete each other's, so each recompiles. Returns the
    count."""
    removed = 0
    try:
        entries = list(cache_root().iterdir())
    except OSError:  # no root yet, or not readable: nothing to prune
        return 0
    own = cache_folder().name
    for d in entries:
        if d.name != own and _FOLDER.fullmatch(d.name) and d.is_dir():
            shutil.rmtree(d, ignore_errors=True)  # a file in use or read-only: not ours to fix
            removed += 1
    return removed


try:
    from numba.core.caching import CacheImpl, _CacheLocator, _SourceFileBackedLocatorMixin
except ImportError:  # another numba layout: its own locators apply
    CacheImpl = None
else:
    class EngineCacheLocator(_SourceFileBackedLocatorMixin, _CacheLocator):
        """numba's locator for the functions of this package's files: cache_folder(), the rest as numba's
        (source stamp: the file's hash; disambiguator: the function's first line)."""

        def __init__(self, py_func, py_file):
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno
            self._cache_path = str(cache_folder())

        def get_cache_path(self):
            return self._cache_path

        @classmethod
        def from_function(cls, py_func, py_file):
            if os.path.dirname(os.path.abspath(py_file)) != PACKAGE_DIR:
                return None  # not ours: the next locator (numba's) decides
            return super().from_function(py_func, py_file)  # None if the folder cannot be written


def install() -> bool:
    """Put EngineCacheLocator first in numba's locators (once); it must run before the package's njit
    functions are made, which pick their locator then. False where numba has no such list."""
    if CacheImpl is None or not isinstance(getattr(CacheImpl, "_locator_classes", None), list):
        return False
    if EngineCacheLocator not in CacheImpl._locator_classes:
        CacheImpl._locator_classes.insert(0, EngineCacheLocator)
    return True
