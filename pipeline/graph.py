"""The stage graph: declarations, cache keys, freshness and the order stages run in.

A stage is declared once (``stages/__init__.py``): its name, the config sections it reads,
its upstream stages, the dotted path of its pure ``compute(config, inputs) -> StageOutput``
and the source files it depends on.  Its cache key hashes exactly those config sections,
the upstream artefacts' content hashes and those files.  The same declaration generates
``dvc.yaml``.

Run order for one stage (``Runner.run``):
  1. make every upstream stage fresh, in graph order;
  2. if the stamp's key equals the current key and the artefact's hash matches, skip;
  3. read upstream artefacts (hash-checked), call ``compute``;
  4. write the artefact atomically, then extra files, then metrics, then the stamp last,
     so a crash at any point leaves the stage stale, never falsely fresh.
"""
from __future__ import annotations

import contextlib
import hashlib
import importlib
import inspect
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import xarray as xr

from pipeline import __version__
from pipeline.artefacts import (SCHEMA_VERSION, ArtefactError, atomic_write_bytes, atomic_write_json, read_artefact,
                                sha256_file, write_artefact)
from pipeline.checkpoint import Checkpointer, Interrupted, graceful_interrupt, interrupt_requested, stop_signal_name
from pipeline.config import PipelineConfig

#: Repository root: every declared code path is relative to it.
REPO_ROOT = Path(__file__).resolve().parent.parent


class StageError(RuntimeError):
    """A stage could not do its work with the config it was given (no equilibrium within its step budget, discs
    that cannot be placed): the message says which setting to change. The CLI prints it and exits with 4."""


def _metrics_problem(path: Path) -> list[str]:
    """[] if ``path`` holds a JSON object, else the one reason its stage is stale."""
    if not path.is_file():
        return [f"metrics file {path.name} is missing"]
    try:
        ok = isinstance(json.loads(path.read_text()), dict)
    except (json.JSONDecodeError, UnicodeDecodeError, OSError):
        ok = False
    return [] if ok else [f"metrics file {path.name} is unreadable"]


@dataclass
class StageOutput:
    """What a stage's compute returns: one dataset, small metrics, optional extra files, and warnings about the
    result (the runner logs them as the stage finishes; a study that calls compute itself keeps what it reports)."""

    dataset: xr.Dataset
    metrics: dict[str, Any]
    files: dict[str, bytes] = field(default_factory=dict)  # relative to the stage's extra folder
    warnings: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class Stage:
    name: str
    description: str
    sections: tuple[str, ...]
    inputs: tuple[str, ...]
    compute: str                      # "module:function"
    code: tuple[str, ...]             # repo-relative files or folders (all *.py inside)
    extra_folder: str | None = None   # e.g. "figures": files returned by compute land here
    exclude: tuple[str, ...] = ()     # "section.field" entries of its sections that it never reads
    check: str | None = None          # "module:function"(config): raises ConfigError if the stage cannot run on it

    def config_sections(self, config: PipelineConfig) -> dict[str, Any]:
        """The config this stage reads: its sections, less the excluded fields."""
        dump = config.model_dump(mode="json")
        out = {sec: dict(dump[sec]) for sec in self.sections}
        for dotted in self.exclude:
            sec, fld = dotted.split(".")
            out[sec].pop(fld)
        return out

    def load_compute(self) -> Callable[..., StageOutput]:
        module, func = self.compute.split(":")
        return getattr(importlib.import_module(module), func)

    def check_config(self, config: PipelineConfig) -> None:
        """The stage's own limits on the config (``check``), if it declares any."""
        if self.check is not None:
            module, func = self.check.split(":")
            getattr(importlib.import_module(module), func)(config)


def code_files(stage: Stage) -> list[Path]:
    files: list[Path] = []
    for rel in stage.code:
        p = REPO_ROOT / rel
        files.extend(sorted(p.rglob("*.py")) if p.is_dir() else [p])
    return files


def code_hashes(stage: Stage) -> dict[str, str]:
    """sha256 of each source file the stage depends on, keyed by repo-relative path."""
    return {_rel(f): hashlib.sha256(f.read_bytes()).hexdigest() for f in code_files(stage)}


