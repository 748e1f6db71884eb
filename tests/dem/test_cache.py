"""pipeline/dem/cache.py: one cache folder per version of the engine's numba sources, shared by every copy."""
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from numba import njit
from numba.core.caching import CacheImpl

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
        assert edited["folder"] != first["folder"] and edited["pruned"] == 1  # the first version's folder
        assert sorted(p.name for p in shared.iterdir()) == [Path(edited["folder"]).name]


class TestPrune:
    def test_removes_only_this_packages_other_versions(self, tmp_path, monkeypatch):
        import numba
        monkeypatch.setattr(numba.config, "CACHE_DIR", str(tmp_path))
        own = cache.cache_folder()
        assert own.parent == tmp_path
        keep = [own.name, "dem_at_0123456789ab-0123456789",  # another package (bench --against's copy)
                "dem_4f3a9b0c1d2e3f40516273849a0b1c2d3e4f5a6b",  # numba's own path-named folder
                "pipeline.dem-notahash"]
        drop = ["pipeline.dem-0123456789", "pipeline.dem-abcdef0123"]
        for name in keep + drop:
            (tmp_path / name).mkdir()
            (tmp_path / name / "x.nbi").write_bytes(b"x")
        (tmp_path / "pipeline.dem-fedcba9876").write_bytes(b"a file, not a folder")
        assert cache.prune() == 2
        assert sorted(p.name for p in tmp_path.iterdir()) == sorted(keep + ["pipeline.dem-fedcba9876"])

    def test_no_root_yet_prunes_nothing(self, tmp_path, monkeypatch):
        import numba
        monkeypatch.setattr(numba.config, "CACHE_DIR", str(tmp_path / "absent"))
        assert cache.prune() == 0

    def test_without_numba_cache_dir_the_root_is_the_packages_pycache(self, monkeypatch):
        import numba
        monkeypatch.setattr(numba.config, "CACHE_DIR", "")
        assert cache.cache_root() == Path(cache.PACKAGE_DIR) / "__pycache__"


class TestLocator:
    def test_installed_first_and_only_for_this_package(self):
        assert cache.install() and CacheImpl._locator_classes[0] is cache.EngineCacheLocator
        assert CacheImpl._locator_classes.count(cache.EngineCacheLocator) == 1  # install() twice: once

        def elsewhere(x):
            return x
        assert cache.EngineCacheLocator.from_function(elsewhere, __file__) is None  # numba's locators decide
        f = njit(cache=True)(elsewhere)
        assert f(2) == 2 and not f._cache._cache_path.startswith(str(cache.cache_root() / "pipeline.dem-"))

    def test_every_module_with_numba_code_is_hashed(self):
        uses = {p.name for p in Path(cache.PACKAGE_DIR).glob("*.py")
                if re.search(r"^from numba(\.\S+)? import .*\b(njit|prange|intrinsic)\b", p.read_text(), re.M)}
        assert uses and uses == set(cache.SOURCES)

    @pytest.mark.parametrize("name", cache.SOURCES)
    def test_a_change_to_any_source_changes_the_hash(self, name, tmp_path, monkeypatch):
        copy = _engine_copy(tmp_path) / "pipeline" / "dem"
        monkeypatch.setattr(cache, "PACKAGE_DIR", str(copy))
        assert cache._sources_hash() == cache.SOURCES_HASH
        (copy / name).write_text((copy / name).read_text() + " ")
        assert cache._sources_hash() != cache.SOURCES_HASH
