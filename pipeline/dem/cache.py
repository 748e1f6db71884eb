"""Where numba keeps the engine's compiled code: one folder per version of the engine's numba sources.

numba files a cached function under a folder named after the absolute path of its source folder, so two
copies of this repository (a second clone, or the temporary copy in which ``dvc exp run --queue`` runs each
experiment) never reuse each other's compiled code and each pays the whole compile (~30 s per build); and it
checks only the function's own file for changes, not the files of the functions compiled into it. So every
cached function of this package's numba sources (SOURCES) is filed under

    <root>/<package>-<hash>/      root: $NUMBA_CACHE_DIR if set, else this package's __pycache__

where <package> is this package's import name and <hash> a hash of the contents of all of SOURCES, which is
also each entry's freshness stamp. The same sources at any path share one folder, and a change to any of
them starts a new one, so a stale callee can never be loaded. Processes that share a folder take a file lock
around numba's index-and-data reads and writes (numba's own writes are not atomic together: two processes
saving two signatures of one function at once could pair one's index entry with the other's code). prune()
deletes the folders of this package's older versions.

Where numba's list of locators (internal) is missing, or $NUMBA_CACHE_LOCATOR_CLASSES sets its own,
install() does nothing and numba's scheme applies: bound to the path, and blind to edits in other files.
"""
from __future__ import annotations

import functools
import hashlib
import os
import pathlib
import re
import shutil

import numba

try:
    import fcntl
except ImportError:  # not POSIX: no lock (numba's own behaviour)
    fcntl = None

PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__))
PACKAGE = __name__.rpartition(".")[0]  # "pipeline.dem" (another name where bench --against imports a revision)
#: every module of the package with numba code (tests/dem/test_cache.py checks that none is missing); numba
#: functions in any other file of the package keep numba's own locators
SOURCES = ("balance.py", "contact.py", "integrate.py", "kernels.py", "measure.py", "memory.py", "neighbours.py", "space.py")
#: prune() keeps this many of the other versions' folders, the most recently used (an A/B timing of two
#: versions, or a test run of an edited tree beside a clean clone, then recompiles neither)
KEEP_OTHER_VERSIONS = 2


def _sources_hash() -> str:
    h = hashlib.sha256()
    for name in SOURCES:
        h.update(name.encode() + b"\0" + (pathlib.Path(PACKAGE_DIR) / name).read_bytes())
    return h.hexdigest()[:10]


#: names this version of the numba sources (its cache folder, and the cache entries of kernels.py's builds)
SOURCES_HASH = _sources_hash()
_FOLDER = re.compile(re.escape(PACKAGE) + r"-[0-9a-f]{10}")
_ANY_FOLDER = re.compile(r"[A-Za-z_][\w.]*-[0-9a-f]{10}")  # this naming, for any copy of the package
_LOCK = ".lock"


def cache_root() -> pathlib.Path:
    """$NUMBA_CACHE_DIR (numba.config.CACHE_DIR) if set, else this package's __pycache__."""
    return pathlib.Path(numba.config.CACHE_DIR) if numba.config.CACHE_DIR else pathlib.Path(PACKAGE_DIR) / "__pycache__"


def cache_folder() -> pathlib.Path:
    """The folder of this version's compiled code: <root>/<package>-<hash>."""
    return cache_root() / f"{PACKAGE}-{SOURCES_HASH}"


def _last_used(folder: pathlib.Path) -> float:
    try:
        return folder.stat().st_mtime
    except OSError:  # removed meanwhile by another process's prune
        return 0.0


def prune() -> int:
    """Mark this version's folder as used (its time stamp) and delete the folders of this package's other
    versions under cache_root(), all but the KEEP_OTHER_VERSIONS most recently used (numba would never load
    them again: every engine edit leaves ~10 MB behind). Returns the count deleted."""
    own = cache_folder()
    try:
        os.utime(own)
    except OSError:  # not made yet (nothing compiled): nothing to mark
        pass
    try:
        others = [d for d in cache_root().iterdir() if d.name != own.name and _FOLDER.fullmatch(d.name) and d.is_dir()]
    except OSError:  # no root yet, or not readable: nothing to prune
        return 0
    others.sort(key=_last_used, reverse=True)
    for d in others[KEEP_OTHER_VERSIONS:]:
        shutil.rmtree(d, ignore_errors=True)  # a file in use or read-only: not ours to fix
    return max(0, len(others) - KEEP_OTHER_VERSIONS)


def _locked(method, mode):
    """numba's IndexDataCacheFile.<method>, under a lock on <folder>/.lock (mode: fcntl.LOCK_SH or LOCK_EX)
    when the folder is named as this package's are (any copy's, any version's); unlocked, as numba runs it,
    where the lock file cannot be opened (the folder is gone or read-only)."""
    @functools.wraps(method)
    def call(self, *args, **kwargs):
        if not _ANY_FOLDER.fullmatch(os.path.basename(self._cache_path)):
            return method(self, *args, **kwargs)
        try:
            f = open(os.path.join(self._cache_path, _LOCK), "a")
        except OSError:
            return method(self, *args, **kwargs)
        with f:
            fcntl.flock(f, mode)  # released when f closes
            return method(self, *args, **kwargs)
    call._engine_lock = True
    return call


try:
    from numba.core.caching import CacheImpl, IndexDataCacheFile, _CacheLocator, _SourceFileBackedLocatorMixin
except ImportError:  # another numba layout: its own locators apply
    CacheImpl = None
else:
    class EngineCacheLocator(_SourceFileBackedLocatorMixin, _CacheLocator):
        """numba's locator for the functions of SOURCES: cache_folder(), stamp SOURCES_HASH (the contents,
        not the file's time, which every copy changes), disambiguator the function's first line (numba's)."""

        def __init__(self, py_func, py_file):
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno
            self._cache_path = str(cache_folder())

        def get_cache_path(self):
            return self._cache_path

        def get_source_stamp(self):
            return SOURCES_HASH

        @classmethod
        def from_function(cls, py_func, py_file):
            path = os.path.abspath(py_file)
            if os.path.dirname(path) != PACKAGE_DIR or os.path.basename(path) not in SOURCES:
                return None  # not ours: the next locator (numba's) decides
            return super().from_function(py_func, py_file)  # None if the folder cannot be written


def install() -> bool:
    """Put EngineCacheLocator first in numba's locators and the lock around numba's index-and-data reads and
    writes (once); it must run before the package's njit functions are made, which pick their locator then.
    False (nothing done) where numba has no such list or $NUMBA_CACHE_LOCATOR_CLASSES overrides it."""
    if CacheImpl is None or not isinstance(getattr(CacheImpl, "_locator_classes", None), list) \
            or getattr(numba.config, "CACHE_LOCATOR_CLASSES", None):
        return False
    if fcntl is not None and not getattr(IndexDataCacheFile.save, "_engine_lock", False):
        IndexDataCacheFile.save = _locked(IndexDataCacheFile.save, fcntl.LOCK_EX)
        IndexDataCacheFile.load = _locked(IndexDataCacheFile.load, fcntl.LOCK_SH)
    if EngineCacheLocator not in CacheImpl._locator_classes:
        CacheImpl._locator_classes.insert(0, EngineCacheLocator)
    return True
