"""Stage ``consolidation``: isotropic compression to the confining stress, then friction on.

Protocol: from the packing, both axes servo-controlled to ``confining_stress`` with friction
``compaction_friction`` (near zero: the route to the paper's dense e0 = 0.15), then the
paper's friction is switched on and the assembly re-equilibrated at the same stress.
Equilibrium: every normal stress within ``stress_tolerance`` of the target, unbalanced force
ratio below ``unbalanced_tolerance`` and (second phase) kinetic / elastic energy below
``kinetic_tolerance``.  Checkpoints carry the phase and the steps taken in it.
"""
from __future__ import annotations

import sys

import numpy as np

from pipeline.checkpoint import Checkpointer, Interrupted, flatten, interrupt_requested, unflatten
from pipeline.config import PipelineConfig
from pipeline.dem import Simulation
from pipeline.graph import StageOutput
from stages.common import (compact, contact_law, dt_attrs, simulation_from_dataset, simulation_kwargs,
                           state_dataset, void_ratio)

PHASES = ("compaction", "friction on")


def compute(cfg: PipelineConfig, inputs: dict, checkpoint: Checkpointer | None = None) -> StageOutput:
    c = cfg.consolidation
    target = c.confining_stress
    laws = (contact_law(cfg, friction=c.compaction_friction, local_damping=c.local_damping),
            contact_law(cfg, local_damping=c.local_damping))
    checkpoint = checkpoint or Checkpointer(None, 1)
    saved = checkpoint.load()
    if saved is not None:
        phase, in_phase = int(saved["loop/phase"]), int(saved["loop/steps_in_phase"])
        steps_compaction = int(saved["loop/steps_compaction"])
        sim = Simulation.from_state(unflatten("state", saved), law=laws[phase], **simulation_kwargs(cfg))
        print(f"  [consolidation] resuming from the checkpoint: phase '{PHASES[phase]}', step {in_phase}",
              file=sys.stderr, flush=True)
    else:
        phase, in_phase, steps_compaction = 0, 0, 0
        sim = simulation_from_dataset(inputs["packing"], cfg, laws[0])

    common = dict(gain=c.servo_gain, max_rate=c.max_strain_rate, stress_tol=c.stress_tolerance,
                  unbalanced_tol=c.unbalanced_tolerance, check_every=c.check_every, max_steps=c.max_steps,
                  chunk_steps=checkpoint.every_steps)
    for k in range(phase, len(PHASES)):
        if k == 1 and not (saved is not None and phase == 1):
            sim.set_law(laws[1])

        def on_chunk(steps, k=k):
            checkpoint.save({**flatten("state", sim.state()), "loop/phase": np.array(k),
                             "loop/steps_in_phase": np.array(steps), "loop/steps_compaction": np.array(steps_compaction)})
            if interrupt_requested():
                raise Interrupted(f"consolidation stopped in phase '{PHASES[k]}' at step {steps}; "
                                  f"checkpoint written to {checkpoint.path}")
        taken = compact(sim, target, kinetic_tol=c.kinetic_tolerance if k == 1 else None,
                        label=f"consolidation: {PHASES[k]}", section="consolidation",
                        steps_done=in_phase if k == phase else 0, on_chunk=on_chunk, **common)
        if k == 0:
            steps_compaction = taken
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
        "servo_loop_gain": sim.servo_loop_gain(),  # of the equilibrium phase's servo, in the final contacts
        "e0_target_paper": 0.15,
        "mean_overlap_over_d50_paper": 1.01e-2,
    }
    attrs = {"title": "isotropically consolidated assembly", "e0": e0,
             "void_ratio_definition": "(A_cell - A_solid)/A_solid, overlaps not subtracted", **dt_attrs(cfg)}
    return StageOutput(state_dataset(sim, {}, attrs), metrics)
