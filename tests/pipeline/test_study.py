"""The studies' arithmetic on runs whose answers are known: fake biaxial runs (curves with chosen offsets) stand
in for the engine, so every error, spread and verdict can be checked exactly, in a fraction of a second."""
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from pipeline import cli, study
from pipeline.config import ConfigError, PipelineConfig, load_config

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "configs" / "paper.yaml"


def _offset(inertial, dt_factor):
    """The fake run's stress-ratio offset from the reference curve: 0 for the reference (I = 1e-4), else a value
    that differs for every grid point."""
    return 0.0 if inertial == 1e-4 else 1e-3 * (1 + 100 * inertial) * (2.0 + dt_factor)


SEED_OFFSETS = {2: 0.03, 3: -0.02, 4: 0.05, 5: 0.07}


def _sigma11(inertial, dt_factor):
    """The fake servo deviation: a different value for every grid point."""
    return 10 * inertial * dt_factor


def _curve(cfg, offset):
    eps = np.linspace(0.0, cfg.biaxial.final_axial_strain, 401)
    base = 1.0 + 1.5 * np.sin(np.pi * np.minimum(eps / 0.07, 0.5)) - 4.0 * np.maximum(eps - 0.035, 0.0)
    return eps, base + offset, 0.16 + 0.5 * eps + offset / 10


@pytest.fixture
def fake_runs(monkeypatch):
    """study._biaxial_run and _seed_run replaced by runs whose curves are the reference's plus a known offset;
    the pool runs them in this process."""
    def biaxial_run(args):
        cfg_json, _, label = args
        cfg = PipelineConfig.model_validate_json(cfg_json)
        factor = cfg.integration.dt / 1e-6
        off = _offset(cfg.biaxial.inertial_number, factor)
        if cfg.scene.seed in SEED_OFFSETS and cfg.scene.seed != 1:
            off = SEED_OFFSETS[cfg.scene.seed]
        eps, ratio, void = _curve(cfg, off)
        return {"label": label, "wall": 1.0 + factor, "eps": eps, "ratio": ratio, "void": void,
                "metrics": {"energy_closure_residual": 1e-4,
                            "sigma11_rms_deviation": _sigma11(cfg.biaxial.inertial_number, factor)}}

    monkeypatch.setattr(study, "_biaxial_run", biaxial_run)
    monkeypatch.setattr(study, "_seed_run", lambda args: biaxial_run((args[0], None, args[1])))
    monkeypatch.setattr(study, "_pool", lambda: ThreadPoolExecutor(max_workers=1))


