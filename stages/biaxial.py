"""Stage ``biaxial``: constant-rate axial compression, sigma11 held by a servo (paper Sec. 3).

The cell height decreases at the constant engineering rate eps_rate = I / (d50 sqrt(rho/p))
(Hdot22 = -eps_rate H22(0), so eps22 = eps_rate t exactly), while a servo adjusts the width
to hold sigma11 at the consolidation stress.  Records a time series every
``record_every_strain`` and, on a regular strain grid, snapshot pairs ``snapshot_increment``
apart (first: positions, images, cell and contacts; second: positions, images, cell), which
is all the void-cell stages need.
"""
from __future__ import annotations

import math
import sys

import numpy as np
import xarray as xr

from pipeline.artefacts import var
from pipeline.config import PipelineConfig
from pipeline.checkpoint import Checkpointer, Interrupted, flatten, interrupt_requested, unflatten
from pipeline.dem import SERVO_SUSPECT_GAIN, CellControl, Simulation
from pipeline.graph import StageOutput
from pipeline.progress import Progress
from stages.common import contact_law, dt_attrs, servo_named, simulation_from_dataset, simulation_kwargs

#: Energy terms booked by the engine (cumulative J) and written to the time series.
ENERGY_TERMS = ("boundary_work", "elastic_normal", "elastic_tangential", "friction_dissipation",
                "viscous_dissipation_normal", "viscous_dissipation_tangential", "local_damping_dissipation")
SERIES_META = {
    "kinetic_energy": ("J", "translational kinetic energy of the fluctuations"),
    "rotational_kinetic_energy": ("J", "rotational kinetic energy"),
    "unbalanced_force_ratio": ("1", "mean |net force| / mean |contact force|"),
    "coordination": ("1", "coordination number 2 Nc / N"),
    "coordination_no_rattlers": ("1", "coordination number without rattlers"),
    "n_contacts": ("1", "number of contacts"),
    "mean_overlap": ("m", "mean contact overlap"),
    "max_overlap": ("m", "largest contact overlap"),
    "servo_loop_gain": ("1", "loop gain of the sigma11 servo in the current contacts (Simulation.servo_loop_gain): "
                             "above 1 the lateral rate flips sign every step"),
    **{k: ("J", k.replace("_", " ") + " (cumulative, carried over from the stages before: this stage's share is "
                "the change from the first record)" if "work" in k or "dissipation" in k
           else k.replace("_", " ") + " energy stored") for k in ENERGY_TERMS},
}


def loading_schedule(cfg: PipelineConfig) -> dict:
    """Axial rate (1/s), total steps, record interval and snapshot steps, all in steps of dt."""
    b, s = cfg.biaxial, cfg.scene
    p = cfg.consolidation.confining_stress
    rate = b.inertial_number / (s.d50 * math.sqrt(s.density / p))
    per_step = rate * cfg.integration.dt  # axial strain per step
    n_total = int(math.ceil(b.final_axial_strain / per_step))
    record = max(1, int(round(b.record_every_strain / per_step)))
    inc = max(1, int(round(b.snapshot_increment / per_step)))
    firsts = [int(round(k * b.snapshot_every_strain / per_step))
              for k in range(int(b.final_axial_strain / b.snapshot_every_strain) + 1)]
    firsts = [f for f in firsts if f + inc <= n_total]
    return {"rate": rate, "per_step": per_step, "n_total": n_total, "record": record, "increment": inc,
            "snapshot_firsts": firsts}


