"""``python -m pipeline bench --scaling``: the cost per particle-step across N, every size in one process.

The bench scene (run.py) is built at every size of ``--sizes`` and each gets a Simulation, warmed up with
``--warmup`` steps (compilation excluded). Then the sizes take turns: ``--repeats`` rounds, in each of which
every size runs ``--steps`` steps in one engine call. All sizes run the same number of steps per call, so a
call's fixed costs (the backup of the state and the measures at its end, each a few steps' worth of memory
traffic) weigh the same at every N; a smaller call at the larger sizes would bias the comparison against them.
On one thread a call is timed by the CPU time of the thread (time the process spends descheduled does not
count); with more threads, by the wall clock. Alternating the sizes in one process lets every size see the
same machine load, which on a shared machine moves single figures by more than the sizes differ.

Printed per size: the listed pairs per disc and the neighbour rebuilds per 1000 steps (the work per disc, which
an O(N) step keeps constant), the best and the median ns per particle-step, and the best as a multiple of
the smallest best. The spread (largest best / smallest best) is the issue's "linear in N" figure.

``--vs-lammps`` adds a LAMMPS run of the same scene at every size in every round (one process, as the plain
bench runs it): a code whose work per disc does not change with N either, on the same memory hierarchy.
"""
from __future__ import annotations

import time

import numpy as np

from .run import bench_config, bench_simulation, build_scene, engine_bytes, loading_control

DEFAULT_SIZES = "1000,4000,16000,64000,256000"


def parse_sizes(text: str) -> list[int]:
    """--sizes: comma-separated disc counts (each at least 2, no repeats), in the order given."""
    try:
        sizes = [int(s) for s in str(text).split(",") if s.strip()]
    except ValueError:
        raise ValueError(f"--sizes must be a comma-separated list of disc counts, e.g. {DEFAULT_SIZES} "
                         f"(got {text!r})") from None
    if not sizes:
        raise ValueError(f"--sizes names no size; give disc counts, e.g. {DEFAULT_SIZES}")
    small = [n for n in sizes if n < 2]
    if small:
        raise ValueError(f"--sizes: every size needs at least 2 discs (got {small[0]})")
    if len(set(sizes)) != len(sizes):
        raise ValueError(f"--sizes names a size twice ({text!r}); give each once")
    return sizes


def time_rounds(sims: dict, control, steps: int, repeats: int, clock, lammps=None) -> dict:
    """``repeats`` rounds; in each, every Simulation of ``sims`` (N -> Simulation) runs ``steps`` steps in one
    call, timed by ``clock`` (s) and by the wall clock, and then ``lammps(N)`` (ms per step by LAMMPS's own wall
    clock, if given) runs. Returns N -> dict(ours=[ns per particle-step per round, by clock], wall=[the same by
    the wall clock], lammps=[...])."""
    runs = {n: dict(ours=[], wall=[], lammps=[]) for n in sims}
    for _ in range(int(repeats)):
        for n, sim in sims.items():
            w0, t0 = time.perf_counter(), clock()
            sim.run(steps, control, record_every=steps)
            t1, w1 = clock(), time.perf_counter()
            runs[n]["ours"].append((t1 - t0) / steps / sim.n_particles * 1e9)
            runs[n]["wall"].append((w1 - w0) / steps / sim.n_particles * 1e9)
            if lammps is not None:
                runs[n]["lammps"].append(lammps(n) * 1e6 / sim.n_particles)
    return runs


def summarise(runs: dict, work: dict) -> dict:
    """The table from time_rounds' ``runs`` and ``work`` (N -> dict(pairs_per_disc, rebuilds_per_1000_steps,
    engine_bytes_per_disc)): per size the best and median ns per particle-step and the best over the smallest
    best; the spreads (largest / smallest) of the bests and of the medians, ours and LAMMPS's. The ratio to
    LAMMPS compares wall clocks (LAMMPS reports its loop's wall time), best against best."""
    rows = []
    best = {n: float(min(r["ours"])) for n, r in runs.items()}
    low = min(best.values())
    lam = {n: float(min(r["lammps"])) for n, r in runs.items() if r["lammps"]}
    lam_low = min(lam.values()) if lam else None
    for n, r in runs.items():
        row = dict(particles=int(n), ns_per_particle_step=best[n],
                   ns_per_particle_step_median=float(np.median(r["ours"])), of_smallest=best[n] / low, runs=[float(x) for x in r["ours"]],
                   wall_runs=[float(x) for x in r["wall"]], **work[n])
        if n in lam:
            row.update(lammps_ns_per_particle_step=lam[n], lammps_of_smallest=lam[n] / lam_low,
                       lammps_runs=[float(x) for x in r["lammps"]], ratio=float(min(r["wall"])) / lam[n])
        rows.append(row)
    med = [row["ns_per_particle_step_median"] for row in rows]
    res = dict(sizes=rows, spread=max(best.values()) / low, spread_median=max(med) / min(med))
    if lam:
        res["lammps_spread"] = max(lam.values()) / lam_low
    return res