def _rel(f: Path) -> str:
    return str(f.relative_to(REPO_ROOT)) if f.is_relative_to(REPO_ROOT) else str(f)


def _flatten(d: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(d, dict):
        out: dict[str, Any] = {}
        for k, v in d.items():
            out.update(_flatten(v, f"{prefix}{k}."))
        return out
    return {prefix[:-1]: d}


class Graph:
    """Stages in dependency order, bound to one config and one results folder."""

    def __init__(self, stages: list[Stage], config: PipelineConfig, results_root: str | Path = "results",
                 log: Callable[[str], None] | None = None, shared_cache: str | Path | None = None):
        """``shared_cache``: a folder of finished stage outputs keyed by cache key, shared between
        configs (a parameter sweep): a stage whose key is there is copied, not recomputed."""
        names = [s.name for s in stages]
        for s in stages:
            for i in s.inputs:
                if i not in names[: names.index(s.name)]:
                    raise ValueError(f"stage {s.name!r}: input {i!r} is not declared before it")
        self.stages = {s.name: s for s in stages}
        self.order = names
        self.config = config
        self.folder = Path(results_root) / config.name
        self.log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
        self.shared_cache = Path(shared_cache) if shared_cache else None

    # ---------------------------------------------------------------- paths
    def artefact_path(self, name: str) -> Path:
        return self.folder / f"{name}.nc"

    def metrics_path(self, name: str) -> Path:
        return self.folder / f"{name}.metrics.json"

    def stamp_path(self, name: str) -> Path:
        return self.folder / ".stamps" / f"{name}.json"

    def extra_path(self, name: str) -> Path | None:
        folder = self.stages[name].extra_folder
        return self.folder / folder if folder else None

    # ---------------------------------------------------------------- keys
    def _stamp(self, name: str) -> dict[str, Any] | None:
        p = self.stamp_path(name)
        if not p.is_file():
            return None
        try:
            return json.loads(p.read_text())
        except (json.JSONDecodeError, OSError):
            return None

    def upstream_hashes(self, name: str) -> dict[str, str | None]:
        out: dict[str, str | None] = {}
        for i in self.stages[name].inputs:
            st = self._stamp(i)
            out[i] = st["sha256"] if st else None
        return out

    def key_parts(self, name: str) -> dict[str, Any]:
        stage = self.stages[name]
        return {
            "stage": name,
            "schema": SCHEMA_VERSION,
            "config": stage.config_sections(self.config),
            "upstream": self.upstream_hashes(name),
            "code": code_hashes(stage),
        }

    @staticmethod
    def key_of(parts: dict[str, Any]) -> str:
        return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()

    def code_version(self, name: str, parts: dict[str, Any]) -> str:
        code = hashlib.sha256(json.dumps(parts["code"], sort_keys=True).encode()).hexdigest()
        return f"{__version__}+code.{code[:16]}"

    # ---------------------------------------------------------------- status
    def status(self, name: str) -> tuple[str, list[str]]:
        """('fresh' | 'stale' | 'missing', reasons)."""
        stamp = self._stamp(name)
        path = self.artefact_path(name)
        if stamp is None or not path.is_file():
            return "missing", ["no artefact yet" if not path.is_file() else "no stamp (interrupted run?)"]
        reasons: list[str] = []
        parts = self.key_parts(name)
        old = stamp.get("parts", {})
        new_cfg, old_cfg = _flatten(parts["config"]), _flatten(old.get("config", {}))
        for k in sorted(set(new_cfg) | set(old_cfg)):
            if new_cfg.get(k, "<absent>") != old_cfg.get(k, "<absent>"):
                reasons.append(f"config {k}: {old_cfg.get(k, '<absent>')!r} -> {new_cfg.get(k, '<absent>')!r}")
        for i, h in parts["upstream"].items():
            if h is None:
                reasons.append(f"input {i} is missing")
            elif old.get("upstream", {}).get(i) != h:
                reasons.append(f"input {i} changed")
        if old.get("schema") != parts["schema"]:
            reasons.append(f"schema version {old.get('schema')} -> {parts['schema']}")
        old_code = old.get("code", {})
        for f in sorted(set(parts["code"]) | set(old_code)):
            if parts["code"].get(f) != old_code.get(f):
                reasons.append(f"code {f} changed")
        if not reasons and sha256_file(path) != stamp.get("sha256"):
            reasons.append(f"artefact {path.name} was modified or truncated (hash mismatch)")
        extra = self.extra_path(name)
        for rel, h in sorted(stamp.get("files", {}).items()) if not reasons else ():
            f = extra / rel
            if not f.is_file():
                reasons.append(f"file {self.stages[name].extra_folder}/{rel} is missing")
            elif sha256_file(f) != h:
                reasons.append(f"file {self.stages[name].extra_folder}/{rel} was modified")
        if not reasons:  # its content is not checked: git may hold another run's, differing in wall_time_s only
            reasons += _metrics_problem(self.metrics_path(name))
        return ("stale", reasons) if reasons else ("fresh", [])

    # ---------------------------------------------------------------- running
    def needed(self, target: str) -> list[str]:
        """The target and everything upstream of it, in run order."""
        want = {target}
        for name in reversed(self.order):
            if name in want:
                want.update(self.stages[name].inputs)
        return [n for n in self.order if n in want]

    def run(self, target: str, force: bool = False) -> bool:
        """Make ``target`` fresh; returns True if anything was recomputed."""
        ran = False
        needed = self.needed(target)
        for name in needed:  # every stage's own limits first, before any of them runs
            self.stages[name].check_config(self.config)
        for name in needed:
            state, reasons = self.status(name)
            if state == "fresh" and not (force and name == target):
                self.log(f"[{name}] fresh, skipped")
                continue
            why = "; ".join(reasons[:3]) + (" ..." if len(reasons) > 3 else "") or "forced (--force)"
            if self._restore_shared(name):
                self.log(f"[{name}] {state}: {why} -> copied from the shared cache")
                continue
            self.log(f"[{name}] {state}: {why} -> running")
            stop = self._execute(name)
            self._store_shared(name)
            ran = True
            if stop:
                rest = ("it was the last stage asked for" if name == needed[-1]
                        else "the stages after it were not run")
                raise Interrupted(f"{stop_signal_name()} as [{name}] finished: it was written, {rest}")
        return ran

    def _execute(self, name: str) -> bool:
        """Run one stage and write its outputs; True if Ctrl-C or SIGTERM came as a stage with checkpoints finished
        (its outputs are written, and the run should stop)."""
        stage = self.stages[name]
        parts = self.key_parts(name)
        inputs: dict[str, xr.Dataset] = {}
        for i in stage.inputs:
            stamp = self._stamp(i)
            try:
                inputs[i] = read_artefact(self.artefact_path(i), stamp["sha256"] if stamp else None)
            except ArtefactError as exc:
                raise ArtefactError(f"[{name}] cannot read its input: {exc}") from None
        compute = stage.load_compute()
        kwargs = {}
        ckpt = None
        if "checkpoint" in inspect.signature(compute).parameters:
            ckpt = Checkpointer(self.folder / ".checkpoints" / f"{name}-{self.key_of(parts)[:16]}.npz",
                                self.config.execution.checkpoint_every_steps)
            kwargs["checkpoint"] = ckpt
        t0 = time.perf_counter()
        # a stage that takes checkpoints turns Ctrl-C and SIGTERM into a flag it reads between chunks (it writes a
        # checkpoint, then raises Interrupted); any other stage is stopped at once, before it writes anything
        with graceful_interrupt() if ckpt is not None else contextlib.nullcontext():
            try:
                out = compute(self.config, inputs, **kwargs)
            except Exception as exc:
                from pipeline.dem import InstabilityError  # loaded already: the stage's compute imports the engine
                if ckpt is not None and isinstance(exc, (StageError, InstabilityError)):
                    # this config's own outcome: a re-run would end the same way and a changed config has another
                    # key, so the checkpoint could only be resumed into the same failure, or be left behind
                    ckpt.clear()
                raise
            stop = ckpt is not None and interrupt_requested()  # it came as the stage finished: keep it, stop after
        wall = time.perf_counter() - t0
        for line in out.warnings:
            self.log(f"  [{name}] WARNING: {line}")
        digest = write_artefact(out.dataset, self.artefact_path(name), stage=name,
                                config_json=json.dumps(parts["config"], sort_keys=True, separators=(",", ":")),
                                upstream={k: v for k, v in parts["upstream"].items() if v},
                                code_version=self.code_version(name, parts))
        extra = self.extra_path(name)
        old_files = (self._stamp(name) or {}).get("files", {})
        for rel, data in sorted(out.files.items()):
            atomic_write_bytes(extra / rel, data)
        self._remove_old_files(name, old_files, out.files)
        files = {rel: hashlib.sha256(data).hexdigest() for rel, data in sorted(out.files.items())}
        metrics = {**out.metrics, "wall_time_s": round(wall, 3)}
        atomic_write_json(self.metrics_path(name), metrics, strict=True)
        atomic_write_json(self.stamp_path(name), {"key": self.key_of(parts), "parts": parts, "sha256": digest,
                                                  "files": files})
        if ckpt is not None:
            ckpt.clear()
        self.log(f"[{name}] wrote {self.artefact_path(name)} in {wall:.1f} s")
        return stop

    def _remove_old_files(self, name: str, old_files: dict[str, str], new_files) -> None:
        """Remove the files the stage wrote for an earlier config (its last stamp lists them) that the new run did
        not write again, e.g. the PDFs of a format no longer asked for; nothing else in the folder."""
        for rel in sorted(set(old_files) - set(new_files)):
            f = self.extra_path(name) / rel
            if f.is_file():
                f.unlink()

    # ---------------------------------------------------------------- shared cache
    def _shared_entry(self, name: str) -> Path | None:
        if self.shared_cache is None:
            return None
        return self.shared_cache / name / self.key_of(self.key_parts(name))

    def _store_shared(self, name: str) -> None:
        entry = self._shared_entry(name)
        if entry is None or ((entry / "stamp.json").is_file()
                             and "files" in json.loads((entry / "stamp.json").read_text())):
            return  # complete (an entry of an older version, whose stamp does not list its files, is replaced)
        atomic_write_bytes(entry / "artefact.nc", self.artefact_path(name).read_bytes())
        atomic_write_bytes(entry / "metrics.json", self.metrics_path(name).read_bytes())
        extra = self.extra_path(name)
        for rel in sorted((self._stamp(name) or {}).get("files", {})):  # the stage's own files, no one else's
            atomic_write_bytes(entry / "extra" / rel, (extra / rel).read_bytes())
        atomic_write_bytes(entry / "stamp.json", self.stamp_path(name).read_bytes())  # last: marks it complete

    def _restore_shared(self, name: str) -> bool:
        entry = self._shared_entry(name)
        if entry is None or not (entry / "stamp.json").is_file():
            return False
        stamp = json.loads((entry / "stamp.json").read_text())
        files = stamp.get("files")
        if self.extra_path(name) is not None and files is None:
            return False  # an entry from before stamps listed the files: which of its files are the stage's is unknown
        if sha256_file(entry / "artefact.nc") != stamp["sha256"] or any(
                not (entry / "extra" / rel).is_file() or sha256_file(entry / "extra" / rel) != h
                for rel, h in (files or {}).items()) or _metrics_problem(entry / "metrics.json"):
            self.log(f"[{name}] shared cache entry {entry} is damaged; recomputing")
            return False
        old_files = (self._stamp(name) or {}).get("files", {})
        atomic_write_bytes(self.artefact_path(name), (entry / "artefact.nc").read_bytes())
        self._remove_old_files(name, old_files, files or {})
        for rel in sorted(files or {}):  # the stage's own files only
            atomic_write_bytes(self.extra_path(name) / rel, (entry / "extra" / rel).read_bytes())
        atomic_write_bytes(self.metrics_path(name), (entry / "metrics.json").read_bytes())
        atomic_write_bytes(self.stamp_path(name), (entry / "stamp.json").read_bytes())
        return True

    def metrics(self) -> dict[str, dict[str, Any]]:
        """Every stage's metrics that exist; ArtefactError for a damaged file (its stage re-runs: ``status``)."""
        out = {}
        for name in self.order:
            p = self.metrics_path(name)
            if p.is_file():
                problem = _metrics_problem(p)
                if problem:
                    raise ArtefactError(f"{problem[0]}: {p} (`python -m pipeline all`, with the same --config and "
                                        f"--results, re-runs {name} and rewrites it)")
                out[name] = json.loads(p.read_text())
        return out
