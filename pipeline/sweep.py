"""Parameter sweeps on Dask distributed: ``python -m pipeline sweep FILE``.

A sweep file (``configs/sweeps/*.yaml``) names a base config and the overrides to vary::

    name: smoke-friction          # optional; default: the file's stem
    base: ../smoke.yaml           # the base config, relative to this file
    fixed:                        # optional: overrides applied to every variant (not in the names)
      figures.formats: [png]
    grid:                         # optional: the Cartesian product of these lists
      contact.friction: [0.3, 0.5, 0.7]
      scene.seed: [1, 2]
    variants:                     # optional: explicit variants, appended after the grid
      - {contact.friction: 0.4, scene.seed: 1}
    retries: 2                    # optional: Dask retries of a variant whose task raised
    figure:                       # optional: the summary figure
      x: contact.friction         # default: the first numeric grid key
      metrics: [biaxial.peak_stress_ratio, biaxial.critical_stress_ratio_mean]

Keys are ``section.field`` of :class:`pipeline.config.PipelineConfig` (``name`` is set by the
sweep).  Unknown fields, empty lists, overrides of fields that do not exist, duplicate
variants and variants whose config is invalid are all a :class:`ConfigError` (the CLI exits 2)
before any work starts.

Every variant is a full ``python -m pipeline all`` run in its own results folder
``DIR/<sweep>__<key>=<value>__...`` (characters outside ``[A-Za-z0-9_.=-]`` become ``_``).
The equivalent serial command of each variant is printed by ``--dry-run``::

    python -m pipeline all --config configs/smoke.yaml --set contact.friction=0.3 --set scene.seed=1 \\
        --set name=smoke-friction__contact.friction=0.3__scene.seed=1

Sharing: every variant's Graph uses ``DIR/.shared/`` as its shared cache, so a stage whose cache
key another variant has already produced is copied, not recomputed.  The keys hash the config
each stage reads (its sections, less fields it declares it never reads): variants differing only
in ``slip.*`` share packing to voidcells, ``biaxial.*`` share packing and consolidation,
``contact.friction`` share the (frictionless) packing, ``scene.seed`` share nothing.
The client plans this from the configs: a variant that shares stages with an earlier variant
waits for it (its "leader") so they are computed once; if the leader fails, it computes them
itself.  Concurrent writes to the shared cache are safe anyway: files are written atomically,
the entry's stamp last, and the same config gives byte-identical bytes.

Running:

* no ``--scheduler``: a ``LocalCluster`` with ``--workers`` worker processes (default one per
  core), one thread each;
* ``--scheduler tcp://host:8786``: an existing cluster.  Start it by hand, from a checkout of the
  same commit on every machine, with the results folder on storage every worker sees::

      dask scheduler --port 8786                        # prints tcp://host:8786
      cd /path/to/repo && PYTHONPATH=$PWD NUMBA_CACHE_DIR=$PWD/.numba_cache \\
          dask worker tcp://host:8786 --nworkers 1 --nthreads 1     # on each machine, per core
      python -m pipeline sweep configs/sweeps/paper-friction.yaml --scheduler tcp://host:8786 \\
          --results /shared/results

  A variant whose worker runs different stage code than the client's is flagged with a warning
  (its cache keys record the code it really used).

A worker dying mid-variant costs only that task: the scheduler reschedules it (up to
``distributed.scheduler.allowed-failures`` deaths) and a task that raised is retried
``retries`` times; the retry skips the stages that were already finished (stamps) and nothing is
half-written (atomic writes).  Re-running the same sweep resumes it the same way.

Output under ``DIR/<sweep name>/``: ``summary.nc`` (dimension ``variant``; every override and every
stage metric as ``stage.metric``, with units and long_name), ``summary.csv``, ``summary.png``
(metrics against ``figure.x``, mean and sample standard deviation over the other keys, e.g.
seeds, as error bars) and ``logs/<variant>.log`` (each variant's stage log).  Exit status: 0
all variants finished, 1 some failed (listed; the summary holds the rest), 2 bad sweep file.

DVC equivalent (one experiment per variant, queued, two at a time)::

    dvc exp run --queue -S 'configs/paper.yaml:contact.friction=0.3' -S 'configs/paper.yaml:scene.seed=1'
    ...                                   # one line per variant
    dvc queue start -j 2

Speed-up measurement (wall time of the smoke sweep, 1 against 2 local workers)::

    time python -m pipeline sweep configs/sweeps/smoke-friction.yaml --workers 1 --results /tmp/w1
    time python -m pipeline sweep configs/sweeps/smoke-friction.yaml --workers 2 --results /tmp/w2
"""
from __future__ import annotations

