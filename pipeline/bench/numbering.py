"""``python -m pipeline bench --numbering``: discs numbered along a Morton curve against a random numbering.

A packing placed at random numbers its discs in placement order, which is random in space: a disc's contacts are
with discs anywhere in memory. The packing stage renumbers the gas along a Morton curve from
``packing.morton_numbering_min_particles`` discs on; this is the measurement behind that threshold. Two
Simulations of the bench scene, one numbered along the curve (``pipeline.dem.space.spatial_order``), one in a
seeded random order (what the placement gives), alternate segments of ``--steps`` steps, ``--repeats`` times, in
one process (CPU time of the thread on one thread, else the wall clock). Printed: the best of each, the random
over the Morton time (best over best) and the median of the per-round ratios. The two runs add each disc's forces
in different orders, so their states are not compared (they are the same scene, not the same bits).
"""
from __future__ import annotations

import time

import numpy as np

from .against import alternate
from .run import bench_config, bench_simulation, build_scene, loading_control, permute_scene

#: the seed of the random numbering (any fixed seed: the measurement is of locality, not of one order)
RANDOM_SEED = 1


def bench_numbering(args, log=lambda m: None) -> dict:
    import numba

    from pipeline.dem import Simulation
    from pipeline.dem.space import spatial_order

    if args.no_sort:
        raise ValueError("--numbering sets the numbering itself (Morton against random): drop --no-sort")
    cfg = bench_config(args)
    numba.set_num_threads(int(args.threads))
    sc, how = build_scene(cfg, int(args.particles), args.packing, sort=False, log=log)
    n = len(sc["radii"])
    orders = {"morton": spatial_order(sc["positions"], sc["cell"]),
              "random": np.random.default_rng(RANDOM_SEED).permutation(n)}
    control = loading_control(cfg)
    sims = {}
    for label, order in orders.items():
        sim = bench_simulation(Simulation, cfg, permute_scene(sc, order), args)
        log(f"[bench] warm-up ({label} numbering)")
        sim.run(max(1, int(args.warmup)), control, record_every=max(1, int(args.warmup)))  # compiles
        sims[label] = sim
    clock = time.thread_time if int(args.threads) == 1 else time.perf_counter
    runs = alternate(sims, control, int(args.steps), int(args.repeats), clock)
    morton, rand = np.array(runs["morton"]), np.array(runs["random"])
    return dict(particles=n, steps=int(args.steps), repeats=int(args.repeats), threads=int(args.threads),
                scene=how, clock="thread CPU time" if clock is time.thread_time else "wall clock",
                steps_run=[int(s.step) for s in sims.values()],
                ms_per_step=float(morton.min()), random_ms_per_step=float(rand.min()),
                ms_per_step_runs=morton.tolist(), random_ms_per_step_runs=rand.tolist(),
                ratio_random=float(rand.min() / morton.min()),
                ratio_random_median=float(np.median(rand / morton)))


def print_numbering(res: dict) -> None:
    print(f"scene: {res['particles']} discs ({res['scene']}); {res['repeats']} alternating runs of "
          f"{res['steps']} steps each, {res['threads']} thread(s), {res['clock']}")
    for label, key in (("Morton numbering", "ms_per_step"), ("random numbering", "random_ms_per_step")):
        print(f"{label:>17}: best {res[key]:.4f} ms/step, median {np.median(res[key + '_runs']):.4f}")
    print(f"random / Morton: {res['ratio_random']:.3f} best over best, {res['ratio_random_median']:.3f} median of "
          f"the per-round ratios")
