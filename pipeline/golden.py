"""Golden artefacts: the smoke config's stage artefacts, committed under ``tests/golden/``.

CI regenerates them and compares with :func:`compare` at zero tolerance (the pipeline is
deterministic bit for bit); provenance attributes that name code versions and upstream
hashes are left out of the comparison, so only a change of results fails.  ``python -m
pipeline bless`` regenerates the references deliberately after a physics change.
"""
from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

from pipeline.diff import PROVENANCE, diff_files
from pipeline.graph import REPO_ROOT

GOLDEN = REPO_ROOT / "tests" / "golden"
#: stages whose artefacts are references (figures are pictures of the same data)
GOLDEN_STAGES = ("packing", "consolidation", "biaxial", "voidcells", "slip")


def compare(results_folder: Path, golden_folder: Path) -> dict[str, list[str]]:
    """Per stage, the differences between a fresh artefact and its reference ([] = identical)."""
    from pipeline.diff import _open, diff_datasets
    out = {}
    for stage in GOLDEN_STAGES:
        out[stage] = diff_datasets(_open(results_folder / f"{stage}.nc"), _open(golden_folder / f"{stage}.nc"),
                                   ignore_attrs=PROVENANCE)
    return out


def bless(config: str = "configs/smoke.yaml") -> int:
    from pipeline.config import load_config
    from pipeline.graph import Graph
    from stages import STAGES
    cfg = load_config(config)
    with tempfile.TemporaryDirectory() as tmp:
        graph = Graph(STAGES, cfg, tmp)
        graph.run(GOLDEN_STAGES[-1])
        target = GOLDEN / cfg.name
        target.mkdir(parents=True, exist_ok=True)
        for stage in GOLDEN_STAGES:
            old = target / f"{stage}.nc"
            changes = diff_files(graph.artefact_path(stage), old) if old.is_file() else ["new reference"]
            shutil.copyfile(graph.artefact_path(stage), old)
            print(f"blessed {old.relative_to(REPO_ROOT)}: {len(changes)} change(s)", file=sys.stderr)
    return 0
