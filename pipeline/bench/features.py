"""``python -m pipeline bench --specialisation``: what the scene-specialised kernels save.

On the bench scene (run.py: the consolidated packing under the biaxial stage's loading), each contact-law
variant is timed with the build a Simulation picks for it (pipeline.dem.kernels.Features.of_scene: every
feature it does not use compiled out, the run-time switches frozen) and with the general build (all
features compiled in, switched off by run-time arguments), interleaved:

* pair kernel: one force evaluation (contact.pair_forces) on one frozen configuration, the same for every
  variant (the paper scene after ``--warmup`` steps), best of ``--repeats`` x 200 calls: the cleanest
  comparison, since the scene does not change (pair_forces reads the switches at run time in every build: the
  step loop is where a build freezes them);
* whole step: ``--steps`` steps of the biaxial loading from the bench scene, best of ``--repeats``. The
  variants' dynamics differ (a frictionless sample flows and rebuilds its list more often), so compare
  specialised with general within a row; across rows the pair kernel is the fair measure.

The minimum of the repeats is the timing least disturbed by other jobs on a shared machine.
"""
from __future__ import annotations

import dataclasses
import time

#: name -> (changes to the paper's contact law, track_energy)
VARIANTS = {
    "paper law (friction, damping, energy)": ({}, True),
    "frictionless (mu = 0)": ({"friction": 0.0}, True),
    "undamped (no dashpots, no local damping)": ({"normal_damping": 0.0, "tangential_damping": 0.0,
                                                  "local_damping": 0.0}, True),
    "no energy bookkeeping": ({}, False),
    "frictionless, undamped, no energy": ({"friction": 0.0, "normal_damping": 0.0, "tangential_damping": 0.0,
                                           "local_damping": 0.0}, False),
}


def bench_features(args, log=lambda m: None) -> dict:
    import numba

    from pipeline.bench.run import bench_config, build_scene, loading_control
    from pipeline.dem import Simulation
    from pipeline.dem.kernels import Features, step_kernels
    from stages.common import contact_law, simulation_kwargs

    cfg = bench_config(args)
    numba.set_num_threads(int(args.threads))
    sc, how = build_scene(cfg, int(args.particles), args.packing, sort=not args.no_sort, log=log)
    base = contact_law(cfg, local_damping=cfg.biaxial.local_damping)
    control = loading_control(cfg)
    kw = simulation_kwargs(cfg)

    warmup = max(1, int(args.warmup))  # the first block compiles the build: never timed
    parallel = int(args.threads) > 1
    n = len(sc["radii"])

    def timed(law, track, build):
        sim = Simulation(sc["positions"], sc["radii"], sc["cell"], law=law, velocities=sc["velocities"],
                         spins=sc["spins"], contacts=sc["contacts"], **{**kw, "track_energy": track})
        sim.threads = int(args.threads)
        sim.specialise = build
        sim.run(warmup, control, record_every=warmup)
        t0 = time.perf_counter()
        sim.run(args.steps, control, record_every=args.steps)
        return (time.perf_counter() - t0) / args.steps * 1e3

    frozen = Simulation(sc["positions"], sc["radii"], sc["cell"], law=base, velocities=sc["velocities"],
                        spins=sc["spins"], contacts=sc["contacts"], **kw)
    frozen.run(warmup, control, record_every=warmup)

    # pair kernel: every (variant, build) once per round, one untimed round first
    cases = []
    for name, (change, track) in VARIANTS.items():
        law = dataclasses.replace(base, **change)
        for features in (Features.of_scene(law, track_energy=track, parallel=parallel, n_particles=n),
                         Features.general(parallel=parallel)):
            cases.append((name, law, track, step_kernels(features)))
    pair_best = {}
    for rnd in range(int(args.repeats) + 1):
        for c, (name, law, track, k) in enumerate(cases):
            s = _time_pair_kernel(frozen, law, track, k, calls=200)
            if rnd:
                pair_best[c] = min(pair_best.get(c, float("inf")), s * 1e6)

    rows = []
    for v, (name, (change, track)) in enumerate(VARIANTS.items()):
        law = dataclasses.replace(base, **change)
        spec = Features.of_scene(law, track_energy=track, parallel=parallel, n_particles=n)
        row = dict(variant=name, build=spec.tag,
                   pair_specialised_us=pair_best[2 * v], pair_general_us=pair_best[2 * v + 1])
        best = {True: float("inf"), False: float("inf")}
        for _ in range(int(args.repeats)):
            for specialised in (True, False):
                best[specialised] = min(best[specialised], timed(law, track, spec if specialised else False))
        row.update(step_specialised_ms=best[True], step_general_ms=best[False])
        row["pair_saving"] = 1.0 - row["pair_specialised_us"] / row["pair_general_us"]
        row["step_saving"] = 1.0 - best[True] / best[False]
        rows.append(row)
        log(f"  {name}: pair kernel {row['pair_specialised_us']:.1f} / {row['pair_general_us']:.1f} us, "
            f"step {best[True]:.4f} / {best[False]:.4f} ms (specialised / general)")
    full = rows[0]["pair_specialised_us"]
    for r in rows:
        r["pair_cost_vs_paper_law"] = r["pair_specialised_us"] / full
    return dict(particles=n, steps=int(args.steps), repeats=int(args.repeats),
                threads=int(args.threads), scene=how, listed_pairs=frozen.listed_pairs, variants=rows)


def _time_pair_kernel(sim, law, track, kernels, calls):
    """Seconds per contact.pair_forces call of ``kernels`` on sim's configuration with ``law``'s run-time
    arguments (springs, forces and counters go to scratch copies: sim is not changed)."""
    import numpy as np
    nl = sim._nl
    la = law.as_array()
    scratch = [np.array(a) for a in (nl.spring, sim._fpair, sim._tcp, sim._delta, sim._fn, sim._inc, sim._cdamp)]
    spring, fpair, tcp, delta, fn, inc, cdamp = scratch
    kernels.pair_damping(nl.meta[0], nl.i, nl.j, sim._inv_m, la[0], la[3], cdamp)
    M, energy = np.zeros((2, 2)), np.zeros(sim._energy.shape)
    a = (nl.meta[0], nl.i, nl.j, nl.S, sim._s, sim._v, sim._w, sim._r, sim._inv_m, sim._H, sim._Hdot,
         spring, fpair, tcp, delta, fn, inc, cdamp, la[0], la[1], la[2], la[3], la[4], sim.dt, 0.5,
         bool(la[2] > 0), True, bool(track), np.array(sim._F), np.array(sim._tq), M, energy)
    kernels.pair_forces(*a)  # compile / warm
    t0 = time.perf_counter()
    for _ in range(calls):
        kernels.pair_forces(*a)
    return (time.perf_counter() - t0) / calls


def print_table(res: dict) -> None:
    print(f"scene: {res['particles']} discs ({res['scene']}), {res['listed_pairs']} listed pairs; "
          f"best of {res['repeats']}; threads {res['threads']}")
    print("| contact law | scene's build | pair kernel, specialised us | general us | saving | vs paper law "
          f"| step ({res['steps']} steps), specialised ms | general ms | saving |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in res["variants"]:
        print(f"| {r['variant']} | {r['build']} | {r['pair_specialised_us']:.1f} "
              f"| {r['pair_general_us']:.1f} "
              f"| {100 * r['pair_saving']:.1f} % | {r['pair_cost_vs_paper_law']:.2f} | {r['step_specialised_ms']:.4f} "
              f"| {r['step_general_ms']:.4f} | {100 * r['step_saving']:.1f} % |")
