"""Measurements on the current state (contact stress, coordination, unbalanced force, energies).

Stress (compression-positive Eq. 2.2, contact part only, no kinetic/Reynolds term):
    sigma_ab = (1/V) sum_c f_a^c b_b^c = (M H^T)_ab / V,   V = |det H| * thickness,
with f^c the force on j (repulsive: along b, the branch from i to j) and M = sum_c f^c (x) d^c the
reduced contact moment kept by the step loop.
"""
import numpy as np
from numba import njit


def stress(M, H, thickness):
    """(2, 2) Pa compression-positive contact stress from the reduced moment M (2, 2) and cell H (2, 2)."""
    vol = abs(np.linalg.det(H)) * thickness
    return (np.asarray(M) @ np.asarray(H).T) / vol


def speed2(v):
    """|v|^2 (N,) of the rows of v (N, 2), with the bits of (v ** 2).sum(1): a + b either way. numpy's reduction over an
    axis of length 2 took 0.98 ms at 64000 discs, this 0.14 ms (Simulation.measure runs once per block of steps)."""
    return v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1]


def kinetic_energy(v, mass):
    """Translational kinetic energy 1/2 sum m |v|^2 of the fluctuation velocities v (N, 2) m/s, mass (N,) kg -> J."""
    return 0.5 * float(np.sum(mass * speed2(v)))


def rotational_kinetic_energy(w, inertia):
    """Rotational kinetic energy 1/2 sum I w^2 of the spins w (N,) rad/s, inertia (N,) kg m^2 -> J."""
    return 0.5 * float(np.sum(inertia * w ** 2))


def inertial_number(strain_rate, d50, density, p):
    """I = |strain_rate| d50 sqrt(density / p) (nan when p <= 0)."""
    if p <= 0.0:
        return float("nan")
    return abs(strain_rate) * d50 * np.sqrt(density / p)


@njit(cache=True)
def contact_stats(npair, pi, pj, inc, delta, fpair, spring, F, kn, kt, friction, csr_start, csr_ent):
    """Per-contact statistics of the last force evaluation.

    Returns (n_contacts, mean_overlap m, max_overlap m, elastic_normal J, elastic_tangential J,
    unbalanced_force_ratio, z_no_rattlers). Elastic energies: kn delta^2 / 2 and spring^2 / (2 kt).
    Unbalanced ratio = mean_p |F_p| / mean_c |f_c| (0 without contacts or contact force).
    Rattlers: particles with fewer than 2 contacts (3 if frictionless) are removed iteratively;
    Z without rattlers = 2 Nc' / N' over the remaining particles (0 if none remain).
    """
    n = F.shape[0]
    cnt = np.zeros(n, np.int64)
    nc = 0
    ov_sum = 0.0
    ov_max = 0.0
    en = 0.0
    et = 0.0
    fsum = 0.0
    for k in range(npair):
        if inc[k]:
            nc += 1
            ov = delta[k]
            ov_sum += ov
            if ov > ov_max:
                ov_max = ov
            en += 0.5 * kn * ov * ov
            if kt > 0.0:
                et += spring[k] * spring[k] / (2.0 * kt)
            fsum += np.sqrt(fpair[k, 0] ** 2 + fpair[k, 1] ** 2)
            cnt[pi[k]] += 1
            cnt[pj[k]] += 1
    fp = 0.0
    for p in range(n):
        fp += np.sqrt(F[p, 0] ** 2 + F[p, 1] ** 2)
    ratio = 0.0
    mean_ov = 0.0
    if nc > 0:
        mean_ov = ov_sum / nc
        if fsum > 0.0:
            ratio = (fp / n) / (fsum / nc)
    # rattler removal: a particle's removal lowers its partners' counts; repeat until stable
    thr = 2 if friction > 0.0 else 3
    alive = np.ones(n, np.bool_)
    changed = True
    while changed:
        changed = False
        for p in range(n):
            if alive[p] and cnt[p] < thr:
                alive[p] = False
                changed = True
                for e in range(csr_start[p], csr_start[p + 1]):
                    k = csr_ent[e] >> 1
                    if inc[k]:
                        q = pj[k] if pi[k] == p else pi[k]
                        if q != p and alive[q]:
                            cnt[q] -= 1
    n_alive = 0
    nc_alive = 0
    for p in range(n):
        if alive[p]:
            n_alive += 1
    for k in range(npair):
        if inc[k] and alive[pi[k]] and alive[pj[k]]:
            nc_alive += 1
    z_nr = 0.0
    if n_alive > 0:
        z_nr = 2.0 * nc_alive / n_alive
    return nc, mean_ov, ov_max, en, et, ratio, z_nr


