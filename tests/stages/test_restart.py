"""Exact restart: a biaxial run killed at random moments and resumed writes the same artefact."""
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.helpers import stop_signals_as_at_a_terminal

REPO = Path(__file__).resolve().parents[2]
# slow loading so that the run lasts a few seconds; checkpoints every 5000 steps
ARGS = ["--config", "configs/smoke.yaml", "--set", "biaxial.inertial_number=2e-5",
        "--set", "biaxial.final_axial_strain=0.03", "--set", "execution.checkpoint_every_steps=5000"]


def cli(*args, results, env=None, wait=True):
    cmd = [sys.executable, "-m", "pipeline", *args, *ARGS, "--results", str(results)]
    p = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env={**os.environ, **(env or {})})
    if wait:
        out, err = p.communicate(timeout=600)
        return p.returncode, out, err
    return p


def diff(a, b):
    r = subprocess.run([sys.executable, "-m", "pipeline", "diff", str(a), str(b)], cwd=REPO,
                       capture_output=True, text=True)
    return r.returncode, r.stdout


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    root = tmp_path_factory.mktemp("reference")
    rc, _, err = cli("run", "biaxial", results=root)
    assert rc == 0, err
    return root / "smoke" / "biaxial.nc"


def _wait_for_new_checkpoint(folder, p, timeout=300.0) -> bool:
    """Block until a checkpoint newer than now appears (True) or the process ends (False)."""
    t0 = time.time()
    while time.time() - t0 < timeout:
        if p.poll() is not None:
            return False
        for f in (folder / ".checkpoints").glob("biaxial-*.npz"):
            if f.stat().st_mtime > t0:
                return True
        time.sleep(0.05)
    raise AssertionError("no checkpoint within the timeout")


def _prepare(tmp_path):
    rc, _, err = cli("run", "consolidation", results=tmp_path)
    assert rc == 0, err
    return tmp_path / "smoke"


class TestKillAndResume:
    def test_sigkill_while_stepping(self, reference, tmp_path):
        folder = _prepare(tmp_path)
        rng = random.Random(7)
        kills = 0
        for _ in range(3):
            p = cli("run", "biaxial", results=tmp_path, wait=False)
            if not _wait_for_new_checkpoint(folder, p):
                break  # finished before another checkpoint: nothing left to interrupt
            time.sleep(rng.uniform(0.0, 0.6))  # somewhere in the stepping after that checkpoint
            p.send_signal(signal.SIGKILL)
            p.communicate()
            kills += p.returncode == -signal.SIGKILL
        rc, _, err = cli("run", "biaxial", results=tmp_path)
        assert rc == 0, err
        assert kills >= 2 and "resuming from the checkpoint" in err
        assert diff(reference, folder / "biaxial.nc") == (0, "identical within tolerance\n")
        assert not list((folder / ".checkpoints").glob("*.npz"))

    @pytest.mark.parametrize("fault", ["checkpoint", "artefact"])
    def test_sigkill_during_a_write(self, reference, tmp_path, fault):
        folder = _prepare(tmp_path)
        rc, _, _ = cli("run", "biaxial", results=tmp_path, env={"PIPELINE_FAULT": fault})
        assert rc == -signal.SIGKILL
        assert not (folder / "biaxial.nc").exists()  # never a half-written artefact
        rc, _, err = cli("run", "biaxial", results=tmp_path)
        assert rc == 0, err
        assert diff(reference, folder / "biaxial.nc")[0] == 0

    @pytest.mark.parametrize("signame, rc, said", [("SIGINT", 130, "interrupted"),
                                                   ("SIGTERM", 143, "stopped by SIGTERM")])
    def test_ctrl_c_writes_a_checkpoint_and_says_how_to_resume(self, reference, tmp_path, signame, rc, said):
        """Ctrl-C, or SIGTERM (kill, a batch scheduler's time limit: the checkpoint saves the hours already run)."""
        folder = _prepare(tmp_path)
        with stop_signals_as_at_a_terminal():
            p = cli("run", "biaxial", results=tmp_path, wait=False)
        assert _wait_for_new_checkpoint(folder, p)
        p.send_signal(getattr(signal, signame))
        _, err = p.communicate(timeout=120)
        assert p.returncode == rc, err
        assert f"{said}: biaxial stopped at step" in err and "checkpoint written" in err
        assert "re-run the same command to resume" in err
        rc, _, err = cli("run", "biaxial", results=tmp_path)
        assert rc == 0 and "resuming from the checkpoint" in err
        assert diff(reference, folder / "biaxial.nc")[0] == 0
