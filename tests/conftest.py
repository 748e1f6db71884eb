import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
from pipeline import share_numba_cache  # noqa: E402

share_numba_cache()  # the test processes share one folder of compiled builds, with `all` and CI

import subprocess  # noqa: E402

import pytest  # noqa: E402


@pytest.fixture(scope="session")
def smoke_results(tmp_path_factory):
    """Two clean runs of the smoke config into separate results folders: (first, second)."""
    roots = []
    for k in range(2):
        root = tmp_path_factory.mktemp(f"smoke{k}")
        r = subprocess.run([sys.executable, "-m", "pipeline", "all", "--config", "configs/smoke.yaml",
                            "--results", str(root)], cwd=REPO, capture_output=True, text=True, timeout=1800)
        assert r.returncode == 0, r.stderr[-4000:]
        roots.append(root)
    return tuple(roots)