def compute(cfg: PipelineConfig, inputs: dict, checkpoint: Checkpointer | None = None) -> StageOutput:
    b = cfg.biaxial
    p0 = cfg.consolidation.confining_stress
    law = contact_law(cfg, local_damping=b.local_damping)
    sched = loading_schedule(cfg)
    rate, n_total = sched["rate"], sched["n_total"]
    first_set = set(sched["snapshot_firsts"])
    second_set = {f + sched["increment"] for f in first_set}
    events = sorted(set(range(sched["record"], n_total + 1, sched["record"])) | first_set | second_set | {n_total})
    events = [e for e in events if e > 0]
    # engineering rate on the original height: Hdot22 = -rate * H22(0); the engine keeps H0 while the control is unchanged
    control = CellControl(mode=("stress", "strain"), strain_rate=(0.0, rate), target_stress=(p0, 0.0),
                          servo_gain=b.servo_gain, max_strain_rate=b.max_strain_rate_factor * rate)
    checkpoint = checkpoint or Checkpointer(None, 1)

    saved = checkpoint.load()
    if saved is not None:
        sim = Simulation.from_state(unflatten("state", saved), law=law, **simulation_kwargs(cfg))
        records, snaps = _unpack_records(saved), _unpack_snaps(saved)
        done, h0, step0 = int(saved["loop/done"]), saved["loop/h0"], int(saved["loop/step0"])
        print(f"  [biaxial] resuming from the checkpoint at step {done} of {n_total}", file=sys.stderr, flush=True)
    else:
        sim = simulation_from_dataset(inputs["consolidation"], cfg, law)
        h0, step0, done = np.array(sim.cell, dtype=np.float64), int(sim.step), 0
        records, snaps = [_record(sim, 0, control)], []
        if 0 in first_set:
            snaps.append(_snapshot(sim, 0, first=True))
    progress = Progress("biaxial", n_total)
    last_saved = done

    def save() -> None:
        checkpoint.save({**flatten("state", sim.state()), **_pack_records(records), **_pack_snaps(snaps),
                         "loop/done": np.array(done), "loop/h0": h0, "loop/step0": np.array(step0)})

    for e in (e for e in events if e > done):
        with servo_named("biaxial"):
            sim.run(e - done, control, record_every=e - done)
        done = e
        if done % sched["record"] == 0 or done == n_total:
            records.append(_record(sim, done, control))
        if done in first_set or done in second_set:
            snaps.append(_snapshot(sim, done, first=done in first_set))
        progress(done)
        if interrupt_requested():
            save()
            raise Interrupted(f"biaxial stopped at step {done} of {n_total}; checkpoint written to {checkpoint.path}")
        if done - last_saved >= checkpoint.every_steps and done < n_total:
            save()
            last_saved = done

    ds = _dataset(cfg, records, snaps, h0, sched, step0, np.asarray(sim.state()["radii"]))
    metrics = _metrics(cfg, ds, sched)
    ds.attrs["critical_state_after_peak"] = int(metrics["critical_state_after_peak"])  # for the figures; 0 / 1 in NetCDF
    warnings = []
    if metrics.get("energy_balance_closed") is False:
        # a ringing servo breaks the balance too, and a smaller dt makes it ring more (Simulation.servo_loop_gain)
        fix = (f"the sigma11 servo's loop gain reached {metrics['servo_loop_gain_max']:.2f}: lower biaxial.servo_gain"
               if metrics["servo_loop_gain_max"] >= SERVO_SUSPECT_GAIN else
               "lower integration.dt or biaxial.inertial_number")
        warnings.append(f"the energy balance stopped closing at eps22 = "
                        f"{metrics['energy_balance_broken_at_axial_strain']:.4g}: worst |W - dE - D| / W = "
                        f"{metrics['energy_closure_worst']:.3g} > biaxial.energy_closure_tolerance = "
                        f"{cfg.biaxial.energy_closure_tolerance:g} ({fix})")
    if not metrics["critical_state_after_peak"]:
        warnings.append(f"the critical-state window (eps22 >= {100 * ds.attrs['critical_state_from_strain']:.3g} %) "
                        f"holds the stress ratio's peak (eps22 = {100 * metrics['axial_strain_at_peak']:.3g} %): unless "
                        f"the curve is flat there, critical_stress_ratio_mean is not a critical-state value (raise "
                        f"biaxial.final_axial_strain or biaxial.critical_state_fraction)")
    return StageOutput(ds, metrics, warnings=warnings)


