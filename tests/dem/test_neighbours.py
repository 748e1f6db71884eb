import numpy as np
import pytest

from pipeline.dem import CellControl, ContactLaw, Simulation
from pipeline.dem import neighbours as nb
from pipeline.dem.space import wrap

from .helpers import KN, KT, RHO, THICK, random_gas


def _listed(nl):
    k = nl.n_pairs
    return {(int(a), int(b), int(c), int(d)) for a, b, (c, d) in zip(nl.i[:k], nl.j[:k], nl.S[:k])}


def _check_sorted_and_csr(nl, n):
    k = nl.n_pairs
    keys = list(zip(nl.i[:k], nl.j[:k], nl.S[:k, 0], nl.S[:k, 1]))
    assert keys == sorted(keys)
    assert len(set(keys)) == k
    for p in range(n):
        ent = nl.csr_ent[nl.csr_start[p]:nl.csr_start[p + 1]]
        ks = ent >> 1
        assert np.all(np.diff(ks) >= 0)
        for e in ent:
            kk, role = e >> 1, e & 1
            assert (nl.j[kk] if role else nl.i[kk]) == p


@pytest.mark.parametrize("shear", [0.0, 0.3, -0.45])
def test_matches_brute_force_random_and_sheared(shear):
    rng = np.random.default_rng(1)
    n = 150
    r = rng.uniform(0.5e-3, 1.5e-3, n)
    H = np.array([[0.04, shear * 0.04], [0.0, 0.035]])
    s = rng.random((n, 2))
    img = rng.integers(-3, 4, (n, 2))
    skin = 0.4e-3
    nl = nb.allocate(s, img, r, H, skin)
    assert not nl.overflow and nl.meta[3] == 0  # cell-list path
    assert _listed(nl) == nb.brute_force_pairs(s, r, H, skin)
    _check_sorted_and_csr(nl, n)


def test_small_cell_self_images():
    # cell thinner than 3 cutoffs: all-image path, including a disc touching its own image
    r = np.array([1.0e-3, 0.6e-3, 0.8e-3])
    H = np.array([[2.2e-3, 0.5e-3], [0.0, 6e-3]])
    s = np.array([[0.1, 0.2], [0.6, 0.5], [0.3, 0.8]])
    img = np.zeros((3, 2), np.int64)
    skin = 0.3e-3
    nl = nb.allocate(s, img, r, H, skin)
    assert nl.meta[3] == 1
    ref = nb.brute_force_pairs(s, r, H, skin)
    assert any(i == j for i, j, _, _ in ref)
    assert _listed(nl) == ref
    _check_sorted_and_csr(nl, 3)


class TestShiftRange:
    """Image shifts are int8 (nb.SHIFT_INT): a cell whose shifts could leave that range is refused up front."""

    R = np.array([1.0e-3, 0.6e-3, 0.8e-3])
    S = np.array([[0.1, 0.2], [0.6, 0.5], [0.3, 0.8]])
    SKIN = 0.3e-3

    def _thinnest(self):
        """The face height at the limit: ceil(cut / (h/2)) + 1 + ceil(skin / (h/2)) + 2 = SHIFT_MAX."""
        cut = 2 * self.R.max() + self.SKIN
        return 2 * (cut + self.SKIN) / (nb.SHIFT_MAX - 5), cut

    def test_the_thinnest_allowed_cell_lists_every_image_exactly(self):
        h, cut = self._thinnest()
        H = np.array([[h * (1 + 1e-9), 0.0], [0.0, 6e-3]])
        nl = nb.allocate(self.S, np.zeros((3, 2), np.int64), self.R, H, self.SKIN)
        assert nl.S.dtype == nb.SHIFT_INT and int(np.abs(nl.S[:nl.n_pairs].astype(np.int64)).max()) >= int(cut / h)
        assert _listed(nl) == nb.brute_force_pairs(self.S, self.R, H, self.SKIN)

    def test_a_thinner_cell_is_refused_with_the_size_it_needs(self):
        h, _ = self._thinnest()
        H = np.array([[h * 0.97, 0.0], [0.0, 6e-3]])
        with pytest.raises(ValueError, match="too thin for the neighbour cutoff.*at least"):
            nb.allocate(self.S, np.zeros((3, 2), np.int64), self.R, H, self.SKIN)

    def test_a_large_skin_counts_its_wraps(self):
        # the same cell passes with no skin to speak of and is refused with a skin of many face heights
        H = np.array([[1.2e-3, 0.0], [0.0, 6e-3]])
        nb.allocate(self.S, np.zeros((3, 2), np.int64), self.R, H, 1e-5)
        with pytest.raises(ValueError, match="too thin"):
            nb.allocate(self.S, np.zeros((3, 2), np.int64), self.R, H, 0.08)

    @pytest.mark.parametrize("shift", [200, -128])
    def test_a_contact_shift_out_of_range_is_refused(self, shift):
        H = np.array([[5e-3, 0.0], [0.0, 6e-3]])
        hist = (np.array([0]), np.array([1]), np.array([[shift, 0]]), np.array([0.0]))
        with pytest.raises(ValueError, match="image shift exceeds"):
            nb.allocate(self.S, np.zeros((3, 2), np.int64), self.R, H, self.SKIN, history=hist)
        int8_hist = (hist[0], hist[1], np.array([[-128, 0]], np.int8), hist[3])  # abs(-128) is -128 in int8
        with pytest.raises(ValueError, match="image shift exceeds"):
            nb.allocate(self.S, np.zeros((3, 2), np.int64), self.R, H, self.SKIN, history=int8_hist)


