"""Atomic, described, hash-checked artefacts."""
import os

import numpy as np
import pytest
import xarray as xr

from pipeline import artefacts
from pipeline.artefacts import ArtefactError, read_artefact, sha256_file, var, write_artefact


def _ds(scale=1.0):
    return xr.Dataset({"x": var(("n",), np.linspace(0, 1, 100) * scale, "m", "a length")})


def _write(ds, path):
    return write_artefact(ds, path, stage="s", config_json="{}", upstream={}, code_version="v")


class TestWrite:
    def test_same_dataset_gives_identical_bytes(self, tmp_path):
        a, b = tmp_path / "a.nc", tmp_path / "b.nc"
        assert _write(_ds(), a) == _write(_ds(), b) == sha256_file(a)
        assert a.read_bytes() == b.read_bytes()

    def test_undescribed_variable_is_refused(self, tmp_path):
        ds = xr.Dataset({"x": (("n",), np.zeros(3))})
        with pytest.raises(ArtefactError, match="units"):
            _write(ds, tmp_path / "a.nc")

    def test_text_needs_a_long_name_but_no_units_and_numbers_need_both(self, tmp_path):
        _write(xr.Dataset(coords={"stage": var(("stage",), ["a", "b"], None, "loading stage")}), tmp_path / "t.nc")
        for bad, what in ((var(("n",), [1.0, 2.0], None, "a length"), "x"),
                          (xr.Variable(("n",), np.array(["a", "b"]), attrs={"units": "1"}), "x")):
            with pytest.raises(ArtefactError, match="without units/long_name: x"):
                _write(xr.Dataset({what: bad}), tmp_path / "b.nc")
        assert not (tmp_path / "b.nc").exists()

    def test_crash_during_write_keeps_the_old_file(self, tmp_path, monkeypatch):
        path = tmp_path / "a.nc"
        _write(_ds(), path)
        before = path.read_bytes()

        def fail(src, dst):
            raise OSError(28, "No space left on device")
        monkeypatch.setattr(artefacts.os, "replace", fail)
        with pytest.raises(OSError, match="No space"):
            _write(_ds(2.0), path)
        assert path.read_bytes() == before
        assert [p.name for p in tmp_path.iterdir()] == ["a.nc"]


class TestRead:
    def test_round_trip(self, tmp_path):
        digest = _write(_ds(), tmp_path / "a.nc")
        ds = read_artefact(tmp_path / "a.nc", digest)
        assert np.array_equal(ds.x.values, _ds().x.values) and ds.x.attrs["units"] == "m"

    def test_truncated_file_is_reported(self, tmp_path):
        p = tmp_path / "a.nc"
        _write(_ds(), p)
        p.write_bytes(p.read_bytes()[:200])
        with pytest.raises(ArtefactError, match="unreadable"):
            read_artefact(p)

    def test_hash_mismatch_is_reported(self, tmp_path):
        p = tmp_path / "a.nc"
        _write(_ds(), p)
        with pytest.raises(ArtefactError, match="hash mismatch"):
            read_artefact(p, "0" * 64)

    def test_old_schema_is_reported(self, tmp_path):
        p = tmp_path / "a.nc"
        ds = _ds()
        ds.attrs["schema_version"] = 0
        ds.to_netcdf(p)
        with pytest.raises(ArtefactError, match="schema version 0"):
            read_artefact(p)

    def test_missing_file(self, tmp_path):
        with pytest.raises(ArtefactError, match="missing"):
            read_artefact(tmp_path / "nope.nc")


class TestMetricsJson:
    def test_non_finite_numbers_are_written_as_null_and_the_file_is_strict_json(self, tmp_path):
        import json

        from pipeline.artefacts import atomic_write_json

        p = tmp_path / "m.json"
        atomic_write_json(p, {"p": float("nan"), "x": np.float64(np.inf), "v": np.array([1.5, np.nan]),
                              "n": np.int64(3), "ok": 0.25, "nested": {"t": (-np.inf, 2.0)}}, strict=True)

        def refuse(name):
            raise ValueError(f"{name} in the file")
        got = json.loads(p.read_text(), parse_constant=refuse)
        assert got == {"p": None, "x": None, "v": [1.5, None], "n": 3, "ok": 0.25, "nested": {"t": [None, 2.0]}}