class TestAccuracy:
    def test_errors_are_the_known_offsets(self, fake_runs):
        cfg = load_config(PAPER)
        out = study.accuracy(cfg, {"consolidation": None})
        ds = out.dataset
        ref = ds.is_reference.values
        assert ref.sum() == 1 and ds.inertial_number.values[ref][0] == 1e-4 and ds.dt.values[ref][0] == 1e-6
        for k in range(ds.sizes["run"]):
            if ds.is_seed_run.values[k]:
                continue
            off = _offset(ds.inertial_number.values[k], ds.dt.values[k] / 1e-6)
            # a constant offset moves the peak, the critical mean and the curve's RMS distance by itself
            for err in ("error_peak", "error_critical", "error_curve_l2"):
                assert ds[err].values[k] == pytest.approx(off, rel=1e-9, abs=1e-12), err
            assert ds.error_void10.values[k] == pytest.approx(off / 10, rel=1e-9, abs=1e-12)
        expected = [_sigma11(i, dt / 1e-6) for i, dt in zip(ds.inertial_number.values, ds.dt.values)]
        np.testing.assert_allclose(ds.sigma11_rms_deviation.values, expected, rtol=1e-12)

    def test_seed_spread_is_the_spread_of_the_offsets(self, fake_runs):
        cfg = load_config(PAPER)
        ds = study.accuracy(cfg, {"consolidation": None}).dataset
        offs = [_offset(2e-4, 1.0)] + [SEED_OFFSETS[s] for s in (2, 3, 4)]  # the default run and three seeds
        # every band is the RMS difference between two seeds, as each error is a difference of two single runs;
        # constant offsets: the RMS distance of two curves is the difference of their offsets
        pairs = [(a - b) ** 2 for i, a in enumerate(offs) for b in offs[i + 1:]]
        rms_difference = np.sqrt(np.mean(pairs))
        assert rms_difference == pytest.approx(np.sqrt(2) * np.std(offs, ddof=1), rel=1e-12)  # the identity
        for band, scale in (("peak", 1), ("critical", 1), ("curve_l2", 1), ("void10", 10)):
            assert float(ds[f"seed_spread_{band}"]) == pytest.approx(rms_difference / scale, rel=1e-9), band

    def test_writes_its_table_and_figure(self, fake_runs):
        out = study.accuracy(load_config(PAPER), {"consolidation": None})
        assert set(out.files) == {"accuracy.csv", "accuracy.png", "accuracy.pdf"}
        header = out.files["accuracy.csv"].decode().splitlines()[0].split(",")
        assert "sigma11_rms_deviation" in header and "error_curve_l2" in header
        assert out.metrics["runs"] == 3 * len(study.INERTIAL_NUMBERS) + len(study.EXTRA_RUNS) + study.N_SEEDS

    def test_a_configured_rate_off_the_grid_joins_it(self, fake_runs):
        cfg = load_config(PAPER, ["biaxial.inertial_number=5e-4"])
        assert (5e-4, 1.0) in study.accuracy_grid(cfg)
        out = study.accuracy(cfg, {"consolidation": None})
        assert out.metrics["default_error_peak"] == pytest.approx(_offset(5e-4, 1.0), rel=1e-9)

    def test_a_configured_rate_of_the_reference_is_run_once_and_stays_the_reference(self):
        grid = study.accuracy_grid(load_config(PAPER, ["biaxial.inertial_number=1e-4"]))
        assert len(grid) == len(set(grid)) == 3 * (len(study.INERTIAL_NUMBERS) + 1)
        assert grid[study.reference_run(grid)] == (1e-4, 1.0)
        slower = study.accuracy_grid(load_config(PAPER, ["biaxial.inertial_number=5e-5"]))
        assert slower[study.reference_run(slower)] == (5e-5, 1.0)  # the slowest loading, at the configured dt

    def test_seed_runs_leave_out_the_configs_own_seed(self):
        assert study.study_seeds(load_config(PAPER)) == (2, 3, 4)
        assert study.study_seeds(load_config(PAPER, ["scene.seed=3"])) == (2, 4, 5)

    def test_runs_shorter_than_the_void_strain_are_refused_before_any_work(self, tmp_path, monkeypatch):
        cfg = load_config(PAPER, ["biaxial.final_axial_strain=0.06"])
        with pytest.raises(ConfigError, match="biaxial.final_axial_strain"):
            study.accuracy_grid(cfg)
        monkeypatch.chdir(ROOT)
        rc = cli.main(["study", "accuracy", "--config", str(PAPER), "--set", "biaxial.final_axial_strain=0.06",
                       "--results", str(tmp_path / "r")])
        assert rc == 2
        assert not any((tmp_path / "r").rglob("*.nc"))  # no stage ran


def test_pairwise_rms_against_brute_force():
    rng = np.random.default_rng(4)
    curves = rng.normal(size=(5, 30))
    brute = [np.sqrt(np.mean((curves[a] - curves[b]) ** 2)) for a in range(5) for b in range(5) if a < b]
    assert study.pairwise_rms(curves) == pytest.approx(np.sqrt(np.mean(np.square(brute))), rel=1e-12)


