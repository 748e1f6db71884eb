"""The DVC route to a parameter sweep, checked against ``python -m pipeline sweep`` on the smoke scene.

    python .ci/dvc_queue_smoke.py [--jobs 2] [--keep DIR]

In a fresh clone of this repository (committed HEAD) it queues one ``dvc exp run --queue`` per variant
of configs/sweeps/smoke-friction.yaml, with the smoke scene and the variant's values set on
configs/paper.yaml by ``-S`` (dvc.yaml reads its params from there), runs the queue with
``dvc queue start -j JOBS``, waits for it, and compares every experiment's stage metrics with the same
variant run by ``python -m pipeline sweep`` in the same clone. Exit 0 when all experiments succeeded and
every metric but the wall time is equal (bit for bit: the same engine inputs give the same floats), 1
otherwise. dvc exp show reads the metrics from each experiment's commit, which is why
results/paper/*.metrics.json are tracked by git (.gitignore) rather than ignored with the artefacts.
Takes minutes. Each queued experiment runs in its own temporary copy; they share the compiled engine through
NUMBA_CACHE_DIR (pipeline/dem/cache.py files it by the sources' hash, not their path): the caller's if set (CI
sets it, so the test suite's compiles are reused), else the clone's .numba_cache.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TIMINGS = {"wall_time_s"}  # metrics that are measurements of the machine, not results


def run(cmd, cwd, **kw):
    print("$", " ".join(map(str, cmd)), flush=True)
    return subprocess.run(cmd, cwd=cwd, check=True, text=True, **kw)


def same(a, b) -> bool:
    """Equal metric values, NaN equal to NaN (JSON has no NaN literal, but pipeline metrics may carry one)."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def smoke_overrides(repo: Path) -> list[str]:
    """``section.field=value`` for every field where configs/smoke.yaml differs from configs/paper.yaml."""
    sys.path.insert(0, str(repo))
    from pipeline.config import load_config
    paper = load_config(repo / "configs" / "paper.yaml").model_dump(mode="json")
    smoke = load_config(repo / "configs" / "smoke.yaml").model_dump(mode="json")
    out = []
    for section, fields in smoke.items():
        if not isinstance(fields, dict):
            continue
        for k, v in fields.items():
            if paper[section][k] != v:
                out.append(f"{section}.{k}={json.dumps(v)}")
    return out


def experiment_metrics(show: list) -> dict:
    """{experiment name: {stage: metrics}} from ``dvc exp show --json`` (DVC 3 layout)."""
    found = {}

    def walk(node):
        if isinstance(node, list):
            for x in node:
                walk(x)
            return
        if not isinstance(node, dict):
            return
        name = node.get("name")
        data = node.get("data") or {}
        metrics = data.get("metrics") or {}
        if name and metrics:
            found[name] = {Path(f).name.split(".")[0]: (m.get("data") or {}) for f, m in metrics.items()}
        for v in node.values():  # experiments sit under "experiments" / "revs" at some depth
            if isinstance(v, (list, dict)) and v is not data:
                walk(v)

    walk(show)
    return found


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--keep", default=None, help="work in this folder and keep it")
    ap.add_argument("--timeout", type=float, default=1800, help="give up on the queue after this many s (1800)")
    args = ap.parse_args()
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="dvc-queue-"))
    work.mkdir(parents=True, exist_ok=True)
    clone = work / "repo"
    run(["git", "clone", "-q", str(REPO), str(clone)], cwd=work)
    for key, value in (("user.name", "dvc-queue-check"), ("user.email", "dvc-queue-check@localhost")):
        run(["git", "config", key, value], cwd=clone)  # dvc exp run commits each experiment
    numba_cache = Path(os.environ.get("NUMBA_CACHE_DIR") or clone / ".numba_cache").resolve()
    env = dict(os.environ, NUMBA_CACHE_DIR=str(numba_cache), PYTHONPATH=str(clone))
    sys.path.insert(0, str(clone))
    from pipeline import sweep as sweep_mod
    sweep_file = clone / "configs" / "sweeps" / "smoke-friction.yaml"
    spec = sweep_mod.load_sweep(sweep_file)
    base = smoke_overrides(clone)
    print("smoke scene as -S overrides of configs/paper.yaml:", " ".join(base), flush=True)

    t0 = time.time()
    names = {}
    for v in spec.variants:
        exp = "v-" + "-".join(f"{k.split('.')[-1]}{x}".replace(".", "p") for k, x in v.values.items())
        names[exp] = v.name
        sets = [f"configs/paper.yaml:{o}" for o in base] + [
            f"configs/paper.yaml:{k}={json.dumps(x)}" for k, x in v.values.items()]
        run(["dvc", "exp", "run", "--queue", "-n", exp] + [a for s in sets for a in ("-S", s)], cwd=clone, env=env)
    run(["dvc", "queue", "start", "-j", str(args.jobs)], cwd=clone, env=env)
    deadline = time.time() + args.timeout
    while True:
        q = subprocess.run(["dvc", "queue", "status"], cwd=clone, env=env, capture_output=True, text=True)
        if q.returncode != 0:
            print(f"FAIL: `dvc queue status` exited {q.returncode}:\n{q.stderr}")
            return 1
        st = q.stdout
        if not any(w in st for w in ("Queued", "Running")):
            break
        if time.time() > deadline:
            subprocess.run(["dvc", "queue", "kill", *names], cwd=clone, env=env)
            print(f"FAIL: the queue did not finish within {args.timeout} s:\n{st}")
            return 1
        time.sleep(5)
    t_dvc = time.time() - t0
    subprocess.run(["dvc", "queue", "stop"], cwd=clone, env=env, capture_output=True)  # no idle workers left behind
    print(st, flush=True)
    show = json.loads(run(["dvc", "exp", "show", "--json"], cwd=clone, env=env, capture_output=True).stdout)
    got = experiment_metrics(show)

    t0 = time.time()
    run([sys.executable, "-m", "pipeline", "sweep", str(sweep_file), "--workers", str(args.jobs),
         "--results", str(work / "sweep-results")], cwd=clone, env=env)
    t_sweep = time.time() - t0

    bad = 0
    for exp, variant in names.items():
        if exp not in got:
            print(f"FAIL {exp}: no metrics (the experiment failed; see `dvc queue logs {exp}`)")
            bad += 1
            continue
        for stage in ("packing", "consolidation", "biaxial", "voidcells", "slip"):
            ours = json.loads((work / "sweep-results" / variant / f"{stage}.metrics.json").read_text())
            theirs = got[exp].get(stage, {})
            diff = [k for k in ours if k not in TIMINGS and not same(theirs.get(k), ours[k])]
            if diff:
                print(f"FAIL {exp} ({variant}) {stage}: differs in {diff[:5]}")
                bad += 1
        b = got[exp].get("biaxial", {})
        print(f"{exp}: peak {b.get('peak_stress_ratio')}, critical {b.get('critical_stress_ratio_mean')} "
              f"= sweep variant {variant}")
    print(f"dvc queue ({len(names)} experiments, -j {args.jobs}): {t_dvc:.0f} s; "
          f"pipeline sweep --workers {args.jobs}: {t_sweep:.0f} s")
    print("OK: every experiment's metrics equal the sweep's" if not bad else f"{bad} mismatches")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
