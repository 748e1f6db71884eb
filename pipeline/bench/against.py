"""``python -m pipeline bench --against REV``: this engine against the engine of a git revision, in one process.

Separate processes on a shared machine differ by more than an engine change does (one build measured 0.149 -
0.268 ms a step at 4000 discs within an hour), so a before/after comparison runs both engines in one process:
the revision's ``pipeline/dem`` (its files as ``git show`` gives them; the engine imports nothing outside
itself) is written under a package of its own in the bench cache (``~/.cache/dem-bench/engines/<commit>/``, so
numba's compiled kernels for it are kept between runs), both engines build a Simulation of the bench scene,
and they alternate segments of ``--steps`` steps, ``--repeats`` times. On one thread each segment is timed by
the CPU time of the thread (time the process spends descheduled does not count); with more threads, by the
wall clock. Both Simulations run the same steps, so their final states are compared too: an engine change
that claims bit-identical results can be checked with the same command.
"""
from __future__ import annotations

import importlib
import math
import os
import subprocess
import sys
import time

import numpy as np

from .run import ROOT, _cache_dir, bench_config, bench_simulation, build_scene, loading_control, mark_used, \
    prune_bench_cache

ENGINE = "pipeline/dem"


def _git(*args: str) -> str:
    out = subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True)
    if out.returncode != 0:
        raise ValueError(f"--against: git {' '.join(args)} failed: {out.stderr.strip() or out.stdout.strip()}")
    return out.stdout


def engine_at(rev: str):
    """The engine (``pipeline/dem``) of git revision ``rev``, imported as its own package ``dem_at_<commit>``.
    ValueError if git does not know the revision or it has no engine."""
    try:
        sha = _git("rev-parse", "--verify", "--quiet", f"{rev}^{{commit}}").strip()
    except ValueError:
        raise ValueError(f"--against: git knows no commit {rev!r}; give a commit, branch or tag (e.g. HEAD~1)") \
            from None
    files = [f for f in _git("ls-tree", "-r", "--name-only", sha, ENGINE).split() if f.endswith(".py")]
    if not files:
        raise ValueError(f"--against: revision {rev} ({sha[:12]}) has no {ENGINE}/*.py")
    name = f"dem_at_{sha[:12]}"
    base = _cache_dir() / "engines" / sha
    pkg = base / name
    pkg.mkdir(parents=True, exist_ok=True)
    mark_used(base)
    prune_bench_cache()
    for f in files:
        text = _git("show", f"{sha}:{f}")
        dest = pkg / f[len(ENGINE) + 1:]
        if not dest.exists() or dest.read_text() != text:  # rewritten only if different: keeps numba's cache
            dest.parent.mkdir(parents=True, exist_ok=True)
            dest.write_text(text)
    if str(base) not in sys.path:
        sys.path.insert(0, str(base))
    return importlib.import_module(name)


def alternate(sims: dict, control, steps: int, repeats: int, clock, probe=None, samples=None) -> dict:
    """``repeats`` rounds; in each, every Simulation of ``sims`` (label -> Simulation) runs ``steps`` steps in one
    call, timed by ``clock`` (s), the first one of a round taking turns (round k starts with the (k mod n)-th), so
    no Simulation always runs first, right after another's data went through the caches. Returns label -> [ms per
    step of each round], rounds in order. With ``probe`` (a function returning a tuple of counters, e.g.
    host_counters) and ``samples`` (label -> list), the counters' increase over each segment is appended to
    samples[label], rounds in order."""
    runs = {label: [] for label in sims}
    labels = list(sims)
    for k in range(repeats):
        for label in labels[k % len(labels):] + labels[:k % len(labels)]:
            c0 = probe() if probe else None
            t0 = clock()
            sims[label].run(steps, control, record_every=steps)
            runs[label].append((clock() - t0) / steps * 1e3)
            if probe:
                samples[label].append(tuple(b - a for a, b in zip(c0, probe())))
    return runs


def host_counters(stat="/proc/stat") -> tuple[float, float]:
    """(CPU seconds this process has used, seconds the hypervisor has stolen from this machine's CPUs, summed over
    them; NaN where ``stat`` cannot be read, e.g. off Linux). Their increase over a timed segment says how much of
    the machine the segment had: a T-thread segment of wall time W that used T W CPU seconds had its T cores, and
    steal is time a core of this virtual machine spent running someone else."""
    cpu = time.process_time()
    try:
        with open(stat) as f:
            fields = f.readline().split()
        # "cpu user nice system idle iowait irq softirq steal ...", in clock ticks
        steal = float(fields[8]) / os.sysconf("SC_CLK_TCK") if fields[0] == "cpu" and len(fields) > 8 else math.nan
    except (OSError, ValueError):
        steal = math.nan
    return cpu, steal


def same_state(a, b) -> bool:
    """True if the two Simulations' states hold the same arrays, bit for bit."""
    sa, sb = a.state(), b.state()
    return set(sa) == set(sb) and all(np.array_equal(sa[k], sb[k]) for k in sa)


def bench_against(args, log=lambda m: None) -> dict:
    import numba

    from pipeline.dem import Simulation

    other = engine_at(args.against)  # before any work: a bad revision fails here
    cfg = bench_config(args)
    numba.set_num_threads(int(args.threads))
    sc, how = build_scene(cfg, int(args.particles), args.packing, sort=not args.no_sort, log=log)
    control = loading_control(cfg)
    sims = {}
    for label, engine in (("this", Simulation), ("against", other.Simulation)):
        sim = bench_simulation(engine, cfg, sc, args)
        log(f"[bench] warm-up ({label}: {getattr(engine, '__module__', '?')})")
        sim.run(max(1, int(args.warmup)), control, record_every=max(1, int(args.warmup)))  # compiles
        sims[label] = sim
    clock = time.thread_time if int(args.threads) == 1 else time.perf_counter
    runs = alternate(sims, control, int(args.steps), int(args.repeats), clock)
    identical = same_state(sims["this"], sims["against"])
    this, against = np.array(runs["this"]), np.array(runs["against"])
    return dict(particles=sims["this"].n_particles, steps=int(args.steps), repeats=int(args.repeats),
                threads=int(args.threads), scene=how, against=args.against,
                against_commit=_git("rev-parse", args.against).strip(),
                clock="thread CPU time" if clock is time.thread_time else "wall clock",
                ms_per_step=float(this.min()), against_ms_per_step=float(against.min()),
                ms_per_step_runs=this.tolist(), against_ms_per_step_runs=against.tolist(),
                ratio_against=float(this.min() / against.min()),
                ratio_against_median=float(np.median(this / against)), identical_state=bool(identical))


def print_against(res: dict) -> None:
    print(f"scene: {res['particles']} discs ({res['scene']}); {res['repeats']} alternating runs of "
          f"{res['steps']} steps each, {res['threads']} thread(s), {res['clock']}")
    for label, key in (("this engine", "ms_per_step"), (f"at {res['against']}", "against_ms_per_step")):
        runs = res[key + "_runs"]
        print(f"{label:>20}: best {res[key]:.4f} ms/step, median {np.median(runs):.4f}")
    print(f"ratio this / {res['against']} ({res['against_commit'][:12]}): {res['ratio_against']:.3f} best, "
          f"{res['ratio_against_median']:.3f} median of the per-round ratios")
    print("final states bit-identical: " + ("yes" if res["identical_state"] else "NO"))
