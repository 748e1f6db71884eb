"""``python -m pipeline bench --numbering``: discs numbered along a Morton curve against a random numbering.

A packing placed at random numbers its discs in placement order, which is random in space: a disc's contacts are
with discs anywhere in memory. The packing stage renumbers the gas along a Morton curve from
``packing.morton_numbering_min_particles`` discs on; this is the measurement behind that threshold. Two
Simulations of the bench scene, one numbered along the curve (``pipeline.dem.space.spatial_order``), one in a
seeded random order (what the placement gives), alternate segments of ``--steps`` steps, ``--repeats`` times, in
one process (CPU time of the thread on one thread, else the wall clock). Printed: the best of each, the random
over the Morton time (best over best) and the median of the per-round ratios. The two runs add each disc's forces
in different orders, so their states are not compared (they are the same scene, not the same bits).

``python -m pipeline.bench.numbering results/<config>/biaxial.nc`` asks whether a numbering set at the start of a
run stays local while the discs rearrange (locality_through_run): the contacts of every snapshot pair, numbered
along the curve of the run's first snapshot and along a fresh curve of their own snapshot.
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


def _numbers(reduced, cell):
    """number[p] of each disc along the Morton curve of its positions (reduced (N, 2), cell (2, 2))."""
    from pipeline.dem.space import spatial_order
    order = spatial_order(reduced @ np.asarray(cell).T, cell)
    number = np.empty(len(order), np.int64)
    number[order] = np.arange(len(order))
    return number


def locality_through_run(biaxial) -> list[dict]:
    """How far apart in a Morton numbering the discs of each contact lie, along a biaxial run (the stage's
    artefact, an xarray Dataset): for each snapshot pair, the contacts of its first snapshot with the discs
    numbered along the curve of the run's first snapshot (a numbering kept through the run) and along the curve of
    that snapshot (a fresh one). Per pair: axial_strain, and for each numbering the median |number_i - number_j|
    and the share of contacts farther apart than a pair block (contact.DISC_BLOCK discs)."""
    from pipeline.dem.contact import DISC_BLOCK
    reduced, cell = biaxial["snapshot_reduced"].values, biaxial["snapshot_cell"].values
    kept = _numbers(reduced[0], cell[0])
    offsets = biaxial["pair_contact_offset"].values
    rows = []
    for pair, k in enumerate(biaxial["pair_first"].values):
        i, j = (biaxial[v].values[offsets[pair]:offsets[pair + 1]] for v in ("contact_i", "contact_j"))
        row = dict(snapshot=int(k), axial_strain=float(biaxial["snapshot_axial_strain"].values[k]))
        for label, number in (("kept", kept), ("fresh", _numbers(reduced[k], cell[k]))):
            gap = np.abs(number[i] - number[j])
            row[f"{label}_median_gap"] = float(np.median(gap))
            row[f"{label}_far_share"] = float(np.mean(gap > DISC_BLOCK))
        rows.append(row)
    return rows


def main(argv=None) -> int:
    """``python -m pipeline.bench.numbering results/<config>/biaxial.nc``: locality_through_run as a table."""
    import argparse

    import xarray as xr
    p = argparse.ArgumentParser(prog="python -m pipeline.bench.numbering", description=main.__doc__)
    p.add_argument("biaxial", help="a biaxial stage artefact (biaxial.nc)")
    p.add_argument("--every", type=int, default=8, help="print every k-th snapshot pair (8), and the last")
    a = p.parse_args(argv)
    with xr.open_dataset(a.biaxial) as ds:
        rows = locality_through_run(ds.load())
    print("| axial strain | median gap, numbering of the first snapshot | fresh | contacts farther than a block, "
          "first snapshot's numbering | fresh |")
    print("|---|---|---|---|---|")
    for r in rows[::max(1, a.every)] + ([rows[-1]] if (len(rows) - 1) % max(1, a.every) else []):
        print(f"| {r['axial_strain']:.3f} | {r['kept_median_gap']:.0f} | {r['fresh_median_gap']:.0f} | "
              f"{100 * r['kept_far_share']:.1f} % | {100 * r['fresh_far_share']:.1f} % |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