@njit(cache=True)
def servo_response(npair, pi, pj, S, s, H, inv_m, inc, delta, spring, kn, kt, mu, beta_n, beta_t, thickness):
    """(D (2, 2) Pa s, E (2, 2) Pa): how the contact stress answers a cell strain rate rate_b = Hdot_bb / H_bb (1/s)
    within one step of dt, before any disc moves: sigma_aa falls by sum_b (D_ab + E_ab dt) rate_b, D through the
    dashpots (the contact law's relative velocity has the affine part Hdot d = L b, contact.py), E through the
    springs (the affine stiffness: the overlaps and the tangential springs change by L b dt):

        D_ab = (1/V) sum_c |b|^2 [ c_n n_a^2 n_b^2  +  c_t (t_a n_a)(t_b n_b) ]
        E_ab = (1/V) sum_c |b|^2 [ kn  n_a^2 n_b^2  +  k_t (t_a n_a)(t_b n_b) ],   V = |det H| thickness,

    over the contacts, c_n = 2 beta_n sqrt(m_eff kn); the tangential terms (c_t = 2 beta_t sqrt(m_eff kt), k_t = kt)
    over the contacts that stick (|spring| < mu kn delta); n = b / |b|, t = (-n_y, n_x). A normal force clipped at 0
    (discs separating fast) counts as unclipped: the response about the quasi-static state, where the clip does not
    act (a servo that already rings clips many contacts every other step). A spring at its cap counts as sliding (it
    slides on while the motion goes on). Left out: the terms of order sigma / E from the change of b and V, and a
    sliding contact's cap following its overlap (of order mu kn, and not symmetric). A stress servo reads this
    stress (Simulation.servo_loop_gain).
    S: (capacity, 2) image shifts of the wrapped positions s (N, 2); inc, delta, spring: the last force
    evaluation's per-pair outputs."""
    D = np.zeros((2, 2))
    E = np.zeros((2, 2))
    for k in range(npair):
        if not inc[k]:
            continue
        i, j = pi[k], pj[k]
        dx = s[j, 0] - s[i, 0] + S[k, 0]
        dy = s[j, 1] - s[i, 1] + S[k, 1]
        bx = H[0, 0] * dx + H[0, 1] * dy
        by = H[1, 0] * dx + H[1, 1] * dy
        b2 = bx * bx + by * by
        meff = 1.0 / (inv_m[i] + inv_m[j])
        cn = 2.0 * beta_n * np.sqrt(meff * kn)
        stick = abs(spring[k]) < mu * (kn * delta[k])  # the law's cap, rounded as it rounds it: at the cap = sliding
        ct = 2.0 * beta_t * np.sqrt(meff * kt) if stick else 0.0
        kt_c = kt if stick else 0.0
        # |b|^2 n_a^2 n_b^2 = b_a^2 b_b^2 / |b|^2; |b|^2 (t_x n_x)^2 = (b_x b_y)^2 / |b|^2, t_x n_x = -t_y n_y
        xx, yy, xy = bx * bx / b2, by * by / b2, bx * by * bx * by / b2
        D[0, 0] += cn * xx * bx * bx + ct * xy
        D[1, 1] += cn * yy * by * by + ct * xy
        D[0, 1] += (cn - ct) * xy
        E[0, 0] += kn * xx * bx * bx + kt_c * xy
        E[1, 1] += kn * yy * by * by + kt_c * xy
        E[0, 1] += (kn - kt_c) * xy
    D[1, 0] = D[0, 1]
    E[1, 0] = E[0, 1]
    vol = abs(H[0, 0] * H[1, 1] - H[0, 1] * H[1, 0]) * thickness
    return D / vol, E / vol
