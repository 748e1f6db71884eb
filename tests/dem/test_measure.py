"""Stress, coordination and rattlers against analytic answers."""
import numpy as np
import pytest

from pipeline.dem import ContactLaw, Simulation

from .helpers import KN, KT, RHO, THICK


def hex_lattice(nx, ny, R, delta):
    a = 2 * R - delta
    pos = [[(i + 0.5 * (k % 2)) * a, k * a * np.sqrt(3) / 2] for k in range(ny) for i in range(nx)]
    return np.array(pos) + 0.1 * a, np.diag([nx * a, ny * a * np.sqrt(3) / 2]), a


def test_hexagonal_lattice_stress():
    """Each disc has 6 contacts of force kn delta along the lattice directions; per disc (area sqrt3/2 a^2)
    the 3 contacts it owns give sum n n^T = 3/2 I, so sigma = (3/2) kn delta a / (sqrt3/2 a^2 t) I:
    p = sqrt(3) kn delta / (a t)."""
    R, delta = 1.5e-3, 2e-5
    pos, H, a = hex_lattice(8, 6, R, delta)
    sim = Simulation(pos, np.full(len(pos), R), H, density=RHO, thickness=THICK,
                     law=ContactLaw(KN, KT, 0.5), dt=1e-6)
    m = sim.measure()
    p = np.sqrt(3) * KN * delta / (a * THICK)
    np.testing.assert_allclose(m["stress"], p * np.eye(2), rtol=0, atol=1e-10 * p)
    assert m["n_contacts"] == 3 * len(pos)
    assert m["coordination"] == 6.0 and m["coordination_no_rattlers"] == 6.0
    assert m["unbalanced_force_ratio"] < 1e-12
    assert m["mean_overlap"] == pytest.approx(delta, rel=1e-9)
    assert m["max_overlap"] == pytest.approx(delta, rel=1e-9)
    assert m["elastic_normal"] == pytest.approx(3 * len(pos) * 0.5 * KN * delta ** 2, rel=1e-9)
    solid = len(pos) * np.pi * R ** 2
    assert m["void_ratio"] == pytest.approx((np.linalg.det(H) - solid) / solid, rel=1e-12)


@pytest.mark.parametrize("as_vectors", [False, True], ids=["scalar springs", "spring vectors"])
def test_rotating_scene_rotates_stress(packing, as_vectors):
    """Turning the scene a quarter turn turns the stress; springs given as scalars along t (unchanged by the
    turn) or as arbitrary force vectors (turned with the scene; their component along t is taken)."""
    st = packing
    law = ContactLaw(KN, KT, 0.5)
    rng = np.random.default_rng(0)
    k = len(st["contact_i"])
    springs = rng.normal(0, 20.0, (k, 2) if as_vectors else k)  # arbitrary tangential history
    contacts = dict(i=st["contact_i"], j=st["contact_j"], shift=st["contact_shift"], spring=springs)
    H = st["cell"]
    a = Simulation(st["positions"], st["radii"], H, density=RHO, thickness=THICK, law=law, dt=1e-6,
                   contacts=contacts)
    Rm = np.array([[0.0, -1.0], [1.0, 0.0]])
    # the rotated lattice of periods (0, Lx), (-Ly, 0) is the lattice of diag(Ly, Lx)
    H2 = np.diag([H[1, 1], H[0, 0]])
    S = st["contact_shift"]
    contacts2 = dict(i=st["contact_i"], j=st["contact_j"], shift=np.stack([-S[:, 1], S[:, 0]], 1),
                     spring=springs @ Rm.T if as_vectors else springs)
    b = Simulation(st["positions"] @ Rm.T, st["radii"], H2, density=RHO, thickness=THICK, law=law, dt=1e-6,
                   contacts=contacts2)
    sa, sb = a.measure()["stress"], b.measure()["stress"]
    assert abs(sa[0, 1]) > 1e3  # the springs make it anisotropic and non-symmetric
    np.testing.assert_allclose(sb, Rm @ sa @ Rm.T, rtol=0, atol=1e-9 * np.abs(sa).max())


