"""Linear spring-dashpot contact law with Coulomb friction (2D discs), per-pair kernel.

For a pair (i, j) with reduced branch d = s_j - s_i + T + img_j - img_i and b = H d (m, from i to j):

* overlap delta = r_i + r_j - |b|; contact iff delta > 0; n = b / |b|; t = (-n_y, n_x).
* relative velocity of j's contact point w.r.t. i's (m/s), including the affine field:
  dv = v_j - v_i + Hdot d - (w_i r_i + w_j r_j) t      (L b = Hdot H^-1 H d = Hdot d).
* normal force on j: Fn = kn delta - c_n (dv . n), c_n = 2 beta_n sqrt(m_eff kn), m_eff = m_i m_j / (m_i + m_j);
  Fn is clipped at 0: the dashpot may not make the contact attractive (the clip is counted as
  viscous dissipation, which stays >= 0 because the clip only acts while the discs separate).
* tangential spring (force on j), incremental: the stored vector is first rotated into the current
  tangent line keeping its magnitude, then  spring <- spring - kt dv_t dt.  If |spring| > mu kn delta
  (Coulomb cap on the *elastic* normal force) it is rescaled to the cap (sliding) and the tangential
  dashpot is off; otherwise f_t = spring - c_t dv_t (c_t = 2 beta_t sqrt(m_eff kt)).
* force on j: f = Fn n + f_t, on i: -f. Torque on j: -r_j (n x f), on i: -r_i (n x f).
* pairs not in contact get spring = 0 and force, torque = 0 (the per-particle gather adds them: exact zeros).

Energy increments per step (track_energy; see integrate.py for the balance):
  friction: with a = rotated old spring, u = trial - a, cap c: (|trial| - c)(a . trial/|trial| + c) / (2 kt),
  which is exactly (trapezoidal spring work) - (change of |spring|^2 / 2 kt) for the step;
  viscous normal: -(Fn - kn delta) (dv . n) dt; viscous tangential: c_t |dv_t|^2 dt.
"""
import numpy as np
from numba import prange

# indices of the energy counter array (J, cumulative)
E_WORK, E_FRICTION, E_VISC_N, E_VISC_T, E_LOCAL = 0, 1, 2, 3, 4
N_ENERGY = 5

# pairs per chunk of the parallel pair loop (fixed: the summation order must not depend on threads)
PAIR_CHUNK = 2048
N_PART = 7

# kernel error codes
OK, ERR_OVERLAP, ERR_NONFINITE, ERR_JUMP, ERR_OVERFLOW = 0, 1, 2, 3, 4

# Compile-time features: kernels.py compiles these sources (they are plain functions here) with some of the
# flags False for a scene that does not use them; numba freezes globals as constants, so those branches vanish
# from the machine code. All True: the general build, where the run-time arguments decide.
FRICTION = True  # tangential springs, tangential forces, torques
DAMPING = True   # normal and tangential dashpots
ENERGY = True    # energy counters


