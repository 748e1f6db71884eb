"""Self-describing NetCDF artefacts: atomic writes, content hashes, schema checks.

Each stage writes one NetCDF file (netCDF4 engine) whose attributes carry the schema
version, the stage name, the resolved config sections as JSON, the upstream artefacts'
hashes and the code version.  Nothing time-dependent goes in, so the same inputs give
byte-identical files.  Writes go to a temporary file in the same folder, are flushed and
fsync'ed, then renamed over the target: a reader sees the old file or the new one.
"""
from __future__ import annotations

import errno
import hashlib
import json
import os
import signal
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

#: Bump when the layout of any artefact changes; older artefacts are then re-made.
SCHEMA_VERSION = 2


class ArtefactError(RuntimeError):
    """An artefact is missing, unreadable, corrupted or from an older schema."""


def _umask_mode() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _fault(tag: str) -> None:
    """Test hooks, half-way through a write: PIPELINE_FAULT=<tag> kills this process (a crash),
    PIPELINE_FAULT=enospc:<tag> fails it as a full disk would."""
    fault = os.environ.get("PIPELINE_FAULT")
    if fault == tag:
        os.kill(os.getpid(), signal.SIGKILL)
    if fault == f"enospc:{tag}":
        raise OSError(errno.ENOSPC, "No space left on device")


def atomic_write_bytes(path: str | Path, data: bytes, fault_tag: str = "file") -> None:
    """Write ``data`` to ``path`` via a temporary sibling, fsync and rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, _umask_mode())  # mkstemp makes 0600; artefacts are shared like any file
        with os.fdopen(fd, "wb") as f:
            f.write(data[: len(data) // 2])
            f.flush()
            _fault(fault_tag)
            f.write(data[len(data) // 2:])
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        _unlink_quietly(tmp)
        raise


def atomic_write_json(path: str | Path, obj: Any, *, strict: bool = False) -> None:
    """obj as JSON; strict: NaN and infinities (which JSON has no literal for) are written as null, as metrics
    files must be for other readers (a stamp keeps Python's NaN / Infinity: its config values are compared)."""
    if strict:
        text = json.dumps(_finite_or_none(obj), indent=2, sort_keys=True, default=_json_default, allow_nan=False)
    else:
        text = json.dumps(obj, indent=2, sort_keys=True, default=_json_default)
    atomic_write_bytes(path, (text + "\n").encode())


def _finite_or_none(o):
    """o with every non-finite float (also numpy's, also in arrays) replaced by None, containers rebuilt."""
    if isinstance(o, np.ndarray):
        o = o.tolist()
    elif isinstance(o, np.generic):
        o = o.item()
    if isinstance(o, float):
        return o if np.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _finite_or_none(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite_or_none(v) for v in o]
    return o


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _unlink_quietly(p) -> None:
    try:
        os.unlink(p)
    except FileNotFoundError:
        pass


def check_described(ds: xr.Dataset) -> None:
    """Every variable and coordinate must carry a ``long_name``, and ``units`` unless it holds text."""
    missing = [name for name, var in {**ds.data_vars, **ds.coords}.items()
               if "long_name" not in var.attrs or ("units" not in var.attrs and var.dtype.kind not in "USO")]
    if missing:
        raise ArtefactError(f"variables without units/long_name: {', '.join(map(str, missing))}")


def write_artefact(ds: xr.Dataset, path: str | Path, *, stage: str, config_json: str,
                   upstream: dict[str, str], code_version: str) -> str:
    """Stamp ``ds`` with provenance and write it atomically; returns the file's sha256."""
    check_described(ds)
    ds = ds.copy()
    ds.attrs.update({
        "schema_version": SCHEMA_VERSION,
        "stage": stage,
        "config": config_json,
        "upstream_sha256": json.dumps(upstream, sort_keys=True),
        "code_version": code_version,
        "conventions": ("SI units unless a variable's units attribute names another (angles in degree); stress and "
                        "strain compression-positive; axis 1 = x, axis 2 = y"),
    })
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.fchmod(fd, _umask_mode())
    os.close(fd)
    try:
        encoding = {name: {"zlib": True, "complevel": 1} for name, v in ds.data_vars.items()
                    if v.dtype.kind in "fiub" and v.size > 64}
        ds.to_netcdf(tmp, engine="netcdf4", encoding=encoding)
        _fault("artefact")
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        digest = sha256_file(tmp)
        os.replace(tmp, path)
    except BaseException:
        _unlink_quietly(tmp)
        raise
    return digest


def read_artefact(path: str | Path, expected_sha256: str | None = None) -> xr.Dataset:
    """Load an artefact fully into memory, checking its hash and schema version."""
    path = Path(path)
    if not path.is_file():
        raise ArtefactError(f"missing artefact {path} (run its stage first)")
    if expected_sha256 is not None and sha256_file(path) != expected_sha256:
        raise ArtefactError(f"{path} has been changed since it was written (hash mismatch)")
    try:
        with xr.open_dataset(path, engine="netcdf4") as ds:
            ds = ds.load()
    except Exception as exc:  # netCDF4 raises OSError/RuntimeError/ValueError for damaged files
        raise ArtefactError(f"{path} is unreadable ({type(exc).__name__}: {exc}); delete it or re-run its stage") from None
    version = ds.attrs.get("schema_version")
    if version != SCHEMA_VERSION:
        raise ArtefactError(f"{path} has schema version {version}, this code writes {SCHEMA_VERSION}; re-run its stage")
    return ds


def var(dims, data, units: str | None, long_name: str, **attrs) -> xr.Variable:
    """A described variable: ``var(("step",), x, "Pa", "axial stress")``; units None for text (CF gives it none)."""
    described = {"long_name": long_name} if units is None else {"units": units, "long_name": long_name}
    return xr.Variable(dims, np.asarray(data), attrs={**described, **attrs})