def _record(sim, done: int, control: CellControl) -> dict:
    return ({k: np.asarray(v) for k, v in sim.measure().items()}
            | {"done": np.asarray(done), "servo_loop_gain": np.asarray(sim.servo_loop_gain(control))})


def overlapping(st: dict) -> np.ndarray:
    """(K,) bool: the pairs of a Simulation.state() ``st`` whose discs overlap at its positions,
    r_i + r_j > |b| with b = H (s_j - s_i + S), as the engine's contact test computes it. state() also
    lists the springs of just-opened pairs; and a normal force of 0 does not mean apart: the dashpot's
    force is clipped at 0 while overlapping discs separate quickly."""
    s, S, H, r = st["reduced"], st["contact_shift"], st["cell"], st["radii"]
    i, j = st["contact_i"], st["contact_j"]
    d = (s[j] - s[i]) + S
    bx = H[0, 0] * d[:, 0] + H[0, 1] * d[:, 1]
    by = H[1, 0] * d[:, 0] + H[1, 1] * d[:, 1]
    rr = r[i] + r[j]
    return bx * bx + by * by < rr * rr


def _snapshot(sim, done: int, first: bool) -> dict:
    st = sim.state()
    touching = overlapping(st)  # the void-cell graph's edges: contacts with overlap > 0 (void-cells.md)
    out = {"step": np.asarray(done), "role": np.asarray(0 if first else 1), "reduced": st["reduced"],
           "images": st["images"], "cell": np.array(sim.cell)}
    if first:
        out.update({k: st[k][touching] for k in ("contact_i", "contact_j", "contact_shift", "contact_normal_force")})
    return out


def _pack_records(records: list[dict]) -> dict:
    return {f"records/{k}": np.array([r[k] for r in records]) for k in records[0]}


def _unpack_records(saved: dict) -> list[dict]:
    cols = unflatten("records", saved)
    n = len(next(iter(cols.values())))
    return [{k: v[i] for k, v in cols.items()} for i in range(n)]


def _pack_snaps(snaps: list[dict]) -> dict:
    return {f"snap{i:05d}/{k}": v for i, sn in enumerate(snaps) for k, v in sn.items()}


def _unpack_snaps(saved: dict) -> list[dict]:
    idx = sorted({k.split("/")[0] for k in saved if k.startswith("snap")})
    return [unflatten(i, saved) for i in idx]


