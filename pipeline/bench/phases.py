"""``python -m pipeline bench --phases``: where a step's time goes, at every size of ``--sizes``, one thread.

A profile that needs no hardware counters (the shared machines this runs on expose none). Each phase of the
step is the scene's own compiled kernel, the one integrate._run_block calls, called alone on the bench scene:

* drift: ``drift`` (s += H^-1 v dt, the wraps and the speed bound), over every disc;
* skin measure: ``max_displacement2_chunks``, the displacement since the last rebuild (the step runs it only
  when the speed bound cannot settle the skin test: a few steps in a thousand on the bench scene);
* forces and kick: ``forces_kick``, the contact law of every listed pair, the sums and the kick.

They are called with dt = 0, so that a call moves nothing: every position, velocity, spring and counter comes
out bit for bit as it went in, while every call does a step's work on a step's data (the law has no branches, so
dt = 0 takes the same path). Only the forces, torques and the contact moment come out otherwise (the dashpots
now see the velocities of the last kick, half a step on), and the next step's cell control reads that moment:
those three are put back before the whole step (Simulation.run, ``--steps`` steps in one call) runs in the same
round and advances the run as if nothing had been timed (tests/bench/test_phases.py).
The serial build only (``--threads`` 1). Per size and phase: the best and median ns per disc over ``--repeats``
rounds of ``--steps`` calls, thread CPU time; the step's time beside the sum of the phases that every step runs
(drift, forces and kick) shows what the step does besides (the cell control, the skin test, the block call). Sizes alternate within a round, as in --scaling.
"""
from __future__ import annotations

import time

import numpy as np

from .run import bench_config, bench_simulation, build_scene, loading_control

PHASES = ("drift", "skin measure", "forces and kick")
EVERY_STEP = ("drift", "forces and kick")  # the phases every step runs (their sum is set beside the step)