def test_overflow_flag_and_grow():
    rng = np.random.default_rng(2)
    n = 200
    r = np.full(n, 1e-3)
    H = np.diag([0.03, 0.03])
    s = rng.random((n, 2))
    img = np.zeros((n, 2), np.int64)
    nl = nb.allocate(s, img, r, H, 1e-3, capacity=8)  # fixed capacity: grows internally until it fits
    assert not nl.overflow
    small = nb._empty(n, 8, nl.head.shape[0], 1e-3, 1e-3)
    nb.update(small, s, img, r, H)
    assert small.overflow
    big = nb.grow(nl, s, img, r, H)
    assert big.capacity > nl.capacity and _listed(big) == _listed(nl)


def test_simulation_counts_its_list_builds_through_growths():
    """Simulation.neighbour_rebuilds: 1 at construction, then +1 per rebuild, and a growth after an overflow
    (a compressed gas outgrows its list) keeps counting instead of starting again at 1."""
    pos, r, H = random_gas(300, solid_fraction=0.3, seed=5)
    sim = Simulation(pos, r, H, density=RHO, thickness=THICK, law=ContactLaw(KN, KT, 0.5, local_damping=0.1),
                     dt=1e-6, skin=0.2e-3)
    assert sim.neighbour_rebuilds == 1
    assert sim.listed_pairs == len(nb.brute_force_pairs(sim._s, r, sim.cell, sim.skin))
    ctrl = CellControl(("strain", "strain"), strain_rate=(40.0, 40.0))
    counts, grew = [1], 0
    for _ in range(8):
        cap = sim._nl.capacity
        sim.run(500, ctrl, record_every=500)
        grew += sim._nl.capacity > cap
        counts.append(sim.neighbour_rebuilds)
    assert grew >= 1 and counts[-1] > 10
    assert all(b > a for a, b in zip(counts, counts[1:]))  # every block rebuilt, so every count is higher


def test_list_stays_valid_through_rebuilds_on_deforming_sheared_cell():
    pos, r, H = random_gas(120, solid_fraction=0.5, seed=3)
    H = H.copy()
    H[0, 1] = 0.35 * H[0, 0]  # sheared cell (off-diagonal entry stays fixed)
    rng = np.random.default_rng(4)
    law = ContactLaw(KN, KT, 0.5, local_damping=0.1)
    sim = Simulation(pos, r, H, density=RHO, thickness=THICK, law=law, dt=1e-6, skin=0.2e-3,
                     velocities=rng.normal(0, 0.5, (120, 2)))
    ctrl = CellControl(("strain", "strain"), strain_rate=(20.0, -15.0))
    rebuilds0 = sim._nl.meta[2]
    for _ in range(15):
        sim.run(400, ctrl, record_every=400)
        nl = sim._nl
        listed = _listed(nl)
        # every pair within contact distance (+ the remaining skin margin, 0 here) must be listed
        touching = nb.brute_force_pairs(sim._s, r, sim.cell, 0.0)
        assert touching <= listed
        _check_sorted_and_csr(nl, 120)
    assert sim._nl.meta[2] - rebuilds0 > 5  # the scene did rebuild many times
    nl = sim._nl.copy()
    nb.update(nl, sim._s, sim._img, r, sim.cell)
    assert _listed(nl) == nb.brute_force_pairs(sim._s, r, sim.cell, nl.skin)


def _unwrapped_keys(nl, img):
    """{(i, j, T): spring} with T = S - img_j + img_i, the shift that does not change when discs wrap."""
    k = nl.n_pairs
    i, j = nl.i[:k].astype(np.int64), nl.j[:k].astype(np.int64)
    T = nl.S[:k] - img[j] + img[i]
    return {(int(a), int(b), int(c), int(d)): sp for a, b, (c, d), sp in zip(i, j, T, nl.spring[:k])}


