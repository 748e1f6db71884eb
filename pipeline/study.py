"""Studies beside the main graph: error against run time, and stability on stiff and extreme cases.

Each study is declared like a stage (``stages.STUDIES``) so it is cached the same way: its
key hashes the config sections it reads, its inputs and its code, and a re-run is free.

``accuracy``: the biaxial test from one consolidated packing over a grid of inertial
numbers and time steps, plus several packing seeds at the default setting.  Each run is
compared with the reference run (the slowest loading, I = 1e-4, at the configured dt): error in
peak stress ratio, critical-state stress ratio, void ratio at 10 % strain, and the RMS distance
of the whole stress-ratio curve; with its wall time and the sigma11 servo's RMS deviation.

``stability``: a matrix of small, time-bounded scenes, then three time steps past the validator's
limit on the config's own scene; each ends "stable" (finite, and its
energy balance closed within biaxial.energy_closure_tolerance), "energy balance open" (finite,
but the stage's own check failed), "stopped" (with the engine's message) or "crashed" (an
unexpected exception: a bug, reported in the table instead of losing the study).
"""
from __future__ import annotations

import io
import math
import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager

import numpy as np
import pandas as pd
import xarray as xr

from pipeline.artefacts import var
from pipeline.config import SERVO_LOOP_GAIN_LIMIT, ConfigError, PipelineConfig, build_config
from pipeline.graph import StageError, StageOutput

#: Accuracy grid: inertial numbers x time steps (as factors of the configured dt; the configured
#: inertial number joins the grid if it is not in it), plus the slowest rate at the configured dt
#: alone (the reference: half the paper config's rate).
INERTIAL_NUMBERS = (1e-2, 3e-3, 1e-3, 4e-4, 2e-4)
DT_FACTORS = (0.5, 1.0, 1.5)
EXTRA_RUNS = ((1e-4, 1.0),)
#: packing seeds of the seed runs at the default setting, the config's own seed left out
SEED_CANDIDATES = (2, 3, 4, 5)
N_SEEDS = 3
#: axial strain at which void ratios are compared
VOID_STRAIN = 0.10


@contextmanager
def _pool():
    """Two worker processes, spawned: the engine's OpenMP runtime must not be forked.  If the study stops (Ctrl-C,
    SIGTERM, a failed run) the workers are ended, not waited for: their runs can take minutes, and a batch
    scheduler's SIGKILL follows its SIGTERM within seconds."""
    pool = ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("spawn"))
    try:
        yield pool
    except BaseException:
        if hasattr(pool, "kill_workers"):  # Python 3.14: shutdown(wait=False, cancel_futures=True), then SIGKILL
            pool.kill_workers()
        else:
            workers = list(pool._processes.values())  # private, but the only handle before 3.14
            pool.shutdown(wait=False, cancel_futures=True)  # first, so the jobs not started are cancelled
            for proc in workers:
                proc.kill()  # SIGKILL: a worker inherits an ignored SIGTERM
        raise
    pool.shutdown(wait=True)


def _variant(cfg: PipelineConfig, **sections) -> PipelineConfig:
    data = cfg.model_dump(mode="json")
    for dotted, value in sections.items():
        sec, field = dotted.split("__")
        data[sec][field] = value
    return build_config(data, "study variant")


def _biaxial_run(args) -> dict:
    """One biaxial run (in a worker process); returns its curve and wall time."""
    cfg_json, consolidated, label = args
    from stages import biaxial
    cfg = PipelineConfig.model_validate_json(cfg_json)
    t0 = time.perf_counter()
    out = biaxial.compute(cfg, {"consolidation": consolidated})
    wall = time.perf_counter() - t0
    ds = out.dataset
    return {"label": label, "wall": wall, "eps": ds.axial_strain.values, "ratio": ds.stress_ratio.values,
            "void": ds.void_ratio.values, "metrics": out.metrics}


