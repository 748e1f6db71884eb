"""Linear spring-dashpot contact law with Coulomb friction (2D discs), per-pair kernel.

For a pair (i, j) with reduced branch d = s_j - s_i + T + img_j - img_i and b = H d (m, from i to j):

* overlap delta = r_i + r_j - |b|; contact iff delta > 0; n = b / |b|; t = (-n_y, n_x).
* relative velocity of j's contact point w.r.t. i's (m/s), including the affine field:
  dv = v_j - v_i + Hdot d - (w_i r_i + w_j r_j) t      (L b = Hdot H^-1 H d = Hdot d).
* normal force on j: Fn = kn delta - c_n (dv . n), c_n = 2 beta_n sqrt(m_eff kn), m_eff = m_i m_j / (m_i + m_j);
  Fn is clipped at 0: the dashpot may not make the contact attractive (the clip is counted as
  viscous dissipation, which stays >= 0 because the clip only acts while the discs separate).
* tangential spring (force on j), incremental and scalar: s is the spring force along t, so it turns with the
  contact (in 2D the tangent line is t itself: rotating a stored vector into the current tangent line, keeping
  its magnitude, is the same thing); s <- s - kt (dv . t) dt. If |s| > mu kn delta (Coulomb cap on the *elastic*
  normal force) it is set to +-cap (sliding) and the tangential dashpot is off; otherwise
  f_t = s - c_t (dv . t) (c_t = 2 beta_t sqrt(m_eff kt)), along t.
* force on j: f = Fn n + f_t t, on i: -f. Torque on j: -r_j (n x f), on i: -r_i (n x f).
* pairs not in contact get s = 0 and force, torque = 0 (a parallel build adds them to its discs: exact zeros,
  which change no sum that starts from 0.0; a serial build's scatter skips them).

Energy increments per step (track_energy; see integrate.py for the balance):
  friction: with a = old spring, trial = a - kt (dv . t) dt, cap c: (|trial| - c)(a sign(trial) + c) / (2 kt),
  which is exactly (trapezoidal spring work) - (change of s^2 / 2 kt) for the step;
  viscous normal: -(Fn - kn delta) (dv . n) dt; viscous tangential: c_t (dv . t)^2 dt.
"""
import numpy as np
from numba import prange

from .memory import prefetch

# indices of the energy counter array (J, cumulative)
E_WORK, E_FRICTION, E_VISC_N, E_VISC_T, E_LOCAL = 0, 1, 2, 3, 4
N_ENERGY = 5

# discs per block: pairs are summed in blocks of their first disc i (pairs are sorted by (i, j, T)), so a block
# holds the same contacts whatever else the list holds (skin, rebuild timing); fixed, so sums do not depend on threads
DISC_BLOCK = 1024
N_PART = 7

# kernel error codes
OK, ERR_OVERLAP, ERR_NONFINITE, ERR_JUMP, ERR_OVERFLOW = 0, 1, 2, 3, 4

# Compile-time features: kernels.py compiles these sources (they are plain functions here) with some of the
# flags False for a scene that does not use them; numba freezes globals as constants, so those branches vanish
# from the machine code. FRICTION, DAMPING, ENERGY all True: the general build, where the run-time arguments decide.
FRICTION = True  # tangential springs, tangential forces, torques
DAMPING = True   # normal and tangential dashpots
ENERGY = True    # energy counters
SCATTER = False  # serial builds: add each pair's force to F, tq as it is computed (same order as _assemble)
PREFETCH = False  # large scenes: fetch the data of pairs ahead into the caches (memory.py; changes no result)

# how far ahead the prefetch reaches, in pairs: the discs of pair k + PREFETCH_DISCS_AHEAD (whose index needs a
# load of pj), the pair arrays' lines at k + PREFETCH_PAIRS_AHEAD; 16-32 and 64-128 measured alike (README)
PREFETCH_DISCS_AHEAD = 16
PREFETCH_PAIRS_AHEAD = 64


