"""Regenerate the benchmark table of RESULTS.md: ``python -m pipeline.bench.table [N ...]``.

Each row runs three fresh processes back to back (so peak memory is per run): ours at 1 thread together
with LAMMPS (``--vs-lammps``, one process, same scene), then ours at 2 threads. Each time is the best of
bench's default three runs (``--repeats``; ours and LAMMPS alternate). Timings on a shared machine are
noisy: compare the ratios within a row. Also times the engine's compilation from a cold
numba cache (NUMBA_CACHE_DIR = an empty temporary folder).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

SIZES = (1000, 4000, 16000, 64000, 256000)
LAMMPS_MAX = 256000


def steps_for(n: int) -> int:
    # at least 200 steps: a run call's fixed costs (backup copy and measures: ~50 ms at 256000 discs) stay ~1 %
    return int(max(200, min(2000, 1.6e7 / n)))


def bench(n: int, threads: int, lammps: bool) -> dict:
    cmd = [sys.executable, "-c", "import sys, argparse, pipeline.bench as b; p = argparse.ArgumentParser(); "
           "b.add_arguments(p); sys.exit(b.main(p.parse_args(sys.argv[1:])))",
           "--particles", str(n), "--steps", str(steps_for(n)), "--threads", str(threads), "--json"]
    if lammps:
        cmd.append("--vs-lammps")
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def compile_time() -> float:
    code = ("import time; t = time.perf_counter(); import numpy as np; "
            "from pipeline.bench.scene import hex_scene; from pipeline.dem import *; "
            "p, r, H = hex_scene(8); law = ContactLaw(kn=2.5e8, kt=6.25e7, friction=0.5, normal_damping=0.1); "
            "s = Simulation(p, r, H, density=2e3, thickness=1.0, law=law, dt=1e-6); "
            "s.run(10, CellControl(mode=('stress', 'strain'), strain_rate=(0, 1.0), target_stress=(1e6, 0)), "
            "record_every=10); s.measure(); print(time.perf_counter() - t)")
    with tempfile.TemporaryDirectory() as d:
        env = dict(os.environ, NUMBA_CACHE_DIR=d)
        return float(subprocess.run([sys.executable, "-c", code], env=env, check=True, capture_output=True,
                                    text=True).stdout.split()[-1])


def main(sizes=SIZES) -> int:
    rows = []
    print("| N | steps | ours 1 thread ms/step | ours 2 threads ms/step | 2-thread speed-up | LAMMPS 1 proc ms/step "
          "| ours/LAMMPS | ns per particle-step (1 thr) | pairs | rebuilds | peak RSS MiB (1 thr) | engine arrays MiB |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for n in sizes:
        a = bench(n, 1, n <= LAMMPS_MAX)
        b = bench(n, 2, False)
        rows.append((a, b))
        lm = a.get("lammps_ms_per_step")
        lms = "" if lm is None else f"{lm:.3f}"
        ratio = "" if lm is None else f"{a['ratio']:.2f}"
        print(f"| {n} | {a['steps']} | {a['ms_per_step']:.3f} | {b['ms_per_step']:.3f} | "
              f"{a['ms_per_step'] / b['ms_per_step']:.2f} | {lms} | {ratio} | {a['ms_per_step'] * 1e6 / n:.0f} | {a['pairs']} | "
              f"{a['neighbour_rebuilds']} | {a['peak_rss_bytes'] / 2**20:.0f} | {a['engine_bytes'] / 2**20:.1f} |",
              flush=True)
    print(f"\ncold-cache compile + first 10 steps: {compile_time():.1f} s")
    print(json.dumps(rows), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main(tuple(int(x) for x in sys.argv[1:]) or SIZES))