def study_seeds(cfg: PipelineConfig) -> tuple[int, ...]:
    """The N_SEEDS packing seeds of the seed runs: SEED_CANDIDATES without the config's own seed (a base seed among
    them would repeat the base run and shrink the spread)."""
    return tuple(s for s in SEED_CANDIDATES if s != cfg.scene.seed)[:N_SEEDS]


def accuracy_grid(cfg: PipelineConfig) -> list[tuple[float, float]]:
    """(inertial number, dt factor) of every grid run: INERTIAL_NUMBERS with the config's own inertial number,
    times DT_FACTORS, then EXTRA_RUNS. Raises ConfigError when the runs end before VOID_STRAIN (the study's
    declared check: Graph.run calls it before any stage runs)."""
    if cfg.biaxial.final_axial_strain < VOID_STRAIN:
        raise ConfigError(f"biaxial.final_axial_strain = {cfg.biaxial.final_axial_strain:g}: the accuracy study "
                          f"compares void ratios at {VOID_STRAIN:g} axial strain, so the runs must reach it (set "
                          f"biaxial.final_axial_strain >= {VOID_STRAIN:g})")
    rates = sorted(set(INERTIAL_NUMBERS) | {cfg.biaxial.inertial_number}, reverse=True)
    grid = [(i, f) for i in rates for f in DT_FACTORS]
    return grid + [run for run in EXTRA_RUNS if run not in grid]  # a configured I = 1e-4 is already there


def reference_run(grid: list[tuple[float, float]]) -> int:
    """Index in ``grid`` of the reference: the slowest loading at the configured dt (factor 1)."""
    return min((k for k, (_, f) in enumerate(grid) if f == 1.0), key=lambda k: grid[k][0])


def pairwise_rms(curves: np.ndarray) -> float:
    """RMS over all pairs (a, b) of the RMS distance between curves a and b (curves: (runs, points)): the typical
    distance between two single runs, which is what each run's error against the reference is.  For one point per
    run it is sqrt(2) times the sample standard deviation (ddof=1)."""
    n = curves.shape[0]
    d2 = [np.mean((curves[a] - curves[b]) ** 2) for a in range(n) for b in range(a + 1, n)]
    return float(np.sqrt(np.mean(d2)))


def _seed_run(args) -> dict:
    """Packing, consolidation and biaxial test for another seed (in a worker process)."""
    cfg_json, label = args
    from stages import biaxial, consolidation, packing
    cfg = PipelineConfig.model_validate_json(cfg_json)
    pk = packing.compute(cfg, {}).dataset
    cons = consolidation.compute(cfg, {"packing": pk}).dataset
    return _biaxial_run((cfg_json, cons, label))


def curve_measures(eps, ratio, void, critical_from: float) -> dict:
    """Peak and critical-state (mean from critical_from on) stress ratio, and the void ratio at VOID_STRAIN."""
    cs = eps >= critical_from
    return {"peak": float(np.max(ratio)), "critical": float(np.mean(ratio[cs])),
            "void10": float(np.interp(VOID_STRAIN, eps, void))}