class TestStability:
    def test_verdicts(self):
        assert study.stability_verdict(False, {"energy_balance_closed": True}) == "NON-FINITE"
        assert study.stability_verdict(True, {"energy_balance_closed": True}) == "stable"
        assert study.stability_verdict(True, {"energy_balance_closed": False}) == "energy balance open"
        assert study.stability_verdict(True, {}) == "finished (no energy check)"  # track_energy false: no claim

    def test_open_balance_message_reads_none_as_nan(self):
        # a NaN closure leaves energy_balance_broken_at_axial_strain None (stages.biaxial.energy_balance_metrics)
        m = {"energy_balance_closed": False, "energy_balance_broken_at_axial_strain": None,
             "energy_closure_worst": None}
        assert study._balance_message("energy balance open", m) == \
            "energy balance open from eps22 = nan: worst residual nan"
        assert study._balance_message("stable", {"energy_balance_closed": True}) == ""

    def test_an_unexpected_exception_is_a_crashed_row(self, monkeypatch):
        from stages import packing

        def broken(cfg, inputs):
            raise KeyError("boom")
        monkeypatch.setattr(packing, "compute", broken)
        cfg = load_config(PAPER)
        row = study._stability_case((cfg.model_dump_json(), "broken case", 30))
        assert row["outcome"] == "crashed" and row["message"].startswith("KeyError")

    @staticmethod
    def _stability_with_fake_runs(monkeypatch, cfg):
        """study.stability(cfg) with every case that reaches a run recorded, not run: (dataset, {name: config})."""
        seen = {}

        def case(args):
            cfg_json, name, _ = args
            seen[name] = PipelineConfig.model_validate_json(cfg_json)
            return {"case": name, "outcome": "stable", "message": ""}
        monkeypatch.setattr(study, "_stability_case", case)
        monkeypatch.setattr(study, "_pool", lambda: ThreadPoolExecutor(max_workers=1))
        return study.stability(cfg, {}).dataset, seen

    def test_grading_cases_run_at_the_configured_dt_ratio(self, monkeypatch):
        """The configs stability() hands to its cases: the two gradings (other smallest discs, so another
        dt_crit) at the paper config's dt / dt_crit, a dt case at its own ratio."""
        cfg = load_config(PAPER)
        _, seen = self._stability_with_fake_runs(monkeypatch, cfg)
        for name in ("monodisperse (size ratio 1)", "wide grading (size ratio 10)"):
            assert seen[name].dt_ratio == pytest.approx(cfg.dt_ratio, rel=1e-12), name
            assert seen[name].dt_critical != cfg.dt_critical
        assert seen["dt/dt_crit = 1.2"].dt_ratio == pytest.approx(1.2, rel=1e-12)
        assert seen["dt/dt_crit = 1.2"].scene.particles == 200
        # the last cases run on the config's own scene, whole
        full = seen["4000 discs to 0.25, dt/dt_crit = 1.5"]
        assert full.dt_ratio == pytest.approx(1.5, rel=1e-12) and full.integration.allow_unstable_dt
        assert full.model_dump(exclude={"integration"}) == cfg.model_dump(exclude={"integration"})

    def test_the_servo_cases_are_refused_or_let_past_the_check(self, monkeypatch):
        """d50 x 10 is refused by the servo check (its row says why and gives the estimate); the cases let past it
        reach the run with estimates above 1."""
        cfg = load_config(PAPER)
        ds, seen = self._stability_with_fake_runs(monkeypatch, cfg)
        row = {k: ds[k].values[list(ds.case.values).index("d50 x 10 (servo loop gain > 1)")] for k in ds.data_vars}
        assert row["outcome"] == "refused by the config" and "biaxial.servo_gain = 0.1 gives" in row["message"]
        assert row["servo_loop_gain_estimate"] > 1 and "d50 x 10 (servo loop gain > 1)" not in seen
        assert row["dt_over_dt_critical"] == pytest.approx(cfg.dt_ratio / 10)  # dt_crit goes as d
        for name in ("d50 x 10, past the servo check", "d50 x 15, past the servo check",
                     "dt/dt_crit = 0.03, past the servo check"):
            assert seen[name].integration.allow_unstable_servo and max(seen[name].servo_loop_gains.values()) > 1
        assert not seen["baseline"].integration.allow_unstable_servo

    def test_an_open_balance_names_a_ringing_servo(self):
        m = {"energy_balance_closed": False, "energy_balance_broken_at_axial_strain": 0.001,
             "energy_closure_worst": 0.2, "servo_loop_gain_max": 1.47}
        assert study._balance_message("energy balance open", m).endswith("the sigma11 servo's loop gain reached 1.47")
        assert "servo" not in study._balance_message("energy balance open", {**m, "servo_loop_gain_max": 0.2})

    def test_each_case_gets_a_budget_in_proportion_to_its_scene(self, monkeypatch):
        """300 s for the small scene and the paper's (4000 discs to 25 %); four times that for 16000 discs."""
        budgets = {}

        def case(args):
            _, name, budget_s = args
            budgets[name] = budget_s
            return {"case": name, "outcome": "stable", "message": ""}
        monkeypatch.setattr(study, "_stability_case", case)
        monkeypatch.setattr(study, "_pool", lambda: ThreadPoolExecutor(max_workers=1))
        paper = load_config(PAPER)
        study.stability(paper, {})
        assert set(budgets.values()) == {300}
        budgets.clear()
        big = load_config(PAPER, overrides=["scene.particles=16000"])
        study.stability(big, {})
        assert budgets["baseline"] == 300  # the small scene does not grow with the config
        assert budgets["16000 discs to 0.25, dt/dt_crit = 1.2"] == 1200

    def test_markdown_writes_whole_numbers_whole(self):
        import pandas as pd
        md = study._markdown(pd.DataFrame({"steps": [2066.0, float("nan")], "x": [0.4172, 1.0], "p": [2.5e6, 3e6]}))
        assert "| 2066 | 0.417 | 2.5e+06 |" in md and "|  | 1 | 3e+06 |" in md