def _pair_forces(npair, pi, pj, pT, s, img, v, w, r, inv_m, Hm, Hdot, spring, fpair, tcp, delta, fn, inc, cdamp,
                kn, kt, mu, beta_n, beta_t, dt, overlap_frac, has_friction, update, track, M, energy):
    """Contact forces of all listed pairs, in key order, in parallel over fixed chunks of PAIR_CHUNK pairs.

    Inputs: pair arrays (cap,), s/img/v (N, 2), w/r/inv_m (N,), Hm/Hdot (2, 2) cell and its rate.
    Outputs (per pair k): fpair (k, 2) N force on j; tcp (k,) = n x f (torques are -r n x f);
    delta (k,) m overlap; fn (k,) N normal force; inc (k,) uint8 in-contact flag; cdamp (k,) N s/m the
    normal dashpot coefficient of each pair (pair_damping, kept with the list);
    M (2, 2) N*1 = sum_c f (x) d (reduced contact moment; V sigma = M H^T).
    update=False: springs are neither incremented nor written (static evaluation, no dashpots).
    Returns -1, or the index of the first pair whose overlap exceeds overlap_frac * min(r_i, r_j).

    Determinism: every pair writes only its own slots; the sums (M, energies) are taken per chunk
    and the chunk sums are added in chunk order, so results do not depend on the thread count.
    """
    n_chunks = (npair + PAIR_CHUNK - 1) // PAIR_CHUNK
    part = np.zeros((n_chunks, N_PART))
    first_bad = np.full(n_chunks, -1, np.int64)
    for c in prange(n_chunks):
        m00, m01, m10, m11, e_fr, e_vn, e_vt, bad = _pair_range(
            c * PAIR_CHUNK, min(npair, (c + 1) * PAIR_CHUNK), pi, pj, pT, s, img, v, w, r, inv_m, Hm, Hdot,
            spring, fpair, tcp, delta, fn, inc, cdamp, kn, kt, mu, beta_n, beta_t, dt, overlap_frac, has_friction,
            update, track)
        part[c, 0] = m00
        part[c, 1] = m01
        part[c, 2] = m10
        part[c, 3] = m11
        part[c, 4] = e_fr
        part[c, 5] = e_vn
        part[c, 6] = e_vt
        first_bad[c] = bad
    # fixed-order combination of the chunk sums
    tot = np.zeros(N_PART)
    bad = -1
    for c in range(n_chunks):
        for q in range(N_PART):
            tot[q] += part[c, q]
        if bad < 0 and first_bad[c] >= 0:
            bad = first_bad[c]
    M[0, 0] = tot[0]
    M[0, 1] = tot[1]
    M[1, 0] = tot[2]
    M[1, 1] = tot[3]
    if ENERGY and track:
        energy[E_FRICTION] += tot[4]
        energy[E_VISC_N] += tot[5]
        energy[E_VISC_T] += tot[6]
    return bad


def _pair_damping(npair, pi, pj, inv_m, kn, beta_n, cdamp):
    """cdamp[k] = c_n = 2 beta_n sqrt(m_eff kn) of each listed pair (set after every rebuild and law change)."""
    if not DAMPING:
        return  # the undamped build never reads cdamp
    for k in prange(npair):
        meff = 1.0 / (inv_m[pi[k]] + inv_m[pj[k]])
        cdamp[k] = 2.0 * beta_n * np.sqrt(meff * kn)