def accuracy(cfg: PipelineConfig, inputs: dict) -> StageOutput:
    """Error against run time over the (I, dt) grid and the seed spread at the default."""
    cons = inputs["consolidation"]
    base_dt = cfg.integration.dt
    jobs, meta = [], []
    seeds = study_seeds(cfg)
    grid_runs = accuracy_grid(cfg)
    for inertial, f in grid_runs:
        v = _variant(cfg, biaxial__inertial_number=inertial, integration__dt=base_dt * f,
                     integration__allow_unstable_dt=True)
        jobs.append((v.model_dump_json(), cons, f"I={inertial:g} dt={base_dt * f:g}"))
        meta.append({"inertial_number": inertial, "dt": base_dt * f, "seed": cfg.scene.seed})
    seed_jobs = []
    for seed in seeds:
        v = _variant(cfg, scene__seed=seed)
        seed_jobs.append((v.model_dump_json(), f"seed={seed}"))
    with _pool() as pool:
        seed_futs = [pool.submit(_seed_run, j) for j in seed_jobs]
        runs = list(pool.map(_biaxial_run, jobs))
        seed_runs = [f.result() for f in seed_futs]

    crit_from = cfg.biaxial.critical_state_fraction * cfg.biaxial.final_axial_strain
    grid = np.linspace(0.0, cfg.biaxial.final_axial_strain, 501)
    ref_i = reference_run(grid_runs)
    ref = runs[ref_i]
    ref_m = curve_measures(ref["eps"], ref["ratio"], ref["void"], crit_from)
    ref_curve = np.interp(grid, ref["eps"], ref["ratio"])

    rows = []
    for m, run in zip(meta + [{"inertial_number": cfg.biaxial.inertial_number, "dt": base_dt, "seed": s}
                              for s in seeds], runs + seed_runs):
        cm = curve_measures(run["eps"], run["ratio"], run["void"], crit_from)
        curve = np.interp(grid, run["eps"], run["ratio"])
        rows.append({**m, "dt_over_dt_critical": m["dt"] / cfg.dt_critical, "wall_time_s": run["wall"],
                     "peak_stress_ratio": cm["peak"], "critical_stress_ratio": cm["critical"],
                     "void_ratio_at_10pct": cm["void10"],
                     "error_peak": abs(cm["peak"] - ref_m["peak"]),
                     "error_critical": abs(cm["critical"] - ref_m["critical"]),
                     "error_void10": abs(cm["void10"] - ref_m["void10"]),
                     "error_curve_l2": float(np.sqrt(np.mean((curve - ref_curve) ** 2))),
                     "energy_closure_residual": run["metrics"].get("energy_closure_residual", float("nan")),
                     "sigma11_rms_deviation": run["metrics"].get("sigma11_rms_deviation", float("nan")),
                     "is_reference": run is ref, "is_seed_run": m["seed"] != cfg.scene.seed})
    table = pd.DataFrame(rows)
    default = table[(table.inertial_number == cfg.biaxial.inertial_number) & (table.dt == base_dt)]
    # seed to seed: the RMS difference between two seeds' values (sqrt(2) sd) and curves, since each error is the
    # difference between two single runs, the run and the reference
    spread = {k: pairwise_rms(default[c].values[:, None]) for k, c in
              (("peak", "peak_stress_ratio"), ("critical", "critical_stress_ratio"),
               ("void10", "void_ratio_at_10pct"))}
    seed_curves = np.array([np.interp(grid, r["eps"], r["ratio"]) for r in
                            [runs[k] for k in range(len(meta)) if meta[k]["inertial_number"] == cfg.biaxial.inertial_number
                             and meta[k]["dt"] == base_dt] + seed_runs])
    spread["curve_l2"] = pairwise_rms(seed_curves)

    ds = xr.Dataset({
        c: var(("run",), table[c].values, _UNITS.get(c, "1"), c.replace("_", " ")) for c in table.columns
    })
    for k, v in spread.items():
        what = "RMS distance between two seeds' curves" if k == "curve_l2" else "RMS difference between two seeds"
        ds[f"seed_spread_{k}"] = var((), v, "1", f"{what} at the default setting: {k}")
    ds.attrs.update({"title": "error against run time",
                     "reference": f"I={meta[ref_i]['inertial_number']:g}, dt={meta[ref_i]['dt']:g} s",
                     "note": "wall times depend on the machine and its load; compare ratios within one study"})
    csv = table.to_csv(index=False, float_format="%.6g").encode()
    files = {"accuracy.csv": csv, **_accuracy_figure(cfg, table, spread)}
    metrics = {"runs": len(rows), **{f"seed_spread_{k}": v for k, v in spread.items()},
               "default_error_peak": float(default[~default.is_seed_run].error_peak.iloc[0]),
               "default_error_critical": float(default[~default.is_seed_run].error_critical.iloc[0]),
               "default_error_curve_l2": float(default[~default.is_seed_run].error_curve_l2.iloc[0])}
    return StageOutput(ds, metrics, files)


_UNITS = {"inertial_number": "1", "dt": "s", "wall_time_s": "s", "seed": "1"}


