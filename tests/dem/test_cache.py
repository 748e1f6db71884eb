"""pipeline/dem/cache.py: one cache folder per version of the engine's numba sources, shared by every copy."""
import ast
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from numba import njit
from numba.core.caching import CacheImpl, IndexDataCacheFile

from pipeline.dem import cache

REPO = Path(__file__).resolve().parents[2]

# compiles integrate.cell_rate (a small cached numba function) in the engine found on sys.path[0] and prints
# where its cache folder is and whether numba loaded it from disk or compiled it
PROBE = """
import json, sys
import numpy as np
sys.path.insert(0, sys.argv[1])
from pipeline.dem import cache, integrate
assert cache.PACKAGE_DIR.startswith(sys.argv[1]), cache.PACKAGE_DIR
H, Hd = np.eye(2), np.zeros((2, 2))
integrate.cell_rate(H, H.copy(), np.zeros((2, 2)), np.zeros(64), 1e6, 1e-6, Hd)
st = integrate.cell_rate.stats
print(json.dumps(dict(folder=str(cache.cache_folder()), hits=sum(st.cache_hits.values()),
                      misses=sum(st.cache_misses.values()), pruned=cache.prune())))
"""


def _engine_copy(root: Path) -> Path:
    """A copy of the pipeline package's __init__ and its engine under root (another path, same sources)."""
    (root / "pipeline").mkdir(parents=True)
    shutil.copy(REPO / "pipeline" / "__init__.py", root / "pipeline")
    shutil.copytree(REPO / "pipeline" / "dem", root / "pipeline" / "dem",
                    ignore=shutil.ignore_patterns("__pycache__"))
    for f in (root / "pipeline").rglob("*.py"):  # a fresh copy's file times (git writes new ones)
        os.utime(f, (1e9 + len(str(root)), 1e9 + len(str(root))))
    return root


def _probe(copy: Path, cache_dir: Path) -> dict:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache_dir))
    r = subprocess.run([sys.executable, "-c", PROBE, str(copy)], env=env, capture_output=True, text=True,
                       timeout=600, cwd=copy)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


class TestSharedFolder:
    def test_two_copies_share_one_folder_and_an_edit_starts_another(self, tmp_path):
        shared = tmp_path / "numba"
        a, b = _engine_copy(tmp_path / "a"), _engine_copy(tmp_path / "b")
        first = _probe(a, shared)
        assert (first["misses"], first["hits"]) == (1, 0)  # compiled
        assert first["folder"] == str(shared / f"pipeline.dem-{cache.SOURCES_HASH}")
        second = _probe(b, shared)  # another path: numba's own scheme would compile again
        assert (second["misses"], second["hits"]) == (0, 1)
        assert second["folder"] == first["folder"]
        # an edit to any numba source (here a comment in a file cell_rate does not come from) is a new version
        space = b / "pipeline" / "dem" / "space.py"
        space.write_text(space.read_text() + "\n# edited\n")
        edited = _probe(b, shared)
        assert (edited["misses"], edited["hits"]) == (1, 0)
        assert edited["folder"] != first["folder"] and edited["pruned"] == 0  # the other version is kept
        assert sorted(p.name for p in shared.iterdir()) == sorted({Path(first["folder"]).name,
                                                                   Path(edited["folder"]).name})
        assert (Path(first["folder"]) / ".lock").is_file()  # the index and data were written under the lock


class TestPrune:
    def test_keeps_the_most_recently_used_other_versions_and_other_packages(self, tmp_path, monkeypatch):
        import numba
        monkeypatch.setattr(numba.config, "CACHE_DIR", str(tmp_path))
        own = cache.cache_folder()
        assert own.parent == tmp_path
        keep = [own.name, "dem_at_0123456789ab-0123456789",  # another package (bench --against's copy)
                "dem_4f3a9b0c1d2e3f40516273849a0b1c2d3e4f5a6b",  # numba's own path-named folder
                "pipeline.dem-notahash"]
        versions = [f"pipeline.dem-{k:010x}" for k in range(cache.KEEP_OTHER_VERSIONS + 2)]
        for name in keep + versions:
            (tmp_path / name).mkdir()
            (tmp_path / name / "x.nbi").write_bytes(b"x")
        for age, name in enumerate(versions):  # versions[0] the most recently used
            os.utime(tmp_path / name, (2e9 - 1000 * age, 2e9 - 1000 * age))
        (tmp_path / "pipeline.dem-fedcba9876").write_bytes(b"a file, not a folder")
        assert cache.prune() == 2
        assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
            keep + versions[:cache.KEEP_OTHER_VERSIONS] + ["pipeline.dem-fedcba9876"])

    def test_no_root_yet_prunes_nothing(self, tmp_path, monkeypatch):
        import numba
        monkeypatch.setattr(numba.config, "CACHE_DIR", str(tmp_path / "absent"))
        assert cache.prune() == 0

    def test_without_numba_cache_dir_the_root_is_the_packages_pycache(self, monkeypatch):
        import numba
        monkeypatch.setattr(numba.config, "CACHE_DIR", "")
        assert cache.cache_root() == Path(cache.PACKAGE_DIR) / "__pycache__"


