"""Contact law against analytic answers (head-on impact, press and shear), periodic invariance, and an
independent NumPy implementation of the whole law over many pairs."""
import numpy as np
import pytest

from pipeline.dem import CellControl, ContactLaw, Simulation
from pipeline.dem import neighbours as nb
from pipeline.dem.contact import E_FRICTION, N_ENERGY
from pipeline.dem.kernels import Features, step_kernels
from pipeline.dem.space import to_reduced

from .helpers import KN, KT, RHO, THICK

R = 1.5e-3
L = 0.05
FIXED = CellControl(("strain", "strain"))
GENERAL = step_kernels(Features.general(parallel=True))  # the build that runs every law


def _head_on(zeta, v0=0.1, dt=1e-8):
    gap = 2e-7
    pos = np.array([[0.02, 0.025], [0.02 + 2 * R + gap, 0.025]])
    law = ContactLaw(KN, KT, 0.0, normal_damping=zeta)
    sim = Simulation(pos, [R, R], np.diag([L, L]), density=RHO, thickness=THICK, law=law, dt=dt,
                     velocities=[[v0 / 2, 0.0], [-v0 / 2, 0.0]])
    m = RHO * np.pi * R * R * THICK
    meff = m / 2
    w0 = np.sqrt(KN / meff)
    n_steps = int((gap / v0 + 2.5 * np.pi / w0) / dt)
    rec = sim.run(n_steps, FIXED, record_every=1)
    assert rec["n_contacts"][-1] == 0
    duration = rec["n_contacts"].sum() * dt
    st = sim.state()
    e = (st["velocities"][1, 0] - st["velocities"][0, 0]) / v0
    return duration, e, w0, v0


def test_head_on_undamped():
    duration, e, w0, _ = _head_on(0.0)
    assert duration == pytest.approx(np.pi / w0, rel=2e-3)
    assert e == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize("zeta", [0.1, 0.4])
def test_head_on_damped(zeta):
    """Linear dashpot with the force clipped at zero: the discs leave the force-free at t*, where
    kn x + c x' = 0, i.e. tan(wd t*) = -2 zeta sqrt(1-zeta^2) / (1 - 2 zeta^2); then e = -x'(t*)/v0 and the
    overlap lasts t* + x(t*) / (e v0) (x the damped-oscillator overlap, wd = w0 sqrt(1 - zeta^2))."""
    duration, e, w0, v0 = _head_on(zeta)
    q = np.sqrt(1 - zeta ** 2)
    wd = w0 * q
    ts = (np.pi - np.arctan(2 * zeta * q / (1 - 2 * zeta ** 2))) / wd
    decay = np.exp(-zeta * w0 * ts)
    e_ref = -decay * (np.cos(wd * ts) - zeta / q * np.sin(wd * ts))
    x_ts = v0 / wd * decay * np.sin(wd * ts)
    assert e == pytest.approx(e_ref, rel=3e-3)
    assert duration == pytest.approx(ts + x_ts / (e_ref * v0), rel=3e-3)
    # the textbook (unclipped) restitution is lower: the clip only removes attraction
    assert e > np.exp(-zeta * np.pi / q)


def _pair_scene(pos, radii, H, skin=0.5e-3):
    H = np.asarray(H, float)
    s = to_reduced(np.asarray(pos, float), H)
    img = np.zeros_like(s, dtype=np.int64)
    nl = nb.allocate(s, img, np.asarray(radii, float), H, skin)
    cap = nl.capacity
    work = dict(fpair=np.zeros((cap, 2)), tcp=np.zeros(cap), delta=np.zeros(cap), fn=np.zeros(cap),
                inc=np.zeros(cap, np.uint8), cdamp=np.zeros(cap), M=np.zeros((2, 2)), energy=np.zeros(N_ENERGY))
    return s, img, nl, work


def _eval(s, v, w, r, H, nl, work, law, dt, update=True):
    m = RHO * np.pi * np.asarray(r) ** 2 * THICK
    GENERAL.pair_damping(nl.meta[0], nl.i, nl.j, 1.0 / m, law.kn, law.normal_damping, work["cdamp"])
    GENERAL.pair_forces(nl.meta[0], nl.i, nl.j, nl.S, s, v, w, np.asarray(r, float), 1.0 / m, H, np.zeros((2, 2)),
                nl.spring, work["fpair"], work["tcp"], work["delta"], work["fn"], work["inc"], work["cdamp"],
                law.kn, law.kt,
                law.friction, law.normal_damping, law.tangential_damping, dt, np.inf, law.friction > 0, update, True,
                np.zeros((len(r), 2)), np.zeros(len(r)), work["M"], work["energy"])


