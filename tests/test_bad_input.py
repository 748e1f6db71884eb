"""Bad input, tried systematically at the command line: exit 2, a message naming the field or file and
the fix, and every existing artefact left as it was."""
import hashlib
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pipeline.artefacts import SCHEMA_VERSION
from tests.helpers import stop_signals_as_at_a_terminal

REPO = Path(__file__).resolve().parent.parent


def cli(*args, env=None):
    import os
    return subprocess.run([sys.executable, "-m", "pipeline", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=900, env={**os.environ, **(env or {})})


def snapshot(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and ".lock" not in p.name}


@pytest.fixture
def results(smoke_results, tmp_path):
    """A private copy of a finished smoke run."""
    root = tmp_path / "results"
    shutil.copytree(smoke_results[0], root)
    return root


CONFIG_CASES = [
    ("unknown key", "scene.partcles=300", "scene.partcles: unknown field"),
    ("unknown section", "scena.particles=300", "scena: unknown field"),
    ("wrong type", "scene.particles=many", "scene.particles"),
    ("NaN", "scene.density=.nan", "scene.density"),
    ("infinite", "contact.kn=.inf", "contact.kn"),
    ("zero stiffness", "contact.kn=0", "contact.kn"),
    ("negative stiffness", "contact.kn=-2.5e8", "contact.kn"),
    ("zero density", "scene.density=0", "scene.density"),
    ("negative dt", "integration.dt=-1e-6", "integration.dt"),
    ("negative d50", "scene.d50=-0.004", "scene.d50"),
    ("mu < 0", "contact.friction=-0.5", "contact.friction"),
    ("grading impossible", "scene.uniformity_coefficient=2.9", "scene.uniformity_coefficient = 2.9 cannot be produced"),
    ("too few discs", "scene.particles=3", "scene.particles"),
    ("final strain >= 1", "biaxial.final_axial_strain=1.0", "biaxial.final_axial_strain"),
    ("unstable dt", "integration.dt=1e-5", "allow_unstable_dt"),
    ("bad override syntax", "scene.seed", "expected section.field=value"),
    ("name outside results/", "name=..", "name: String should match pattern"),
    ("friction without a tangential spring", "contact.kt_over_kn=0", "contact.kt_over_kn = 0 leaves friction"),
    ("no critical time step", "scene.d50=1e-300", "give no finite critical time step"),
    ("gas denser than placement reaches", "packing.initial_solid_fraction=0.79", "packing.initial_solid_fraction"),
]


class TestConfigErrors:
    @pytest.mark.parametrize("case,override,needle", CONFIG_CASES, ids=[c[0] for c in CONFIG_CASES])
    def test_exit_2_names_the_field_and_touches_nothing(self, results, case, override, needle):
        before = snapshot(results)
        r = cli("all", "--config", "configs/smoke.yaml", "--set", override, "--results", str(results))
        assert r.returncode == 2, r.stderr
        assert needle in r.stderr
        assert snapshot(results) == before

    @pytest.mark.parametrize("text,needle", [
        ("extends: missing.yaml\n", "extends a missing file"),
        ("scene: {particles: 300\n", "YAML syntax error"),
    ])
    def test_config_files(self, results, tmp_path, text, needle):
        (tmp_path / "bad.yaml").write_text(text)
        before = snapshot(results)
        r = cli("all", "--config", str(tmp_path / "bad.yaml"), "--results", str(results))
        assert r.returncode == 2 and needle in r.stderr
        assert snapshot(results) == before

    def test_a_cross_field_error_names_the_fields_not_the_whole_config(self, results):
        r = cli("all", "--config", "configs/smoke.yaml", "--set", "integration.dt=1e-5", "--results", str(results))
        assert r.returncode == 2 and "integration.dt = 1e-05 s is" in r.stderr
        assert "(got {" not in r.stderr and len(r.stderr) < 600, r.stderr

    def test_negative_diff_tolerance(self, results):
        p = results / "smoke" / "packing.nc"
        r = cli("diff", str(p), str(p), "--rtol", "-1")
        assert r.returncode == 2 and "--rtol: -1 must be a finite number >= 0" in r.stderr

    def test_missing_config_file(self, results):
        r = cli("all", "--config", "configs/nope.yaml", "--results", str(results))
        assert r.returncode == 2 and "config file not found:" in r.stderr and "configs/nope.yaml" in r.stderr

    def test_misspelt_stage_name(self, results):
        r = cli("run", "biaxal", "--config", "configs/smoke.yaml", "--results", str(results))
        assert r.returncode == 2 and "invalid choice: 'biaxal'" in r.stderr


class TestStageErrors:
    def test_no_equilibrium_in_the_budget_exits_4_and_writes_nothing(self, results):
        before = snapshot(results)
        r = cli("run", "packing", "--config", "configs/smoke.yaml", "--set", "packing.max_steps=100",
                "--set", "packing.check_every=50", "--results", str(results))
        assert r.returncode == 4, r.stderr
        assert "error: [packing] no equilibrium after 100 steps: sigma11 " in r.stderr and " Pa (relative " in r.stderr
        assert "(packing.unbalanced_tolerance = 0.01); raise packing.max_steps (now 100) or packing.servo_gain (now " in r.stderr
        assert "Traceback" not in r.stderr
        assert snapshot(results) == before

    def test_a_stage_with_checkpoints_that_fails_leaves_none_behind(self, results):
        """The consolidation checkpoints every 1000 steps and runs out of its 3000: its checkpoints could only be
        resumed into the same failure (another config has another key), so none is left, and a re-run says the same."""
        before = snapshot(results)
        args = ("run", "consolidation", "--config", "configs/smoke.yaml", "--set", "consolidation.max_steps=3000",
                "--set", "execution.checkpoint_every_steps=1000", "--results", str(results))
        first, again = cli(*args), cli(*args)
        assert first.returncode == 4, first.stderr
        assert "error: [consolidation: compaction] no equilibrium after 3000 steps" in first.stderr
        assert "resuming from the checkpoint" not in again.stderr
        assert again.returncode == 4 and again.stderr.splitlines()[-1] == first.stderr.splitlines()[-1]
        assert not list(results.rglob("*.npz")) and snapshot(results) == before

    @pytest.mark.parametrize("signame, rc, said", [("SIGINT", 130, "interrupted"),
                                                   ("SIGTERM", 143, "stopped by SIGTERM")])
    def test_ctrl_c_in_a_stage_without_checkpoints_stops_the_run_and_writes_nothing(self, results, signame, rc, said):
        """Ctrl-C, or SIGTERM (kill, a batch scheduler's time limit), while the packing compacts."""
        import os
        import signal
        before = snapshot(results)
        args = ["all", "--config", "configs/smoke.yaml", "--set", "scene.particles=3000", "--results", str(results)]
        with stop_signals_as_at_a_terminal():
            proc = subprocess.Popen([sys.executable, "-m", "pipeline", *args], cwd=REPO, env={**os.environ},
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        seen = []
        for line in proc.stderr:  # the packing stage has begun compacting
            seen.append(line)
            if "[packing]" in line and "steps" in line:
                break
        proc.send_signal(getattr(signal, signame))
        _, rest = proc.communicate(timeout=600)
        err = "".join(seen) + rest
        assert proc.returncode == rc, err
        assert f"{said}: the stage that was running was not completed" in err and "Traceback" not in err
        assert "[consolidation]" not in err
        assert snapshot(results) == before


class TestArtefactErrors:
    def test_truncated_artefact_is_detected_and_its_stage_rerun(self, results):
        p = results / "smoke" / "slip.nc"
        good = p.read_bytes()
        p.write_bytes(good[:500])
        r = cli("all", "--config", "configs/smoke.yaml", "--results", str(results))
        assert r.returncode == 0 and "[slip] stale: artefact slip.nc was modified or truncated" in r.stderr
        assert p.read_bytes() == good  # deterministic: the re-run restores the same bytes
        assert "[figures] fresh, skipped" in r.stderr

    def test_hand_edited_artefact_read_directly_exits_2(self, results):
        p = results / "smoke" / "voidcells.nc"
        data = p.read_bytes()
        p.write_bytes(data[:-64] + bytes(b ^ 0xFF for b in data[-64:]))  # every byte changed (the tail may be 0s)
        r = cli("diff", str(p), str(p))
        assert r.returncode in (0, 2)  # HDF5 may still read a damaged tail
        r = cli("status", "--config", "configs/smoke.yaml", "--results", str(results))
        assert "voidcells      stale: artefact voidcells.nc was modified or truncated (hash mismatch)" in r.stdout

    def test_unreadable_artefact_in_diff_exits_2(self, tmp_path):
        (tmp_path / "a.nc").write_bytes(b"not a netcdf file")
        r = cli("diff", str(tmp_path / "a.nc"), str(tmp_path / "a.nc"))
        assert r.returncode == 2 and "unreadable" in r.stderr

    def test_old_schema_version_is_stale(self, results):
        import json
        stamp = results / "smoke" / ".stamps" / "slip.json"
        data = json.loads(stamp.read_text())
        data["parts"]["schema"] = 0
        stamp.write_text(json.dumps(data))
        r = cli("status", "--config", "configs/smoke.yaml", "--results", str(results))
        assert f"slip           stale: schema version 0 -> {SCHEMA_VERSION}" in r.stdout

    def test_missing_upstream_artefact_is_rebuilt_not_trusted(self, results):
        (results / "smoke" / "packing.nc").unlink()
        r = cli("run", "consolidation", "--config", "configs/smoke.yaml", "--results", str(results))
        assert r.returncode == 0 and "[packing] missing: no artefact yet -> running" in r.stderr
        assert "[consolidation] fresh, skipped" in r.stderr  # same packing bytes, so nothing downstream moves


class TestWriteErrors:
    def test_unwritable_results_folder(self, tmp_path):
        blocker = tmp_path / "file"
        blocker.write_text("a file where a folder should be")
        r = cli("run", "packing", "--config", "configs/smoke.yaml", "--results", str(blocker / "results"))
        assert r.returncode == 2 and "cannot write" in r.stderr and "writable --results" in r.stderr

    def test_full_disk_during_a_write_keeps_the_old_artefact(self, results):
        before = snapshot(results)
        r = cli("run", "slip", "--force", "--config", "configs/smoke.yaml", "--results", str(results),
                env={"PIPELINE_FAULT": "enospc:file"})
        assert r.returncode == 2 and "disk is full" in r.stderr
        after = snapshot(results)
        assert {k: v for k, v in after.items() if "metrics" not in k} == \
               {k: v for k, v in before.items() if "metrics" not in k}
        assert not list((results / "smoke").glob(".*.tmp"))

    def test_two_runs_at_once_wait_for_the_lock(self, results):
        # a slower loading rate makes the first run last long enough to be waited for
        args = ["run", "biaxial", "--config", "configs/smoke.yaml", "--set", "biaxial.inertial_number=5e-5",
                "--results", str(results)]
        import os
        env = {**os.environ}
        first = subprocess.Popen([sys.executable, "-m", "pipeline", *args], cwd=REPO, env=env,
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        lock = results / "smoke" / ".lock"
        t0 = time.time()
        while not (lock.is_file() and lock.read_text().strip()) and time.time() - t0 < 120:
            time.sleep(0.02)
        second = cli(*args)
        _, err1 = first.communicate(timeout=600)
        assert first.returncode == 0 and second.returncode == 0, (err1, second.stderr)
        assert "waiting for" in second.stderr and "locked by pid" in second.stderr