import hashlib
import io
import itertools
import json
import math
import os
import re
import sys
import time
import uuid
from contextlib import redirect_stderr
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from pipeline import share_numba_cache
from pipeline.config import ConfigError, PipelineConfig, Section, format_errors, load_config, read_yaml_mapping

REPO_ROOT = Path(__file__).resolve().parent.parent
_NAME_RE = r"^[A-Za-z0-9_.-]+$"
DEFAULT_METRICS = ["biaxial.peak_stress_ratio", "biaxial.critical_stress_ratio_mean"]


# ---------------------------------------------------------------------------- the sweep file

class FigureSpec(BaseModel):
    model_config = ConfigDict(extra="forbid")
    x: str | None = Field(None, description="override key on the x axis (default: first numeric grid key)")
    metrics: Annotated[list[str], Field(min_length=1)] = Field(
        default_factory=lambda: list(DEFAULT_METRICS), description="stage.metric names plotted against x")


class SweepFile(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str | None = Field(None, pattern=_NAME_RE, description="sweep name (default: the file's stem)")
    base: str = Field(..., description="base config, relative to the sweep file")
    fixed: dict[str, Any] = Field(default_factory=dict, description="overrides applied to every variant")
    grid: dict[str, Annotated[list[Any], Field(min_length=1)]] = Field(
        default_factory=dict, description="section.field -> values; the Cartesian product")
    variants: list[Annotated[dict[str, Any], Field(min_length=1)]] = Field(
        default_factory=list, description="explicit variants (section.field -> value), after the grid")
    retries: int = Field(2, ge=0, le=10, description="Dask retries of a variant whose task raised")
    figure: FigureSpec = Field(default_factory=FigureSpec)


@dataclass
class Variant:
    name: str
    values: dict[str, Any]          # the varied overrides, in name order
    overrides: list[str]            # --set strings: fixed + varied + name
    config: PipelineConfig
    signatures: dict[str, str] = field(default_factory=dict)   # stage -> key-determining hash
    leader: str | None = None       # earlier variant this one waits for
    shares: list[str] = field(default_factory=list)            # stages it expects to copy


@dataclass
class Sweep:
    file: Path
    spec: SweepFile
    name: str
    base: Path
    variants: list[Variant]


def _format_errors(exc: ValidationError, source: Path) -> str:
    return format_errors(exc, f"invalid sweep file {source}:",
                         "allowed: name, base, fixed, grid, variants, retries, figure")


def _check_key(key: str, where: str) -> None:
    """``section.field`` must name a field of PipelineConfig."""
    parts = key.split(".")
    sections = [n for n, f in PipelineConfig.model_fields.items()
                if isinstance(f.annotation, type) and issubclass(f.annotation, Section)]
    if key == "name":
        raise ConfigError(f"{where}: 'name' cannot be overridden: the sweep names each variant")
    if len(parts) != 2 or parts[0] not in sections:
        raise ConfigError(f"{where}: {key!r} is not a config field; use section.field with a section "
                          f"among {', '.join(sections)}")
    model = PipelineConfig.model_fields[parts[0]].annotation
    if parts[1] not in model.model_fields:
        raise ConfigError(f"{where}: {key!r} is not a config field; {parts[0]} has "
                          f"{', '.join(model.model_fields)}")


def _yaml_value(value: Any, key: str) -> str:
    """A value as YAML text that ``parse_override`` reads back to the same value."""
    text = yaml.safe_dump(value, default_flow_style=True, width=10**9).strip()
    if text.endswith("\n..."):
        text = text[: -len("\n...")].strip()
    elif text.endswith("..."):
        text = text[:-3].strip()
    if yaml.safe_load(text) != value or "\n" in text:
        raise ConfigError(f"{key}: value {value!r} cannot be written as a --set override")
    return text


def _name_part(value: Any) -> str:
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, float):
        text = repr(value)
    elif isinstance(value, (list, tuple)):
        text = "_".join(_name_part(v) for v in value)
    else:
        text = str(value)
    return text