def test_spring_history_survives_wraps_and_rebuild():
    rng = np.random.default_rng(5)
    n = 60
    r = rng.uniform(0.8e-3, 1.2e-3, n)
    H = np.diag([0.02, 0.02])
    s, img = wrap(rng.random((n, 2)))
    nl = nb.allocate(s, img, r, H, 0.5e-3)
    k = nl.n_pairs
    nl.spring[:k] = rng.normal(size=k)
    before = _unwrapped_keys(nl, img)
    # move every disc across the boundary as the drift does: s wraps, the image counters take the cells, and
    # each wrapped disc's pairs' shifts move with it (shift_pairs), so every branch d = s_j - s_i + S is unchanged
    s2, w = wrap(s + 0.5)
    img2 = img + w
    S_before = nl.S[:k].copy()
    for p in range(n):
        for a in range(2):
            if w[p, a]:
                nb.shift_pairs(p, a, int(w[p, a]), nl.csr_start, nl.csr_ent, nl.S)
    ii, jj = nl.i[:k].astype(np.int64), nl.j[:k].astype(np.int64)
    # the same branches up to the rounding of s + 0.5 (wrong by whole cells without the moved shifts)
    np.testing.assert_allclose((s2[jj] - s2[ii]) + nl.S[:k], (s[jj] - s[ii]) + S_before, rtol=0, atol=1e-12)
    assert np.any(nl.S[:k] != S_before)  # some shifts did move
    nb.update(nl, s2, img2, r, H)  # the rebuild finds the same pairs and keeps their springs
    after = _unwrapped_keys(nl, img2)
    assert set(after) == set(before)
    for key in before:
        assert after[key] == before[key]
    assert _listed(nl) == nb.brute_force_pairs(s2, r, H, nl.skin)


def test_shift_pairs_moves_each_role_and_leaves_a_self_image_pair():
    # a thin cell (all-image path): disc 1 touches its own image and has pairs where it is i and where it is j;
    # disc 3 touches only its own image
    r = np.array([1.0e-3, 1.05e-3, 0.8e-3, 1.1e-3])
    H = np.array([[2.3e-3, 0.0], [0.0, 9e-3]])
    s = np.array([[0.5, 0.1], [0.2, 0.32], [0.6, 0.5], [0.4, 0.75]])
    nl = nb.allocate(s, np.zeros((4, 2), np.int64), r, H, 0.3e-3)
    k = nl.n_pairs
    i, j = nl.i[:k], nl.j[:k]
    own = (i == 1) & (j == 1)
    as_i = (i == 1) & (j != 1)
    as_j = (j == 1) & (i != 1)
    others = (i != 1) & (j != 1)
    assert own.any() and as_i.any() and as_j.any() and others.any()  # every case is present
    S0 = nl.S[:k].copy()
    nb.shift_pairs(1, 0, 3, nl.csr_start, nl.csr_ent, nl.S)
    S1 = nl.S[:k]
    np.testing.assert_array_equal(S1[own], S0[own])
    np.testing.assert_array_equal(S1[as_i, 0], S0[as_i, 0] - 3)
    np.testing.assert_array_equal(S1[as_j, 0], S0[as_j, 0] + 3)
    np.testing.assert_array_equal(S1[others], S0[others])
    np.testing.assert_array_equal(S1[:, 1], S0[:, 1])


def test_drift_moves_the_shifts_of_wrapping_discs_between_rebuilds():
    # a skin wide enough that the list is never rebuilt, so nothing but the drift's wraps keeps the shifts right
    pos, r, H = random_gas(120, solid_fraction=0.5, seed=3)
    rng = np.random.default_rng(8)
    sim = Simulation(pos, r, H, density=RHO, thickness=THICK, law=ContactLaw(KN, KT, 0.5), dt=1e-6, skin=3e-3,
                     velocities=rng.normal(0, 1.0, (120, 2)))
    img0, rebuilds0 = sim._img.copy(), int(sim._nl.meta[2])
    sim.run(300, CellControl(("strain", "strain"), strain_rate=(0.0, 0.0)), record_every=300)
    nl = sim._nl
    assert int(nl.meta[2]) == rebuilds0  # no rebuild
    assert np.count_nonzero(sim._img != img0) >= 3  # several discs wrapped
    k = nl.n_pairs
    i, j = nl.i[:k].astype(np.int64), nl.j[:k].astype(np.int64)
    b = (sim._s[j] - sim._s[i] + nl.S[:k]) @ np.asarray(sim.cell).T
    # every listed branch is still a short one (a shift one cell off would give a branch of about a cell)
    assert np.hypot(b[:, 0], b[:, 1]).max() < 2 * r.max() + 2 * nl.skin
    assert nb.brute_force_pairs(sim._s, r, sim.cell, 0.0) <= _listed(nl)