def _accuracy_figure(cfg, table: pd.DataFrame, spread: dict) -> dict[str, bytes]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker
    grid = table[~table.is_seed_run & ~table.is_reference]
    fig, axes = plt.subplots(1, 3, figsize=(13, 4), layout="constrained")
    for ax, (err, key, label) in zip(axes, (("error_peak", "peak", "peak stress ratio"),
                                            ("error_critical", "critical", "critical-state stress ratio"),
                                            ("error_curve_l2", "curve_l2", "stress-ratio curve (L2)"))):
        # the floor of the log axis: a third of the smallest error or spread shown (an exact 0 sits on it)
        positive = np.concatenate([grid[err].values[grid[err].values > 0], [spread[key]]])
        floor = 0.3 * float(np.min(positive)) if np.all(np.isfinite(positive)) and positive.min() > 0 else 1e-6
        for dt, g in grid.groupby("dt"):
            ax.loglog(g.wall_time_s, np.maximum(g[err], floor), "o-", label=f"dt/dt_crit = {dt / cfg.dt_critical:.2f}")
            for _, r in g.iterrows():
                ax.annotate(f"I={r.inertial_number:g}", (r.wall_time_s, max(r[err], floor)), fontsize=6)
        ax.axhspan(floor, spread[key], color="0.85", label="seed to seed (RMS difference of two seeds)")
        ax.set_ylim(bottom=floor)
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())  # minor labels overlap on a short range
        ax.set_xlabel("wall time of the biaxial run (s)")
        ax.set_ylabel(f"error in {label}")
        ax.legend(fontsize=7)
    ref = table[table.is_reference].iloc[0]
    fig.suptitle(f"Error against run time (reference: I = {ref['inertial_number']:g}, dt = {ref['dt']:g} s)")
    out = {}
    for fmt in ("png", "pdf"):
        buf = io.BytesIO()
        fig.savefig(buf, format=fmt, dpi=130, metadata={"CreationDate": None} if fmt == "pdf" else {"Software": None})
        out[f"accuracy.{fmt}"] = buf.getvalue()
    plt.close(fig)
    return out


# ---------------------------------------------------------------------------- stability

#: dt / dt_crit of the cases run on the config's own scene (the paper's: 4000 discs to 25 % strain), where the
#: small scene's threshold is checked at full size
PAPER_SCENE_DT_RATIOS = (1.2, 1.5, 2.0)


#: wall-clock budget of one stability case (s) on a scene of up to BUDGET_SCENE discs loaded to BUDGET_STRAIN; a larger
#: scene gets it in proportion to discs x strain, so that a parameter study at 16000 discs is not cut off as "stopped"
STABILITY_BUDGET_S = 300
BUDGET_SCENE, BUDGET_STRAIN = 4000, 0.25


def stability_budget_s(cfg: PipelineConfig) -> int:
    """Seconds one case on ``cfg``'s scene may take: STABILITY_BUDGET_S x max(1, N / 4000 x strain / 0.25)."""
    scale = cfg.scene.particles / BUDGET_SCENE * cfg.biaxial.final_axial_strain / BUDGET_STRAIN
    return int(math.ceil(STABILITY_BUDGET_S * max(1.0, scale)))


