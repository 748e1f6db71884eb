"""Stage ``consolidation``: isotropic compression to the confining stress, then friction on.

Protocol: from the packing, both axes servo-controlled to ``confining_stress`` with friction
``compaction_friction`` (0: frictionless, the route to the paper's dense e0 = 0.15), then the
paper's friction is switched on and the assembly re-equilibrated at the same stress.
Equilibrium: every normal stress within ``stress_tolerance`` of the target, unbalanced force
ratio below ``unbalanced_tolerance`` and kinetic / elastic energy below ``kinetic_tolerance``.
"""
from __future__ import annotations

import numpy as np

from pipeline.config import PipelineConfig
from pipeline.graph import StageOutput
from stages.common import compact, contact_law, dt_attrs, simulation_from_dataset, state_dataset, void_ratio


def compute(cfg: PipelineConfig, inputs: dict) -> StageOutput:
    c = cfg.consolidation
    target = c.confining_stress
    law = contact_law(cfg, friction=c.compaction_friction, local_damping=c.local_damping)
    sim = simulation_from_dataset(inputs["packing"], cfg, law)
    common = dict(gain=c.servo_gain, max_rate=c.max_strain_rate, stress_tol=c.stress_tolerance,
                  unbalanced_tol=c.unbalanced_tolerance, check_every=c.check_every, max_steps=c.max_steps)
    compact(sim, target, label="consolidation: compaction", **common)
    steps_compaction = int(sim.step)
    sim.set_law(contact_law(cfg, local_damping=c.local_damping))
    compact(sim, target, kinetic_tol=c.kinetic_tolerance, label="consolidation: friction on", **common)
    m = sim.measure()
    d50 = cfg.scene.d50
    e0 = void_ratio(np.asarray(sim.state()["radii"]), sim.cell)
    metrics = {
        "e0": e0,
        "mean_overlap_over_d50": m["mean_overlap"] / d50,
        "max_overlap_over_d50": m["max_overlap"] / d50,
        "confining_stress_Pa": target,
        "sigma11_Pa": float(m["stress"][0, 0]),
        "sigma22_Pa": float(m["stress"][1, 1]),
        "coordination": m["coordination"],
        "coordination_no_rattlers": m["coordination_no_rattlers"],
        "unbalanced_force_ratio": m["unbalanced_force_ratio"],
        "steps_compaction": steps_compaction,
        "steps_total": int(sim.step),
        "dt_over_dt_critical": cfg.dt_ratio,
        "e0_target_paper": 0.15,
        "mean_overlap_over_d50_paper": 1.01e-2,
    }
    attrs = {"title": "isotropically consolidated assembly", "e0": e0,
             "void_ratio_definition": "(A_cell - A_solid)/A_solid, overlaps not subtracted", **dt_attrs(cfg)}
    return StageOutput(state_dataset(sim, {}, attrs), metrics)