class TestLocator:
    def test_the_package_import_installed_it_before_its_functions_were_made(self):
        """Ahead of numba's own locators; another engine loaded in this process (``bench --against``, as
        tests/bench/test_run.py does) puts its own in front, which answers only for its own files."""
        from pipeline.dem import integrate, neighbours
        classes = CacheImpl._locator_classes
        numbas = [classes.index(c) for c in classes if c.__module__.startswith("numba.")]
        assert numbas and classes.index(cache.EngineCacheLocator) < min(numbas)
        for f in (integrate.cell_rate, neighbours.rebuild):
            assert f._cache._cache_path == str(cache.cache_folder())

    def test_installing_again_changes_nothing(self):
        before = list(CacheImpl._locator_classes), IndexDataCacheFile.save, IndexDataCacheFile.load
        assert cache.install()
        assert (list(CacheImpl._locator_classes), IndexDataCacheFile.save, IndexDataCacheFile.load) == before

    def test_other_files_keep_numbas_locators(self):
        def elsewhere(x):
            return x
        assert cache.EngineCacheLocator.from_function(elsewhere, __file__) is None
        stats = Path(cache.PACKAGE_DIR) / "simulation.py"  # in the package, but not a numba source
        assert cache.EngineCacheLocator.from_function(elsewhere, str(stats)) is None
        f = njit(cache=True)(elsewhere)
        assert f(2) == 2 and f._cache._cache_path != str(cache.cache_folder())

    def test_every_module_with_numba_code_is_hashed(self):
        compiles = {"njit", "jit", "prange", "intrinsic", "vectorize", "guvectorize", "cfunc", "stencil",
                    "overload", "generated_jit", "jitclass"}
        uses = set()
        for p in Path(cache.PACKAGE_DIR).glob("*.py"):
            for node in ast.walk(ast.parse(p.read_text())):
                name = node.id if isinstance(node, ast.Name) else node.attr if isinstance(node, ast.Attribute) \
                    else node.name if isinstance(node, ast.alias) else None
                if name is not None and name.rpartition(".")[2] in compiles:
                    uses.add(p.name)
        assert uses == set(cache.SOURCES)

    @pytest.mark.parametrize("name", cache.SOURCES)
    def test_a_change_to_any_source_changes_the_hash(self, name, tmp_path, monkeypatch):
        copy = _engine_copy(tmp_path) / "pipeline" / "dem"
        monkeypatch.setattr(cache, "PACKAGE_DIR", str(copy))
        assert cache._sources_hash() == cache.SOURCES_HASH
        (copy / name).write_text((copy / name).read_text() + " ")
        assert cache._sources_hash() != cache.SOURCES_HASH


@pytest.mark.skipif(cache.fcntl is None, reason="file locks need POSIX fcntl")
class TestLock:
    """cache._locked: numba's index-and-data save and load under a lock on the folder's .lock file."""

    class _CacheFile:  # what _locked reads of numba's IndexDataCacheFile
        def __init__(self, folder):
            self._cache_path = str(folder)

    @pytest.fixture
    def folder(self, tmp_path):
        """A folder named as the package's are (the tests hold its .lock from an open file of their own: flock
        conflicts between two open files, in one process too)."""
        f = tmp_path / "pipeline.dem-0123456789"
        f.mkdir()
        return f

    def _start(self, mode, folder, events, label):
        """A thread running a method wrapped by _locked(mode) that appends label to events."""
        import threading
        method = cache._locked(lambda self: events.append(label), mode)
        t = threading.Thread(target=method, args=(self._CacheFile(folder),), daemon=True)
        t.start()
        return t

    @staticmethod
    def _waits(t):
        import time
        time.sleep(0.5)  # without the lock the call is done in microseconds
        return t.is_alive()

    def test_a_save_waits_while_another_holds_the_lock(self, folder):
        fcntl, events = cache.fcntl, []
        with open(folder / ".lock", "a") as held:
            fcntl.flock(held, fcntl.LOCK_EX)
            t = self._start(fcntl.LOCK_EX, folder, events, "saved")
            assert self._waits(t) and events == []
        t.join(10)  # the lock is released when its file closes
        assert events == ["saved"] and not t.is_alive()

    def test_loads_share_the_lock_and_wait_for_a_save(self, folder):
        fcntl, events = cache.fcntl, []
        with open(folder / ".lock", "a") as held:
            fcntl.flock(held, fcntl.LOCK_SH)  # another reader
            self._start(fcntl.LOCK_SH, folder, events, "loaded").join(10)
            assert events == ["loaded"]  # readers do not wait for each other
            fcntl.flock(held, fcntl.LOCK_EX)  # now a writer
            t = self._start(fcntl.LOCK_SH, folder, events, "loaded")
            assert self._waits(t) and events == ["loaded"]
        t.join(10)
        assert events == ["loaded", "loaded"]

    def test_folders_of_numbas_own_scheme_are_not_locked(self, tmp_path):
        folder = tmp_path / "__pycache__"
        folder.mkdir()
        save = cache._locked(lambda self: "saved", cache.fcntl.LOCK_EX)
        assert save(self._CacheFile(folder)) == "saved"
        assert not (folder / ".lock").exists()