def stability_cases(cfg: PipelineConfig) -> list[tuple[str, dict]]:
    """(name, overrides) of the stability matrix: on a small scene derived from ``cfg``, then the time steps
    PAPER_SCENE_DT_RATIOS x dt_crit on ``cfg``'s own scene."""
    small = {"scene__particles": 200, "biaxial__final_axial_strain": 0.02, "biaxial__inertial_number": 1e-3,
             "biaxial__snapshot_every_strain": 0.01, "biaxial__record_every_strain": 1e-3}
    def at_dt(r):  # dt = r dt_crit, past the validator's limit where r is
        return {"integration__dt": r * cfg.dt_critical, "integration__allow_unstable_dt": True}
    past_servo = {"integration__allow_unstable_servo": True}
    cases = [("baseline", {})]
    for f in (10, 100, 1000):
        cases.append((f"kn x {f}", {"contact__kn": cfg.contact.kn * f, "integration__allow_unstable_dt": True}))
    for r in (0.1, 0.5, 0.9, 1.0, 1.2, 2.0):
        cases.append((f"dt/dt_crit = {r}", at_dt(r)))
    cases += [
        ("monodisperse (size ratio 1)", {"scene__d_min_ratio": 0.999, "scene__d_max_ratio": 1.001,
                                         "scene__uniformity_coefficient": 1.0005, "dt_fraction": cfg.dt_ratio}),
        ("wide grading (size ratio 10)", {"scene__d_min_ratio": 2 / 11, "scene__d_max_ratio": 20 / 11,
                                          "scene__uniformity_coefficient": 1.8, "dt_fraction": cfg.dt_ratio}),
        ("mu = 0", {"contact__friction": 0.0}),
        ("mu = 1e3", {"contact__friction": 1e3}),
        ("no damping at all", {"contact__normal_damping": 0.0, "contact__local_damping": 0.0,
                               "consolidation__local_damping": 0.0}),
        ("near-zero confinement", {"consolidation__confining_stress": 1e2, "packing__pressure": 1e1}),
        ("fast loading I = 0.3", {"biaxial__inertial_number": 0.3}),
        ("confinement x 10 (large overlaps)",
         {"consolidation__confining_stress": cfg.consolidation.confining_stress * 10}),
        # the stress servos' loop gain (PipelineConfig.servo_loop_gains) grows with the disc size and with 1 / dt
        ("d50 x 10 (servo loop gain > 1)", {"scene__d50": cfg.scene.d50 * 10}),
        ("d50 x 10, past the servo check", {"scene__d50": cfg.scene.d50 * 10, **past_servo}),
        ("d50 x 15, past the servo check", {"scene__d50": cfg.scene.d50 * 15, **past_servo}),
        ("dt/dt_crit = 0.03, past the servo check", {**at_dt(0.03), **past_servo}),
    ]
    full = [(f"{cfg.scene.particles} discs to {cfg.biaxial.final_axial_strain:g}, dt/dt_crit = {r}", at_dt(r))
            for r in PAPER_SCENE_DT_RATIOS]
    return [(name, {**small, **ov}) for name, ov in cases] + full


def _stability_case(args) -> dict:
    import signal
    cfg_json, name, budget_s = args
    from pipeline.dem import InstabilityError
    from stages import biaxial, consolidation, packing
    cfg = PipelineConfig.model_validate_json(cfg_json)

    def _timeout(signum, frame):
        raise TimeoutError(f"exceeded the {budget_s} s budget")
    signal.signal(signal.SIGALRM, _timeout)
    signal.alarm(budget_s)
    t0 = time.perf_counter()
    servo = max(cfg.servo_loop_gains.values())
    accepts = cfg.dt_ratio <= cfg.integration.max_dt_fraction and servo <= SERVO_LOOP_GAIN_LIMIT
    row = {"case": name, "dt_over_dt_critical": cfg.dt_ratio, "servo_loop_gain_estimate": servo,
           "validator": "accepts" if accepts else "refuses"}
    try:
        pk = packing.compute(cfg, {}).dataset
        cons_out = consolidation.compute(cfg, {"packing": pk})
        row["e0"] = cons_out.metrics["e0"]  # void ratio after consolidation (disc areas, overlaps not subtracted)
        out = biaxial.compute(cfg, {"consolidation": cons_out.dataset})
        ds = out.dataset
        finite = all(np.all(np.isfinite(ds[v].values)) for v in ds.data_vars if ds[v].dtype.kind == "f")
        verdict = stability_verdict(finite, out.metrics)
        row.update(outcome=verdict, message=_balance_message(verdict, out.metrics),
                   energy_closure=_metric(out.metrics, "energy_closure_residual"),
                   energy_closure_worst=_metric(out.metrics, "energy_closure_worst"),
                   max_overlap_over_d50=float(np.max(ds.max_overlap.values)) / cfg.scene.d50,
                   peak_stress_ratio=out.metrics["peak_stress_ratio"], biaxial_steps=int(out.metrics["steps"]),
                   servo_loop_gain_max=out.metrics["servo_loop_gain_max"])
    except InstabilityError as exc:
        row.update(_not_finished("stopped", str(exc)))
    except (RuntimeError, TimeoutError, ConfigError, ValueError) as exc:
        row.update(_not_finished("stopped", f"{type(exc).__name__}: {exc}"))
    except Exception as exc:  # noqa: BLE001 - a bug in one case is this study's finding, not the end of the study
        row.update(_not_finished("crashed", f"{type(exc).__name__}: {exc}"))
    finally:
        signal.alarm(0)
    row["wall_time_s"] = time.perf_counter() - t0
    return row


