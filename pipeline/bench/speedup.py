"""``python -m pipeline bench --speedup --threads T``: T threads against one, in one process, alternating.

Two fresh processes on a shared machine see different loads on the other core, and that moved the same
engine's two-thread speed-up by 0.3 within half an hour (RESULTS.md run O), more than any engine change does.
So both thread counts run in one process: two Simulations of the bench scene (one with ``threads = 1``, one
with ``threads = T``) alternate segments of ``--steps`` steps, ``--repeats`` times, and each segment is timed
by the wall clock (the only clock that credits the second thread; the serial segment is timed by the same
clock, so time the process spends descheduled counts against both alike). The speed-up of a round is its
serial time over its T-thread time; printed are the best over the best (bench's convention: the run least
disturbed by the machine) and the median of the per-round ratios, and each thread count's slowest segment over its
fastest (a note says so above 1.25 x: the host's speed moved more than the engine could). Both Simulations run the same steps, so their final states are compared bit for bit:
the thread-count determinism claim, checked on the benchmark's own scene.

What each segment had of the machine is printed beside it (against.host_counters): the CPU seconds the process used
per second of wall clock (T for a T-thread segment that had its T cores all along; the threads wait for each other by
spinning, so a core taken away shows as less) and the share of the machine's CPU time the hypervisor stole (Linux's
/proc/stat; absent elsewhere). A slow T-thread segment with CPU use well below T or a steal share of several per
cent was short of a core, which no engine change can fix. Both are counted in clock ticks (1/100 s), so they mean
little for segments much shorter than a second (one tick is 2 % of a 0.25 s two-thread segment); and a one-thread
segment can use more than one core, while the other segment's threads spin on for a while after it.
"""
from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np

from .against import alternate, host_counters, same_state
from .run import bench_config, bench_simulation, build_scene, loading_control


def bench_speedup(args, log=lambda m: None) -> dict:
    import numba

    from pipeline.dem import Simulation
    from pipeline.dem.simulation import MIN_PARTICLES_PER_THREAD

    threads = int(args.threads)
    if threads < 2:
        raise ValueError(f"--speedup compares --threads T against one thread: give --threads 2 or more "
                         f"(got {threads})")
    n = int(args.particles)  # build_scene makes exactly this many discs
    if n < threads * MIN_PARTICLES_PER_THREAD:  # else the engine runs the T-thread Simulation on fewer threads
        smallest = 4000 * math.ceil(math.sqrt(threads * MIN_PARTICLES_PER_THREAD / 4000)) ** 2
        raise ValueError(f"--speedup --threads {threads}: {n} discs are too few (the engine gives each thread at "
                         f"least {MIN_PARTICLES_PER_THREAD} discs); give --particles {smallest} or more")
    if threads > numba.config.NUMBA_NUM_THREADS:
        raise ValueError(f"--threads {threads}: numba has only {numba.config.NUMBA_NUM_THREADS} threads here "
                         f"(NUMBA_NUM_THREADS); give at most that")
    cfg = bench_config(args)
    sc, how = build_scene(cfg, n, args.packing, sort=not args.no_sort, log=log)
    control = loading_control(cfg)
    sims = {}
    for label, t in (("serial", 1), ("parallel", threads)):
        sim = bench_simulation(Simulation, cfg, sc, argparse.Namespace(**{**vars(args), "threads": t}))
        log(f"[bench] warm-up ({label}, {t} thread(s))")
        sim.run(max(1, int(args.warmup)), control, record_every=max(1, int(args.warmup)))  # compiles
        sims[label] = sim
    used = sims["parallel"]._threads_used()
    samples = {label: [] for label in sims}
    moves0 = sims["parallel"].split_moves
    runs = alternate(sims, control, int(args.steps), int(args.repeats), time.perf_counter, probe=host_counters,
                     samples=samples)
    identical = same_state(sims["serial"], sims["parallel"])
    serial, parallel = np.array(runs["serial"]), np.array(runs["parallel"])
    machine = {}
    for label, ms in (("serial", serial), ("parallel", parallel)):
        wall = ms * int(args.steps) / 1e3  # s per segment
        d = np.array(samples[label], dtype=float).reshape(-1, 2)
        machine[label + "_cpu_use_runs"] = (d[:, 0] / wall).tolist()  # CPU s per wall s
        steal = d[:, 1] / (wall * (os.cpu_count() or 1))
        machine[label + "_steal_share_runs"] = [None if math.isnan(x) else x for x in steal.tolist()]  # None: unknown
    return dict(particles=sims["serial"].n_particles, steps=int(args.steps), repeats=int(args.repeats),
                threads=used, serial_threads=sims["serial"]._threads_used(), build=sims["parallel"].features().tag,
                serial_build=sims["serial"].features().tag, scene=how, clock="wall clock",
                serial_ms_per_step=float(serial.min()), ms_per_step=float(parallel.min()),
                serial_ms_per_step_runs=serial.tolist(), ms_per_step_runs=parallel.tolist(),
                speedup=float(serial.min() / parallel.min()),
                speedup_median=float(np.median(serial / parallel)), identical_state=bool(identical),
                split_moves=sims["parallel"].split_moves - moves0, timed_steps=int(args.steps) * int(args.repeats),
                serial_spread=float(serial.max() / serial.min()),
                parallel_spread=float(parallel.max() / parallel.min()),
                **machine)


#: a thread count's slowest segment over its fastest above which the host's speed, not the engine, sets the ratios
NOISY_SPREAD = 1.25


def print_speedup(res: dict) -> None:
    print(f"scene: {res['particles']} discs ({res['scene']}); {res['repeats']} alternating runs of "
          f"{res['steps']} steps each, {res['clock']}")
    for label, key in (("1 thread", "serial_ms_per_step"), (f"{res['threads']} threads", "ms_per_step")):
        print(f"{label:>10}: best {res[key]:.4f} ms/step, median {np.median(res[key + '_runs']):.4f}")
    for label, key in (("1 thread", "serial"), (f"{res['threads']} threads", "parallel")):
        use, steal = np.array(res[key + "_cpu_use_runs"]), res[key + "_steal_share_runs"]
        line = f"{label:>10}: CPU use {use.min():.2f} - {use.max():.2f} cores (median {np.median(use):.2f})"
        if None not in steal:  # known (Linux)
            steal = np.array(steal)
            line += f", host steal {100 * steal.min():.1f} - {100 * steal.max():.1f} % (median {100 * np.median(steal):.1f} %)"
        print(line)
    print(f"{res['threads']} threads: the split of the disc blocks among the threads moved {res['split_moves']} "
          f"times in {res['timed_steps']} steps (Simulation.balance_threads)")
    print(f"speed-up: {res['speedup']:.3f} best over best, {res['speedup_median']:.3f} median of the per-round "
          f"ratios")
    print(f"run-to-run spread (slowest segment over fastest): 1 thread {res['serial_spread']:.2f} x, "
          f"{res['threads']} threads {res['parallel_spread']:.2f} x")
    if max(res["serial_spread"], res["parallel_spread"]) > NOISY_SPREAD:
        print(f"note: the same steps' time moved by more than {NOISY_SPREAD:.2f} x between segments: the host's speed "
              f"changed during the run, and neither speed-up is resolved better than that (RESULTS.md runs U - X)")
    print("final states bit-identical: " + ("yes" if res["identical_state"] else "NO"))