class TestSkinBound:
    """bound_reset / bound_advance / rebuild_excluded: the speed bound that lets the step loop skip the
    displacement measure (integrate._run_block), against the measure itself (max_displacement2)."""

    def _scene(self, H_offdiag=0.0):
        pos, r, H = random_gas(120, solid_fraction=0.5, seed=3)
        H = H.copy()
        H[0, 1] = H_offdiag * H[0, 0]
        law = ContactLaw(KN, KT, 0.5, local_damping=0.1)
        v = np.random.default_rng(4).normal(0, 0.5, (120, 2))
        sim = Simulation(pos, r, H, density=RHO, thickness=THICK, law=law, dt=1e-6, skin=0.2e-3, velocities=v)
        return sim, CellControl(("strain", "strain"), strain_rate=(20.0, -15.0))

    def test_bounds_every_displacement_on_a_deforming_cell(self):
        """Step by step on a compressed/extended cell with fast discs: the bound is never below the largest
        measured displacement, and it settles most steps (it is not vacuous)."""
        sim, ctrl = self._scene()
        nl = sim._nl
        bd = np.empty(nb.N_BOUND)
        nb.bound_reset(bd, sim._H, np.sqrt(nb.max_displacement2(0, 120, sim._s, sim._img, sim._H, nl.s_ref,
                                                                nl.img_ref)))
        settled = rebuilds = 0
        ratios = []
        for _ in range(600):
            speed = np.hypot(np.abs(sim._v[:, 0]).max(), np.abs(sim._v[:, 1]).max())  # what the drift reads
            before = int(nl.meta[2])
            sim.run(1, ctrl, record_every=1)
            nl = sim._nl
            if int(nl.meta[2]) != before:
                rebuilds += 1
                nb.bound_reset(bd, sim._H, 0.0)
                continue
            u = nb.bound_advance(bd, sim._H, speed, sim.dt)
            m = np.sqrt(nb.max_displacement2(0, 120, sim._s, sim._img, sim._H, nl.s_ref, nl.img_ref))
            assert u >= m
            ratios.append(m / u)
            if nb.rebuild_excluded(u, sim._H, nl.H_ref, nl.skin, nl.r_max):
                settled += 1
                assert not nb.rebuild_due(m * m, sim._H, nl.H_ref, nl.skin, nl.r_max)
        assert rebuilds >= 3 and settled > 0.5 * 600
        assert max(ratios) > 0.3  # and not far above the displacement it bounds

    def test_refuses_where_it_does_not_apply(self):
        """A sheared cell (the cell factor assumes a diagonal one), a NaN speed, dt <= 0 or a bound started in
        a degenerate cell give inf, which never settles a step; with no displacement and no cell change a
        rebuild is excluded."""
        H = np.diag([0.04, 0.03])
        bd = np.empty(nb.N_BOUND)
        nb.bound_reset(bd, H, 0.0)
        assert nb.rebuild_excluded(0.0, H, H, 1e-4, 1e-3)
        assert np.isfinite(nb.bound_advance(bd, H, 1.0, 1e-6))
        assert nb.bound_advance(bd, H, np.nan, 1e-6) == np.inf
        sheared = H.copy()
        sheared[0, 1] = 0.01
        nb.bound_reset(bd, sheared, 0.0)
        assert nb.bound_advance(bd, sheared, 1.0, 1e-6) == np.inf
        nb.bound_reset(bd, H, 0.0)
        assert nb.bound_advance(bd, H, 1.0, -1e-6) == np.inf and nb.bound_advance(bd, H, 1.0, 0.0) == np.inf
        nb.bound_reset(bd, np.diag([0.0, 0.03]), 0.0)  # started in a degenerate cell: no cell factor
        assert nb.bound_advance(bd, H, 1.0, 1e-6) == np.inf
        assert not nb.rebuild_excluded(np.inf, H, H, 1e-4, 1e-3)
        assert not nb.rebuild_excluded(np.nan, H, H, 1e-4, 1e-3)
        # the widened bound grows with the speed and with the cell's range (rho)
        nb.bound_reset(bd, H, 1e-5)
        u1 = nb.bound_advance(bd, H, 1.0, 1e-6)
        assert 1e-5 + 1e-6 <= u1 < (1e-5 + 1e-6) * (1 + 1e-8)
        u2 = nb.bound_advance(bd, np.diag([0.041, 0.03]), 1.0, 1e-6)
        assert u2 >= (1e-5 + 2e-6) * 0.041 / 0.04

    def test_sheared_cell_measures_every_step(self):
        """Off the bound's domain the step loop measures on every step (integrate._run_block, out[4])."""
        sim, ctrl = self._scene(H_offdiag=0.35)
        sim.run(50, ctrl, record_every=50)
        assert sim.displacement_measures == 50
        flat, ctrl = self._scene()
        flat.run(50, ctrl, record_every=50)
        assert 1 <= flat.displacement_measures < 25