def _pair_forces(npair, pi, pj, pT, s, img, v, w, r, inv_m, Hm, Hdot, spring, fpair, tcp, delta, fn, inc, cdamp,
                kn, kt, mu, beta_n, beta_t, dt, overlap_frac, has_friction, update, track, F, tq, M, energy):
    """Contact forces of all listed pairs, in key order, in parallel over the pairs of fixed blocks of
    DISC_BLOCK first discs.

    Inputs: pair arrays (cap,) (spring: N, the scalar tangential spring of each pair), s/img/v (N, 2), w/r/inv_m (N,), Hm/Hdot (2, 2) cell and its rate.
    Outputs (per pair k): fpair (k, 2) N force on j; tcp (k,) = n x f (torques are -r n x f);
    delta (k,) m overlap; fn (k,) N normal force; inc (k,) uint8 in-contact flag; cdamp (k,) N s/m the
    normal dashpot coefficient of each pair (pair_damping, kept with the list);
    M (2, 2) N*1 = sum_c f (x) d (reduced contact moment; V sigma = M H^T).
    SCATTER builds (serial) also set F (N, 2) N and tq (N,) N m, the net force and torque per disc, equal bit
    for bit to integrate._assemble's (each disc's pairs are added in key order, starting from 0.0); else untouched.
    update=False: springs are neither incremented nor written (static evaluation, no dashpots).
    Returns -1, or the index of the first pair whose overlap exceeds overlap_frac * min(r_i, r_j).

    Determinism: every pair writes only its own slots (and, in SCATTER builds, which are serial, its two
    discs' F and tq); the sums (M, energies) are taken per block and the block sums are added in block order, so results do not depend on the thread count; open
    pairs add nothing, so they do not depend on which open pairs are listed (the skin) either.
    """
    n_blocks = (s.shape[0] + DISC_BLOCK - 1) // DISC_BLOCK
    return _pair_forces_into(
        np.empty((n_blocks, N_PART)), np.empty(n_blocks, np.int64), npair, pi, pj, pT, s, img, v, w, r, inv_m, Hm,
        Hdot, spring, fpair, tcp, delta, fn, inc, cdamp, kn, kt, mu, beta_n, beta_t, dt, overlap_frac, has_friction,
        update, track, F, tq, M, energy)


def _pair_forces_into(part, first_bad, npair, pi, pj, pT, s, img, v, w, r, inv_m, Hm, Hdot, spring, fpair, tcp,
                      delta, fn, inc, cdamp, kn, kt, mu, beta_n, beta_t, dt, overlap_frac, has_friction, update, track,
                      F, tq, M, energy):
    """_pair_forces with its block scratch given: part (n_blocks, N_PART), first_bad (n_blocks,) int64, n_blocks =
    ceil(N / DISC_BLOCK) (the step loop allocates them once per block of steps, not per step)."""
    if SCATTER:
        _zero_forces(F, tq)
    for c in prange(part.shape[0]):
        k0, k1 = _block_pairs(pi, npair, c)
        sums = _pair_range(
            k0, k1, pi, pj, pT, s, img, v, w, r, inv_m, Hm, Hdot, spring, fpair, tcp, delta, fn, inc, cdamp,
            kn, kt, mu, beta_n, beta_t, dt, overlap_frac, has_friction, update, track, F, tq)
        first_bad[c] = _store_sums(sums, part, c)
    if SCATTER and FRICTION:
        for p in range(s.shape[0]):
            tq[p] = -r[p] * tq[p]
    return _combine_blocks(part, first_bad, track, M, energy)


def _zero_forces(F, tq):
    """F, tq = 0 before a scatter (tq only exists with friction)."""
    for p in range(F.shape[0]):
        F[p, 0] = 0.0
        F[p, 1] = 0.0
        if FRICTION:
            tq[p] = 0.0


def _block_pairs(pi, npair, c):
    """The pair range k0 <= k < k1 whose first disc lies in block c (pi is sorted)."""
    lead = pi[:npair]
    return np.searchsorted(lead, c * DISC_BLOCK), np.searchsorted(lead, (c + 1) * DISC_BLOCK)