def bench_scaling(args, log=lambda m: None) -> dict:
    import numba

    from pipeline.dem import Simulation

    sizes = parse_sizes(args.sizes)  # before any work: a bad list fails here
    cfg = bench_config(args)
    numba.set_num_threads(int(args.threads))
    control = loading_control(cfg)
    sims, scenes, how = {}, {}, {}
    for n in sizes:  # build_scene gives exactly n discs
        scenes[n], how[n] = build_scene(cfg, n, args.packing, sort=not args.no_sort, log=log)
        sims[n] = bench_simulation(Simulation, cfg, scenes[n], args)
        log(f"[bench] {n} discs: warm-up")
        sims[n].run(max(1, int(args.warmup)), control, record_every=max(1, int(args.warmup)))  # compiles
    rb0 = {n: sim.neighbour_rebuilds for n, sim in sims.items()}
    lammps = None
    if args.vs_lammps:
        from stages.biaxial import loading_schedule

        from .run import _lammps
        sched = loading_schedule(cfg)
        lammps = (lambda n: float(_lammps(cfg, scenes[n], sched, args)["lammps_ms_per_step"]))
    clock = time.thread_time if int(args.threads) == 1 else time.perf_counter
    log(f"[bench] {args.repeats} rounds of {args.steps} steps at each of {len(sims)} sizes")
    runs = time_rounds(sims, control, int(args.steps), int(args.repeats), clock, lammps)
    total = int(args.steps) * int(args.repeats)
    work = {n: dict(pairs_per_disc=sim.listed_pairs / sim.n_particles,
                    rebuilds_per_1000_steps=(sim.neighbour_rebuilds - rb0[n]) * 1000.0 / total,
                    engine_bytes_per_disc=engine_bytes(sim) / sim.n_particles, scene=how[n])
            for n, sim in sims.items()}
    res = summarise(runs, work)
    res.update(steps=int(args.steps), repeats=int(args.repeats), threads=int(args.threads),
               clock="thread CPU time" if clock is time.thread_time else "wall clock",
               track_energy=not args.no_energy)
    return res


def print_scaling(res: dict) -> None:
    lam = "lammps_spread" in res
    print(f"{res['repeats']} rounds of {res['steps']} steps at every size, one process, {res['threads']} thread(s), "
          f"{res['clock']}" + ("" if res["track_energy"] else ", no energy counters"))
    head = ("| N | pairs per disc | rebuilds per 1000 steps | engine bytes per disc | best ns per particle-step "
            "| median | x smallest |")
    if lam:
        head += " LAMMPS ns per particle-step | x smallest | ours / LAMMPS (wall clocks) |"
    print(head)
    print("|" + "---|" * head.count(" |"))
    for r in res["sizes"]:
        line = (f"| {r['particles']} | {r['pairs_per_disc']:.3f} | {r['rebuilds_per_1000_steps']:.2f} | "
                f"{r['engine_bytes_per_disc']:.0f} | {r['ns_per_particle_step']:.1f} | "
                f"{r['ns_per_particle_step_median']:.1f} | {r['of_smallest']:.2f} |")
        if lam:
            line += f" {r['lammps_ns_per_particle_step']:.1f} | {r['lammps_of_smallest']:.2f} | {r['ratio']:.3f} |"
        print(line)
    print(f"spread (largest / smallest ns per particle-step): {res['spread']:.2f} best, {res['spread_median']:.2f} "
          f"medians" + (f"; LAMMPS {res['lammps_spread']:.2f}" if lam else ""))