def stability_verdict(finite: bool, metrics: dict) -> str:
    """A finished case's outcome: "NON-FINITE" if any float in its artefact is not finite; else, where the biaxial
    stage checked its energy balance (energy_balance_closed, absent with integration.track_energy false), "stable"
    if it closed and "energy balance open" if not; else "finished (no energy check)"."""
    if not finite:
        return "NON-FINITE"
    if "energy_balance_closed" not in metrics:
        return "finished (no energy check)"
    return "stable" if metrics["energy_balance_closed"] else "energy balance open"


def _balance_message(verdict: str, metrics: dict) -> str:
    """The table's message for a finished case: where and how far an open energy balance broke."""
    if verdict != "energy balance open":
        return ""
    from pipeline.dem import SERVO_SUSPECT_GAIN
    servo = _metric(metrics, "servo_loop_gain_max")
    return (f"energy balance open from eps22 = {_metric(metrics, 'energy_balance_broken_at_axial_strain'):.3g}: "
            f"worst residual {_metric(metrics, 'energy_closure_worst'):.3g}"
            + (f"; the sigma11 servo's loop gain reached {servo:.2f}" if servo >= SERVO_SUSPECT_GAIN else ""))


def _metric(metrics: dict, key: str) -> float:
    """metrics[key] as a float; absent or None (e.g. no record beyond the tolerance) reads as NaN."""
    x = metrics.get(key)
    return float("nan") if x is None else float(x)


def _not_finished(outcome: str, message: str) -> dict:
    """The row entries of a case that stopped or crashed: its outcome and message, no measures."""
    return {"outcome": outcome, "message": message, "energy_closure": float("nan"),
            "max_overlap_over_d50": float("nan"), "peak_stress_ratio": float("nan")}


