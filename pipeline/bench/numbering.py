"""``python -m pipeline bench --numbering``: discs numbered along a Morton curve against a random numbering.

A packing placed at random numbers its discs in placement order, which is random in space: a disc's contacts are
with discs anywhere in memory. The packing stage renumbers the gas along a Morton curve from
``packing.morton_numbering_min_particles`` discs on; this is the measurement behind that threshold. Two
Simulations of the bench scene, one numbered along the curve (``pipeline.dem.space.spatial_order``), one in a
seeded random order (what the placement gives), alternate segments of ``--steps`` steps, ``--repeats`` times, in
one process (CPU time of the thread on one thread, else the wall clock), with a third in the numbering the
scene comes with ("as packed": the packing stage's own, which is the curve's from the threshold on; tiles of it in
the tiled scenes). Printed: the best of each, each numbering's time over the Morton time (best over best) and the
median of the per-round ratios, and the neighbour rebuilds of each run (a rebuild in one run and not in another
moves a short round's ratio). The runs add each disc's forces in different orders, so their states are not compared
(they are the same scene, not the same bits).

``python -m pipeline.bench.numbering results/<config>/biaxial.nc`` asks whether a numbering set at the start of a
run stays local while the discs rearrange (locality_through_run): the contacts of every snapshot pair, numbered
along the curve of the run's first snapshot and along a fresh curve of their own snapshot.
"""
from __future__ import annotations

import sys
import time

import numpy as np

from .against import alternate
from .run import bench_config, bench_simulation, build_scene, loading_control, permute_scene

#: numbers along the curve within which a disc's contacts lie in a fresh numbering (locality_through_run)
NEAR_GAP = 64
#: the seed of the random numbering (any fixed seed: the measurement is of locality, not of one order)
RANDOM_SEED = 1


def bench_numbering(args, log=lambda m: None) -> dict:
    import numba

    from pipeline.dem import Simulation
    from pipeline.dem.space import spatial_order

    cfg = bench_config(args)
    numba.set_num_threads(int(args.threads))
    sc, how = build_scene(cfg, int(args.particles), args.packing, sort=False, log=log)
    n = len(sc["radii"])
    orders = {"morton": spatial_order(sc["positions"], sc["cell"]), "packed": np.arange(n),
              "random": np.random.default_rng(RANDOM_SEED).permutation(n)}
    control = loading_control(cfg)
    sims = {}
    for label, order in orders.items():
        sim = bench_simulation(Simulation, cfg, permute_scene(sc, order), args)
        log(f"[bench] warm-up ({label} numbering)")
        sim.run(max(1, int(args.warmup)), control, record_every=max(1, int(args.warmup)))  # compiles
        sims[label] = sim
    rebuilds0 = {label: sim.neighbour_rebuilds for label, sim in sims.items()}
    threads = sims["morton"]._threads_used()
    clock = time.thread_time if threads == 1 else time.perf_counter
    runs = {label: np.array(r) for label, r in alternate(sims, control, int(args.steps), int(args.repeats),
                                                         clock).items()}
    res = dict(particles=n, steps=int(args.steps), repeats=int(args.repeats), threads=threads, scene=how,
               clock="thread CPU time" if clock is time.thread_time else "wall clock",
               ms_per_step=float(runs["morton"].min()), ms_per_step_runs=runs["morton"].tolist(),
               neighbour_rebuilds=sims["morton"].neighbour_rebuilds - rebuilds0["morton"])
    for label in ("packed", "random"):
        res.update({f"{label}_ms_per_step": float(runs[label].min()), f"{label}_ms_per_step_runs": runs[label].tolist(),
                    f"{label}_neighbour_rebuilds": sims[label].neighbour_rebuilds - rebuilds0[label],
                    f"ratio_{label}": float(runs[label].min() / runs["morton"].min()),
                    f"ratio_{label}_median": float(np.median(runs[label] / runs["morton"]))})
    return res


def print_numbering(res: dict) -> None:
    print(f"scene: {res['particles']} discs ({res['scene']}); {res['repeats']} alternating runs of "
          f"{res['steps']} steps each, {res['threads']} thread(s), {res['clock']}")
    for label, key in (("Morton numbering", ""), ("as packed", "packed_"), ("random numbering", "random_")):
        print(f"{label:>17}: best {res[key + 'ms_per_step']:.4f} ms/step, median "
              f"{np.median(res[key + 'ms_per_step_runs']):.4f}, neighbour rebuilds {res[key + 'neighbour_rebuilds']}")
    for label in ("packed", "random"):
        print(f"{label} / Morton: {res[f'ratio_{label}']:.3f} best over best, {res[f'ratio_{label}_median']:.3f} "
              f"median of the per-round ratios")


def _numbers(reduced, cell):
    """number[p] of each disc along the Morton curve of its positions (reduced (N, 2), cell (2, 2))."""
    from pipeline.dem.space import spatial_order
    return np.argsort(spatial_order(reduced @ np.asarray(cell).T, cell))  # the inverse of the curve's order


def locality_through_run(biaxial) -> list[dict]:
    """How far apart in a Morton numbering the discs of each contact lie, along a biaxial run (the stage's
    artefact, an xarray Dataset): for each snapshot pair, the contacts of its first snapshot with the discs
    numbered along the curve of the run's first snapshot (a numbering kept through the run) and along the curve of
    that snapshot (a fresh one). Per pair: axial_strain, and for each numbering the median |number_i - number_j|
    and the shares of contacts farther apart than a pair block (contact.DISC_BLOCK discs: far) and than NEAR_GAP
    numbers (a scale of the discs' neighbourhood along the curve, whatever the size of the scene: near_gap)."""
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
            row[f"{label}_beyond_near_share"] = float(np.mean(gap > NEAR_GAP))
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
    if not rows:
        print(f"{a.biaxial}: no snapshot pairs", file=sys.stderr)
        return 1
    print("| axial strain | median gap: first snapshot's numbering / fresh | contacts farther than "
          f"{NEAR_GAP} numbers | farther than a block |")
    print("|---|---|---|---|")
    every = max(1, a.every)
    for r in rows[::every] + ([rows[-1]] if (len(rows) - 1) % every else []):
        print(f"| {r['axial_strain']:.3f} | {r['kept_median_gap']:.0f} / {r['fresh_median_gap']:.0f} | "
              f"{100 * r['kept_beyond_near_share']:.1f} / {100 * r['fresh_beyond_near_share']:.1f} % | "
              f"{100 * r['kept_far_share']:.1f} / {100 * r['fresh_far_share']:.1f} % |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