def _store_sums(sums, part, c):
    """part[c] = the first N_PART entries of _pair_range's result; returns its bad-pair entry."""
    part[c, 0] = sums[0]
    part[c, 1] = sums[1]
    part[c, 2] = sums[2]
    part[c, 3] = sums[3]
    part[c, 4] = sums[4]
    part[c, 5] = sums[5]
    part[c, 6] = sums[6]
    return sums[7]


def _combine_blocks(part, first_bad, track, M, energy):
    """M and the energy counters from the block sums part (n_blocks, N_PART), added in block order; returns the
    first bad pair of the first block that has one, or -1."""
    m00 = m01 = m10 = m11 = e_fr = e_vn = e_vt = 0.0
    bad = -1
    for c in range(part.shape[0]):
        m00 += part[c, 0]
        m01 += part[c, 1]
        m10 += part[c, 2]
        m11 += part[c, 3]
        e_fr += part[c, 4]
        e_vn += part[c, 5]
        e_vt += part[c, 6]
        if bad < 0 and first_bad[c] >= 0:
            bad = first_bad[c]
    M[0, 0] = m00
    M[0, 1] = m01
    M[1, 0] = m10
    M[1, 1] = m11
    if ENERGY and track:
        energy[E_FRICTION] += e_fr
        energy[E_VISC_N] += e_vn
        energy[E_VISC_T] += e_vt
    return bad


def _pair_damping(npair, pi, pj, inv_m, kn, beta_n, cdamp):
    """cdamp[k] = c_n = 2 beta_n sqrt(m_eff kn) of each listed pair (set after every rebuild and law change)."""
    if not DAMPING:
        return  # the undamped build never reads cdamp
    for k in prange(npair):
        meff = 1.0 / (inv_m[pi[k]] + inv_m[pj[k]])
        cdamp[k] = 2.0 * beta_n * np.sqrt(meff * kn)