def test_pressed_and_sheared_follows_spring_then_slides():
    delta = 3e-5
    H = np.diag([L, L])
    pos = [[0.02, 0.02], [0.02 + 2 * R - delta, 0.02]]
    r = np.array([R, R])
    s, img, nl, work = _pair_scene(pos, r, H)
    law = ContactLaw(KN, KT, 0.5)
    dt, u = 1e-6, 0.01  # disc 1 slides along +y at u relative to disc 0, geometry held fixed
    v = np.array([[0.0, 0.0], [0.0, u]])
    w = np.zeros(2)
    cap = law.friction * KN * delta
    slip_start = cap / (KT * u * dt)  # steps until the Coulomb cap
    ft, slip = [], 0.0
    for n in range(1, int(2.5 * slip_start)):
        _eval(s, v, w, r, H, nl, work, law, dt)
        assert work["fn"][0] == pytest.approx(KN * delta, rel=1e-9)
        assert work["fpair"][0, 0] == pytest.approx(KN * delta, rel=1e-9)
        ft.append(work["fpair"][0, 1])
        expected = -min(KT * u * dt * n, cap)
        assert ft[-1] == pytest.approx(expected, rel=1e-9, abs=1e-9 * cap)
        if KT * u * dt * n > cap:
            slip += u * dt
    # friction dissipation = mu Fn x slip distance once sliding steadily (first step is partial)
    assert work["energy"][E_FRICTION] == pytest.approx(cap * slip, rel=2.0 / (1.5 * slip_start))
    # torque on each disc is -r (n x f): sign and magnitude
    assert work["tcp"][0] == pytest.approx(-cap, rel=1e-9)


def test_spring_rotates_with_the_normal():
    """The spring is a scalar along t = (-n_y, n_x): when the contact turns, its force turns with it,
    magnitude kept, still tangent and opposing the same sense of sliding."""
    H = np.diag([L, L])
    r = np.array([R, R])
    delta = 3e-5
    law = ContactLaw(KN, KT, 0.5)
    s, img, nl, work = _pair_scene([[0.02, 0.02], [0.02 + 2 * R - delta, 0.02]], r, H)
    nl.spring[0] = -100.0  # n = +x, t = +y: a force of 100 N along -y on disc 1
    theta = 0.3
    d = (2 * R - delta) * np.array([np.cos(theta), np.sin(theta)])
    s[1] = to_reduced(np.array([[0.02, 0.02]]) + d, H)[0]
    _eval(s, np.zeros((2, 2)), np.zeros(2), r, H, nl, work, law, 1e-6)
    n = d / np.linalg.norm(d)
    f_t = work["fpair"][0] - work["fn"][0] * n  # tangential part of the force on disc 1
    assert nl.spring[0] == -100.0  # no sliding velocity: no increment
    assert np.linalg.norm(f_t) == pytest.approx(100.0, rel=1e-12)
    assert abs(f_t @ n) < 1e-9
    assert f_t @ np.array([-n[1], n[0]]) == pytest.approx(-100.0, rel=1e-12)  # still opposing the same sense


def test_contact_power_matches_particle_power():
    """sum_c f_c . dv_c = sum_p (F_p . v_p + tau_p w_p): torques and spin kinematics are consistent."""
    rng = np.random.default_rng(0)
    n = 40
    r = rng.uniform(0.8e-3, 1.2e-3, n)
    H = np.diag([0.012, 0.012])
    s, img = rng.random((n, 2)), np.zeros((n, 2), np.int64)
    nl = nb.allocate(s, img, r, H, 0.2e-3)
    cap = nl.capacity
    k = nl.n_pairs
    nl.spring[:k] = rng.normal(0, 10, k)
    law = ContactLaw(KN, KT, 0.5, normal_damping=0.2, tangential_damping=0.2)
    v, w = rng.normal(0, 0.1, (n, 2)), rng.normal(0, 50, n)
    work = dict(fpair=np.zeros((cap, 2)), tcp=np.zeros(cap), delta=np.zeros(cap), fn=np.zeros(cap),
                inc=np.zeros(cap, np.uint8), cdamp=np.zeros(cap), M=np.zeros((2, 2)), energy=np.zeros(N_ENERGY))
    _eval(s, v, w, r, H, nl, work, law, 1e-6)
    F, tq = np.zeros((n, 2)), np.zeros(n)
    GENERAL.assemble(nl.csr_start, nl.csr_ent, work["fpair"], work["tcp"], r, F, tq)
    p_part = np.sum(F * v) + np.sum(tq * w)
    p_cont = 0.0
    for c in np.nonzero(work["inc"][:k])[0]:
        i, j = nl.i[c], nl.j[c]
        b = H @ (s[j] - s[i] + nl.S[c])
        nn = b / np.linalg.norm(b)
        t = np.array([-nn[1], nn[0]])
        dv = v[j] - v[i] - (w[i] * r[i] + w[j] * r[j]) * t
        p_cont += work["fpair"][c] @ dv
    assert np.count_nonzero(work["inc"]) > 10
    assert p_part == pytest.approx(p_cont, rel=1e-10)


