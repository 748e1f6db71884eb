"""Parameter sweeps on a real Dask cluster (scheduler + 2 worker processes on 127.0.0.1).

The sweep here is the smoke scene, friction [0.3, 0.7] x slip.beta_deg [40, 45]: the two
beta variants at one friction share packing .. voidcells (the slip section is read only by
slip), so the sweep also exercises the shared cache.  Every variant's artefacts must be
byte-identical to the same variant run serially with ``python -m pipeline all``.
"""
import os
import signal
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

pytest.importorskip("distributed")

from pipeline import cli, sweep  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
STAGE_FILES = ["packing", "consolidation", "biaxial", "voidcells", "slip", "figures"]
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH")) if p),
       "NUMBA_CACHE_DIR": os.environ.get("NUMBA_CACHE_DIR", str(REPO / ".numba_cache"))}

SWEEP_YAML = f"""
name: tsweep
base: {REPO / 'configs' / 'smoke.yaml'}
fixed:
  figures.formats: [png]
grid:
  contact.friction: [0.3, 0.7]
  slip.beta_deg: [40.0, 45.0]
retries: 2
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def dask_cluster(tmp: Path, n_workers: int = 2):
    """``dask scheduler`` and ``n_workers`` ``dask worker`` processes (no nanny: killing one kills it)."""
    from distributed import Client
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    logs = tmp / "cluster-logs"
    logs.mkdir(parents=True, exist_ok=True)
    procs = {}
    sched = subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port", str(port),
                              "--no-dashboard", "--idle-timeout", "900"], cwd=tmp, env=ENV, stdout=open(logs / "scheduler.log", "w"),
                             stderr=subprocess.STDOUT)
    try:
        for k in range(n_workers):
            procs[f"w{k}"] = subprocess.Popen(
                [sys.executable, "-m", "dask", "worker", addr, "--nworkers", "1", "--nthreads", "1", "--no-dashboard",
                 "--no-nanny", "--host", "127.0.0.1", "--name", f"w{k}", "--death-timeout", "60"],  # orphans exit
                cwd=tmp, env=ENV, stdout=open(logs / f"w{k}.log", "w"), stderr=subprocess.STDOUT)
        with Client(addr, timeout=60) as c:
            c.wait_for_workers(n_workers, timeout=90)
        yield addr, procs
    finally:
        for p in list(procs.values()) + [sched]:
            if p.poll() is None:
                p.terminate()
        for p in list(procs.values()) + [sched]:
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.fixture(scope="module")
def sweep_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("sweepfile") / "tsweep.yaml"
    p.write_text(SWEEP_YAML)
    return p


@pytest.fixture(scope="module")
def serial(sweep_file, tmp_path_factory):
    """Every variant run serially with ``python -m pipeline all`` (two at a time), from its YAML."""
    root = tmp_path_factory.mktemp("serial")
    s = sweep.load_sweep(sweep_file)
    cmds = []
    for cfg in sweep.variant_configs(sweep_file):
        y = sweep.write_variant_yaml(cfg, root / "configs" / f"{cfg.name}.yaml")
        cmds.append([sys.executable, "-m", "pipeline", "all", "--config", str(y), "--results", str(root)])
    assert [c[5].split("/")[-1][:-5] for c in cmds] == [v.name for v in s.variants]
    for i in range(0, len(cmds), 2):
        procs = [subprocess.Popen(c, cwd=REPO, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
                 for c in cmds[i:i + 2]]
        for p in procs:
            _, err = p.communicate(timeout=600)
            assert p.returncode == 0, err[-3000:]
    return root, s


def _sweep_cmd(sweep_file, addr, results):
    return [sys.executable, "-m", "pipeline", "sweep", str(sweep_file), "--scheduler", addr,
            "--results", str(results), "--progress-interval", "2"]


def _assert_identical(results: Path, serial_root: Path, s) -> None:
    for v in s.variants:
        for stage in STAGE_FILES:
            a, b = results / v.name / f"{stage}.nc", serial_root / v.name / f"{stage}.nc"
            assert a.read_bytes() == b.read_bytes(), f"{v.name}: {stage}.nc differs from the serial run"
        figs = sorted(p.name for p in (results / v.name / "figures").iterdir())
        assert figs == sorted(p.name for p in (serial_root / v.name / "figures").iterdir())


@pytest.fixture(scope="module")
def cluster_sweep(sweep_file, serial, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cluster")
    results = tmp / "results"
    with dask_cluster(tmp) as (addr, _):
        r = subprocess.run(_sweep_cmd(sweep_file, addr, results), cwd=REPO, env=ENV, capture_output=True,
                           text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-4000:]
    return results, r.stderr


# ---------------------------------------------------------------------------- without a cluster

def test_plan_shares_what_the_keys_allow(sweep_file):
    s = sweep.load_sweep(sweep_file)
    names = [v.name for v in s.variants]
    assert len(names) == 4 and len(set(names)) == 4
    assert names[0] == "tsweep__contact.friction=0.3__slip.beta_deg=40.0"
    leaders = {v.name: v.leader for v in s.variants}
    assert leaders[names[0]] is None
    assert leaders[names[1]] == names[0] and leaders[names[3]] == names[2]
    assert s.variants[1].shares == ["packing", "consolidation", "biaxial", "voidcells"]
    # another friction still shares the (frictionless) packing
    assert leaders[names[2]] == names[0] and s.variants[2].shares == ["packing"]
    # The shipped friction sweep: packing compacts frictionlessly and its key leaves contact.friction
    # out, so the variants of one seed share their packing and nothing after it.
    smoke = sweep.load_sweep(REPO / "configs" / "sweeps" / "smoke-friction.yaml")
    assert len(smoke.variants) >= 6
    for v in smoke.variants:
        if v.leader is not None:
            leader = next(u for u in smoke.variants if u.name == v.leader)
            assert v.shares == ["packing"] and leader.config.scene.seed == v.config.scene.seed
    assert sum(v.leader is None for v in smoke.variants) == len({v.config.scene.seed for v in smoke.variants})
    assert {v.config.contact.friction for v in smoke.variants} == {0.3, 0.5, 0.7}
    paper = sweep.load_sweep(REPO / "configs" / "sweeps" / "paper-friction.yaml")
    assert len(paper.variants) == 9 and paper.variants[0].config.scene.particles == 4000


BAD = {
    "unknown field": ("base: {base}\ngrid: {{contact.friction: [0.3]}}\nrepeats: 2\n", "repeats: unknown field"),
    "empty list": ("base: {base}\ngrid: {{contact.friction: []}}\n", "must not be empty"),
    "no variants": ("base: {base}\n", "no variants"),
    "missing field": ("base: {base}\ngrid: {{contact.fricton: [0.3, 0.5]}}\n", "'contact.fricton' is not a config field"),
    "missing section": ("base: {base}\nvariants: [{{contct.friction: 0.3}}]\n", "'contct.friction' is not a config field"),
    "invalid value": ("base: {base}\ngrid: {{contact.friction: [0.3, -1.0]}}\n", "contact.friction"),
    "duplicate": ("base: {base}\nvariants: [{{scene.seed: 1}}, {{scene.seed: 1}}]\n", "are the same"),
    "duplicate spelt two ways": ("base: {base}\ngrid: {{integration.dt: [5e-7, 5.0e-7]}}\n", "give the same config"),
    "missing base": ("base: nowhere.yaml\ngrid: {{scene.seed: [1]}}\n", "not found"),
    "one folder name for two variants": ("base: {base}\nvariants: [{{figures.formats: [png, pdf]}}, "
                                         "{{figures.formats: [png_pdf]}}]\n", "differ but get the same folder name"),
    "figure metric of no stage": ("base: {base}\ngrid: {{contact.friction: [0.3, 0.5]}}\n"
                                  "figure: {{metrics: [biaxal.peak_stress_ratio]}}\n", "names no stage"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_sweep_file_exits_2_before_any_work(case, tmp_path, capsys):
    text, message = BAD[case]
    f = tmp_path / "bad.yaml"
    f.write_text(text.format(base=REPO / "configs" / "smoke.yaml"))
    results = tmp_path / "results"
    assert cli.main(["sweep", str(f), "--results", str(results), "--workers", "1"]) == 2
    err = capsys.readouterr().err
    assert "error:" in err and message in err, err
    assert not results.exists()


# ---------------------------------------------------------------------------- on a cluster

def test_cluster_sweep_matches_serial_runs(cluster_sweep, serial):
    results, stderr = cluster_sweep
    serial_root, s = serial
    _assert_identical(results, serial_root, s)
    # the followers copied the four stages they share with their leader
    for v in s.variants:
        log = (results / "tsweep" / "logs" / f"{v.name}.log").read_text()
        copied = [st for st in STAGE_FILES if f"[{st}] missing: no artefact yet -> copied from the shared cache" in log]
        assert copied == (v.shares if v.leader else []), (v.name, copied)
    assert "[sweep tsweep] 100.0%  4/4 variants" in stderr


def test_summary_has_a_variant_dimension(cluster_sweep, serial):
    results, _ = cluster_sweep
    _, s = serial
    ds = xr.open_dataset(results / "tsweep" / "summary.nc")
    assert ds.sizes["variant"] == 4
    assert list(ds["variant"].values) == [v.name for v in s.variants]
    for name in ["biaxial.peak_stress_ratio", "biaxial.critical_stress_ratio_mean", "packing.void_ratio",
                 "contact.friction", "slip.beta_deg", "status"]:
        assert ds[name].dims == ("variant",), name
    for name, v in {**ds.data_vars, **ds.coords}.items():
        assert "units" in v.attrs and "long_name" in v.attrs, name
    assert list(ds["status"].values) == ["ok"] * 4
    np.testing.assert_array_equal(ds["contact.friction"].values, [0.3, 0.3, 0.7, 0.7])
    for v in s.variants:
        m = sweep.json.loads((results / v.name / "biaxial.metrics.json").read_text())
        assert float(ds["biaxial.peak_stress_ratio"].sel(variant=v.name)) == m["peak_stress_ratio"]
    assert ds.attrs["stage"] == "sweep"
    csv = (results / "tsweep" / "summary.csv").read_text().splitlines()
    assert len(csv) == 5 and csv[0].startswith("variant,")
    assert (results / "tsweep" / "summary.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    ds.close()


def test_killed_worker_costs_only_its_task(sweep_file, serial, tmp_path):
    from distributed import Client
    serial_root, s = serial
    results = tmp_path / "results"
    with dask_cluster(tmp_path) as (addr, procs):
        proc = subprocess.Popen(_sweep_cmd(sweep_file, addr, results), cwd=REPO, env=ENV,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        victim, before = None, {}
        with Client(addr, timeout=30) as c:
            deadline = time.time() + 300
            while victim is None and time.time() < deadline and proc.poll() is None:
                workers = c.scheduler_info()["workers"]
                for w, keys in c.processing().items():
                    for key in keys:  # a variant that has finished packing and is still running
                        name = next((v.name for v in s.variants if f"sweep-{v.name}-" in str(key)), None)
                        if name and (results / name / ".stamps" / "packing.json").is_file():
                            victim = (workers[w]["name"], name)
                            break
                    if victim:
                        break
                time.sleep(0.05)
            assert victim is not None, "no variant was caught mid-run"
            before = {p: (p.stat().st_mtime_ns, p.stat().st_ino)
                      for p in (results / victim[1] / ".stamps").glob("*.json")}
            procs[victim[0]].send_signal(signal.SIGKILL)
            procs[victim[0]].wait()
        out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-4000:]
    _assert_identical(results, serial_root, s)
    # the stages the killed task had finished were not redone
    assert before
    for p, stat in before.items():
        assert (p.stat().st_mtime_ns, p.stat().st_ino) == stat, f"{p.name} was rewritten"
    log = (results / "tsweep" / "logs" / f"{victim[1]}.log").read_text()
    assert log.count(f"=== {victim[1]}: pid") == 2, log  # it ran twice: killed, then rescheduled
    assert "[packing] fresh, skipped" in log
    ds = xr.open_dataset(results / "tsweep" / "summary.nc")
    assert list(ds["status"].values) == ["ok"] * 4
    ds.close()


def test_summary_takes_the_validated_values(tmp_path):
    """YAML reads 1e8 (no decimal point) as a string; the summary column holds the floats the runs used."""
    f = tmp_path / "kn.yaml"
    f.write_text(f"base: {REPO / 'configs' / 'smoke.yaml'}\ngrid: {{contact.kn: [1e8, 2e8]}}\n")
    s = sweep.load_sweep(f)
    assert [v.values["contact.kn"] for v in s.variants] == ["1e8", "2e8"]  # as YAML gives them
    ds = sweep.summary_dataset(s, {})
    assert ds["contact.kn"].dtype.kind == "f" and ds["contact.kn"].values.tolist() == [1e8, 2e8]


def test_a_misspelt_metric_is_named_and_an_old_figure_removed(tmp_path, capsys):
    """A figure metric that no variant has (a typo of the metric, the stage being right) is named in a warning, and
    a summary.png of an earlier run does not survive beside a summary it no longer shows."""
    f = tmp_path / "typo.yaml"
    f.write_text(f"name: typo\nbase: {REPO / 'configs' / 'smoke.yaml'}\ngrid: {{contact.friction: [0.3, 0.5]}}\n"
                 f"figure: {{metrics: [biaxial.peak_stres_ratio, biaxial.peak_stress_ratio]}}\n")
    s = sweep.load_sweep(f)
    results = tmp_path / "results"
    ok = {v.name: {"metrics": {"biaxial": {"peak_stress_ratio": 2.5 + k}}} for k, v in enumerate(s.variants)}
    sweep.write_summary(s, ok, results)
    err = capsys.readouterr().err
    assert "figure.metrics biaxial.peak_stres_ratio: no variant has such a metric" in err  # only the misspelt one
    assert (results / "typo" / "summary.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    sweep.write_summary(s, {}, results)  # every variant failed: nothing to plot
    assert not (results / "typo" / "summary.png").exists() and (results / "typo" / "summary.nc").is_file()


def test_failed_variants_exit_1_and_a_follower_runs_when_its_leader_failed(tmp_path):
    """Packing cannot reach equilibrium in 100 steps: the leader fails there, its follower (same packing, other
    slip.beta_deg) is still submitted, computes the packing itself rather than waiting for a copy, fails the same
    way; the sweep writes its summary, names both failures and exits 1."""
    f = tmp_path / "fails.yaml"
    f.write_text(f"name: fails\nbase: {REPO / 'configs' / 'smoke.yaml'}\nfixed: {{packing.max_steps: 100}}\n"
                 f"grid: {{slip.beta_deg: [40.0, 45.0]}}\n")
    s = sweep.load_sweep(f)
    leader, follower = s.variants
    assert follower.leader == leader.name and "packing" in follower.shares
    results = tmp_path / "results"
    with dask_cluster(tmp_path, n_workers=1) as (addr, _):
        r = subprocess.run(_sweep_cmd(f, addr, results), cwd=REPO, env=ENV, capture_output=True, text=True,
                           timeout=600)
    assert r.returncode == 1, r.stderr[-4000:]
    for v in s.variants:
        assert f"FAILED {v.name}: StageError" in r.stderr
        log = (results / "fails" / "logs" / f"{v.name}.log").read_text()
        assert "[packing] missing: no artefact yet -> running" in log, log  # the follower found nothing to copy
        assert not (results / v.name / "packing.nc").exists()
    assert r.stderr.index(f"FAILED {leader.name}") < r.stderr.index(f"FAILED {follower.name}")
    assert "2 variant(s) failed" in r.stderr and "re-run the same command" in r.stderr
    ds = xr.open_dataset(results / "fails" / "summary.nc")
    assert list(ds["status"].values) == ["failed", "failed"]
    assert all("no equilibrium" in e or "max_steps" in e for e in ds["error"].values), ds["error"].values
    ds.close()
    assert not (results / "fails" / "summary.png").exists()  # nothing numeric to plot


def test_summary_of_mixed_outcomes_gives_nan_metrics_to_the_failed(tmp_path):
    f = tmp_path / "mixed.yaml"
    f.write_text(f"name: mixed\nbase: {REPO / 'configs' / 'smoke.yaml'}\ngrid: {{contact.friction: [0.3, 0.5, 0.7]}}\n")
    s = sweep.load_sweep(f)
    a, b, c = (v.name for v in s.variants)
    outcomes = {a: {"metrics": {"biaxial": {"peak_stress_ratio": 2.5, "note": "text"}}},
                b: {"name": b, "error": "StageError: boom"},
                c: {"metrics": {"biaxial": {"peak_stress_ratio": 2.9}, "slip": {"bands": 2}}}}
    ds = sweep.summary_dataset(s, outcomes)
    assert list(ds["status"].values) == ["ok", "failed", "ok"]
    assert list(ds["error"].values) == ["", "StageError: boom", ""]
    np.testing.assert_array_equal(ds["biaxial.peak_stress_ratio"].values, [2.5, np.nan, 2.9])
    np.testing.assert_array_equal(ds["slip.bands"].values, [np.nan, np.nan, 2.0])
    assert "biaxial.note" not in ds  # text metrics are not columns
    assert ds["contact.friction"].values.tolist() == [0.3, 0.5, 0.7]
    # a variant with no outcome at all (the client stopped before it) counts as failed
    assert list(sweep.summary_dataset(s, {a: outcomes[a]})["status"].values) == ["ok", "failed", "failed"]