def _pair_range(k0, k1, pi, pj, pT, s, img, v, w, r, inv_m, Hm, Hdot, spring, fpair, tcp, delta, fn, inc, cdamp,
                kn, kt, mu, beta_n, beta_t, dt, overlap_frac, has_friction, update, track, F, tq):
    """The contact law (module docstring) for pairs k0 <= k < k1; returns the range's sums
    (M00, M01, M10, M11, friction, viscous normal, viscous tangential) and its first bad pair or -1.
    SCATTER: also adds each contact's force and n x f to F and tq of its two discs (i first).
    PREFETCH: also asks for the cache lines of pairs ahead (memory.prefetch; changes no value)."""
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
    # flat views of the (n, 2) arrays, indexed 2 p and 2 p + 1: a shift instead of a multiply by a run-time
    # stride per access, and fewer array descriptors held in registers (measured 9 % of the loop)
    s_, img_, v_, T_, fpair_ = s.reshape(-1), img.reshape(-1), v.reshape(-1), pT.reshape(-1), fpair.reshape(-1)
    F_ = F.reshape(-1)
    one = np.uint64(1)
    k1u = np.uint64(k1)
    # unsigned indices: numba wraps negative signed indices, which costs a shift, mask and add per access
    for ku in range(np.uint64(k0), k1u):
        k = np.uint64(ku)
        if PREFETCH:
            # written out in the loop: as a helper inlined by numba (inline="always") it measured 11 x slower
            # the second disc of a pair ahead (first discs come in order: the hardware streams theirs)
            kd = k + np.uint64(PREFETCH_DISCS_AHEAD)
            if kd < k1u:
                jd = np.uint64(pj[kd])
                prefetch(s_, jd + jd)
                prefetch(img_, jd + jd)
                prefetch(v_, jd + jd)
                prefetch(r, jd)
                if FRICTION:
                    prefetch(w, jd)
                if SCATTER:  # the pair's force goes into F, tq now
                    prefetch(F_, jd + jd)
                    if FRICTION:
                        prefetch(tq, jd)
            # every pair array further ahead (may pass the end: harmless for a prefetch)
            kp = k + np.uint64(PREFETCH_PAIRS_AHEAD)
            prefetch(pi, kp)
            prefetch(pj, kp)
            prefetch(T_, kp + kp)
            prefetch(fpair_, kp + kp)
            prefetch(delta, kp)
            prefetch(fn, kp)
            if FRICTION:
                prefetch(spring, kp)
                prefetch(tcp, kp)
            if DAMPING:
                prefetch(cdamp, kp)
        i = np.uint64(pi[k])
        j = np.uint64(pj[k])
        ix, jx, kx = i + i, j + j, k + k  # x components; y at +1
        dx = (s_[jx] - s_[ix]) + (T_[kx] + img_[jx] - img_[ix])
        dy = (s_[jx + one] - s_[ix + one]) + (T_[kx + one] + img_[jx + one] - img_[ix + one])
        bx = h00 * dx + h01 * dy
        by = h10 * dx + h11 * dy
        rr = r[i] + r[j]
        d2 = bx * bx + by * by
        if not d2 < rr * rr:
            inc[k] = 0
            fpair_[kx] = 0.0  # a parallel build adds every listed pair
            fpair_[kx + one] = 0.0
            tcp[k] = 0.0
            if update:
                spring[k] = 0.0
            continue
        dist = np.sqrt(d2)
        inv_d = 1.0 / dist
        nx = bx * inv_d
        ny = by * inv_d
        ov = rr - dist
        if bad < 0 and ov > overlap_frac * min(r[i], r[j]):
            bad = np.int64(k)
        fel = kn * ov
        fnt = fel
        ftx = 0.0
        fty = 0.0
        if update:
            # relative velocity of the contact points, affine part Hdot d included
            # spins enter only the tangential velocity (their part of dv . n is 0): dropped without friction
            wr = w[i] * r[i] + w[j] * r[j] if FRICTION and has_friction else 0.0
            dvx = v_[jx] - v_[ix] + g00 * dx + g01 * dy + wr * ny
            dvy = v_[jx + one] - v_[ix + one] + g10 * dx + g11 * dy - wr * nx
            vn = dvx * nx + dvy * ny
            if DAMPING and beta_n > 0.0:
                fnt = fel - cdamp[k] * vn
                if fnt < 0.0:
                    fnt = 0.0
                if ENERGY and track:
                    e_vn -= (fnt - fel) * vn * dt
            if FRICTION and has_friction:
                a_t = spring[k]
                vt = dvy * nx - dvx * ny  # dv . t
                st = a_t - kt * vt * dt
                cap = mu * fel
                ft = st
                if abs(st) > cap:
                    if ENERGY and track:
                        e_fr += (abs(st) - cap) * (a_t * np.sign(st) + cap) / (2.0 * kt)
                    st = np.copysign(cap, st)
                    ft = st
                elif DAMPING and beta_t > 0.0:
                    meff = 1.0 / (inv_m[i] + inv_m[j])
                    ct = 2.0 * beta_t * np.sqrt(meff * kt)
                    ft -= ct * vt
                    if ENERGY and track:
                        e_vt += ct * vt * vt * dt
                spring[k] = st
                ftx = -ft * ny
                fty = ft * nx
        elif FRICTION and has_friction:
            # static evaluation: the stored spring, no increment
            ftx = -spring[k] * ny
            fty = spring[k] * nx
        fx = fnt * nx + ftx
        fy = fnt * ny + fty
        fpair_[kx] = fx
        fpair_[kx + one] = fy
        tc = nx * fty - ny * ftx
        if FRICTION:
            tcp[k] = tc
        delta[k] = ov
        fn[k] = fnt
        inc[k] = 1
        m00 += fx * dx
        m01 += fx * dy
        m10 += fy * dx
        m11 += fy * dy
        if SCATTER:
            # i before j, pairs in key order: integrate._block_forces's order
            F_[ix] -= fx
            F_[ix + one] -= fy
            F_[jx] += fx
            F_[jx + one] += fy
            if FRICTION:
                tq[i] += tc
                tq[j] += tc
    return m00, m01, m10, m11, e_fr, e_vn, e_vt, bad
