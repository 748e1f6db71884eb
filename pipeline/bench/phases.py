"""``python -m pipeline bench --phases``: where a step's time goes, at every size of ``--sizes``, one thread.

A profile that needs no hardware counters (the shared machines this runs on expose none). Each phase of the
step is the scene's own compiled kernel, the one integrate._run_block calls, called alone on the bench scene:

* drift: ``drift`` (s += H^-1 v dt, the wraps and the speed bound), over every disc;
* skin measure: ``max_displacement2_chunks``, the displacement since the last rebuild (the step runs it only
  when the speed bound cannot settle the skin test: a few steps in a thousand on the bench scene);
* forces and kick: ``forces_kick``, the contact law of every listed pair, the sums and the kick.

They are called with dt = 0, so that a call moves nothing: every position, velocity, spring and counter comes
out bit for bit as it went in, while every call does a step's work on a step's data (the law has no branches, so
dt = 0 takes the same path; the drift then wraps no disc, which a step does for a few). Only the forces, torques
and the contact moment come out otherwise (the dashpots now see the velocities of the last kick, half a step on),
and the next step's cell control reads that moment: it is put back (with the forces and torques) before the whole
step (Simulation.run, ``--steps`` steps in one call) runs in the same round and advances the run as if nothing had
been timed (tests/bench/test_phases.py). Each phase runs ``--steps`` times in one compiled loop that calls its
kernel as integrate._run_block does, switches frozen the same way, so numba runs the step loop's own machine code
for it and no call goes through Python (the test checks that no other specialisation is compiled).
The serial build only (``--threads`` 1). Per size and phase: the best and median ns per disc over ``--repeats``
rounds, thread CPU time. The step's time beside the sum of the phases that every step runs (drift, forces and kick)
shows what the step does besides: the cell control and the skin test, the neighbour rebuilds and the skin
measures when they fall due, and each Simulation.run call's own work (the backup of the state, the energy check,
the measures at its end), which weighs most at small N and few steps per call. Sizes alternate within a round, as
in --scaling.
"""
from __future__ import annotations

import time

import numpy as np

from .run import bench_config, bench_simulation, build_scene, loading_control

PHASES = ("drift", "skin measure", "forces and kick")
EVERY_STEP = ("drift", "forces and kick")  # the phases every step runs (their sum is set beside the step)


def _phase_loop(which, reps, dt, s, img, v, w, r, inv_m, inv_I, F, tq, Hm, Hdot, M, pi, pj, pS, spring, meta,
                csr_start, csr_ent, s_ref, img_ref, fpair, tcp, delta, fn, inc, cdamp, law, has_friction, track,
                overlap_frac, jump_frac, energy, part, first_bad, scr, cdl, ccode, cidx, cvel, vmax, cmax, none_i,
                none_f, bounds):
    """Kernel source, compiled per build with the build's globals (phase_calls): phase ``which`` (0 drift, 1 skin
    measure, 2 forces and kick) ``reps`` times, called as integrate._run_block calls it, its switches frozen the
    same way, so that numba picks the very machine code the step loop runs (and no call goes through Python).
    Returns the last nonzero code of the force pass, or 0."""
    if not SWITCHES:
        has_friction = FRICTION
        track = ENERGY
    store = reps < 0  # a run-time bool, as the step loop's (False: the outputs of 99 steps in 100)
    code = 0
    for _ in range(reps):
        if which == 0:
            drift(s, img, v, Hm, dt, cvel, vmax, csr_start, csr_ent, pS, bounds)
        elif which == 1:
            max_displacement2_chunks(s, img, Hm, s_ref, img_ref, cmax)
        else:
            c, where = forces_kick(meta[0], pi, pj, pS, s, v, w, r, inv_m, inv_I, Hm, Hdot, spring, fpair, tcp,
                                   delta, fn, inc, cdamp, csr_start, csr_ent, F, tq, M, law, dt, overlap_frac,
                                   has_friction, track, jump_frac, energy, part, first_bad, scr, cdl, ccode, cidx,
                                   store, none_i, none_i, none_i, none_i, none_f, bounds, none_i)
            if c != 0:
                code = c
    return code


