"""The command line: exit codes, bad input before any work, status reasons, diff, dvc.yaml."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def cli(*args, cwd=REPO):
    return subprocess.run([sys.executable, "-m", "pipeline", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=900)


class TestBadInput:
    @pytest.mark.parametrize("args,needle", [
        (["all", "--config", "configs/absent.yaml"], "not found"),
        (["all", "--config", "configs/smoke.yaml", "--set", "scene.d50=-1"], "scene.d50"),
        (["all", "--config", "configs/smoke.yaml", "--set", "scene.partcles=10"], "scene.partcles: unknown field"),
        (["all", "--config", "configs/smoke.yaml", "--set", "integration.dt=1e-3"], "critical estimate"),
        (["run", "pakcing", "--config", "configs/smoke.yaml"], "invalid choice"),
        (["all", "--config", "configs/smoke.yaml", "--config", "configs/paper.yaml"],
         "--config is given twice (configs/smoke.yaml and configs/paper.yaml)"),
        (["all", "--results", "elsewhere"], "--results is given twice"),  # the test adds its own
        (["all", "--config", "configs/smoke.yaml", "--set", "scene.seed=2", "--set", "scene.seed=3"],
         "--set scene.seed is given twice ('scene.seed=2' and 'scene.seed=3')"),
        (["all", "--config", "configs/smoke.yaml", "--set", "scene.d50=0.05"],
         "invalid config configs/smoke.yaml with --set scene.d50=0.05:\n  the stress servo's loop gain"),
    ])
    def test_exit_2_and_nothing_written(self, tmp_path, args, needle):
        r = cli(*args, "--results", str(tmp_path / "res"))
        assert r.returncode == 2, r.stderr
        assert needle in r.stderr
        assert not (tmp_path / "res").exists()

    @pytest.mark.parametrize("args, needle", [
        (["bench", "--config", "configs/smoke.yaml", "--config", "configs/paper.yaml"],
         "--config is given twice (configs/smoke.yaml and configs/paper.yaml): give one (a config can extend another "
         "with `extends:`)\n"),  # bench has no --set to suggest
        (["bless", "--config", "configs/smoke.yaml", "--config", "configs/paper.yaml"], "--config is given twice"),
        (["sweep", "configs/sweeps/smoke-friction.yaml", "--results", "a", "--results", "b"],
         "--results is given twice (a and b): give one\n"),
    ])
    def test_the_other_commands_take_an_option_once_too(self, args, needle):
        r = cli(*args)
        assert r.returncode == 2 and needle in r.stderr, r.stderr

    def test_diff_of_missing_file_exits_2(self, tmp_path):
        r = cli("diff", str(tmp_path / "a.nc"), str(tmp_path / "b.nc"))
        assert r.returncode == 2 and "no such artefact" in r.stderr

    def test_truncated_upstream_artefact_is_rerun(self, smoke_results):
        root, _ = smoke_results
        import shutil
        work = root.parent / "trunc"
        shutil.copytree(root, work)
        p = work / "smoke" / "packing.nc"
        p.write_bytes(p.read_bytes()[:1000])
        r = cli("status", "--config", "configs/smoke.yaml", "--results", str(work))
        assert "packing        stale: artefact packing.nc was modified or truncated" in r.stdout
        assert "consolidation  stale: input packing is stale" in r.stdout


class TestStatusAndReruns:
    def test_second_all_runs_nothing_and_status_is_fresh(self, smoke_results):
        root, _ = smoke_results
        r = cli("all", "--config", "configs/smoke.yaml", "--results", str(root))
        assert r.returncode == 0
        assert r.stderr.count("fresh, skipped") == 6 and "running" not in r.stderr
        st = cli("status", "--config", "configs/smoke.yaml", "--results", str(root)).stdout
        assert st.count(" fresh") == 6

    def test_changed_packing_field_is_named(self, smoke_results):
        root, _ = smoke_results
        r = cli("status", "--config", "configs/smoke.yaml", "--set", "packing.pressure=3e5", "--results", str(root))
        assert "packing        stale: config packing.pressure: 250000.0 -> 300000.0" in r.stdout
        assert "consolidation  stale: input packing is stale" in r.stdout

    def test_path_and_metrics(self, smoke_results):
        root, _ = smoke_results
        r = cli("path", "biaxial", "--config", "configs/smoke.yaml", "--results", str(root))
        assert r.stdout.strip() == str(root / "smoke" / "biaxial.nc")
        m = cli("metrics", "--json", "--config", "configs/smoke.yaml", "--results", str(root))
        import json
        metrics = json.loads(m.stdout)
        assert set(metrics) == {"packing", "consolidation", "biaxial", "voidcells", "slip", "figures"}
        assert abs(metrics["packing"]["cu_area"] - 1.69) < 0.02


class TestDeterminismAndDiff:
    def test_two_clean_runs_are_byte_identical(self, smoke_results):
        root, root2 = smoke_results
        for stage in ("packing", "consolidation", "biaxial", "voidcells", "slip", "figures"):
            a, b = root / "smoke" / f"{stage}.nc", root2 / "smoke" / f"{stage}.nc"
            assert a.read_bytes() == b.read_bytes(), stage
            assert cli("diff", str(a), str(b)).returncode == 0
        for fig in (root / "smoke" / "figures").iterdir():
            assert fig.read_bytes() == (root2 / "smoke" / "figures" / fig.name).read_bytes(), fig.name

    def test_different_seed_differs(self, smoke_results, tmp_path):
        root, _ = smoke_results
        r = cli("run", "packing", "--config", "configs/smoke.yaml", "--set", "scene.seed=2",
                "--results", str(tmp_path))
        assert r.returncode == 0, r.stderr
        d = cli("diff", str(root / "smoke" / "packing.nc"), str(tmp_path / "smoke" / "packing.nc"))
        assert d.returncode == 1 and "variable positions" in d.stdout and "attribute config" in d.stdout


class TestDvcYaml:
    def test_committed_dvc_yaml_is_current(self):
        r = cli("dvc-yaml", "--check")
        assert r.returncode == 0, r.stderr


class TestNumbaCache:
    """`python -m pipeline` files numba's builds where the tests and CI do, unless NUMBA_CACHE_DIR is set."""

    PROBE = ("import sys; from pipeline.cli import main; main(['status', '--config', 'configs/smoke.yaml', "
             "'--results', sys.argv[1]]); import numba; print(numba.config.CACHE_DIR)")

    def _cache_dir(self, tmp_path, env_value):
        import os
        env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
        if env_value is not None:
            env["NUMBA_CACHE_DIR"] = env_value
        r = subprocess.run([sys.executable, "-c", self.PROBE, str(tmp_path)], cwd=REPO, env=env,
                           capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
        return r.stdout.strip().splitlines()[-1]

    def test_default_is_the_repositorys_shared_folder(self, tmp_path):
        assert self._cache_dir(tmp_path, None) == str(REPO / ".numba_cache")

    def test_a_set_variable_is_kept(self, tmp_path):
        mine = str(tmp_path / "my_cache")
        assert self._cache_dir(tmp_path, mine) == mine

    def test_an_installed_copy_leaves_numbas_default(self, tmp_path, monkeypatch):
        """Outside a checkout (no pyproject.toml beside the package, as in site-packages) nothing is set."""
        import os

        import pipeline
        monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
        monkeypatch.setattr(pipeline, "_CHECKOUT", tmp_path)
        assert pipeline.share_numba_cache() is None and "NUMBA_CACHE_DIR" not in os.environ
        (tmp_path / "pyproject.toml").write_text("")
        assert pipeline.share_numba_cache() == str(pipeline.SHARED_NUMBA_CACHE)


class TestStopped:
    @pytest.mark.parametrize("stop, rc, said", [("KeyboardInterrupt", 130, "interrupted"),
                                                ("Terminated", 143, "stopped by SIGTERM")])
    def test_a_command_that_runs_no_stages_says_only_that_it_stopped(self, monkeypatch, capsys, stop, rc, said):
        """Ctrl-C or SIGTERM in ``bench``: the exit code of the signal, and no word of stages it does not have."""
        from pipeline import bench, checkpoint
        from pipeline import cli as cli_module
        exc = KeyboardInterrupt if stop == "KeyboardInterrupt" else checkpoint.Terminated

        def stopped(args):
            raise exc()
        monkeypatch.setattr(bench, "main", stopped)
        assert cli_module.main(["bench"]) == rc
        assert capsys.readouterr().err.strip() == said


class TestOSErrors:
    """What the CLI says of an OSError depends on what failed: a file, a closed pipe, or a connection."""

    def _raising(self, monkeypatch, exc):
        from pipeline import bench

        def fails(args):
            raise exc
        monkeypatch.setattr(bench, "main", fails)

    def test_a_closed_output_pipe_stops_quietly_with_sigpipes_code(self, monkeypatch, capsys):
        from pipeline import cli as cli_module
        self._raising(monkeypatch, BrokenPipeError(32, "Broken pipe"))
        assert cli_module.main(["bench"]) == 141
        assert capsys.readouterr().err == ""

    def test_a_reader_gone_before_the_output_is_flushed_gets_141_and_no_traceback(self, tmp_path):
        """`status | true`: the output fits the buffer, so it is written at the flush, after the reader left."""
        import os
        buffered = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}  # as on most machines
        proc = subprocess.Popen([sys.executable, "-m", "pipeline", "status", "--config", "configs/smoke.yaml",
                                 "--results", str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                cwd=Path(__file__).resolve().parents[2], env=buffered)
        proc.stdout.close()  # long before the child has imported anything
        err = proc.stderr.read().decode()
        assert proc.wait(timeout=120) == 141 and "Traceback" not in err and err == "", err

    def test_a_broken_pipe_that_is_not_stdout_is_reported(self, monkeypatch, capsys):
        from pipeline import cli as cli_module
        self._raising(monkeypatch, BrokenPipeError(32, "Broken pipe"))
        monkeypatch.setattr(cli_module, "_stdout_closed", lambda: False)
        assert cli_module.main(["bench"]) == 2
        assert "Broken pipe" in capsys.readouterr().err

    def test_a_connection_error_is_not_blamed_on_the_results_folder(self, monkeypatch, capsys):
        from pipeline import cli as cli_module
        self._raising(monkeypatch, OSError("Timed out trying to connect to tcp://127.0.0.1:1 after 30 s"))
        assert cli_module.main(["bench"]) == 2
        err = capsys.readouterr().err
        assert "Timed out trying to connect" in err and "results folder" not in err

    @pytest.mark.parametrize("exc, said", [
        (OSError(28, "No space left on device"), "the disk is full"),
        (PermissionError(13, "Permission denied", "/r/slip.nc"), "cannot write /r/slip.nc"),
    ])
    def test_a_failed_write_names_the_file_or_the_folder(self, monkeypatch, capsys, exc, said):
        from pipeline import cli as cli_module
        self._raising(monkeypatch, exc)
        assert cli_module.main(["bench"]) == 2
        assert said in capsys.readouterr().err


def test_metrics_of_an_empty_results_folder_is_an_error_that_says_what_to_run(tmp_path, capsys):
    from pipeline import cli as cli_module
    assert cli_module.main(["metrics", "--config", "configs/smoke.yaml", "--results", str(tmp_path)]) == 2
    assert f"no metrics in {tmp_path / 'smoke'} yet: run `python -m pipeline all`" in capsys.readouterr().err


def test_diff_writes_numpy_scalars_as_plain_numbers():
    import numpy as np
    import xarray as xr

    from pipeline.diff import diff_datasets
    a, b = xr.Dataset(attrs={"peak": np.float64(2.5)}), xr.Dataset(attrs={"peak": np.float64(2.75)})
    assert diff_datasets(a, b) == ["attribute peak: 2.5 != 2.75"]


def test_diff_takes_nan_as_equal_to_nan_and_inf_to_inf():
    import warnings

    import numpy as np
    import xarray as xr

    from pipeline.diff import diff_datasets
    a = xr.Dataset({"x": ("n", [1.0, np.nan, 3.0, np.inf])})
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning from inf - inf
        assert diff_datasets(a, a.copy(deep=True)) == [] and diff_datasets(a, a, rtol=1e-9, atol=1e-9) == []
    assert diff_datasets(a, a.copy(data={"x": [1.0, 2.0, 3.0, np.inf]})) == [
        "variable x: 1 of 4 values differ; 1 NaN or inf against another value (first at (1,))"]
    assert diff_datasets(a, a.copy(data={"x": [2.0, 2.0, 3.5, -np.inf]})) == [
        "variable x: 4 of 4 values differ; max abs 1 (at (0,)), max rel 0.5; 2 NaN or inf against another value "
        "(first at (1,))"]
    # a finite value against inf differs at any relative tolerance (rtol |inf| would admit it)
    assert diff_datasets(a.copy(data={"x": [1.0, np.nan, 3.0, 5.0]}), a, rtol=0.1) == [
        "variable x: 1 of 4 values differ; 1 NaN or inf against another value (first at (3,))"]


def test_diff_of_two_stages_says_so_alone():
    import xarray as xr

    from pipeline.diff import diff_datasets
    a = xr.Dataset({"x": ("n", [1.0])}, attrs={"stage": "biaxial"})
    b = xr.Dataset({"y": ("m", [2.0, 3.0])}, attrs={"stage": "slip"})
    assert diff_datasets(a, b) == ["artefacts of different stages: 'biaxial' and 'slip' (compare two artefacts of "
                                   "one stage)"]
    assert diff_datasets(a, b.assign_attrs(stage="biaxial")) == ["variable x: only in the first",
                                                             "variable y: only in the second"]  # one stage: each


def test_diff_can_leave_out_the_provenance_of_equal_data(tmp_path, capsys):
    """Two writes of the same data by different code: equal but for code_version and upstream_sha256."""
    import numpy as np
    import xarray as xr

    from pipeline import cli as cli_module
    from pipeline.artefacts import var, write_artefact
    ds = xr.Dataset({"x": var(("n",), np.arange(3.0), "m", "a length")})
    for name, code in (("a.nc", "v1"), ("b.nc", "v2")):
        write_artefact(ds, tmp_path / name, stage="s", config_json="{}", upstream={"p": code}, code_version=code)
    a, b = str(tmp_path / "a.nc"), str(tmp_path / "b.nc")
    assert cli_module.main(["diff", a, b]) == 1
    assert "attribute code_version" in capsys.readouterr().out
    assert cli_module.main(["diff", "--ignore-provenance", a, b]) == 0
    assert "identical within tolerance" in capsys.readouterr().out
    write_artefact(ds * 2, tmp_path / "b.nc", stage="s", config_json="{}", upstream={"p": "v2"}, code_version="v2")
    assert cli_module.main(["diff", "--ignore-provenance", a, b]) == 1  # the data still count


def test_metrics_of_stale_stages_are_marked_and_so_are_those_downstream(monkeypatch, capsys):
    from types import SimpleNamespace

    from pipeline import cli as cli_module
    fake = SimpleNamespace(
        folder="r", stages={"a": SimpleNamespace(inputs=()), "b": SimpleNamespace(inputs=("a",)),
                            "c": SimpleNamespace(inputs=())},
        metrics=lambda: {"a": {"x": 1}, "b": {"y": 2}, "c": {"z": 3}},
        status=lambda name: ("stale", ["config s.f: 1 -> 2"]) if name == "a" else ("fresh", []))
    monkeypatch.setattr(cli_module, "_graph", lambda args, with_studies=False: fake)
    assert cli_module.main(["metrics"]) == 0
    out, err = capsys.readouterr()
    assert "[a]  (stale: config s.f: 1 -> 2)" in out and "[b]  (stale: input a is stale)" in out
    assert "\n[c]\n" in out and "the metrics of a, b are from a run before" in err
    assert cli_module.main(["metrics", "--json"]) == 0  # the JSON keeps its shape; the note goes to stderr
    out, err = capsys.readouterr()
    assert json.loads(out) == fake.metrics() and "the metrics of a, b" in err