def test_rattlers_removed_iteratively():
    R, delta = 1e-3, 1e-5
    # a chain of three touching discs: ends have 1 contact, then the middle has 0
    pos = np.array([[0.01, 0.01], [0.01 + 2 * R - delta, 0.01], [0.01 + 4 * R - 2 * delta, 0.01]])
    sim = Simulation(pos, np.full(3, R), np.diag([0.05, 0.05]), density=RHO, thickness=THICK,
                     law=ContactLaw(KN, KT, 0.5), dt=1e-6)
    m = sim.measure()
    assert m["n_contacts"] == 2 and m["coordination"] == pytest.approx(4 / 3)
    assert m["coordination_no_rattlers"] == 0.0
    # lattice with a vacancy and a loose disc in it: the loose disc is the only rattler
    pos, H, a = hex_lattice(6, 6, R, delta)
    pos = np.vstack([pos[:14], pos[15:], pos[14]])
    r = np.concatenate([np.full(35, R), [0.5 * R]])
    sim = Simulation(pos, r, H, density=RHO, thickness=THICK, law=ContactLaw(KN, 0.0, 0.0), dt=1e-6)
    m = sim.measure()
    assert m["n_contacts"] == 3 * 36 - 6
    assert m["coordination_no_rattlers"] == pytest.approx(2 * (3 * 36 - 6) / 35)
    assert m["coordination"] == pytest.approx(2 * (3 * 36 - 6) / 36)


class TestSpringInput:
    """Springs given as (K, 2) force vectors are read by their component along t = (-n_y, n_x)."""

    def test_vector_along_t_gives_its_signed_length_and_along_n_gives_zero(self):
        from pipeline.dem.simulation import _spring_along_tangent
        b = np.array([[3.0, 4.0], [0.0, -2.0]])  # branches; n = b / |b|
        n = b / np.linalg.norm(b, axis=1)[:, None]
        t = np.stack([-n[:, 1], n[:, 0]], 1)
        s = np.array([7.0, -5.0])
        np.testing.assert_allclose(_spring_along_tangent(s[:, None] * t, 2, lambda: b), s, rtol=1e-15)
        np.testing.assert_allclose(_spring_along_tangent(s[:, None] * n, 2, lambda: b), 0.0, atol=1e-14)
        np.testing.assert_array_equal(_spring_along_tangent(s, 2, lambda: 1 / 0), s)  # scalars: no geometry needed

    def test_wrong_shape_names_both_accepted_shapes(self):
        from pipeline.dem.simulation import _spring_along_tangent
        with pytest.raises(ValueError, match=r"\(3,\) N.*\(3, 2\) N"):
            _spring_along_tangent(np.zeros(6), 3, lambda: np.zeros((3, 2)))


def test_kinetic_energies_of_given_velocities():
    """E_k = sum m |v|^2 / 2 with m = rho pi r^2 t, E_rot = sum I w^2 / 2 with I = m r^2 / 2 (discs), against a
    sum in exact rationals; |v|^2 keeps the bits of numpy's (v ** 2).sum(1), special values included."""
    from fractions import Fraction

    from pipeline.dem.measure import speed2
    R, delta = 1.5e-3, 2e-5
    pos, H, a = hex_lattice(8, 6, R, delta)
    rng = np.random.default_rng(3)
    n = len(pos)
    radii = R * (1.0 + 0.1 * rng.random(n))
    v = rng.normal(0.0, 0.2, (n, 2))
    w = rng.normal(0.0, 50.0, n)
    sim = Simulation(pos, radii, H, density=RHO, thickness=THICK, law=ContactLaw(KN, KT, 0.5), dt=1e-6,
                     velocities=v, spins=w)
    m = sim.measure()
    mass = [Fraction(RHO) * Fraction(np.pi) * Fraction(r) ** 2 * Fraction(THICK) for r in radii]
    ek = sum(mk * (Fraction(x) ** 2 + Fraction(y) ** 2) for mk, (x, y) in zip(mass, v)) / 2
    er = sum(mk * Fraction(r) ** 2 / 2 * Fraction(s) ** 2 for mk, r, s in zip(mass, radii, w)) / 2
    assert m["kinetic_energy"] == pytest.approx(float(ek), rel=1e-13)
    assert m["rotational_kinetic_energy"] == pytest.approx(float(er), rel=1e-13)
    odd = np.array([[np.inf, 1.0], [np.nan, 0.0], [-0.0, -0.0], [5e-324, -3e-308], [1e200, 1e200], [-2.5, 3.0]])
    with np.errstate(over="ignore"):  # 1e200 ** 2 overflows to inf in both
        np.testing.assert_array_equal(speed2(odd).view(np.int64), (odd ** 2).sum(1).view(np.int64))
    np.testing.assert_array_equal(speed2(v).view(np.int64), (v ** 2).sum(1).view(np.int64))