def phase_calls(sim):
    """name -> f(reps): that phase's compiled kernel run reps times on sim's state with dt = 0, from compiled code
    (PHASES order). Scratch arrays are allocated here with the shapes integrate._run_block gives them; call again
    after the run reallocates its arrays (a list growth)."""
    from pipeline.dem import contact, integrate, simulation
    k = sim.kernels()
    if k.features.parallel:
        raise ValueError("--phases times the serial build (one thread): drop --threads")
    g = k.run_block.py_func.__globals__  # the build's kernels and flags, as the step loop sees them
    loop = _compiled_loop(k.features, g)
    nl = sim._nl
    pi, pj, pS, spring, meta, csr_start, csr_ent, s_ref, img_ref = nl.arrays()[:9]
    n = sim.n_particles
    n_blocks = -(-n // contact.DISC_BLOCK)
    n_chunks = -(-n // integrate.PARTICLE_CHUNK)
    law = sim._law_arr
    args = (0.0, sim._s, sim._img, sim._v, sim._w, sim._r, sim._inv_m, sim._inv_I, sim._F, sim._tq, sim._H,
            sim._Hdot, sim._M, pi, pj, pS, spring, meta, csr_start, csr_ent, s_ref, img_ref, sim._fpair, sim._tcp,
            sim._delta, sim._fn, sim._inc, sim._cdamp, law, bool(law[integrate.L_MU] > 0.0), bool(sim.track_energy),
            simulation._OVERLAP_FRACTION, simulation._JUMP_FRACTION, sim._energy,
            np.empty((n_blocks, contact.N_PART)), np.empty(n_blocks, np.int64), sim._pair_scratch,
            np.empty(n_blocks), np.empty(n_blocks, np.int64), np.empty(n_blocks, np.int64),
            np.empty((n_chunks, 3), np.int64), np.empty(2), np.empty(n_chunks),
            np.empty(0, np.int64), np.empty((0, 3)),  # these two: the parallel build's partition, not read
            np.array([0, n_blocks], np.int64))  # the one set's blocks

    def call(which):
        def f(reps):
            code = loop(which, reps, *args)
            if code != contact.OK:
                raise RuntimeError(f"--phases: the force pass stopped (code {code}) on the bench scene")
        return f

    return {p: call(i) for i, p in enumerate(PHASES)}


_LOOPS = {}


def _compiled_loop(features, build_globals):
    """_phase_loop compiled against one build's globals (once per build and process; kept off numba's disk
    cache, which would file every build's copy under this file's one name)."""
    if features not in _LOOPS:
        import types

        from numba import njit
        src = _phase_loop
        f = types.FunctionType(src.__code__, build_globals, src.__name__, src.__defaults__, src.__closure__)
        _LOOPS[features] = njit(cache=False, error_model="numpy")(f)
    return _LOOPS[features]


def time_phases(sims: dict, control, steps: int, repeats: int, clock=time.thread_time) -> dict:
    """``repeats`` rounds; in each, every size of ``sims`` (N -> Simulation) runs each phase ``steps`` times (one
    compiled call), then ``steps`` steps of the run. Returns N -> {phase or "step": [ns per disc of each round]}.
    Each phase is called once before the rounds (its first call may compile the loop that calls it)."""
    runs = {n: {p: [] for p in PHASES + ("step",)} for n in sims}
    for rnd in range(-1, int(repeats)):
        for n, sim in sims.items():
            calls = phase_calls(sim)  # afresh: a run may have grown the list and moved its arrays
            kept = [a.copy() for a in (sim._M, sim._F, sim._tq)]  # the force pass's outputs (the run reads M)
            for p in PHASES:
                t0 = clock()
                calls[p](1 if rnd < 0 else steps)
                if rnd >= 0:
                    runs[n][p].append((clock() - t0) / steps / sim.n_particles * 1e9)
            for a, b in zip((sim._M, sim._F, sim._tq), kept):
                a[...] = b
            if rnd < 0:
                continue
            t0 = clock()
            sim.run(steps, control, record_every=steps)
            runs[n]["step"].append((clock() - t0) / steps / sim.n_particles * 1e9)
    return runs


def bench_phases(args, log=lambda m: None) -> dict:
    import numba

    from pipeline.dem import Simulation

    from .scaling import parse_sizes
    sizes = parse_sizes(args.sizes)  # --threads other than 1: refused by run.main, and by phase_calls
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