def stability(cfg: PipelineConfig, inputs: dict) -> StageOutput:
    jobs = []
    rows_pre = []
    for name, ov in stability_cases(cfg):
        loose = None
        try:
            frac = ov.pop("dt_fraction", None)
            allow = bool(ov.pop("integration__allow_unstable_dt", False))
            allow_servo = bool(ov.pop("integration__allow_unstable_servo", False))
            v = loose = _variant(cfg, **ov, integration__allow_unstable_dt=True, integration__allow_unstable_servo=True)
            if frac is not None:  # keep the configured dt/dt_crit on a scene with other small discs
                loose = None
                v = loose = _variant(v, integration__dt=frac * v.dt_critical)
            v = _variant(v, integration__allow_unstable_dt=allow, integration__allow_unstable_servo=allow_servo)
        except ConfigError as exc:
            ratio, servo = (loose.dt_ratio, max(loose.servo_loop_gains.values())) if loose is not None else (
                float("nan"), float("nan"))
            message = str(exc).splitlines()[-1].strip()
            rows_pre.append({"case": name, "outcome": "refused by the config", "message": message,
                             "dt_over_dt_critical": ratio, "servo_loop_gain_estimate": servo, "validator": "refuses",
                             "energy_closure": float("nan"), "max_overlap_over_d50": float("nan"),
                             "peak_stress_ratio": float("nan"), "wall_time_s": 0.0})
            continue
        jobs.append((v.model_dump_json(), name, stability_budget_s(v)))
    with _pool() as pool:
        rows = rows_pre + list(pool.map(_stability_case, jobs))
    order = [n for n, _ in stability_cases(cfg)]
    table = pd.DataFrame(rows).set_index("case").loc[order].reset_index()
    ds = xr.Dataset({c: var(("case",), table[c].values.astype(str if table[c].dtype == object else table[c].dtype),
                            "s" if c == "wall_time_s" else None if table[c].dtype == object else "1",
                            c.replace("_", " ")) for c in table.columns})
    ds.attrs["title"] = "stability on stiff and extreme cases"
    whole = table.astype({c: "Int64" for c in ("biaxial_steps",) if c in table})  # not 4.489e+04 in the csv
    csv = whole.to_csv(index=False, float_format="%.4g").encode()
    shown = ["case", "dt_over_dt_critical", "servo_loop_gain_estimate", "validator", "outcome", "e0", "biaxial_steps",
             "energy_closure", "energy_closure_worst", "max_overlap_over_d50", "servo_loop_gain_max", "message"]
    md = _markdown(table[[c for c in shown if c in table]])  # a column no case reached is left out
    metrics = {"cases": len(table), "stable": int((table.outcome == "stable").sum()),
               "energy_balance_open": int((table.outcome == "energy balance open").sum()),
               "stopped": int((table.outcome == "stopped").sum()),
               "non_finite": int((table.outcome == "NON-FINITE").sum()),
               "crashed": int((table.outcome == "crashed").sum())}
    return StageOutput(ds, metrics, {"stability.csv": csv, "stability.md": md.encode()})


def _markdown(df: pd.DataFrame) -> str:
    def fmt(v):
        if isinstance(v, float):
            if math.isnan(v):
                return ""
            return str(int(v)) if v.is_integer() and abs(v) < 1e6 else f"{v:.3g}"
        return str(v).replace("|", "/").replace("\n", " ")
    lines = ["| " + " | ".join(df.columns) + " |", "|" + "---|" * len(df.columns)]
    lines += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------- consolidation scan

CONFINING_STRESSES = (2.5e6, 3.0e6, 3.5e6)
COMPACTION_FRICTIONS = (0.0, 0.02, 0.05)


def _consolidation_run(args) -> dict:
    cfg_json, packing_ds = args
    from stages import consolidation
    cfg = PipelineConfig.model_validate_json(cfg_json)
    m = consolidation.compute(cfg, {"packing": packing_ds}).metrics
    return {"confining_stress": cfg.consolidation.confining_stress,
            "compaction_friction": cfg.consolidation.compaction_friction,
            "e0": m["e0"], "mean_overlap_over_d50": m["mean_overlap_over_d50"], "coordination": m["coordination"]}


def consolidation_scan(cfg: PipelineConfig, inputs: dict) -> StageOutput:
    """e0 and mean overlap after consolidation against confining stress and compaction friction."""
    stresses = [p for p in CONFINING_STRESSES if p >= cfg.packing.pressure]  # below it the config is refused
    if not stresses:
        raise StageError(f"every confining stress of the scan ({', '.join(f'{p:g}' for p in CONFINING_STRESSES)} Pa) "
                         f"lies below packing.pressure = {cfg.packing.pressure:g} Pa: lower packing.pressure")
    jobs = [(_variant(cfg, consolidation__confining_stress=p, consolidation__compaction_friction=mu).model_dump_json(),
             inputs["packing"]) for p in stresses for mu in COMPACTION_FRICTIONS]
    with _pool() as pool:
        table = pd.DataFrame(list(pool.map(_consolidation_run, jobs)))
    table["e0_minus_paper"] = table.e0 - 0.15
    table["overlap_rel_to_paper"] = table.mean_overlap_over_d50 / 1.01e-2 - 1
    units = {"confining_stress": "Pa"}
    ds = xr.Dataset({c: var(("run",), table[c].values, units.get(c, "1"), c.replace("_", " ")) for c in table.columns})
    ds.attrs["title"] = "consolidation scan: e0 and mean overlap against the protocol"
    md = _markdown(table)
    return StageOutput(ds, {"runs": len(table), "confining_stresses_skipped": len(CONFINING_STRESSES) - len(stresses)},
                       {"consolidation_scan.csv": table.to_csv(index=False).encode(),
                                                   "consolidation_scan.md": md.encode()})


