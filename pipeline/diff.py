"""Compare two artefacts variable by variable and attribute by attribute."""
from __future__ import annotations

import numpy as np
import xarray as xr

from pipeline.artefacts import ArtefactError

#: attributes that change with the code (its hash, the upstream files' hashes) while the data stay the same
PROVENANCE = ("code_version", "upstream_sha256")


def _open(path) -> xr.Dataset:
    try:
        with xr.open_dataset(path, engine="netcdf4") as ds:
            return ds.load()
    except FileNotFoundError:
        raise ArtefactError(f"no such artefact: {path}") from None
    except Exception as exc:
        raise ArtefactError(f"{path} is unreadable ({type(exc).__name__}: {exc})") from None


def diff_datasets(a: xr.Dataset, b: xr.Dataset, rtol: float = 0.0, atol: float = 0.0,
                  ignore_attrs: tuple[str, ...] = ()) -> list[str]:
    """Differences beyond |a - b| <= atol + rtol |b| (NaN equal to NaN); [] if none. Two stages' artefacts differ in
    that alone (a list of every variable of each would only hide it)."""
    stages = a.attrs.get("stage"), b.attrs.get("stage")
    if None not in stages and stages[0] != stages[1]:
        return [f"artefacts of different stages: {stages[0]!r} and {stages[1]!r} (compare two artefacts of one stage)"]
    out: list[str] = []
    for k in sorted(set(a.attrs) | set(b.attrs)):
        if k in ignore_attrs:
            continue
        va, vb = a.attrs.get(k, "<absent>"), b.attrs.get(k, "<absent>")
        if not _attr_equal(va, vb):
            out.append(f"attribute {k}: {_short(va)} != {_short(vb)}")
    names_a = set(a.variables)
    names_b = set(b.variables)
    for n in sorted(names_a - names_b):
        out.append(f"variable {n}: only in the first")
    for n in sorted(names_b - names_a):
        out.append(f"variable {n}: only in the second")
    for n in sorted(names_a & names_b):
        va, vb = a.variables[n], b.variables[n]
        if va.dims != vb.dims or va.shape != vb.shape:
            out.append(f"variable {n}: dims {va.dims}{va.shape} != {vb.dims}{vb.shape}")
            continue
        for k in sorted(set(va.attrs) | set(vb.attrs)):
            if not _attr_equal(va.attrs.get(k), vb.attrs.get(k)):
                out.append(f"variable {n} attribute {k}: {_short(va.attrs.get(k))} != {_short(vb.attrs.get(k))}")
        x, y = np.asarray(va.values), np.asarray(vb.values)
        if x.dtype.kind in "fc" or y.dtype.kind in "fc":
            x64, y64 = x.astype(np.float64), y.astype(np.float64)
            finite = np.isfinite(x64) & np.isfinite(y64)
            with np.errstate(invalid="ignore", over="ignore"):
                err = np.where(finite, np.abs(x64 - y64), 0.0)
                close = finite & (err <= atol + rtol * np.abs(y64))
            # NaN equals NaN and inf equals inf; any other non-finite value differs from what it meets, at any tolerance
            bad = ~close & ~(np.isnan(x64) & np.isnan(y64)) & ~(x64 == y64)
            if bad.any():
                at = lambda flat: tuple(int(i) for i in np.unravel_index(flat, err.shape)) if err.ndim else ()  # noqa: E731
                numbers = bad & finite
                line = f"variable {n}: {int(bad.sum())} of {x.size} values differ"
                if numbers.any():
                    scale = np.maximum(np.abs(y64), np.finfo(float).tiny)
                    line += (f"; max abs {np.max(err[numbers]):.3g} (at {at(np.argmax(np.where(numbers, err, -1.0)))}),"
                             f" max rel {np.max((err / scale)[numbers]):.3g}")
                others = bad & ~finite  # NaN or inf against another value: no size to the difference
                if others.any():
                    line += f"; {int(others.sum())} NaN or inf against another value (first at {at(np.argmax(others))})"
                out.append(line)
        elif not np.array_equal(x, y):
            out.append(f"variable {n}: {int(np.sum(x != y))} of {x.size} values differ")
    return out


def _attr_equal(x, y) -> bool:
    try:
        return bool(np.array_equal(np.asarray(x), np.asarray(y)))
    except Exception:
        return x == y


def _short(v, n: int = 80) -> str:
    s = repr(v.item() if isinstance(v, np.generic) else v)  # 2.5, not np.float64(2.5)
    return s if len(s) <= n else s[: n - 3] + "..."


def diff_files(path_a, path_b, rtol: float = 0.0, atol: float = 0.0, ignore_attrs: tuple[str, ...] = ()) -> list[str]:
    return diff_datasets(_open(path_a), _open(path_b), rtol, atol, ignore_attrs)