def _dataset(cfg, records, snaps, h0, sched, step0, radii) -> xr.Dataset:
    s = cfg.scene
    cells = np.array([r["cell"] for r in records])
    stress = np.array([r["stress"] for r in records])
    eps22 = (h0[1, 1] - cells[:, 1, 1]) / h0[1, 1]
    eps11 = (h0[0, 0] - cells[:, 0, 0]) / h0[0, 0]
    area = np.abs(np.linalg.det(cells))
    epsv = (abs(np.linalg.det(h0)) - area) / abs(np.linalg.det(h0))
    dims = ("record",)
    v = {
        "axial_strain": var(dims, eps22, "1", "axial strain eps22 = (H0 - H)/H0, compression-positive"),
        "lateral_strain": var(dims, eps11, "1", "lateral strain eps11 = (W0 - W)/W0, compression-positive"),
        "volumetric_strain": var(dims, epsv, "1", "volumetric strain (A0 - A)/A0, compression-positive"),
        "sigma11": var(dims, stress[:, 0, 0], "Pa", "horizontal stress, compression-positive"),
        "sigma22": var(dims, stress[:, 1, 1], "Pa", "vertical stress, compression-positive"),
        "sigma12": var(dims, 0.5 * (stress[:, 0, 1] + stress[:, 1, 0]), "Pa", "shear stress"),
        "stress_ratio": var(dims, stress[:, 1, 1] / stress[:, 0, 0], "1", "stress ratio sigma22/sigma11"),
        "step": var(dims, np.array([r["done"] for r in records]) + step0, "1", "time step count"),
        "time": var(dims, np.array([r["done"] for r in records]) * cfg.integration.dt, "s", "time since loading began"),
        "cell": var(dims + ("row", "col"), cells, "m", "cell matrix H, columns are the cell vectors"),
    }
    p = 0.5 * (stress[:, 0, 0] + stress[:, 1, 1])
    v["inertial_number"] = var(dims, sched["rate"] * s.d50 * np.sqrt(s.density / np.maximum(p, 1e-300)), "1",
                               "inertial number I = eps_rate d50 sqrt(rho/p)")
    v["void_ratio"] = var(dims, np.array([float(r["void_ratio"]) for r in records]), "1",
                          "void ratio (A_cell - A_solid)/A_solid, overlaps not subtracted")
    for k, (units, long_name) in SERIES_META.items():
        if k in records[0]:
            v[k] = var(dims, np.array([float(r[k]) for r in records]), units, long_name)
    # snapshots
    sd = ("snapshot",)
    v["snapshot_step"] = var(sd, [sn["step"] for sn in snaps], "1", "biaxial step of the snapshot")
    v["snapshot_axial_strain"] = var(sd, [sn["step"] * sched["per_step"] for sn in snaps], "1", "eps22 of the snapshot")
    v["snapshot_role"] = var(sd, [sn["role"] for sn in snaps], "1", "0 = first of a pair (with contacts), 1 = second")
    v["snapshot_reduced"] = var(sd + ("particle", "axis"), np.array([sn["reduced"] for sn in snaps]), "1",
                                "disc centre in reduced coordinates")
    v["snapshot_images"] = var(sd + ("particle", "axis"), np.array([sn["images"] for sn in snaps]), "1",
                               "periodic images crossed since the start")
    v["snapshot_cell"] = var(sd + ("row", "col"), np.array([sn["cell"] for sn in snaps]), "m", "cell matrix H")
    firsts = [sn for sn in snaps if sn["role"] == 0]
    offsets = np.concatenate([[0], np.cumsum([len(sn["contact_i"]) for sn in firsts])]).astype(np.int64)
    cat = lambda k: np.concatenate([sn[("contact_i", "contact_j", "contact_shift", "contact_normal_force")[k]]  # noqa: E731
                                    for sn in firsts])
    v["pair_first"] = var(("pair",), [i for i, sn in enumerate(snaps) if sn["role"] == 0], "1",
                          "snapshot index of the pair's first snapshot")
    v["pair_second"] = var(("pair",), [i for i, sn in enumerate(snaps) if sn["role"] == 1], "1",
                           "snapshot index of the pair's second snapshot")
    v["pair_contact_offset"] = var(("pair_edge",), offsets, "1", "CSR offsets of each pair's contacts")
    v["contact_i"] = var(("snapshot_contact",), cat(0).astype(np.int64), "1", "first disc of the contact")
    v["contact_j"] = var(("snapshot_contact",), cat(1).astype(np.int64), "1", "second disc of the contact")
    v["contact_shift"] = var(("snapshot_contact", "axis"), cat(2).astype(np.int64), "1",
                             "image shift S: branch = x_j + H S - x_i")
    v["contact_normal_force"] = var(("snapshot_contact",), cat(3), "N", "normal contact force")
    v["radius"] = var(("particle",), radii, "m", "disc radius")
    ds = xr.Dataset(v)
    ds.attrs.update({"title": "periodic biaxial compression", "axial_strain_rate": sched["rate"],
                     "inertial_number_target": cfg.biaxial.inertial_number,
                     "critical_state_from_strain": cfg.biaxial.critical_state_fraction * cfg.biaxial.final_axial_strain,
                     "stress_definition": "Eq. 2.2 over contacts, sign flipped (compression-positive); no kinetic term",
                     **dt_attrs(cfg)})
    return ds