def sanitise(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=-]", "_", text)


def variant_name(sweep_name: str, values: dict[str, Any]) -> str:
    # '=' is allowed in config names (PipelineConfig.name's pattern), so the folder reads like the override
    return sanitise("__".join([sweep_name] + [f"{k}={_name_part(v)}" for k, v in values.items()]))


def stage_signatures(cfg: PipelineConfig, stages=None) -> dict[str, str]:
    """Per stage, a hash of what its cache key depends on apart from code (the same in a sweep):
    its config sections and its inputs' signatures.  Equal signatures -> equal keys."""
    if stages is None:
        from stages import STAGES as stages
    sig: dict[str, str] = {}
    for st in stages:
        blob = json.dumps([st.config_sections(cfg), [sig[i] for i in st.inputs]], sort_keys=True)
        sig[st.name] = hashlib.sha256(blob.encode()).hexdigest()
    return sig


def plan(variants: list[Variant], stages=None) -> None:
    """Set each variant's leader (earliest variant sharing the most stages) and shared stages."""
    if stages is None:
        from stages import STAGES as stages
    names = [s.name for s in stages]
    for v in variants:
        v.signatures = stage_signatures(v.config, stages)
    for i, v in enumerate(variants):
        best: tuple[int, Variant | None] = (0, None)
        for w in variants[:i]:
            n = sum(v.signatures[s] == w.signatures[s] for s in names)
            if n > best[0]:
                best = (n, w)
        if best[1] is not None:
            v.leader = best[1].name
            v.shares = [s for s in names if v.signatures[s] == best[1].signatures[s]]


def load_sweep(path: str | Path) -> Sweep:
    """Read and validate a sweep file and build every variant's config; ConfigError on any problem."""
    path = Path(path)
    data = read_yaml_mapping(path, "sweep file", "configs/sweeps/smoke-friction.yaml",
                             "sweep fields (name, base, grid, variants, ...)")
    try:
        spec = SweepFile.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(_format_errors(exc, path)) from None
    name = spec.name or sanitise(path.stem)
    if not re.fullmatch(_NAME_RE, name):
        raise ConfigError(f"{path}: sweep name {name!r} must match {_NAME_RE}")
    base = (path.parent / spec.base).resolve()
    if not base.is_file():
        raise ConfigError(f"{path}: base config {base} not found (it is relative to the sweep file)")
    for k in spec.fixed:
        _check_key(k, f"{path}: fixed")
    for k in spec.grid:
        _check_key(k, f"{path}: grid")
        if k in spec.fixed:
            raise ConfigError(f"{path}: {k!r} is both fixed and in the grid")
    for i, var in enumerate(spec.variants):
        for k in var:
            _check_key(k, f"{path}: variants[{i}]")
            if k in spec.fixed:
                raise ConfigError(f"{path}: variants[{i}]: {k!r} is also fixed")
    combos: list[dict[str, Any]] = []
    if spec.grid:
        keys = list(spec.grid)
        combos += [dict(zip(keys, vals)) for vals in itertools.product(*spec.grid.values())]
    combos += [dict(v) for v in spec.variants]
    if not combos:
        raise ConfigError(f"{path}: no variants: give a non-empty 'grid' and/or 'variants'")
    fixed = [f"{k}={_yaml_value(v, k)}" for k, v in spec.fixed.items()]
    variants: list[Variant] = []
    seen: dict[str, int] = {}
    seen_configs: dict[str, int] = {}
    for i, values in enumerate(combos):
        vname = variant_name(name, values)
        if vname in seen:
            j = seen[vname]
            if combos[j] == values:
                raise ConfigError(f"{path}: variants {j} and {i} are the same ({vname}); remove one")
            raise ConfigError(f"{path}: variants {j} ({combos[j]}) and {i} ({values}) differ but get the same folder "
                              f"name {vname} (folder names keep only letters, digits and ._=-); make them differ there")
        seen[vname] = i
        overrides = fixed + [f"{k}={_yaml_value(v, k)}" for k, v in values.items()] + [f"name={_yaml_value(vname, 'name')}"]
        try:
            cfg = load_config(base, overrides)
        except ConfigError as exc:
            raise ConfigError(f"{path}: variant {vname} is not a valid config:\n{exc}") from None
        # the same config under another spelling (1e-6 and 1.0e-6): compared as validated, not as written
        same = json.dumps({k: v for k, v in cfg.model_dump(mode="json").items() if k != "name"}, sort_keys=True)
        if same in seen_configs:
            raise ConfigError(f"{path}: variants {seen_configs[same]} and {i} give the same config ({vname}); "
                              f"remove one")
        seen_configs[same] = i
        variants.append(Variant(vname, values, overrides, cfg))
    if spec.figure.x is not None and spec.figure.x not in combos[0] and spec.figure.x not in spec.grid:
        raise ConfigError(f"{path}: figure.x {spec.figure.x!r} is not a varied key")
    from stages import STAGES
    stage_names = [s.name for s in STAGES]
    for m in spec.figure.metrics:
        if m.count(".") != 1:
            raise ConfigError(f"{path}: figure.metrics: {m!r} must be stage.metric")
        if m.split(".")[0] not in stage_names:
            raise ConfigError(f"{path}: figure.metrics: {m!r} names no stage (the stages: {', '.join(stage_names)})")
    plan(variants)
    return Sweep(path, spec, name, base, variants)


