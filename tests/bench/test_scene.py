"""LAMMPS peer bench, the parts that need no LAMMPS: test scene, data file, log parser."""
import numpy as np
import pytest

from pipeline.bench.lammps import disc_masses, parse_log, write_lammps_data
from pipeline.bench.scene import hex_scene

RHO, THICK = 2000.0, 1.0


def test_hex_scene_geometry():
    pos, r, H = hex_scene(10, n_rows=8, seed=3)
    assert pos.shape == (80, 2) and r.shape == (80,) and H.shape == (2, 2)
    assert np.all(pos >= 0) and np.all(pos < np.diag(H))
    assert abs(np.median(2 * r) - 4e-3) < 1e-4
    # overlaps of lattice neighbours: small, mostly positive
    L = np.diag(H)
    d = pos[:, None, :] - pos[None, :, :]
    d -= np.round(d / L) * L
    dist = np.hypot(d[..., 0], d[..., 1]) + np.eye(len(r)) * 1.0
    ov = (r[:, None] + r[None, :] - dist)[np.triu_indices(len(r), 1)]
    assert ov.max() < 0.04 * 4e-3
    assert (ov > 0).sum() > 2 * len(r)  # > 4 contacts per disc


def test_data_file_density_column(tmp_path):
    pos, r, H = hex_scene(4, n_rows=4)
    path = write_lammps_data(tmp_path / "s.data", pos, r, H, RHO, THICK)
    lines = path.read_text().splitlines()
    atoms = np.array([[float(w) for w in ln.split()] for ln in lines[lines.index("Atoms # sphere") + 2:]])
    d, dens = atoms[:, 2], atoms[:, 3]
    # LAMMPS's read_data mass formula for atom_style sphere: dens * 4/3 pi (d/2)^3
    np.testing.assert_allclose(dens * 4 / 3 * np.pi * (d / 2) ** 3, disc_masses(r, RHO, THICK), rtol=1e-14)


def test_parse_log_picks_last_run():
    text = ("LAMMPS (29 Sep 2021 - Update 2)\nLoop time of 1.5 on 1 procs for 100 steps with 10 atoms\n"
            "Neighbor list builds = 3\nDangerous builds = 0\n"
            "Loop time of 2.0 on 1 procs for 1000 steps with 10 atoms\nNeighbor list builds = 7\n"
            "Dangerous builds = 1\nBENCH sigma_yy 12.5\n")
    res = parse_log(text)
    assert res["lammps_ms_per_step"] == pytest.approx(2.0)
    assert res["lammps_neighbour_builds"] == 7 and res["lammps_dangerous_builds"] == 1
    assert res["lammps_version"] == "29 Sep 2021 - Update 2" and res["lammps_sigma_yy"] == 12.5


def test_tile_scene_keeps_the_medium():
    from pipeline.bench.scene import tile_scene
    pos, r, H = hex_scene(6, n_rows=4, seed=2)
    p2, r2, H2 = tile_scene(pos, r, H, 2, 3)
    assert p2.shape == (6 * len(r), 2) and np.allclose(np.diag(H2), [2 * H[0, 0], 3 * H[1, 1]])
    assert np.all(p2 >= 0) and np.all(p2 < np.diag(H2))
    np.testing.assert_array_equal(r2[:len(r)], r)
    np.testing.assert_allclose(p2[len(r):2 * len(r)], pos + [H[0, 0], 0.0])
