"""Regenerate the benchmark table of RESULTS.md: ``python -m pipeline.bench.table [N ...]``.

Each row runs two fresh processes back to back (so peak memory is per run): ours at 1 thread together
with LAMMPS (``--vs-lammps``, one process, same scene; the best of bench's default three runs, ours and
LAMMPS alternating), then, where the scene is large enough for two threads, ``--speedup --threads 2`` (1
and 2 threads alternating in one process, SPEEDUP_REPEATS rounds; its final states compared bit for bit).
The speed-up divides the two times of the --speedup process (printed beside each other), not the first
column. Timings on a shared machine are noisy: compare the ratios within a row, each measured in one process.
Also times the engine's compilation from a cold numba cache (NUMBA_CACHE_DIR = an empty temporary folder).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

import numba

from pipeline.dem.simulation import MIN_PARTICLES_PER_THREAD

SIZES = (1000, 4000, 16000, 64000, 256000)
LAMMPS_MAX = 256000
SPEEDUP_REPEATS = 5


def steps_for(n: int) -> int:
    # at least 200 steps: a run call's fixed costs (backup copy and measures: ~50 ms at 256000 discs) stay ~1 %
    return int(max(200, min(2000, 1.6e7 / n)))


def bench(n: int, *options: str) -> dict:
    """One ``python -m pipeline bench --json`` process on n discs with ``options``; its JSON object."""
    cmd = [sys.executable, "-c", "import sys, argparse, pipeline.bench as b; p = argparse.ArgumentParser(); "
           "b.add_arguments(p); sys.exit(b.main(p.parse_args(sys.argv[1:])))",
           "--particles", str(n), "--steps", str(steps_for(n)), "--json", *options]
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
    print("| N | steps | ours 1 thread ms/step | ours 2 threads ms/step (1 thread in that process) | 2-thread speed-up | LAMMPS 1 proc ms/step "
          "| ours/LAMMPS | ns per particle-step (1 thr) | pairs | rebuilds | peak RSS MiB (1 thr) | engine arrays MiB |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for n in sizes:
        a = bench(n, *(["--vs-lammps"] if n <= LAMMPS_MAX else []))
        b = None
        # smaller scenes run serially whatever --threads says; a host with one numba thread has no second
        if n >= 2 * MIN_PARTICLES_PER_THREAD and numba.config.NUMBA_NUM_THREADS >= 2:
            b = bench(n, "--speedup", "--threads", "2", "--repeats", str(SPEEDUP_REPEATS))
            assert b["threads"] == 2, b
        rows.append((a, b))
        lm = a.get("lammps_ms_per_step")
        lms = "" if lm is None else f"{lm:.3f}"
        ratio = "" if lm is None else f"{a['ratio']:.2f}"
        two = "(serial) | " if b is None else (
            f"{b['ms_per_step']:.3f} ({b['serial_ms_per_step']:.3f}) | {b['speedup']:.2f} (median "
            f"{b['speedup_median']:.2f}{'' if b['identical_state'] else ', NOT bit-identical'})")
        print(f"| {n} | {a['steps']} | {a['ms_per_step']:.3f} | {two} | {lms} | {ratio} | "
              f"{a['ms_per_step'] * 1e6 / n:.0f} | {a['pairs']} | {a['neighbour_rebuilds']} | "
              f"{a['peak_rss_bytes'] / 2**20:.0f} | {a['engine_bytes'] / 2**20:.1f} |", flush=True)
    print(f"\ncold-cache compile + first 10 steps: {compile_time():.1f} s")
    print(json.dumps(rows), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main(tuple(int(x) for x in sys.argv[1:]) or SIZES))