def _two_disc_run(offset, H, steps=60):
    """A frictional, damped pair with relative sliding and spins, placed so its midpoint is at `offset`
    (reduced coordinates), in a deforming cell. Returns (branch, forces, spring, spins) after `steps`."""
    delta = 4e-5
    H = np.asarray(H, float)
    half = 0.5 * (1.8 * R - delta) * np.array([np.cos(0.7), np.sin(0.7)])
    mid = H @ np.asarray(offset, float)
    pos = np.array([mid - half, mid + half])
    law = ContactLaw(KN, KT, 0.5, normal_damping=0.1, tangential_damping=0.1, local_damping=0.05)
    sim = Simulation(pos, [R, 0.8 * R], H, density=RHO, thickness=THICK, law=law, dt=1e-7,
                     velocities=[[0.02, 0.01], [-0.02, -0.01]], spins=[5.0, -3.0])
    sim.run(steps, CellControl(("strain", "strain"), strain_rate=(2.0, -1.0)), record_every=steps)
    st = sim.state()
    assert len(st["contact_i"]) == 1
    b = st["cell"] @ (st["reduced"][1] + st["contact_shift"][0] - st["reduced"][0])
    return b, sim._F.copy(), st["contact_spring"][0].copy(), st["spins"].copy(), st["velocities"].copy()


@pytest.mark.parametrize("shear", [0.0, 0.25])
def test_boundary_and_corner_contacts_equal_interior(shear):
    H = np.array([[0.02, shear * 0.02], [0.0, 0.018]])
    ref = _two_disc_run([0.5, 0.5], H)
    scale = np.abs(ref[1]).max()
    for off in ([0.0, 0.5], [0.5, 0.0], [0.0, 0.0], [1 - 1e-9, 1 - 1e-9]):
        got = _two_disc_run(off, H)
        np.testing.assert_allclose(got[0], ref[0], rtol=0, atol=1e-12 * 2 * R)
        np.testing.assert_allclose(got[1], ref[1], rtol=0, atol=1e-10 * scale)
        np.testing.assert_allclose(got[2], ref[2], rtol=0, atol=1e-10 * scale)
        np.testing.assert_allclose(got[3], ref[3], rtol=1e-10)
        np.testing.assert_allclose(got[4], ref[4], rtol=0, atol=1e-10 * np.abs(ref[4]).max())


def _numpy_law(s, v, w, r, m, H, Hdot, i, j, S, spring, law, dt):
    """The contact law of contact.py's module docstring written out in NumPy over all pairs at once, as an
    independent reference: per-pair force on j, n x f, overlap, normal force, contact flag, new spring, net
    F and tq per disc, the moment M = sum f (x) d and the step's friction / viscous energy increments."""
    d = (s[j] - s[i]) + S
    b = d @ H.T
    dist = np.hypot(b[:, 0], b[:, 1])
    rr = r[i] + r[j]
    touch = dist < rr
    n = b / dist[:, None]
    t = np.stack([-n[:, 1], n[:, 0]], axis=1)
    ov = rr - dist
    dv = v[j] - v[i] + d @ Hdot.T - (w[i] * r[i] + w[j] * r[j])[:, None] * t
    vn = (dv * n).sum(1)
    vt = (dv * t).sum(1)
    meff = m[i] * m[j] / (m[i] + m[j])
    fel = law.kn * ov
    fnt = np.maximum(fel - 2 * law.normal_damping * np.sqrt(meff * law.kn) * vn, 0.0)
    trial = spring - law.kt * vt * dt
    cap = law.friction * fel
    slide = np.abs(trial) > cap
    ct = 2 * law.tangential_damping * np.sqrt(meff * law.kt)
    new_spring = np.where(slide, np.sign(trial) * cap, trial)
    ft = np.where(slide, new_spring, trial - ct * vt)
    f = fnt[:, None] * n + ft[:, None] * t
    f[~touch] = 0.0
    tc = np.where(touch, n[:, 0] * f[:, 1] - n[:, 1] * f[:, 0], 0.0)
    F = np.zeros_like(s)
    tq = np.zeros(len(r))
    np.add.at(F, i, -f)
    np.add.at(F, j, f)
    np.add.at(tq, i, -r[i] * tc)
    np.add.at(tq, j, -r[j] * tc)
    e_fr = np.sum(((np.abs(trial) - cap) * (spring * np.sign(trial) + cap) / (2 * law.kt))[touch & slide])
    e_vn = -np.sum(((fnt - fel) * vn * dt)[touch])
    e_vt = np.sum((ct * vt * vt * dt)[touch & ~slide])
    return dict(fpair=f, tcp=tc, delta=ov[touch], fn=fnt[touch], inc=touch.astype(np.uint8),
                spring=np.where(touch, new_spring, 0.0), F=F, tq=tq, M=f.T @ d, energy=(e_fr, e_vn, e_vt))


