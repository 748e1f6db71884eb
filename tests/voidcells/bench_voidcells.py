"""Timing of extraction + gradients + slip for a 4000-disc snapshot (not a test).

Run:  python -m tests.voidcells.bench_voidcells
Builds a dense polydisperse periodic packing (~4000 discs) with a k-d tree relaxation,
then times extract_void_cells + velocity_gradients + slip_field (+ band_orientation
and slip_statistics separately).
"""
import time

import numpy as np

from pipeline.voidcells import (band_orientation, extract_void_cells, slip_field,
                                slip_statistics, velocity_gradients)

from ._packings import large_packing


def main():
    x, r, H, ci, cj, cs = large_packing(4000, seed=1, phi=0.9, iters=200, scale=1e-3)
    rng = np.random.default_rng(0)
    dH = np.diag([2e-4, -1e-3]) * H[0, 0]
    du = x @ (dH @ np.linalg.inv(H)).T + 1e-6 * rng.standard_normal(x.shape)
    print(f"N = {len(x)}, contacts = {len(ci)}")
    for rep in range(3):
        t0 = time.perf_counter()
        cells = extract_void_cells(x, r, H, ci, cj, cs)
        t1 = time.perf_counter()
        Lb = velocity_gradients(cells, x, H, du, dH)
        pp, pm = slip_field(Lb, dH @ np.linalg.inv(H))
        t2 = time.perf_counter()
        st = slip_statistics(pp, cells.area)
        ang = band_orientation(cells, pp)
        t3 = time.perf_counter()
        print(f"extract {t1 - t0:.3f} s, gradient+slip {t2 - t1:.3f} s, total {t2 - t0:.3f} s;"
              f" stats+band {t3 - t2:.3f} s")
    print({k: cells.invariants[k] for k in ("n_faces", "euler", "area_sum_rel_error",
                                            "crossings_resolved", "n_rattlers", "n_pendants")})
    print(st, ang)


if __name__ == "__main__":
    main()
