"""Stage ``packing``: the paper's grading, a random gas, frictionless compaction.

Protocol: diameters from the fitted grading (``pipeline.grading``); discs placed at random
without overlap (largest first, seeded) in a square periodic cell at
``packing.initial_solid_fraction``; from ``packing.morton_numbering_min_particles`` discs on,
renumbered along a Morton curve of the cell (:func:`number_along_curve`; every later stage keeps
the numbering: discs near in space are then near in memory, which the engine's step needs once
its arrays leave the caches); then both cell axes servo-controlled towards
``packing.pressure`` with friction off and strong local damping, until the stress is within
tolerance and the unbalanced force ratio is small.  Frictionless compaction is the
standard route to the densest disordered state.
"""
from __future__ import annotations

import numpy as np

from pipeline.artefacts import var
from pipeline.config import PipelineConfig
from pipeline.dem import Simulation
from pipeline.dem.space import spatial_order
from pipeline.grading import fit_grading, grading_summary
from pipeline.graph import StageError, StageOutput
from stages.common import compact, contact_law, dt_attrs, simulation_kwargs, state_dataset, void_ratio


def random_gas(radii: np.ndarray, side: float, rng: np.random.Generator, max_tries: int = 20000) -> np.ndarray:
    """Non-overlapping random positions (N,2) in a periodic square of ``side`` m, largest disc first."""
    n = radii.size
    cell_size = 2.0 * radii.max()
    n_grid = max(1, int(side // cell_size))
    h = side / n_grid
    grid: dict[tuple[int, int], list[int]] = {}
    pos = np.empty((n, 2))
    for i in np.argsort(-radii, kind="stable"):
        for _ in range(max_tries):
            p = rng.random(2) * side
            gx, gy = int(p[0] // h) % n_grid, int(p[1] // h) % n_grid
            ok = True
            for dx in (-1, 0, 1):
                for dy in (-1, 0, 1):
                    for j in grid.get(((gx + dx) % n_grid, (gy + dy) % n_grid), ()):
                        d = p - pos[j]
                        d -= side * np.round(d / side)
                        if d @ d < (radii[i] + radii[j]) ** 2:
                            ok = False
                            break
                    if not ok:
                        break
                if not ok:
                    break
            if ok:
                pos[i] = p
                grid.setdefault((gx, gy), []).append(int(i))
                break
        else:
            raise StageError(f"[packing] could not place disc {i} of {len(radii)} without overlap at the solid "
                             f"fraction asked for: lower packing.initial_solid_fraction")
    return pos


def number_along_curve(positions: np.ndarray, radii: np.ndarray, side: float) -> tuple[np.ndarray, np.ndarray]:
    """The discs (positions (N, 2) m, radii (N,) m) renumbered along a Morton curve of the periodic square of
    ``side`` m (pipeline.dem.space.spatial_order): the same discs, numbered so that a disc's contacts are mostly
    with discs of nearby numbers."""
    order = spatial_order(positions, np.diag([side, side]))
    return positions[order], radii[order]


def compute(cfg: PipelineConfig, inputs: dict) -> StageOutput:
    s, p = cfg.scene, cfg.packing
    rng = np.random.Generator(np.random.PCG64(s.seed))
    grading = fit_grading(s.d50, s.d_min_ratio, s.d_max_ratio, s.uniformity_coefficient, s.grading_weighting)
    diameters = grading.sample(s.particles, rng)
    radii = 0.5 * diameters
    side = float(np.sqrt(np.sum(np.pi * radii**2) / p.initial_solid_fraction))
    positions = random_gas(radii, side, rng)
    if s.particles >= p.morton_numbering_min_particles:
        positions, radii = number_along_curve(positions, radii, side)

    law = contact_law(cfg, friction=0.0, local_damping=p.local_damping)
    sim = Simulation(positions, radii, np.diag([side, side]), law=law, **simulation_kwargs(cfg))
    compact(sim, p.pressure, gain=p.servo_gain, max_rate=p.max_strain_rate, stress_tol=p.stress_tolerance,
            unbalanced_tol=p.unbalanced_tolerance, check_every=p.check_every, max_steps=p.max_steps,
            label="packing", section="packing")
    m = sim.measure()
    summary = grading_summary(2.0 * radii)  # the drawn diameters, in the discs' numbering
    e = void_ratio(radii, sim.cell)
    metrics = {
        **{k: (v / s.d50 if k.startswith("d") else v) for k, v in summary.items()},
        "solid_fraction": 1.0 / (1.0 + e),
        "void_ratio": e,
        "mean_overlap_over_d50": m["mean_overlap"] / s.d50,
        "max_overlap_over_d50": m["max_overlap"] / s.d50,
        "pressure_Pa": float(np.trace(m["stress"]) / 2),
        "coordination": m["coordination"],
        "steps": int(sim.step),
        "grading_shape": grading.shape,
        "dt_over_dt_critical": cfg.dt_ratio,
        "servo_loop_gain": sim.servo_loop_gain(),  # of the compaction's servo, in the final contacts
    }
    extra = {
        "diameter_quantile": var(("quantile",), np.array([10.0, 50.0, 60.0]), "percent", "grading percentile"),
        "grading_number": var(("quantile",), [summary[f"d{q}_number"] for q in (10, 50, 60)], "m",
                              "diameter at the percentile, by number"),
        "grading_area": var(("quantile",), [summary[f"d{q}_area"] for q in (10, 50, 60)], "m",
                            "diameter at the percentile, by disc area (mass)"),
    }
    attrs = {
        "title": "dense frictionless packing",
        "grading": f"Beta({grading.shape:.6f}, same) on [{s.d_min_ratio}, {s.d_max_ratio}] d50; d50 = number median; "
                   f"Cu read by {s.grading_weighting}",
        "void_ratio_definition": "(A_cell - A_solid)/A_solid, A_solid = sum of disc areas, overlaps not subtracted",
        **dt_attrs(cfg),
    }
    return StageOutput(state_dataset(sim, extra, attrs), metrics)
