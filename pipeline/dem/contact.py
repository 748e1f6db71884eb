"""Linear spring-dashpot contact law with Coulomb friction (2D discs), per-pair kernel.

For a pair (i, j) with reduced branch d = s_j - s_i + S (S: the pair's image shift, neighbours.py) and b = H d
(m, from i to j):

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
* pairs not in contact get s = 0 and force, torque = 0 (they are added to their discs and to the sums: exact
  zeros, which change no sum that starts from 0.0).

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

# discs per block: pairs are summed in blocks of their first disc i (pairs are sorted by (i, j, S)), so a block
# holds the same contacts whatever else the list holds (skin, rebuild timing); fixed, so sums do not depend on threads
DISC_BLOCK = 1024
N_PART = 7

# kernel error codes
OK, ERR_OVERLAP, ERR_NONFINITE, ERR_JUMP, ERR_OVERFLOW = 0, 1, 2, 3, 4

# Compile-time features: kernels.py compiles these sources (they are plain functions here) with some of the
# flags False for a scene that does not use them; numba freezes globals as constants, so those branches vanish
# from the machine code. FRICTION, DAMPING, ENERGY and SWITCHES all True: the general build, where the run-time
# arguments decide.
FRICTION = True  # tangential springs, tangential forces, torques
DAMPING = True   # normal and tangential dashpots
ENERGY = True    # energy counters
SCATTER = False  # serial builds: add each pair's force to F, tq as it is computed (same order as _gather_discs)
PREFETCH = False  # large scenes: fetch the data of pairs ahead into the caches (memory.py; changes no result)
SWITCHES = True  # False: the step loop takes has_friction = FRICTION and track = ENERGY (integrate._run_block)

# how far ahead the prefetch reaches: the second disc of pair k + PREFETCH_DISCS_AHEAD (its index a load of pj), past
# the end of a chunk or block into the next (RESULTS.md run T: 128 - 256 alike; stopping at the block's end, or 32 -
# 64 ahead, slower at 64000 and 256000 discs)
PREFETCH_DISCS_AHEAD = 128

# _pair_range works in chunks of PAIR_CHUNK pairs through a scratch array (N_SCRATCH, PAIR_CHUNK) per thread:
# rows written by the gather pass (S_DX .. S_CTAN) and by the law (S_FX .. S_FN); 1024 measured as fast as
# 2048 and faster than 256 at 4000 discs (a chunk's fixed costs), and it keeps the scratch (132 kB) in L2
S_DX, S_DY, S_RR, S_RMIN, S_DVX, S_DVY, S_WR, S_CTAN, S_FX, S_FY, S_EFR, S_EVN, S_EVT, S_TC, S_OV, S_FN = range(16)
N_SCRATCH = 16
# 1024 + 8: rows 8 kB apart map the same c of every row to one L1 set; 64 bytes more per row spread them
# (measured 3 % of the step at 4000 discs against 1024, in one process)
PAIR_CHUNK = 1032
# scratch sets of a one-off pair_forces call in a parallel build (its thread count is not known there): at most
# this many threads share its blocks, and its scratch stays under 1 MB
ONE_OFF_SETS = 8


def _pair_forces(npair, pi, pj, pS, s, v, w, r, inv_m, Hm, Hdot, spring, fpair, tcp, delta, fn, inc, cdamp,
                kn, kt, mu, beta_n, beta_t, dt, overlap_frac, has_friction, update, track, F, tq, M, energy):
    """Contact forces of all listed pairs, in key order, in parallel over the pairs of fixed blocks of
    DISC_BLOCK first discs.

    Inputs: pair arrays (cap,) (pS (cap, 2) image shifts; spring: N, the scalar tangential spring of each pair),
    s/v (N, 2),
    w/r/inv_m (N,), Hm/Hdot (2, 2) cell and its rate.
    Outputs (per pair k): fpair (k, 2) N force on j; tcp (k,) = n x f (torques are -r n x f);
    delta (k,) m overlap; fn (k,) N normal force; inc (k,) uint8 in-contact flag; cdamp (k,) N s/m the
    normal dashpot coefficient of each pair (pair_damping, kept with the list);
    M (2, 2) N*1 = sum_c f (x) d (reduced contact moment; V sigma = M H^T).
    SCATTER builds (serial) also set F (N, 2) N and tq (N,) N m, the net force and torque per disc, equal bit
    for bit to integrate._assemble's (each disc's pairs are added in key order, starting from 0.0); a parallel build
    uses them as scratch (each set's own sums, as in the step's pass), for integrate._assemble to set.
    update=False: springs are neither incremented nor written (static evaluation, no dashpots).
    Every output above is written (the step loop's pair pass writes some of them on a block's last step
    only). Returns -1, or the index of the first pair whose overlap exceeds overlap_frac * min(r_i, r_j).

    Determinism: every pair writes only its own slots (and, in SCATTER builds, which are serial, its two
    discs' F and tq); the sums (M, energies) are taken per block and the block sums are added in block order,
    so results do not depend on the thread count; open
    pairs add nothing, so they do not depend on which open pairs are listed (the skin) either.
    """
    n_blocks = (s.shape[0] + DISC_BLOCK - 1) // DISC_BLOCK
    sets = 1 if SCATTER else min(n_blocks, ONE_OFF_SETS)
    return _pair_forces_into(
        np.empty((n_blocks, N_PART)), np.empty(n_blocks, np.int64), pair_scratch(sets), npair,
        pi, pj, pS, s, v, w, r, inv_m, Hm, Hdot, spring, fpair, tcp, delta, fn, inc, cdamp, kn, kt, mu, beta_n,
        beta_t, dt, overlap_frac, has_friction, update, track, F, tq, M, energy, True)


def pair_scratch(sets):
    """_pair_range's scratch (sets, N_SCRATCH, PAIR_CHUNK): a parallel build runs one set per thread, so sets =
    the threads (a serial build uses the first set only); any count gives a parallel build the same results."""
    return np.empty((sets, N_SCRATCH, PAIR_CHUNK))


def _pair_forces_into(part, first_bad, scr, npair, pi, pj, pS, s, v, w, r, inv_m, Hm, Hdot, spring, fpair,
                      tcp, delta, fn, inc, cdamp, kn, kt, mu, beta_n, beta_t, dt, overlap_frac, has_friction, update,
                      track, F, tq, M, energy, store):
    """_pair_forces with its scratch given: part (n_blocks, N_PART), first_bad (n_blocks,) int64, n_blocks =
    ceil(N / DISC_BLOCK), scr from pair_scratch. store=False would leave out the per-pair outputs that nothing
    reads before a block's last step (_add_pairs says which); _pair_forces stores them all."""
    n = s.shape[0]
    # set t runs a contiguous range of blocks (one set per thread, as in integrate._forces_kick_owned); a serial
    # build runs them all in order, with one
    sets = 1 if SCATTER else scr.shape[0]
    for t in prange(sets):
        c0, c1 = _set_blocks(t, sets, part.shape[0])
        hi = min(n, c1 * DISC_BLOCK)
        _zero_forces(c0 * DISC_BLOCK, hi, F, tq)
        for c in range(c0, c1):
            k0, k1 = _block_pairs(pi, npair, c)
            sums = _pair_range(
                k0, k1, pi, pj, pS, s, v, w, r, inv_m, Hm, Hdot, spring, fpair, tcp, delta, fn, inc, cdamp,
                kn, kt, mu, beta_n, beta_t, dt, overlap_frac, has_friction, update, track, F, tq, scr[t], store, hi,
                first_bad[:0])  # store: the list of needed pairs (pneed, empty here) is not read
            first_bad[c] = _store_sums(sums, part, c)
    if SCATTER:
        _finalise_torques(0, n, r, tq)
    return _combine_blocks(part, first_bad, track, M, energy)


def _set_blocks(t, sets, n_blocks):
    """The blocks c0 <= c < c1 of scratch set t of sets (one set per thread): contiguous ranges, the earlier sets
    taking the spare blocks (the later ones also gather their deferred discs: integrate._forces_kick_owned)."""
    return (t * n_blocks + sets - 1) // sets, ((t + 1) * n_blocks + sets - 1) // sets


def _finalise_torques(p0, p1, r, tq):
    """tq = -r tq for discs p0 <= p < p1: the torques -r (n x f) from the sums of n x f (friction builds)."""
    if FRICTION:
        for p in range(p0, p1):
            tq[p] = -r[p] * tq[p]


def _zero_forces(p0, p1, F, tq):
    """F, tq = 0 for discs p0 <= p < p1, before a scatter (tq only exists with friction)."""
    for p in range(p0, p1):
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


def _pair_range(k0, k1, pi, pj, pS, s, v, w, r, inv_m, Hm, Hdot, spring, fpair, tcp, delta, fn, inc, cdamp,
                kn, kt, mu, beta_n, beta_t, dt, overlap_frac, has_friction, update, track, F, tq, scr, store, own_hi,
                pneed):
    """The contact law (module docstring) for pairs k0 <= k < k1; returns the range's sums
    (M00, M01, M10, M11, friction, viscous normal, viscous tangential) and its first bad pair or -1.
    Also adds each pair's force and n x f to F and tq of its two discs (i first, key order); a parallel build
    (not SCATTER) to the discs below own_hi only (the discs of the calling thread: integrate._forces_kick_owned, its
    first disc i is always one), and then stores the forces of the pairs listed in pneed only (those that another
    disc's gather reads; all of them with store). pneed: int64, the pairs in ascending order, then NO_PAIR to its
    end (integrate._owned_discs).

    In chunks of PAIR_CHUNK pairs, three passes over a chunk, with scr (N_SCRATCH, chunk) between them:
    _gather_pairs loads each pair's disc data (indirect loads: scalar code), _contact_law applies the law to
    the gathered rows (contiguous and branch-free, so the compiler turns it into vector instructions),
    _add_pairs adds the results up in key order. Every pair sees the same arithmetic as in one scalar loop over
    the pairs, so results are bit-identical to it (measured faster: pipeline/bench/ENGINE.md)."""
    m00 = m01 = m10 = m11 = e_fr = e_vn = e_vt = 0.0
    bad = -1
    # flat views of the (n, 2) arrays, indexed 2 p and 2 p + 1: a shift instead of a multiply by a run-time
    # stride per access, and fewer array descriptors held in registers (measured 9 % of the loop)
    s_, v_, S_ = s.reshape(-1), v.reshape(-1), pS.reshape(-1)
    fpair_, F_ = fpair.reshape(-1), F.reshape(-1)
    # the scratch rows as separate arrays: the vectoriser checks that arrays do not overlap at run time
    dx, dy, rr, rmin, dvx, dvy, wr, ctan = scr[S_DX], scr[S_DY], scr[S_RR], scr[S_RMIN], scr[S_DVX], \
        scr[S_DVY], scr[S_WR], scr[S_CTAN]
    fx, fy, efr, evn, evt, tc, ov, fnr = scr[S_FX], scr[S_FY], scr[S_EFR], scr[S_EVN], scr[S_EVT], scr[S_TC], \
        scr[S_OV], scr[S_FN]
    chunk = scr.shape[1]  # PAIR_CHUNK from pair_scratch; the rows' own length, so no chunk can overrun them
    listed = not SCATTER and not store  # store the listed pairs' forces only
    q = np.searchsorted(pneed, k0) if listed else 0  # the first listed pair of the range
    for c0 in range(k0, k1, chunk):
        n = min(chunk, k1 - c0)
        _gather_pairs(c0, n, pi, pj, S_, s_, v_, w, r, inv_m, dx, dy, rr, rmin, dvx, dvy, wr, ctan,
                      kt, beta_t, has_friction, update)
        _contact_law(c0, n, Hm, Hdot, dx, dy, rr, dvx, dvy, wr, ctan, spring, cdamp, inc, fx, fy, efr, evn, evt,
                     tc, ov, fnr, kn, kt, mu, beta_n, beta_t, dt, has_friction, update, track)
        m00, m01, m10, m11, e_fr, e_vn, e_vt, bad = _add_pairs(
            c0, n, pi, pj, dx, dy, rmin, fx, fy, efr, evn, evt, tc, ov, fnr, fpair_, tcp, delta, fn, inc, F_, tq,
            beta_n, beta_t, overlap_frac, has_friction, update, track, store, own_hi, m00, m01, m10, m11, e_fr,
            e_vn, e_vt, bad)
        if listed:
            q = _store_listed(c0, n, q, pneed, fx, fy, tc, fpair_, tcp, inc)
    return m00, m01, m10, m11, e_fr, e_vn, e_vt, bad


#: pneed's entries after its last listed pair: above every pair index, so a walk along the list stops there
NO_PAIR = np.iinfo(np.int64).max


def _store_listed(c0, n, q, pneed, fx, fy, tc, fpair_, tcp, inc):
    """fpair, tcp of the listed pairs pneed[q], pneed[q + 1], ... below c0 + n (the chunk c0 <= k < c0 + n just
    added up: its rows fx, fy, tc are still in the scratch), as _add_pairs stores them; returns the next q.
    A loop over the listed pairs alone (~1.5 % of them at 64000 discs on two threads), not a test of every pair
    in _add_pairs."""
    end = c0 + n
    while pneed[q] < end:
        k = pneed[q]
        c = k - c0
        fpair_[k + k] = fx[c]
        fpair_[k + k + 1] = fy[c]
        if FRICTION:
            tcp[k] = tc[c]
        elif inc[k] == 0:
            tcp[k] = 0.0
        q += 1
    return q


def _gather_pairs(c0, n, pi, pj, S_, s_, v_, w, r, inv_m, dx, dy, rr, rmin, dvx, dvy, wr, ctan, kt,
                  beta_t, has_friction, update):
    """Pass 1 of _pair_range, pairs k = c0 + c, 0 <= c < n: the reduced branch dx, dy = d (module docstring),
    rr = r_i + r_j, rmin = min(r_i, r_j) (m); with update, dvx, dvy = v_j - v_i (m/s), wr = w_i r_i + w_j r_j
    (with friction, m/s) and ctan = c_t (with a tangential dashpot, N s/m). Rows (PAIR_CHUNK,); S_, s_, v_:
    flat views of pS, s, v.
    PREFETCH: also asks for the lines of the second disc PREFETCH_DISCS_AHEAD pairs ahead, in this block or the
    next ones, up to the list's capacity (memory.prefetch; changes no value)."""
    one = np.uint64(1)
    cap = np.uint64(pj.shape[0])  # pj[kd] is loaded: kd stays in the array (past npair its entries are stale)
    base = np.uint64(c0)
    # unsigned indices: numba wraps negative signed indices, which costs a shift, mask and add per access
    for cu in range(np.uint64(0), np.uint64(n)):
        c = np.uint64(cu)
        k = base + c
        if PREFETCH:
            # written out in the loop: as a helper inlined by numba (inline="always") it measured 11 x slower;
            # first discs come in order (the hardware streams theirs)
            kd = k + np.uint64(PREFETCH_DISCS_AHEAD)
            if kd < cap:
                jd = np.uint64(pj[kd])
                prefetch(s_, jd + jd)
                prefetch(r, jd)
                if update:
                    prefetch(v_, jd + jd)
                    if FRICTION:
                        prefetch(w, jd)
        i = np.uint64(pi[k])
        j = np.uint64(pj[k])
        ix, jx, kx = i + i, j + j, k + k  # x components; y at +1
        dx[c] = (s_[jx] - s_[ix]) + S_[kx]
        dy[c] = (s_[jx + one] - s_[ix + one]) + S_[kx + one]
        ri = r[i]
        rj = r[j]
        rr[c] = ri + rj
        rmin[c] = min(ri, rj)
        if update:
            dvx[c] = v_[jx] - v_[ix]
            dvy[c] = v_[jx + one] - v_[ix + one]
            if FRICTION and has_friction:
                wr[c] = w[i] * ri + w[j] * rj
                if DAMPING and beta_t > 0.0:  # here, not in the law: its vector code would compute it always
                    meff = 1.0 / (inv_m[i] + inv_m[j])
                    ctan[c] = 2.0 * beta_t * np.sqrt(meff * kt)


def _contact_law(c0, n, Hm, Hdot, dx, dy, rr, dvx, dvy, wr, ctan, spring, cdamp, inc, fx, fy, efr, evn, evt, tc,
                 ov, fnr, kn, kt, mu, beta_n, beta_t, dt, has_friction, update, track):
    """Pass 2 of _pair_range: the law for pairs k = c0 + c, 0 <= c < n, from pass 1's rows. Writes spring
    and inc of pair k (as the module docstring says, open pairs included) and the rows fx, fy (N, force on j;
    0 for open pairs), efr, evn, evt (J, this step's energy increments, where tracked), tc (n x f, with
    friction; 0 for open pairs), ov (m, r_i + r_j - |b|, any sign) and fnr (N, the normal force; meaningful
    for contacts only), which _add_pairs copies to the pair arrays.

    Branch-free: both sides of every test are computed and one is selected, so the loop becomes vector
    instructions. Each selected value is the one the branch would compute (same operations, same order),
    and the run-time switches (update, has_friction, beta_n > 0, ...) are the same for every pair. The
    vectoriser checks at run time that the arrays do not overlap, and gives up beyond a number of them: with
    one more output row (a flag for the overlap check, which is why that check is in _add_pairs) the loop
    stayed scalar (tests/dem/test_kernels.py checks for packed instructions)."""
    h00, h01, h10, h11 = Hm[0, 0], Hm[0, 1], Hm[1, 0], Hm[1, 1]
    g00, g01, g10, g11 = Hdot[0, 0], Hdot[0, 1], Hdot[1, 0], Hdot[1, 1]
    friction = FRICTION and has_friction
    base = np.uint64(c0)
    for cu in range(np.uint64(0), np.uint64(n)):
        c = np.uint64(cu)
        k = base + c
        bx = h00 * dx[c] + h01 * dy[c]
        by = h10 * dx[c] + h11 * dy[c]
        rsum = rr[c]
        d2 = bx * bx + by * by
        touch = d2 < rsum * rsum
        dist = np.sqrt(d2)
        inv_d = 1.0 / dist
        nx = bx * inv_d
        ny = by * inv_d
        ovc = rsum - dist
        fel = kn * ovc
        fnt = fel
        ft = 0.0
        if update:
            # relative velocity of the contact points, affine part Hdot d included
            # spins enter only the tangential velocity (their part of dv . n is 0): dropped without friction
            wrc = wr[c] if friction else 0.0
            dvxc = dvx[c] + g00 * dx[c] + g01 * dy[c] + wrc * ny
            dvyc = dvy[c] + g10 * dx[c] + g11 * dy[c] - wrc * nx
            vn = dvxc * nx + dvyc * ny
            if DAMPING and beta_n > 0.0:
                fnt = fel - cdamp[k] * vn
                fnt = 0.0 if fnt < 0.0 else fnt  # the dashpot may not pull
                if ENERGY and track:
                    evn[c] = -((fnt - fel) * vn * dt) if touch else 0.0
            if friction:
                a_t = spring[k]
                vt = dvyc * nx - dvxc * ny  # dv . t
                st = a_t - kt * vt * dt
                cap = mu * fel
                slide = abs(st) > cap
                if ENERGY and track:
                    efr[c] = (abs(st) - cap) * (a_t * np.sign(st) + cap) / (2.0 * kt) if touch and slide else 0.0
                ft = st
                if DAMPING and beta_t > 0.0:
                    ct = ctan[c]
                    ft = st if slide else st - ct * vt  # no tangential dashpot while sliding
                    if ENERGY and track:
                        evt[c] = ct * vt * vt * dt if touch and not slide else 0.0
                st = np.copysign(cap, st) if slide else st
                ft = st if slide else ft
                spring[k] = st if touch else 0.0
            elif not touch:
                spring[k] = 0.0
        elif friction:
            ft = spring[k]  # static evaluation: the stored spring, no increment
        ftx = -ft * ny if friction else 0.0
        fty = ft * nx if friction else 0.0
        fx[c] = fnt * nx + ftx if touch else 0.0
        fy[c] = fnt * ny + fty if touch else 0.0
        if FRICTION:
            tc[c] = nx * fty - ny * ftx if touch else 0.0
        ov[c] = ovc
        fnr[c] = fnt
        inc[k] = 1 if touch else 0


def _add_pairs(c0, n, pi, pj, dx, dy, rmin, fx, fy, efr, evn, evt, tc, ov, fnr, fpair_, tcp, delta, fn, inc,
               F_, tq, beta_n, beta_t, overlap_frac, has_friction, update, track, store, own_hi, m00, m01, m10,
               m11, e_fr, e_vn, e_vt, bad):
    """Pass 3 of _pair_range: pairs k = c0 + c, 0 <= c < n, in key order: the moment sums M_ab += f_a d_b,
    the energy sums and the first bad pair (a contact whose overlap delta exceeds overlap_frac * rmin) carried
    through (returned, updated); F, tq of both discs (in a parallel build of j only if j < own_hi; PREFETCH: the
    second disc's lines PREFETCH_DISCS_AHEAD pairs ahead, as _gather_pairs). Every build scatters: a run-time
    switch for it (a parallel build's one-off pair_forces once scattered nothing) measured the parallel build's
    force pass 4 % slower (RESULTS.md run V).
    Per-pair outputs from the law's rows: fpair[k] = (fx, fy)[c] and tcp[k] = tc[c] (0 for open pairs), and
    for contacts delta[k] = ov[c], fn[k] = fnr[c] (an open pair's stay as they were). With store, all of them;
    without, none (a parallel build then stores what its force gather reads after this pass: _store_listed):
    they are read only after a block of steps (records, state, snapshots), so the step loop stores them on
    its last step (against storing every step, measured 5 % of the step at 4000 discs, 8 % at 64000 and
    17 % at 256000, where the pair arrays are streamed from memory: pipeline/bench/ENGINE.md).
    Open pairs add exact zeros, which leave every sum as it was (all start from 0.0, so none is -0.0); a
    non-finite branch d (only a non-finite position gives one) makes M non-finite, open pair or not. fpair_,
    F_: flat views of fpair, F."""
    one = np.uint64(1)
    cap = np.uint64(pj.shape[0])
    base = np.uint64(c0)
    energy = ENERGY and track and update
    own_hiu = np.uint64(own_hi)
    for cu in range(np.uint64(0), np.uint64(n)):
        c = np.uint64(cu)
        k = base + c
        fxc = fx[c]
        fyc = fy[c]
        if store:
            kx = k + k
            fpair_[kx] = fxc
            fpair_[kx + one] = fyc
            if FRICTION:
                tcp[k] = tc[c]
            elif inc[k] == 0:
                tcp[k] = 0.0
        if store and inc[k] != 0:
            delta[k] = ov[c]
            fn[k] = fnr[c]
        m00 += fxc * dx[c]
        m01 += fxc * dy[c]
        m10 += fyc * dx[c]
        m11 += fyc * dy[c]
        if energy:
            if DAMPING and beta_n > 0.0:
                e_vn += evn[c]  # evn = -(...): the same bits as subtracting (...)
            if FRICTION and has_friction:
                e_fr += efr[c]
                if DAMPING and beta_t > 0.0:
                    e_vt += evt[c]
        if bad < 0 and (inc[k] != 0) & (ov[c] > overlap_frac * rmin[c]):  # &: no branch on inc
            bad = np.int64(k)
        if PREFETCH:
            kd = k + np.uint64(PREFETCH_DISCS_AHEAD)
            if kd < cap:
                jd = np.uint64(pj[kd])
                prefetch(F_, jd + jd)
                if FRICTION:
                    prefetch(tq, jd)
        # i before j, pairs in key order: the order of every disc's CSR row (integrate._gather_discs)
        i = np.uint64(pi[k])
        j = np.uint64(pj[k])
        ix, jx = i + i, j + j
        F_[ix] -= fxc
        F_[ix + one] -= fyc
        if FRICTION:
            tcc = tc[c]
            tq[i] += tcc
        # a parallel build's thread writes only its own discs (j >= own_hi: another thread's, which gathers it)
        if SCATTER or j < own_hiu:
            F_[jx] += fxc
            F_[jx + one] += fyc
            if FRICTION:
                tq[j] += tcc
    return m00, m01, m10, m11, e_fr, e_vn, e_vt, bad