@pytest.mark.parametrize("parallel", [False, True], ids=["serial", "parallel"])
def test_pair_forces_match_an_independent_numpy_law(parallel):
    """One force evaluation of a 256-disc scene under shear, with every branch of the law taken by some pair
    (open pairs, sticking and sliding springs, a clipped dashpot, tangential damping), against _numpy_law."""
    from pipeline.bench.scene import hex_scene
    from pipeline.dem.contact import E_VISC_N, E_VISC_T
    pos, r, H = hex_scene(16, n_rows=16, seed=3, overlap=0.01)
    r = np.asarray(r, float)
    H = np.asarray(H, float)
    s, img, nl, work = _pair_scene(pos, r, H, skin=0.3 * r.mean())
    npair = nl.meta[0]
    rng = np.random.default_rng(7)
    v = rng.normal(0.0, 0.05, (len(r), 2))
    v[::17] *= 100.0  # fast discs: their separating contacts' dashpots exceed the spring (clipped to 0)
    w = rng.normal(0.0, 20.0, len(r))
    Hdot = np.array([[0.0, 0.0], [0.0, -2.0 * H[1, 1]]])
    law = ContactLaw(KN, KT, 0.5, normal_damping=0.3, tangential_damping=0.2)
    m = RHO * np.pi * r ** 2 * THICK
    i, j, S = nl.i[:npair], nl.j[:npair], nl.S[:npair]
    d = (s[j] - s[i]) + S
    ov = r[i] + r[j] - np.hypot(*(d @ H.T).T)
    nl.spring[:npair] = rng.uniform(-1.5, 1.5, npair) * law.friction * KN * np.abs(ov)  # a third beyond the cap
    spring0 = nl.spring[:npair].copy()
    dt = 1e-6
    ref = _numpy_law(s, v, w, r, m, H, Hdot, i, j, S, spring0, law, dt)
    touch = ref["inc"] == 1
    assert 0.2 * npair < touch.sum() < npair - 20  # open pairs and contacts both
    k = step_kernels(Features.general(parallel=parallel))
    k.pair_damping(npair, nl.i, nl.j, 1.0 / m, law.kn, law.normal_damping, work["cdamp"])
    F, tq = np.full((len(r), 2), np.nan), np.full(len(r), np.nan)
    bad = k.pair_forces(npair, nl.i, nl.j, nl.S, s, v, w, r, 1.0 / m, H, Hdot, nl.spring, work["fpair"],
                        work["tcp"], work["delta"], work["fn"], work["inc"], work["cdamp"], law.kn, law.kt,
                        law.friction, law.normal_damping, law.tangential_damping, dt, np.inf, True, True, True,
                        F, tq, work["M"], work["energy"])
    if parallel:  # a parallel build's pair_forces leaves F, tq (its scratch) to assemble
        k.assemble(nl.csr_start, nl.csr_ent, work["fpair"], work["tcp"], r, F, tq)
    assert bad == -1
    fscale = KN * np.abs(ov).max()
    np.testing.assert_array_equal(work["inc"][:npair], ref["inc"])
    np.testing.assert_allclose(work["fpair"][:npair], ref["fpair"], rtol=0, atol=1e-12 * fscale)
    np.testing.assert_allclose(work["tcp"][:npair], ref["tcp"], rtol=0, atol=1e-12 * fscale)
    np.testing.assert_allclose(work["delta"][:npair][touch], ref["delta"], rtol=0, atol=1e-13 * r.max())
    np.testing.assert_allclose(work["fn"][:npair][touch], ref["fn"], rtol=0, atol=1e-12 * fscale)
    np.testing.assert_allclose(nl.spring[:npair], ref["spring"], rtol=0, atol=1e-12 * fscale)
    np.testing.assert_allclose(F, ref["F"], rtol=0, atol=1e-11 * fscale)
    np.testing.assert_allclose(tq, ref["tq"], rtol=0, atol=1e-11 * fscale * r.max())
    np.testing.assert_allclose(work["M"], ref["M"], rtol=1e-10)
    got = work["energy"][[E_FRICTION, E_VISC_N, E_VISC_T]]
    np.testing.assert_allclose(got, ref["energy"], rtol=1e-10)
    # every branch was exercised: sliding and sticking contacts, a dashpot clipped to zero force
    spring_new = ref["spring"][touch]
    cap = law.friction * KN * ref["delta"]
    sliding = np.isclose(np.abs(spring_new), cap, rtol=1e-12)
    assert 0 < sliding.sum() < touch.sum()
    assert (ref["fn"] == 0.0).any() and (ref["fn"] > 0.0).any()
    assert min(ref["energy"]) > 0.0