def _pair_range(k0, k1, pi, pj, pT, s, img, v, w, r, inv_m, Hm, Hdot, spring, fpair, tcp, delta, fn, inc, cdamp,
                kn, kt, mu, beta_n, beta_t, dt, overlap_frac, has_friction, update, track):
    """The contact law (module docstring) for pairs k0 <= k < k1; returns the range's partial sums
    (M00, M01, M10, M11, friction, viscous normal, viscous tangential) and its first bad pair or -1."""
    # local accumulators: no stores to aliased arrays inside the loop
    m00 = 0.0
    m01 = 0.0
    m10 = 0.0
    m11 = 0.0
    e_fr = 0.0
    e_vn = 0.0
    e_vt = 0.0
    bad = -1
    # the cell and its rate in locals: stores to the pair arrays cannot alias them
    h00, h01, h10, h11 = Hm[0, 0], Hm[0, 1], Hm[1, 0], Hm[1, 1]
    g00, g01, g10, g11 = Hdot[0, 0], Hdot[0, 1], Hdot[1, 0], Hdot[1, 1]
    for k in range(k0, k1):
        i = pi[k]
        j = pj[k]
        dx = (s[j, 0] - s[i, 0]) + (pT[k, 0] + img[j, 0] - img[i, 0])
        dy = (s[j, 1] - s[i, 1]) + (pT[k, 1] + img[j, 1] - img[i, 1])
        bx = h00 * dx + h01 * dy
        by = h10 * dx + h11 * dy
        rr = r[i] + r[j]
        d2 = bx * bx + by * by
        if not d2 < rr * rr:
            inc[k] = 0
            fpair[k, 0] = 0.0  # the gather adds every listed pair
            fpair[k, 1] = 0.0
            tcp[k] = 0.0
            if update:
                spring[k, 0] = 0.0
                spring[k, 1] = 0.0
            continue
        dist = np.sqrt(d2)
        inv_d = 1.0 / dist
        nx = bx * inv_d
        ny = by * inv_d
        ov = rr - dist
        if bad < 0 and ov > overlap_frac * min(r[i], r[j]):
            bad = k
        fel = kn * ov
        fnt = fel
        sx = 0.0
        sy = 0.0
        ftx = 0.0
        fty = 0.0
        if update:
            # relative velocity of the contact points, affine part Hdot d included
            # spins enter only the tangential velocity (their part of dv . n is 0): dropped without friction
            wr = w[i] * r[i] + w[j] * r[j] if FRICTION and has_friction else 0.0
            dvx = v[j, 0] - v[i, 0] + g00 * dx + g01 * dy + wr * ny
            dvy = v[j, 1] - v[i, 1] + g10 * dx + g11 * dy - wr * nx
            vn = dvx * nx + dvy * ny
            if DAMPING and beta_n > 0.0:
                fnt = fel - cdamp[k] * vn
                if fnt < 0.0:
                    fnt = 0.0
                if ENERGY and track:
                    e_vn -= (fnt - fel) * vn * dt
            if FRICTION and has_friction:
                ax = spring[k, 0]
                ay = spring[k, 1]
                a2 = ax * ax + ay * ay
                if a2 > 0.0:
                    # rotate the stored spring into the current tangent line, keeping its magnitude
                    an = ax * nx + ay * ny
                    px = ax - an * nx
                    py = ay - an * ny
                    p2 = px * px + py * py
                    if p2 > 0.0:
                        sc = np.sqrt(a2 / p2)
                        ax = px * sc
                        ay = py * sc
                    else:
                        ax = 0.0
                        ay = 0.0
                dtx = dvx - vn * nx
                dty = dvy - vn * ny
                sx = ax - kt * dtx * dt
                sy = ay - kt * dty * dt
                cap = mu * fel
                s2 = sx * sx + sy * sy
                if s2 > cap * cap:
                    sm = np.sqrt(s2)
                    if ENERGY and track:
                        e_fr += (sm - cap) * ((ax * sx + ay * sy) / sm + cap) / (2.0 * kt)
                    sx *= cap / sm
                    sy *= cap / sm
                    ftx = sx
                    fty = sy
                else:
                    ftx = sx
                    fty = sy
                    if DAMPING and beta_t > 0.0:
                        meff = 1.0 / (inv_m[i] + inv_m[j])
                        ct = 2.0 * beta_t * np.sqrt(meff * kt)
                        ftx -= ct * dtx
                        fty -= ct * dty
                        if ENERGY and track:
                            e_vt += ct * (dtx * dtx + dty * dty) * dt
                spring[k, 0] = sx
                spring[k, 1] = sy
        elif FRICTION and has_friction:
            # static evaluation: stored spring, rotated, no increment
            ax = spring[k, 0]
            ay = spring[k, 1]
            a2 = ax * ax + ay * ay
            if a2 > 0.0:
                an = ax * nx + ay * ny
                px = ax - an * nx
                py = ay - an * ny
                p2 = px * px + py * py
                if p2 > 0.0:
                    sc = np.sqrt(a2 / p2)
                    ftx = px * sc
                    fty = py * sc
        fx = fnt * nx + ftx
        fy = fnt * ny + fty
        fpair[k, 0] = fx
        fpair[k, 1] = fy
        if FRICTION:
            tcp[k] = nx * fty - ny * ftx
        delta[k] = ov
        fn[k] = fnt
        inc[k] = 1
        m00 += fx * dx
        m01 += fx * dy
        m10 += fy * dx
        m11 += fy * dy
    return m00, m01, m10, m11, e_fr, e_vn, e_vt, bad