def _metrics(cfg, ds, sched) -> dict:
    eps = ds.axial_strain.values
    q = ds.stress_ratio.values
    e = ds.void_ratio.values
    i_peak = int(np.argmax(q))
    cs_from = cfg.biaxial.critical_state_fraction * cfg.biaxial.final_axial_strain
    cs = eps >= cs_from
    p0 = cfg.consolidation.confining_stress
    late = eps > 1e-3
    dil = dilatancy_rate(eps, ds.volumetric_strain.values)
    out = {
        "peak_stress_ratio": float(q[i_peak]),
        "axial_strain_at_peak": float(eps[i_peak]),
        "critical_stress_ratio_mean": float(np.mean(q[cs])),
        "critical_stress_ratio_std": float(np.std(q[cs])),
        # whether the window starts after the peak; one that holds it averages hardening and peak unless the curve is
        # flat there (a run too short for a critical state, as the smoke run)
        "critical_state_after_peak": bool(cs_from > eps[i_peak]),
        "void_ratio_min": float(e.min()),
        "void_ratio_final": float(e[-1]),
        "max_dilatancy_rate": float(np.max(dil)),
        "sigma11_rms_deviation": float(np.sqrt(np.mean((ds.sigma11.values[late] / p0 - 1) ** 2))) if late.any() else 0.0,
        "mean_inertial_number": float(np.mean(ds.inertial_number.values[1:])),
        "axial_strain_rate_per_s": sched["rate"],
        "steps": sched["n_total"],
        "snapshots": int(ds.sizes["snapshot"]),
        "dt_over_dt_critical": cfg.dt_ratio,
        "servo_loop_gain_max": float(np.max(ds.servo_loop_gain.values)),
    }
    if "boundary_work" in ds:
        out.update(energy_closure(ds, cfg.biaxial.energy_closure_tolerance))
    return out


def dilatancy_rate(eps: np.ndarray, eps_v: np.ndarray, window: float = 0.01) -> np.ndarray:
    """-d eps_v / d eps22 by a least-squares slope over ``window`` of axial strain around each record
    (a plain difference quotient of the fluctuating volume would report noise as dilatancy)."""
    out = np.zeros_like(eps)
    for k, e in enumerate(eps):
        sel = np.abs(eps - e) <= window / 2
        out[k] = -np.polyfit(eps[sel], eps_v[sel], 1)[0] if sel.sum() >= 3 else 0.0
    return out


def energy_closure(ds: xr.Dataset, tolerance: float = 0.01) -> dict:
    """Energy balance W = dE_elastic + dE_kinetic + D over the stage, from the cumulative terms.

    residual(t) = |W(t) - dE(t) - D(t)| / |W(t)|, all counted from the first record; reported at the end
    (energy_closure_residual) and at worst over the records where |W(t)| >= 1 % of |W(end)| (earlier,
    W ~ 0 makes the ratio meaningless). energy_balance_closed = worst <= tolerance;
    energy_balance_broken_at_axial_strain = eps22 of the first record beyond it (None if closed)."""
    def d(k):
        return ds[k].values - ds[k].values[0] if k in ds else np.zeros(ds.sizes["record"])
    work = d("boundary_work")
    stored = d("elastic_normal") + d("elastic_tangential") + d("kinetic_energy") + d("rotational_kinetic_energy")
    dissipated = sum(d(k) for k in ENERGY_TERMS if "dissipation" in k)
    res = np.abs(work - stored - dissipated)
    scale = np.abs(work)
    rel = res / np.maximum(scale, 1e-300)
    judged = scale >= 0.01 * scale[-1]  # the last record always is
    worst = float(np.max(rel[judged]))
    broken = judged & (rel > tolerance)
    return {"energy_boundary_work_J": float(work[-1]), "energy_stored_change_J": float(stored[-1]),
            "energy_dissipated_J": float(dissipated[-1]), "energy_closure_residual": float(rel[-1]),
            "energy_closure_worst": worst, "energy_balance_closed": bool(worst <= tolerance),
            "energy_balance_broken_at_axial_strain": (float(ds.axial_strain.values[np.argmax(broken)])
                                                      if broken.any() else None)}