class TestPool:
    def test_a_stopped_study_ends_its_workers_instead_of_waiting_for_them(self):
        """Ctrl-C or SIGTERM (Terminated) while worker runs are in flight: leaving the pool does not wait for them."""
        import time
        from concurrent.futures import CancelledError
        from concurrent.futures.process import BrokenProcessPool

        from pipeline.checkpoint import Terminated
        with pytest.raises(Terminated):
            with study._pool() as pool:
                jobs = [pool.submit(time.sleep, 120) for _ in range(4)]  # two at a time
                time.sleep(1.0)  # the workers start and take their jobs
                workers = list(pool._processes.values())
                assert len(workers) == 2
                raise Terminated()
        for w in workers:  # killed, not left to finish their 120 s sleeps
            w.join(timeout=10)
            assert not w.is_alive()
        for job in jobs:  # none ran to its end (a sleep that did returns None): cancelled, or broken with its worker
            with pytest.raises((CancelledError, BrokenProcessPool)):
                job.result(timeout=10)

    def test_a_finished_study_waits_for_its_results(self):
        with study._pool() as pool:
            fut = pool.submit(pow, 3, 4)
        assert fut.result(timeout=0) == 81


class TestBandClipping:
    """The band-clipping study on the golden smoke artefacts."""

    def test_the_configured_quantile_is_the_stage_and_no_clipping_is_the_plain_estimate(self):
        import io

        import pandas as pd
        import xarray as xr

        from pipeline.golden import GOLDEN
        from pipeline.voidcells import band_orientation
        from stages.voidcells import load_pair_cells
        cfg = load_config(ROOT / "configs" / "smoke.yaml")
        inputs = {n: xr.load_dataset(GOLDEN / "smoke" / f"{n}.nc") for n in ("biaxial", "voidcells", "slip")}
        out = study.band_clipping(cfg, inputs)
        table = pd.read_csv(io.BytesIO(out.files["band_clipping.csv"]))
        sl, vc, b = inputs["slip"], inputs["voidcells"], inputs["biaxial"]
        assert len(table) == 2 * sl.sizes["pair"]
        # the slip stage clips at slip.band_clip_quantile (0.98): the same angle (to the csv's 6 digits)
        q = f"angle_q{cfg.slip.band_clip_quantile:g}"
        np.testing.assert_allclose(table[q], table.stage_angle, rtol=1e-5, atol=1e-4)
        assert out.metrics["clip_980_permille_beyond_uncertainty"] == 0
        # q = 1: band_orientation on phi as it is, for the last pair's right slip
        p = sl.sizes["pair"] - 1
        off = vc.pair_face_offset.values
        plain = band_orientation(load_pair_cells(vc, b, p), sl.phi_right.values[off[p]: off[p + 1]],
                                 b.snapshot_cell.values[int(b.pair_first.values[p])], pixel=cfg.slip.band_pixel)[0]
        row = table[(table.pair == p) & (table.sense == "right")].iloc[0]
        assert row["angle_q1"] == pytest.approx(plain, abs=1e-4)
        shifts = np.abs((table["angle_q1"] - table.stage_angle + 90) % 180 - 90)
        assert out.metrics["clip_1000_permille_beyond_uncertainty"] == int((shifts > table.stage_uncertainty).sum())


class TestConsolidationScan:
    def _scan(self, monkeypatch, *overrides):
        seen = []

        def run(args):
            cfg = PipelineConfig.model_validate_json(args[0])
            seen.append(cfg.consolidation.confining_stress)
            return {"confining_stress": cfg.consolidation.confining_stress,
                    "compaction_friction": cfg.consolidation.compaction_friction,
                    "e0": 0.15, "mean_overlap_over_d50": 1e-2, "coordination": 4.0}
        monkeypatch.setattr(study, "_consolidation_run", run)
        monkeypatch.setattr(study, "_pool", lambda: ThreadPoolExecutor(max_workers=1))
        return study.consolidation_scan(load_config(PAPER, list(overrides)), {"packing": None}), seen

    def test_stresses_below_the_packing_pressure_are_left_out(self, monkeypatch):
        out, seen = self._scan(monkeypatch, "packing.pressure=3.0e6")
        assert sorted(set(seen)) == [3.0e6, 3.5e6] and out.metrics["confining_stresses_skipped"] == 1
        out, seen = self._scan(monkeypatch)
        assert sorted(set(seen)) == list(study.CONFINING_STRESSES) and out.metrics["confining_stresses_skipped"] == 0

    def test_a_packing_pressure_above_every_stress_is_a_stage_error(self, monkeypatch):
        from pipeline.graph import StageError
        with pytest.raises(StageError, match="lower packing.pressure"):
            self._scan(monkeypatch, "packing.pressure=4.0e6", "consolidation.confining_stress=4.0e6")
