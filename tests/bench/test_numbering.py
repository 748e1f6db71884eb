"""``bench --numbering`` (pipeline.bench.numbering): the two numberings of one scene, in one process, and what it
refuses before any work."""
import numpy as np
import pytest

from pipeline.bench import numbering, run
from tests.bench.helpers import bench_args, hex_bench_scene


def test_the_three_numberings_of_one_scene(monkeypatch):
    from pipeline.dem.space import spatial_order
    seen = []

    def permute(sc, order):
        seen.append(order)
        return run.permute_scene(sc, order)

    scene = hex_bench_scene(20)
    monkeypatch.setattr(numbering, "build_scene", lambda cfg, n, packing, sort, log: (scene, "hex"))
    monkeypatch.setattr(numbering, "permute_scene", permute)
    res = numbering.bench_numbering(bench_args("--numbering", "--steps", "3", "--warmup", "2", "--repeats", "3"))
    assert res["particles"] == 400 and res["threads"] == 1 and res["clock"] == "thread CPU time"
    morton, packed, rand = seen
    assert np.array_equal(morton, spatial_order(scene["positions"], scene["cell"]))
    assert np.array_equal(packed, np.arange(400))  # the scene's own numbering
    assert np.array_equal(rand, np.random.default_rng(numbering.RANDOM_SEED).permutation(400))
    assert not np.array_equal(morton, packed)  # the hex scene is built row by row, not along the curve
    for label in ("", "packed_", "random_"):
        runs = res[label + "ms_per_step_runs"]
        assert len(runs) == 3 and res[label + "ms_per_step"] == min(runs)
        assert res[label + "neighbour_rebuilds"] >= 0
    for label in ("packed", "random"):
        assert res[f"ratio_{label}"] == pytest.approx(res[f"{label}_ms_per_step"] / res["ms_per_step"])
        ratios = np.array(res[f"{label}_ms_per_step_runs"]) / np.array(res["ms_per_step_runs"])
        assert res[f"ratio_{label}_median"] == pytest.approx(np.median(ratios))


@pytest.mark.parametrize("extra, code, message", [
    (["--no-sort"], 2, "--numbering sets the numbering itself"),
    (["--vs-lammps"], 2, "--numbering cannot be combined with --vs-lammps"),
    (["--speedup", "--threads", "2"], 2, "--speedup and --numbering are separate measurements"),
])
def test_refused_before_any_work(capsys, monkeypatch, extra, code, message):
    monkeypatch.setattr(numbering, "build_scene", lambda *a, **k: pytest.fail("built a scene"))
    assert run.main(bench_args("--numbering", *extra)) == code
    assert message in capsys.readouterr().err


def _lattice_run(moved):
    """A biaxial-like Dataset of two snapshot pairs on a 64 x 64 square lattice (reduced positions), the contacts
    of each snapshot the lattice neighbours of where the discs are then; in the second pair's snapshot the discs
    sit at the sites of ``moved`` (a permutation: disc p at site moved[p])."""
    import xarray as xr
    m = 64
    site = (np.stack(np.meshgrid(np.arange(m), np.arange(m), indexing="ij"), -1).reshape(-1, 2) + 0.5) / m
    right = np.arange(m * m).reshape(m, m)
    nb = np.concatenate([np.stack([right.ravel(), np.roll(right, -1, 0).ravel()], 1),
                         np.stack([right.ravel(), np.roll(right, -1, 1).ravel()], 1)])  # site pairs
    disc_at = np.empty(m * m, np.int64)
    disc_at[moved] = np.arange(m * m)  # the disc sitting at each site in the moved snapshot
    reduced = np.stack([site, site, site[moved], site[moved]])
    contacts = [nb, disc_at[nb]]
    off = np.array([0, len(nb), 2 * len(nb)])
    return xr.Dataset({
        "snapshot_reduced": (("snapshot", "particle", "axis"), reduced),
        "snapshot_cell": (("snapshot", "row", "col"), np.tile(np.eye(2), (4, 1, 1))),
        "snapshot_axial_strain": (("snapshot",), np.array([0.0, 1e-4, 0.1, 0.1001])),
        "pair_first": (("pair",), np.array([0, 2])), "pair_contact_offset": (("pair_edge",), off),
        "contact_i": (("snapshot_contact",), np.concatenate([c[:, 0] for c in contacts])),
        "contact_j": (("snapshot_contact",), np.concatenate([c[:, 1] for c in contacts]))})


class TestLocalityThroughRun:
    def test_discs_that_stay_put_keep_the_fresh_numbering(self):
        rows = numbering.locality_through_run(_lattice_run(np.arange(64 * 64)))
        assert [r["snapshot"] for r in rows] == [0, 2] and rows[1]["axial_strain"] == 0.1
        for r in rows:
            assert r["kept_median_gap"] == r["fresh_median_gap"] and r["kept_far_share"] == r["fresh_far_share"]
        assert rows[0]["kept_far_share"] < 0.1  # a Morton numbering of a lattice: few neighbours a block apart
        assert rows[0]["kept_beyond_near_share"] < 0.3

    def test_shuffled_discs_lose_the_numbering_they_kept(self):
        rows = numbering.locality_through_run(_lattice_run(np.random.default_rng(0).permutation(64 * 64)))
        first, moved = rows
        assert moved["fresh_far_share"] == pytest.approx(first["fresh_far_share"])  # a fresh curve is local again
        assert moved["kept_far_share"] > 0.5 and moved["kept_median_gap"] > 800  # the kept one is random: 0.56, ~1200
        assert moved["kept_beyond_near_share"] > 0.9 > moved["fresh_beyond_near_share"]

    def test_prints_a_table(self, tmp_path, capsys):
        path = tmp_path / "biaxial.nc"
        _lattice_run(np.arange(64 * 64)).to_netcdf(path)
        assert numbering.main([str(path), "--every", "1"]) == 0
        lines = capsys.readouterr().out.splitlines()
        assert len(lines) == 4 and lines[2].startswith("| 0.000 |") and lines[3].startswith("| 0.100 |")

    def test_an_artefact_without_snapshot_pairs_is_refused(self, tmp_path, capsys):
        path = tmp_path / "biaxial.nc"
        run_ = _lattice_run(np.arange(64 * 64))
        run_.isel(pair=slice(0, 0), snapshot_contact=slice(0, 0)).assign(
            pair_contact_offset=("pair_edge", np.array([0]))).to_netcdf(path)
        assert numbering.main([str(path)]) == 1
        assert "no snapshot pairs" in capsys.readouterr().err