def variant_configs(path: str | Path) -> list[PipelineConfig]:
    """Every variant's validated config, in sweep order."""
    return [v.config for v in load_sweep(path).variants]


def write_variant_yaml(cfg: PipelineConfig, path: str | Path) -> Path:
    """A complete, standalone YAML of one variant's config (``--config`` of ``pipeline all``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False))
    return path


def serial_command(sweep: Sweep, v: Variant, results: str = "results", python: str = sys.executable) -> list[str]:
    """The ``python -m pipeline all`` command line giving the same variant."""
    base = os.path.relpath(sweep.base) if sweep.base.is_relative_to(Path.cwd()) else str(sweep.base)
    cmd = [python, "-m", "pipeline", "all", "--config", base, "--results", str(results)]
    for o in v.overrides:
        cmd += ["--set", o]
    return cmd


# ---------------------------------------------------------------------------- the worker task

def _code_fingerprint() -> str:
    from pipeline.graph import code_hashes
    from stages import STAGES
    return hashlib.sha256(json.dumps({s.name: code_hashes(s) for s in STAGES}, sort_keys=True)
                          .encode()).hexdigest()


def run_variant(base: str, overrides: list[str], results_root: str, log_path: str,
                code_fingerprint: str | None = None) -> dict[str, Any]:
    """One variant, in a worker process: exactly ``python -m pipeline all --config BASE --set ...``
    (Graph of stages.STAGES, up to the last stage, under the folder lock), with the sweep's
    shared cache.  The stage log goes to ``log_path``.  Returns its metrics and what it did."""
    share_numba_cache()
    from pipeline.graph import Graph
    from pipeline.lock import folder_lock
    from stages import STAGES

    code_differs = code_fingerprint is not None and _code_fingerprint() != code_fingerprint
    cfg = load_config(base, overrides)
    actions: dict[str, str] = {}
    t0 = time.perf_counter()
    Path(log_path).parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "a") as logf:
        def log(msg: str) -> None:
            print(msg, file=logf, flush=True)
            m = re.match(r"\[(\w+)\] (?:.*-> (copied from the shared cache|running)$|fresh, skipped$)", msg)
            if m:
                actions[m.group(1)] = {"copied from the shared cache": "copied", "running": "computed",
                                       None: "fresh"}[m.group(2)]
        log(f"=== {cfg.name}: pid {os.getpid()} on {os.uname().nodename}, {time.strftime('%Y-%m-%d %H:%M:%S')}")
        if code_differs:
            log(f"warning: this worker's code ({REPO_ROOT}) differs from the client's: the stage code "
                f"changed during the sweep, or workers run another checkout")
        with redirect_stderr(logf):
            graph = Graph(STAGES, cfg, results_root, log=log, shared_cache=Path(results_root) / ".shared")
            with folder_lock(graph.folder):
                graph.run(STAGES[-1].name)
        log(f"=== {cfg.name}: done in {time.perf_counter() - t0:.1f} s")
    return {"name": cfg.name, "metrics": graph.metrics(), "actions": actions,
            "wall_s": time.perf_counter() - t0, "worker": f"{os.uname().nodename}:{os.getpid()}",
            "code_differs": code_differs}


# ---------------------------------------------------------------------------- the client

def add_arguments(parser) -> None:
    from pipeline.cli import OnceOption  # stdlib only at import: no cycle
    parser.add_argument("file", help="sweep file, e.g. configs/sweeps/smoke-friction.yaml")
    parser.add_argument("--scheduler", default=None, help="address of a running scheduler, tcp://host:8786")
    parser.add_argument("--workers", type=int, default=None, help="local worker processes (default: one per core)")
    parser.add_argument("--results", default="results", action=OnceOption, help="results root folder (default results/)")
    parser.add_argument("--dry-run", action="store_true",
                        help="validate, print the variants, their serial commands and the sharing plan; run nothing")
    parser.add_argument("--progress-interval", type=float, default=5.0, help="seconds between progress lines")


def _say(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _describe_plan(sweep: Sweep) -> None:
    n = len(sweep.variants)
    followers = [v for v in sweep.variants if v.leader]
    _say(f"sweep {sweep.name}: {n} variant(s) of {sweep.base.name}; "
         f"{len(followers)} share stages with an earlier variant")
    for v in followers:
        _say(f"  {v.name} waits for {v.leader}, then copies {', '.join(v.shares)}")


def main(args) -> int:
    sweep = load_sweep(args.file)  # ConfigError -> exit 2, before anything is written
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers must be at least 1, got {args.workers}")
    results = Path(args.results).resolve()
    if args.dry_run:
        _describe_plan(sweep)
        for v in sweep.variants:
            print(" ".join(_shell_quote(c) for c in serial_command(sweep, v, args.results, "python")), flush=True)
        return 0
    _describe_plan(sweep)
    from distributed import Client, LocalCluster  # NUMBA_CACHE_DIR: set by cli.main, inherited by local workers

    cluster = None
    if args.scheduler:
        if args.workers is not None:
            _say("note: --workers is ignored with --scheduler (start workers with `dask worker`)")
        client = Client(args.scheduler, timeout=30)
    else:
        n = args.workers or os.cpu_count() or 1
        path = os.environ.get("PYTHONPATH", "")
        if str(REPO_ROOT) not in path.split(os.pathsep):  # workers import pipeline and stages
            os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO_ROOT), path) if p)
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
        _say(f"started a local cluster: {n} worker process(es), 1 thread each")
    try:
        outcomes = _run(client, sweep, results, args.progress_interval)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    failed = [name for name, o in outcomes.items() if "error" in o]
    write_summary(sweep, outcomes, results)
    if failed:
        _say(f"{len(failed)} variant(s) failed: " + "; ".join(f"{n}: {outcomes[n]['error']}" for n in failed))
        _say("re-run the same command to retry them (finished stages are kept)")
        return 1
    return 0


def _shell_quote(s: str) -> str:
    import shlex
    return shlex.quote(s)


def _run(client, sweep: Sweep, results: Path, interval: float) -> dict[str, dict[str, Any]]:
    from distributed import wait

    from pipeline.progress import Progress
    fingerprint = _code_fingerprint()
    logs = results / sweep.name / "logs"
    token = uuid.uuid4().hex[:8]
    by_name = {v.name: v for v in sweep.variants}
    outcomes: dict[str, dict[str, Any]] = {}
    futures: dict[Any, str] = {}
    waiting = [v.name for v in sweep.variants]
    progress = Progress(f"sweep {sweep.name}", len(sweep.variants), unit="variants", interval=interval)
    t0 = time.perf_counter()

    def submit_ready() -> None:
        for name in list(waiting):
            v = by_name[name]
            if v.leader is None or v.leader in outcomes:
                waiting.remove(name)
                fut = client.submit(run_variant, str(sweep.base), v.overrides, str(results),
                                    str(logs / f"{v.name}.log"), fingerprint,
                                    key=f"sweep-{v.name}-{token}", retries=sweep.spec.retries, pure=False)
                futures[fut] = name

    def running() -> int:
        try:
            mine = {f.key for f in futures}
            nthreads = client.nthreads()
            return sum(min(len([k for k in keys if k in mine]), nthreads.get(w, 1))
                       for w, keys in client.processing().items())
        except Exception:  # a worker just left: the count is cosmetic
            return 0

    submit_ready()
    while futures:
        try:
            done, _ = wait(list(futures), timeout=min(interval, 1.0), return_when="FIRST_COMPLETED")
        except TimeoutError:
            done = set()
        for fut in done:
            name = futures.pop(fut)
            if fut.status == "finished":
                outcomes[name] = fut.result()
                acts = outcomes[name]["actions"]
                summary = ", ".join(f"{k} {sum(a == k for a in acts.values())}"
                                    for k in ("computed", "copied", "fresh") if k in acts.values())
                _say(f"  done {name} in {outcomes[name]['wall_s']:.1f} s on {outcomes[name]['worker']} ({summary})")
                if outcomes[name].get("code_differs"):
                    _say(f"  warning: {name} ran with different stage code than the client's (edited during "
                         f"the sweep, or another checkout on that worker); its cache keys record the code it used")
            else:
                exc = fut.exception()
                outcomes[name] = {"name": name, "error": f"{type(exc).__name__}: {exc}"}
                _say(f"  FAILED {name}: {type(exc).__name__}: {exc} (log: {logs / (name + '.log')})")
            fut.release()
        submit_ready()
        n_failed = sum("error" in o for o in outcomes.values())
        run_now = running() if futures else 0
        progress(len(outcomes), note=f"({len(outcomes) - n_failed} done, {run_now} running, "
                                     f"{len(futures) - run_now + len(waiting)} queued, {n_failed} failed)")
    _say(f"sweep {sweep.name}: {len(outcomes)} variant(s) in {time.perf_counter() - t0:.1f} s")
    return outcomes


# ---------------------------------------------------------------------------- the summary

_UNIT_SUFFIXES = [("_per_s", "1/s"), ("_Pa", "Pa"), ("_J", "J"), ("_deg", "deg"), ("_s", "s")]


def _metric_units(name: str) -> str:
    for suffix, unit in _UNIT_SUFFIXES:
        if name.endswith(suffix):
            return unit
    return "1"


def _field_doc(key: str) -> tuple[str, str]:
    """(units, long_name) of a config field from its description 'text [unit]'."""
    section, fname = key.split(".")
    desc = PipelineConfig.model_fields[section].annotation.model_fields[fname].description or key
    m = re.match(r"^(.*?)\s*\[([^\]]*)\]\s*$", desc)
    return (m.group(2), f"{key}: {m.group(1)}") if m else ("1", f"{key}: {desc}")


def summary_dataset(sweep: Sweep, outcomes: dict[str, dict[str, Any]]):
    """One Dataset, dimension ``variant``: status, every override, every ``stage.metric``."""
    import numpy as np
    import xarray as xr

    from pipeline.artefacts import var
    names = [v.name for v in sweep.variants]
    keys: list[str] = []
    for v in sweep.variants:
        keys += [k for k in v.values if k not in keys]
    data: dict[str, Any] = {
        "status": var(("variant",), np.array(["failed" if "error" in outcomes.get(n, {"error": 1}) else "ok"
                                              for n in names], dtype=object), "1", "variant outcome: ok or failed"),
        "error": var(("variant",), np.array([outcomes.get(n, {}).get("error", "") for n in names], dtype=object),
                     "1", "error message of a failed variant (empty if ok)"),
    }
    for k in keys:
        vals = [_config_value(v.config, k) for v in sweep.variants]  # as validated: YAML reads 1e8 as a string
        units, long_name = _field_doc(k)
        arr = np.array([json.dumps(x) if isinstance(x, (list, dict)) else x for x in vals])
        if arr.dtype.kind == "U":
            arr = arr.astype(object)
        data[k] = var(("variant",), arr, units, f"override {long_name}")
    metric_names: list[str] = []
    for n in names:
        for stage, ms in outcomes.get(n, {}).get("metrics", {}).items():
            metric_names += [f"{stage}.{m}" for m, x in ms.items()
                             if isinstance(x, (int, float)) and f"{stage}.{m}" not in metric_names]
    for mn in metric_names:
        stage, m = mn.split(".", 1)
        col = []
        for n in names:
            x = outcomes.get(n, {}).get("metrics", {}).get(stage, {}).get(m)
            col.append(float(x) if isinstance(x, (int, float)) else math.nan)
        data[mn] = var(("variant",), np.array(col, dtype=float), _metric_units(m), f"{stage} metric {m}")
    ds = xr.Dataset(data, coords={"variant": var(("variant",), np.array(names, dtype=object), "1",
                                                 "variant (its results folder name)")})
    ds.attrs["sweep"] = sweep.name
    ds.attrs["base_config"] = str(sweep.base.name)
    return ds


def _config_value(cfg: PipelineConfig, key: str) -> Any:
    section, fname = key.split(".")
    return cfg.model_dump(mode="json")[section][fname]


def write_summary(sweep: Sweep, outcomes: dict[str, dict[str, Any]], results: Path) -> Path:
    from pipeline import __version__
    from pipeline.artefacts import atomic_write_bytes, write_artefact
    folder = results / sweep.name
    ds = summary_dataset(sweep, outcomes)
    upstream = {}
    for v in sweep.variants:
        stamp = results / v.name / ".stamps" / "figures.json"
        if "error" not in outcomes.get(v.name, {"error": 1}) and stamp.is_file():
            upstream[v.name] = json.loads(stamp.read_text())["sha256"]
    nc = folder / "summary.nc"
    write_artefact(ds, nc, stage="sweep", config_json=json.dumps(sweep.spec.model_dump(mode="json"), sort_keys=True),
                   upstream=upstream, code_version=__version__)
    buf = io.StringIO()
    ds.to_dataframe().to_csv(buf)
    atomic_write_bytes(folder / "summary.csv", buf.getvalue().encode())
    unknown = [m for m in sweep.spec.figure.metrics if m not in ds]
    if unknown:
        _say(f"warning: figure.metrics {', '.join(unknown)}: no variant has such a metric "
             f"(`python -m pipeline metrics` lists them); left out of the figure")
    png = summary_figure(sweep, ds)
    if png is not None:
        atomic_write_bytes(folder / "summary.png", png)
    elif (folder / "summary.png").is_file():
        (folder / "summary.png").unlink()  # an earlier run's figure would no longer match summary.nc
    _say(f"wrote {nc}, summary.csv" + (", summary.png" if png is not None else " (no figure: nothing numeric to plot)"))
    return nc


def summary_figure(sweep: Sweep, ds) -> bytes | None:
    """Metrics against figure.x: mean over the other keys (e.g. seeds), sample std as error bars."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    x_key = sweep.spec.figure.x
    if x_key is None:
        x_key = next((k for k, vals in sweep.spec.grid.items()
                      if all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in vals)), None)
    metrics = [m for m in sweep.spec.figure.metrics if m in ds]
    if x_key is None or x_key not in ds or not metrics or ds[x_key].dtype.kind not in "fiu":
        return None
    ok = ds["status"].values == "ok"
    fig, ax = plt.subplots(figsize=(5.5, 4.0), dpi=120)
    xs_all = ds[x_key].values.astype(float)
    for m in metrics:
        y = ds[m].values
        xs = np.unique(xs_all[ok & np.isfinite(y)])
        mean = [np.mean(y[ok & (xs_all == x) & np.isfinite(y)]) for x in xs]
        std = [np.std(y[ok & (xs_all == x) & np.isfinite(y)], ddof=1)
               if np.sum(ok & (xs_all == x) & np.isfinite(y)) > 1 else 0.0 for x in xs]
        line = ax.errorbar(xs, mean, yerr=std, marker="o", capsize=4, label=ds[m].attrs["long_name"])
        ax.plot(xs_all[ok], y[ok], ".", color=line[0].get_color(), alpha=0.4)
    others = [k for k in sweep.variants[0].values if k != x_key]
    ax.set_xlabel(f"{x_key} [{ds[x_key].attrs['units']}]")
    ax.set_ylabel("metric value")
    ax.set_title(f"{sweep.name}: mean" + (f" ± std over {', '.join(others)}" if others else ""), fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()