def phase_calls(sim):
    """name -> a no-argument callable running that phase's compiled kernel once on sim's state with dt = 0
    (PHASES order). Scratch arrays are allocated here with the shapes integrate._run_block gives them."""
    from pipeline.dem import contact, integrate, simulation
    k = sim.kernels()
    if k.features.parallel:
        raise ValueError("--phases times the serial build (one thread): drop --threads")
    g = k.run_block.py_func.__globals__  # the build's kernels, as the step loop calls them
    drift, measure, forces_kick = g["drift"], g["max_displacement2_chunks"], g["forces_kick"]
    nl = sim._nl
    pi, pj, pS, spring, meta, csr_start, csr_ent, s_ref, img_ref = nl.arrays()[:9]
    n = sim.n_particles
    n_blocks = -(-n // contact.DISC_BLOCK)
    n_chunks = -(-n // integrate.PARTICLE_CHUNK)
    cvel, vmax, cmax = np.empty((n_chunks, 3), np.int64), np.empty(2), np.empty(n_chunks)
    part, first_bad = np.empty((n_blocks, contact.N_PART)), np.empty(n_blocks, np.int64)
    cdl, ccode, cidx = np.empty(n_blocks), np.empty(n_blocks, np.int64), np.empty(n_blocks, np.int64)
    none_i, none_f = np.empty(0, np.int64), np.empty((0, 3))  # the parallel build's partition: not read here
    law = sim._law_arr
    has_friction, track = bool(law[integrate.L_MU] > 0.0), bool(sim.track_energy)

    def forces_and_kick():
        code, where = forces_kick(
            meta[0], pi, pj, pS, sim._s, sim._v, sim._w, sim._r, sim._inv_m, sim._inv_I, sim._H, sim._Hdot, spring,
            sim._fpair, sim._tcp, sim._delta, sim._fn, sim._inc, sim._cdamp, csr_start, csr_ent, sim._F, sim._tq,
            sim._M, law, 0.0, simulation._OVERLAP_FRACTION, has_friction, track, simulation._JUMP_FRACTION,
            sim._energy, part, first_bad, sim._pair_scratch, cdl, ccode, cidx, False, none_i, none_i, none_i, none_i,
            none_f)
        if code != contact.OK:
            raise RuntimeError(f"--phases: the force pass stopped (code {code} at {where}) on the bench scene")

    return {"drift": lambda: drift(sim._s, sim._img, sim._v, sim._H, 0.0, cvel, vmax, csr_start, csr_ent, pS),
            "skin measure": lambda: measure(sim._s, sim._img, sim._H, s_ref, img_ref, cmax),
            "forces and kick": forces_and_kick}


def time_phases(sims: dict, control, steps: int, repeats: int, clock=time.thread_time) -> dict:
    """``repeats`` rounds; in each, every size of ``sims`` (N -> Simulation) runs each phase ``steps`` times, then
    ``steps`` steps of the run. Returns N -> {phase or "step": [ns per disc of each round]}."""
    calls = {n: phase_calls(sim) for n, sim in sims.items()}
    runs = {n: {p: [] for p in PHASES + ("step",)} for n in sims}
    for _ in range(int(repeats)):
        for n, sim in sims.items():
            kept = [a.copy() for a in (sim._M, sim._F, sim._tq)]  # the force pass's outputs, which the run reads
            for p in PHASES:
                f = calls[n][p]
                t0 = clock()
                for _ in range(steps):
                    f()
                runs[n][p].append((clock() - t0) / steps / sim.n_particles * 1e9)
            for a, b in zip((sim._M, sim._F, sim._tq), kept):
                a[...] = b
            t0 = clock()
            sim.run(steps, control, record_every=steps)
            runs[n]["step"].append((clock() - t0) / steps / sim.n_particles * 1e9)
    return runs


def bench_phases(args, log=lambda m: None) -> dict:
    import numba

    from pipeline.dem import Simulation

    from .scaling import parse_sizes
    if int(args.threads) != 1:
        raise ValueError("--phases times the serial build (one thread): drop --threads")
    sizes = parse_sizes(args.sizes)
    cfg = bench_config(args)
    numba.set_num_threads(1)
    control = loading_control(cfg)
    sims, how = {}, {}
    for n in sizes:
        sc, how[n] = build_scene(cfg, n, args.packing, sort=not args.no_sort, log=log)
        sims[n] = bench_simulation(Simulation, cfg, sc, args)
        log(f"[bench] {n} discs: warm-up")
        sims[n].run(max(1, int(args.warmup)), control, record_every=max(1, int(args.warmup)))  # compiles
    log(f"[bench] {args.repeats} rounds of {args.steps} calls of each phase and {args.steps} steps at each size")
    runs = time_phases(sims, control, int(args.steps), int(args.repeats))
    rows = []
    for n, r in runs.items():
        row = dict(particles=int(n), build=sims[n].features().tag, scene=how[n])
        for p, xs in r.items():
            row[p] = dict(best=float(min(xs)), median=float(np.median(xs)), runs=[float(x) for x in xs])
        row["every_step_best_sum"] = float(sum(row[p]["best"] for p in EVERY_STEP))
        rows.append(row)
    return dict(sizes=rows, steps=int(args.steps), repeats=int(args.repeats), threads=1, clock="thread CPU time",
                track_energy=not args.no_energy, phases=list(PHASES))


def print_phases(res: dict) -> None:
    print(f"{res['repeats']} rounds of {res['steps']} calls of each phase (dt = 0: nothing moves) and "
          f"{res['steps']} steps, one process, 1 thread, {res['clock']}; ns per disc, best (median)")
    head = "| N | " + " | ".join(res["phases"]) + " | drift + forces and kick | whole step |"
    print(head)
    print("|" + "---|" * head.count(" |"))
    for r in res["sizes"]:
        cells = [f"{r[p]['best']:.1f} ({r[p]['median']:.1f})" for p in res["phases"]]
        print(f"| {r['particles']} | " + " | ".join(cells) + f" | {r['every_step_best_sum']:.1f} | "
              f"{r['step']['best']:.1f} ({r['step']['median']:.1f}) |")
    print("the skin measure runs only on the steps where the speed bound cannot settle the skin test "
          "(displacement measures: bench --json)")
