"""LAMMPS peer bench against a real LAMMPS: the whole module is skipped where no lmp is on PATH."""
import numpy as np
import pytest

from pipeline.bench.lammps import gamma_n_for, lammps_available, run_lammps
from pipeline.bench.scene import hex_scene

RHO, THICK, KN = 2000.0, 1.0, 2.5e8
pytestmark = pytest.mark.skipif(lammps_available() is None, reason="LAMMPS (lmp) not on PATH")

PARAMS = dict(density=RHO, thickness=THICK, kn=KN, kt=0.25 * KN, friction=0.5, normal_damping=0.1,
              dt=1e-6)


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    pos, r, H = hex_scene(16, n_rows=16, seed=1)  # 256 discs
    wd = tmp_path_factory.mktemp("lmp")
    res = run_lammps(pos, r, H, **PARAMS, axial_strain_rate=20.0, steps=300, warmup=100, workdir=wd)
    return pos, r, H, res, wd


def test_timings_positive(small_run):
    pos, r, H, res, _ = small_run
    assert res["lammps_ms_per_step"] > 0
    assert res["lammps_steps"] == 300
    assert res["lammps_particles"] == len(r)
    assert res["lammps_neighbour_builds"] is not None and res["lammps_neighbour_builds"] >= 0
    assert res["lammps_dangerous_builds"] == 0
    assert res["lammps_version"]


def test_default_skin_is_the_config_default(small_run):
    from pipeline.config import IntegrationConfig
    _, r, _, res, _ = small_run
    assert res["lammps_skin"] == pytest.approx(IntegrationConfig().skin_ratio * 2.0 * np.median(r), rel=1e-12)


def test_disc_mass_is_rho_pi_r2_t(small_run):
    pos, r, H, res, _ = small_run
    m = RHO * np.pi * r ** 2 * THICK
    assert res["lammps_mass1"] == pytest.approx(m[0], rel=1e-9)
    assert res["lammps_mass_total"] == pytest.approx(m.sum(), rel=1e-9)


def test_initial_stress_matches_contact_sum(small_run):
    """Step 0 (v = 0, no shear history): sigma = (1/(A t)) sum_c kn delta n (x) l; checks LAMMPS's
    2D volume convention (area) and the N/m -> Pa conversion."""
    pos, r, H, res, _ = small_run
    L = np.diag(H)
    i, j = np.triu_indices(len(r), 1)
    d = pos[j] - pos[i]
    d -= np.round(d / L) * L
    dist = np.hypot(d[:, 0], d[:, 1])
    ov = r[i] + r[j] - dist
    c = ov > 0
    f = (KN * ov[c] / dist[c])[:, None] * d[c]  # repulsive force on j, along l = d
    sig = f.T @ d[c] / (L[0] * L[1] * THICK)
    t0 = res["lammps_thermo_initial"]
    assert t0["Step"] == 0
    assert t0["v_syy"] == pytest.approx(sig[1, 1], rel=1e-8)
    assert t0["v_sxx"] == pytest.approx(sig[0, 0], rel=1e-8)
    assert t0["v_syy_atom"] == pytest.approx(sig[1, 1], rel=1e-8)


def test_compression_gives_positive_vertical_stress(small_run):
    pos, r, H, res, _ = small_run
    assert res["lammps_sigma_yy"] > 0
    assert res["lammps_sigma_yy_atom"] == pytest.approx(res["lammps_sigma_yy"], rel=1e-6)
    # compressed along y with fixed width: sigma_yy grows above its initial value and above sigma_xx
    assert res["lammps_sigma_yy"] > res["lammps_thermo_initial"]["v_syy"]
    assert res["lammps_sigma_yy"] > res["lammps_sigma_xx"]
    # engineering strain rate: Ly = Ly0 (1 - rate t)
    assert res["lammps_ly"] == pytest.approx(H[1, 1] * (1 - 20.0 * 400 * 1e-6), rel=1e-9)


def test_gamma_n_gives_beta_for_median_pair(small_run):
    pos, r, H, res, _ = small_run
    g, meff, how, (bmin, bmax) = gamma_n_for(pos, r, H, density=RHO, thickness=THICK, kn=KN,
                                             normal_damping=0.1)
    assert how == "median contact pair" and g == res["lammps_gamma_n"]
    assert 0.5 * g * np.sqrt(meff / KN) == pytest.approx(0.1, rel=1e-12)
    assert bmin <= 0.1 <= bmax


def test_failure_raises_with_lammps_output(tmp_path):
    pos, r, H = hex_scene(6, n_rows=6)
    with pytest.raises(RuntimeError, match="(?s)LAMMPS failed.*ERROR.*pair_style"):
        # a negative friction coefficient is rejected by LAMMPS itself ("Illegal pair_style command")
        run_lammps(pos, r, H, **{**PARAMS, "friction": -1.0}, axial_strain_rate=1.0, steps=10, warmup=0,
                   workdir=tmp_path)