class TestServoResponse:
    """measure.servo_response (D, E) against the contact law itself: the stress of one force evaluation with a cell
    rate L = diag(rate_0, rate_1), less that without. With dt = 0 (no spring increment, no cell change) the
    difference is -D rate, exactly linear while no dashpot clips the normal force; with the dashpots off and the
    cell moved by L dt, it is -E dt rate up to the terms of order sigma / E that servo_response leaves out."""

    @staticmethod
    def _stress_at(sim, rates, dt):
        nl, la, k = sim._nl, sim._law_arr, sim.kernels()
        Hdot = np.diag(np.asarray(rates) * np.diag(sim._H))
        H = sim._H + Hdot * dt
        M = np.zeros((2, 2))
        k.pair_damping(nl.meta[0], nl.i, nl.j, sim._inv_m, la[0], la[3], sim._cdamp)
        k.pair_forces(nl.meta[0], nl.i, nl.j, nl.S, sim._s, sim._v, sim._w, sim._r, sim._inv_m, H, Hdot,
                      nl.spring.copy(), sim._fpair, sim._tcp, sim._delta.copy(), sim._fn, sim._inc.copy(),
                      sim._cdamp, la[0], la[1], la[2], la[3], la[4], dt, np.inf, la[2] > 0, True, False, sim._F,
                      sim._tq, M, sim._energy.copy())
        return M @ H.T / (abs(np.linalg.det(H)) * sim.thickness)

    @staticmethod
    def _scene(packing, friction, beta_n, beta_t):
        law = ContactLaw(KN, KT, friction, normal_damping=beta_n, tangential_damping=beta_t)
        sim = Simulation.from_state(packing, density=RHO, thickness=THICK, law=law, dt=1e-6)
        sim.threads = 1
        nl = sim._nl
        if friction:  # every other contact's spring past its Coulomb cap: those slide, without tangential terms
            k = np.flatnonzero(sim._inc[:nl.n_pairs])[::2]
            nl.spring[k] = 1.5 * friction * KN * sim._delta[k] * np.where(k % 4 == 0, 1.0, -1.0)
        return sim

    @staticmethod
    def _response(sim):
        from pipeline.dem.measure import servo_response
        nl, law = sim._nl, sim.law
        return servo_response(nl.meta[0], nl.i, nl.j, nl.S, sim._s, sim._H, sim._inv_m, sim._inc, sim._delta,
                              nl.spring, law.kn, law.kt, law.friction, law.normal_damping, law.tangential_damping,
                              sim.thickness)

    @pytest.mark.parametrize("friction, beta_t", [(0.0, 0.0), (0.5, 0.2)], ids=["normal dashpots", "both dashpots"])
    def test_the_dashpots_answer_as_the_contact_law_does(self, packing, friction, beta_t):
        sim = self._scene(packing, friction, 0.3, beta_t)
        D, _ = self._response(sim)
        base = self._stress_at(sim, (0.0, 0.0), 0.0)
        rate = 1e-3  # 1/s: ~1e-6 m/s at the contacts, far below any clip
        for b in range(2):
            got = -(self._stress_at(sim, np.eye(2)[b] * rate, 0.0) - base) / rate
            np.testing.assert_allclose([got[0, 0], got[1, 1]], D[:, b], rtol=1e-5)
        assert np.all(np.linalg.eigvalsh(D) > 0)
        if beta_t == 0:  # normal dashpots alone: D_01 = (1/V) sum c_n b_x^2 b_y^2 / |b|^2 > 0
            assert D[0, 1] > 0

    def test_the_springs_answer_with_the_affine_stiffness(self, packing):
        sim = self._scene(packing, 0.0, 0.0, 0.0)
        D, E = self._response(sim)
        np.testing.assert_array_equal(D, 0.0)
        dt, rate = 1e-6, 1e-3
        base = self._stress_at(sim, (0.0, 0.0), dt)
        sigma = float(np.trace(base)) / 2
        for b in range(2):
            got = -(self._stress_at(sim, np.eye(2)[b] * rate, dt) - base) / (rate * dt)
            # left out: the change of b and V, of order sigma (here ~1 % of E)
            np.testing.assert_allclose([got[0, 0], got[1, 1]], E[:, b], rtol=0, atol=3 * sigma)
            assert 3 * sigma < 0.05 * E[b, b]

    def test_a_spring_the_law_left_at_its_cap_counts_as_sliding(self, packing):
        """A sliding spring is stored at the cap mu (kn delta), rounded as the law rounds it (mu kn delta rounds
        otherwise for many contacts at mu = 0.3): no tangential terms, as without friction."""
        with_friction = self._scene(packing, 0.3, 0.3, 0.2)
        nl = with_friction._nl
        k = np.flatnonzero(with_friction._inc[:nl.n_pairs])
        nl.spring[k] = 0.3 * (KN * with_friction._delta[k]) * np.where(k % 2 == 0, 1.0, -1.0)
        assert np.any(0.3 * KN * with_friction._delta[k] != 0.3 * (KN * with_friction._delta[k]))
        D, E = self._response(with_friction)
        D0, E0 = self._response(self._scene(packing, 0.0, 0.3, 0.2))
        np.testing.assert_array_equal(D, D0)
        np.testing.assert_array_equal(E, E0)

    def test_the_sticking_springs_add_their_tangential_stiffness(self, packing):
        """With a small friction coefficient the tangential forces are small (so are their terms of order sigma), but
        a sticking spring's stiffness kt is whole: the friction scene's response less the frictionless one's is
        the tangential part of E, sliding contacts (half of them) left out. The rate is small enough that no
        sticking spring reaches its cap within the step."""
        dt, rate = 1e-6, 1e-5
        got, E = [], []
        for friction in (0.0, 1e-3):
            sim = self._scene(packing, friction, 0.0, 0.0)
            sim._v[:] = 0.0  # at rest, so that only the cell's rate moves the tiny springs (none starts to slide)
            sim._w[:] = 0.0
            if friction:  # _scene's springs at 1.5 x the cap: those contacts slide
                assert np.sum(np.abs(sim._nl.spring) > 0) > 0.4 * np.sum(sim._inc[:sim._nl.n_pairs])
            base = self._stress_at(sim, (0.0, 0.0), dt)
            got.append([-(self._stress_at(sim, np.eye(2)[b] * rate, dt) - base) / (rate * dt) for b in range(2)])
            E.append(self._response(sim)[1])
        tangential = E[1] - E[0]
        for b in range(2):
            diff = got[1][b] - got[0][b]
            # the sliding springs' forces (1.5e-3 of the normal ones) still add terms of order 1e-3 sigma
            np.testing.assert_allclose([diff[0, 0], diff[1, 1]], tangential[:, b], rtol=1e-3)
        assert tangential[0, 0] > 0 and tangential[1, 1] > 0 and tangential[0, 1] == pytest.approx(-tangential[0, 0])