# ---------------------------------------------------------------------------- band clipping

#: quantiles of |phi| at which the band study clips phi (1: not clipped)
BAND_CLIP_QUANTILES = (0.95, 0.98, 0.99, 0.995, 1.0)


def band_clipping(cfg: PipelineConfig, inputs: dict) -> StageOutput:
    """The band angle of every pair's left and right slip with phi clipped at each of BAND_CLIP_QUANTILES, against
    the slip stage's own (clipped at slip.band_clip_quantile) and its uncertainty: how far the few most extreme
    cells move the angle, and whether the choice of quantile matters."""
    from pipeline.voidcells import band_orientation
    from pipeline.voidcells.bands import _wrap180
    from stages.voidcells import load_pair_cells
    b, vc, sl = inputs["biaxial"], inputs["voidcells"], inputs["slip"]
    off = vc.pair_face_offset.values
    rows = []
    for p in range(sl.sizes["pair"]):
        cells = load_pair_cells(vc, b, p)
        h1 = b.snapshot_cell.values[int(b.pair_first.values[p])]
        for sense in ("left", "right"):
            phi = sl[f"phi_{sense}"].values[off[p]: off[p + 1]]
            row = {"pair": p, "axial_strain": float(sl.pair_axial_strain.values[p]), "sense": sense,
                   "stage_angle": float(sl[f"band_angle_{sense}"].values[p]),
                   "stage_uncertainty": float(sl[f"band_angle_uncertainty_{sense}"].values[p])}
            for q in BAND_CLIP_QUANTILES:  # the angle alone: it does not depend on the bootstrap
                row[f"angle_q{q:g}"] = float(band_orientation(cells, phi, h1, pixel=cfg.slip.band_pixel,
                                                              bootstrap=0, clip_quantile=q)[0])
            rows.append(row)
    table = pd.DataFrame(rows)
    summary = []
    for q in BAND_CLIP_QUANTILES:
        shift = pd.Series(np.abs(_wrap180(table[f"angle_q{q:g}"] - table.stage_angle)))
        summary.append({"clip_quantile": q, "median_shift_deg": float(shift.median()),
                        "max_shift_deg": float(shift.max()),
                        "beyond_uncertainty": int((shift > table.stage_uncertainty).sum()),
                        "beyond_twice_uncertainty": int((shift > 2 * table.stage_uncertainty).sum()),
                        "angles": len(table)})
    summary = pd.DataFrame(summary)
    ds = xr.Dataset({c: var(("angle",), table[c].values, None if table[c].dtype == object else
                            "1" if c in ("pair", "axial_strain") else "degree", c.replace("_", " "))
                     for c in table.columns})
    ds.attrs["title"] = (f"band angles with phi clipped at quantiles {list(BAND_CLIP_QUANTILES)} of |phi|, against "
                         f"the slip stage's (slip.band_clip_quantile = {cfg.slip.band_clip_quantile:g})")
    metrics = {f"clip_{round(1000 * r.clip_quantile)}_permille_{k}": getattr(r, k) for r in summary.itertuples()
               for k in ("median_shift_deg", "beyond_uncertainty", "beyond_twice_uncertainty")}
    md = (f"Shift of each band angle from the slip stage's (clipped at {cfg.slip.band_clip_quantile:g}), over "
          f"{len(table)} angles (left and right slip of every pair):\n\n" + _markdown(summary))
    return StageOutput(ds, metrics, {"band_clipping.csv": table.to_csv(index=False, float_format="%.6g").encode(),
                                     "band_clipping.md": md.encode()})
