"""Step loop (explicit central difference / leapfrog) on the deforming periodic cell, and cell control.

State between steps n and n+1: s^n, img^n, H^n, springs^n, M^n (contact moment of the last force
evaluation), v^{n+1/2}, w^{n+1/2} (fluctuation velocity and spin, half step ahead). One step:

1. cell rate Hdot^{n+1/2} from the control, using sigma^n = M^n H^nT / V^n (stress axes), then
   H^{n+1} = H^n + Hdot dt (only diagonal entries move);
2. drift  s^{n+1} = s^n + (H^{n+1})^-1 v^{n+1/2} dt, wrapped into [0, 1) with the image counter (and the image
   shifts of the wrapped discs' pairs moved with it, neighbours.shift_pairs);
   (so x^{n+1} - x^n = Hdot dt s^n + v dt: particles follow the affine field through s);
3. neighbour list rebuilt if the skin could have been closed (neighbours.rebuild_due; the displacements are
   measured only on steps where a bound from the discs' speeds cannot rule that out, neighbours.bound_advance);
4. contact forces at n+1 (the contact law of contact._pair_range; tangential increments and dashpots use
   v^{n+1/2}); the per-pair outputs that only a block's end reads (forces, overlaps) are stored on the
   block's last step;
5. net force per particle, added in key order, Cundall local damping, kick
   v^{n+3/2} = v^{n+1/2} + (F + F_local) / m dt, same for spins with I = m r^2 / 2.
Steps 4-5 (forces_kick): serial builds scatter each pair's force as it is computed and kick a chunk of
particles as soon as the pairs of its block are done (a pair (i, j) has i <= j, so no later pair touches
the chunk). Parallel builds do the same on each thread's contiguous range of blocks, scattering into its own
discs only and kicking those whose pairs are all its own; the few discs that a pair of an earlier thread
reaches (deferred: ~1 % at 64000 discs on two threads) are gathered from the stored pair forces in key order
and kicked once every thread is done (_forces_kick_owned). Both add every particle's forces in the same
order, so results are bit-identical. Each thread's range of blocks moves toward the faster threads after a step
(balance.py: the cores of a shared machine rarely run at one speed), which changes who adds what, not the order.

Fluctuation equations of motion m dv/dt = F (the small term -m L v of the SLLOD form is neglected,
as in YADE's periodic cell), ds/dt = H^-1 v, so the total velocity is v + L x.

Cell control per axis a (H0 = reference cell, compression-positive rates and stresses):
  strain: Hdot_aa = -strain_rate_a H0_aa
  stress: Hdot_aa / H_aa = clip(gain (sigma_aa - target_a) / (kn / thickness) / dt, +-max_strain_rate)

Energy bookkeeping (derivation). With f_c the force on j and Delta u_c the relative displacement of
the contact points in a step, the spring work telescopes per contact:
  sum_c <f_c> . Delta u_c  =  -(dE_elastic + D_friction + D_viscous)        (<.> = trapezoid in time)
and Delta u_c = (fluctuation + spin part) + Hdot dt d_c. The fluctuation part summed over contacts is
minus the work of the contact forces on the particles, which the leapfrog turns into kinetic energy
(+ local damping) up to O(dt^2) end terms; the affine part gives the boundary work
  dW = -dt sum_ab Hdot_ab (M^n_ab + M^{n+1}_ab) / 2  (= -V sigma : L dt, the stress power),
so  W = dE_elastic + dE_kinetic + D_friction + D_viscous + D_local, with E_kinetic from the
fluctuation velocities (translational + rotational) and D_local = -sum F_local . (v^old + v^new)/2 dt.
"""
import numpy as np
from numba import njit, prange

from .contact import (DAMPING, DISC_BLOCK, ENERGY, E_LOCAL, E_WORK, ERR_JUMP, ERR_NONFINITE, ERR_OVERFLOW,
                      ERR_OVERLAP, FRICTION, NO_PAIR, N_PART, OK, SCATTER, SWITCHES)
from .balance import BALANCE_MIN_GAIN, BALANCE_WEIGHT, block_work, cycles, rebalance
from .neighbours import (N_BOUND, bound_advance, bound_reset, max_displacement2, rebuild, rebuild_due,
                         rebuild_excluded, shift_pairs)

# Functions without @njit below are kernel sources: kernels.py compiles them per build (features, serial or
# parallel); the @njit ones carry no feature flags and are shared by every build.

# indices into the float control array
C_MODE0, C_MODE1, C_RATE0, C_RATE1, C_TARGET0, C_TARGET1, C_GAIN, C_MAXRATE, C_THICK = range(9)
N_CTRL = 9
# particles per chunk of the parallel particle loops (fixed: results must not depend on threads); the pair
# blocks' size, so that the serial step can kick a chunk as soon as its pairs are done (_forces_kick_scatter)
PARTICLE_CHUNK = DISC_BLOCK
# indices into the law array
L_KN, L_KT, L_MU, L_BN, L_BT, L_ALPHA = range(6)


@njit(cache=True)
def cell_rate(Hm, H0, M, ctrl, kn, dt, Hdot):
    """Set Hdot (2, 2) 1/s * m from the control (see module docstring); off-diagonals stay 0."""
    thick = ctrl[C_THICK]
    vol = abs(Hm[0, 0] * Hm[1, 1] - Hm[0, 1] * Hm[1, 0]) * thick
    Hdot[0, 1] = 0.0
    Hdot[1, 0] = 0.0
    for a in range(2):
        if ctrl[C_MODE0 + a] == 0.0:
            Hdot[a, a] = -ctrl[C_RATE0 + a] * H0[a, a]
        else:
            sig = (M[a, 0] * Hm[a, 0] + M[a, 1] * Hm[a, 1]) / vol
            rate = ctrl[C_GAIN] * (sig - ctrl[C_TARGET0 + a]) / (kn / thick) / dt
            mx = ctrl[C_MAXRATE]
            if rate > mx:
                rate = mx
            elif rate < -mx:
                rate = -mx
            Hdot[a, a] = rate * Hm[a, a]


def _drift(s, img, v, Hm, dt, cvel, vmax, csr_start, csr_ent, pS, bounds):
    """s += H^-1 v dt, wrapped into [0, 1) with the image counter (N, 2), over particle chunks, and the image
    shifts pS of the wrapped discs' pairs moved with them (neighbours.shift_pairs); returns a speed bound (m/s):
    sqrt(max_p |v_x|^2 + max_p |v_y|^2) >= |v_p| of every disc (for neighbours.bound_advance; NaN if a velocity
    is NaN). Scratch: cvel (n_chunks, 3) int64 for the chunk maxima and wrap flags, vmax (2,) float64. The chunks
    (= disc blocks) are split among the threads as the force pass splits them (bounds: _forces_kick_owned), so each
    thread drifts the discs whose forces it adds next, and a slow core gets fewer here too.
    The wraps run after the parallel update, in chunk order: a pair's two discs may lie in chunks of different
    threads, and both may wrap in one step (a few discs wrap per step)."""
    n = s.shape[0]
    n_chunks = cvel.shape[0]
    for t in prange(bounds.shape[0] - 1):
        for c in range(bounds[t], bounds[t + 1]):
            _drift_range(c * PARTICLE_CHUNK, min(n, (c + 1) * PARTICLE_CHUNK), s, v, Hm, dt, cvel, c)
    for c in range(n_chunks):
        if cvel[c, 2] != 0:
            _wrap_range(c * PARTICLE_CHUNK, min(n, (c + 1) * PARTICLE_CHUNK), s, img, csr_start, csr_ent, pS)
    # the maxima as the bits of |v| (_drift_range): exact in any order, and NaN stays above everything
    bx = np.int64(0)
    by = np.int64(0)
    for c in range(n_chunks):
        bx = max(bx, cvel[c, 0])
        by = max(by, cvel[c, 1])
    vbits = vmax.view(np.int64)
    vbits[0] = bx
    vbits[1] = by
    return np.sqrt(vmax[0] * vmax[0] + vmax[1] * vmax[1])


# the bits of |x| for a float64 x: clears the sign bit
_ABS_BITS = np.int64(0x7FFFFFFFFFFFFFFF)


def _drift_range(p0, p1, s, v, Hm, dt, cvel, c):
    """The drift of particles p0 <= p < p1 (chunk c), unwrapped; sets cvel[c, :2] = the bits of max_p |v_x| and
    max_p |v_y| (for non-negative doubles the order of the bits as integers is the order of the numbers, with NaN
    above inf, and an integer max is vector code where a float max is not) and cvel[c, 2] = 1 if a disc left
    [0, 1) (then _wrap_range wraps the chunk). One loop without branches: vector code."""
    det = Hm[0, 0] * Hm[1, 1] - Hm[0, 1] * Hm[1, 0]
    i00 = Hm[1, 1] / det
    i01 = -Hm[0, 1] / det
    i10 = -Hm[1, 0] / det
    i11 = Hm[0, 0] / det
    # flat (2 N,) views indexed 2 p, 2 p + 1 and unsigned indices (why: contact._pair_range)
    s_, v_ = s.reshape(-1), v.reshape(-1)
    v_bits = v_.view(np.int64)
    one = np.uint64(1)
    out = False
    bx = np.int64(0)
    by = np.int64(0)
    for pu in range(np.uint64(p0), np.uint64(p1)):
        x = np.uint64(pu) + np.uint64(pu)
        vx = v_[x] * dt
        vy = v_[x + one] * dt
        sx = s_[x] + (i00 * vx + i01 * vy)
        sy = s_[x + one] + (i10 * vx + i11 * vy)
        s_[x] = sx
        s_[x + one] = sy
        out |= (sx < 0.0) | (sx >= 1.0) | (sy < 0.0) | (sy >= 1.0)  # |: no branches (vector code)
        ax = v_bits[x] & _ABS_BITS
        ay = v_bits[x + one] & _ABS_BITS
        bx = ax if ax > bx else bx
        by = ay if ay > by else by
    cvel[c, 0] = bx
    cvel[c, 1] = by
    cvel[c, 2] = 1 if out else 0


def _wrap_range(p0, p1, s, img, csr_start, csr_ent, pS):
    """Wrap s of discs p0 <= p < p1 into [0, 1), the image counters img taking the whole cells, and move the
    image shifts pS of each wrapped disc's pairs by the same number of cells (neighbours.shift_pairs)."""
    s_, img_ = s.reshape(-1), img.reshape(-1)
    for xu in range(np.uint64(p0 + p0), np.uint64(p1 + p1)):
        xa = np.uint64(xu)
        w = s_[xa]
        if w < 0.0 or w >= 1.0:
            k = np.floor(w)
            w -= k
            cells = np.int64(k)
            # w - floor(w) may round to 1.0 for tiny negative w
            if w >= 1.0:
                w = 0.0
                cells += 1
            img_[xa] += cells
            s_[xa] = w
            shift_pairs(np.int64(xa >> np.uint64(1)), np.int64(xa & np.uint64(1)), cells, csr_start, csr_ent, pS)


def _max_displacement2(s, img, Hm, s_ref, img_ref, cmax):
    """The largest squared displacement (m^2) since the last rebuild (neighbours.max_displacement2; a max,
    exact in any order) over particle chunks, for neighbours.rebuild_due. cmax (n_chunks,): chunk maxima."""
    n = s.shape[0]
    n_chunks = cmax.shape[0]
    for c in prange(n_chunks):
        cmax[c] = max_displacement2(c * PARTICLE_CHUNK, min(n, (c + 1) * PARTICLE_CHUNK), s, img, Hm, s_ref, img_ref)
    m2 = 0.0
    for c in range(n_chunks):
        if cmax[c] > m2:
            m2 = cmax[c]
    return m2


def _kick_range(p0, p1, F, tq, v, w, inv_m, inv_I, r, alpha, dt, has_friction, track, jump_frac, raw_torque):
    """v += (F + F_local)/m dt (and spins), F_local = -alpha |F| sign(v), for particles p0 <= p < p1;
    raw_torque: tq holds the sums of n x f, which the kick first turns into torques, tq = -r tq (in the same
    pass: one sweep over tq and r less);
    returns (local-damping energy, code, particle): the first particle (in index order) whose new velocity
    or spin is not finite, or that would move more than jump_frac of its radius in a step (_kick_fails).

    Loops without early exits, so that they become vector code (the checks are OR-ed into one flag and
    only a failing range is searched again; the velocities of a failed step are discarded by the caller).
    The loop that sums the local-damping energy (in particle order: x, y, spin) stays scalar; the compiler
    would not split one loop with that sum under a run-time test into two (measured 2 x slower)."""
    # flat (2 N,) views indexed 2 p, 2 p + 1 and unsigned indices (why: contact._pair_range)
    F_, v_ = F.reshape(-1), v.reshape(-1)
    jump_rate = jump_frac / dt  # 1/s: a disc may move at most jump_frac of its radius per step
    damp = DAMPING and alpha > 0.0
    spin = FRICTION and has_friction
    dl = 0.0
    bad = False
    if ENERGY and damp and track:
        for pu in range(np.uint64(p0), np.uint64(p1)):
            ex, ey, es = _kick_particle(np.uint64(pu), F_, tq, v_, w, inv_m, inv_I, r, alpha, dt, damp, spin,
                                        raw_torque)
            dl -= ex
            dl -= ey
            dl -= es
            bad |= _kick_fails(np.uint64(pu), v_, w, r, jump_rate) != OK
    else:
        for pu in range(np.uint64(p0), np.uint64(p1)):
            _kick_particle(np.uint64(pu), F_, tq, v_, w, inv_m, inv_I, r, alpha, dt, damp, spin, raw_torque)
            bad |= _kick_fails(np.uint64(pu), v_, w, r, jump_rate) != OK
    if bad:
        code, where = _kick_failure(p0, p1, v_, w, r, jump_rate)
        return dl, code, where
    return dl, OK, -1


def _kick_particle(p, F_, tq, v_, w, inv_m, inv_I, r, alpha, dt, damp, spin, raw_torque):
    """The kick of particle p (unsigned; F_, v_ flat views): v += (F + F_local)/m dt, with spin: w += (tq +
    tq_local)/I dt (raw_torque: tq = -r tq first, _kick_range); returns its local-damping energy terms (x, y,
    spin), J, each F_local . (v_old + v_new)/2 dt (0 without damping or spin)."""
    x = p + p
    y = x + np.uint64(1)
    fx, fy, vox, voy = F_[x], F_[y], v_[x], v_[y]
    flx = 0.0
    fly = 0.0
    if damp:
        flx = -alpha * abs(fx) * np.sign(vox)
        fly = -alpha * abs(fy) * np.sign(voy)
    vx = vox + (fx + flx) * inv_m[p] * dt
    vy = voy + (fy + fly) * inv_m[p] * dt
    v_[x] = vx
    v_[y] = vy
    es = 0.0
    if FRICTION and raw_torque:
        tq[p] = -r[p] * tq[p]  # with or without spin (the same bits as _finalise_torques)
    if FRICTION:
        t = tq[p]
        wo = w[p]
        tl = 0.0
        if damp:
            tl = -alpha * abs(t) * np.sign(wo)
        wn = wo + (t + tl) * inv_I[p] * dt
        # selects, not a branch on spin: with spin a run-time switch (the general build) a branch here made
        # the step loop's copy of the kick 40 x slower (measured 385 against 172 us per step)
        w[p] = wn if spin else wo
        es = tl * 0.5 * (wo + wn) * dt if spin else 0.0
    return flx * 0.5 * (vox + vx) * dt, fly * 0.5 * (voy + vy) * dt, es


def _kick_fails(p, v_, w, r, jump_rate):
    """ERR_NONFINITE if particle p's velocity or spin is not finite, else ERR_JUMP if it would move more than
    r jump_rate dt in a step (translation, or spin at its rim), else OK. v_: flat (2 N,) view of v."""
    vx, vy, wp = v_[p + p], v_[p + p + np.uint64(1)], w[p]
    lim = r[p] * jump_rate  # the threshold only: a rounding of it cannot change a trajectory
    finite = np.isfinite(vx) & np.isfinite(vy) & np.isfinite(wp)  # &: no branches (vector code)
    jump = (vx * vx + vy * vy > lim * lim) | (abs(wp) * r[p] > lim)
    return ERR_JUMP if finite and jump else (OK if finite else ERR_NONFINITE)


def _kick_failure(p0, p1, v_, w, r, jump_rate):
    """(code, particle) of the first particle p0 <= p < p1 that _kick_fails, or (OK, -1)."""
    for pu in range(np.uint64(p0), np.uint64(p1)):
        code = _kick_fails(np.uint64(pu), v_, w, r, jump_rate)
        if code != OK:
            return code, np.int64(pu)
    return OK, np.int64(-1)


def _forces_kick_owned(npair, pi, pj, pS, s, v, w, r, inv_m, inv_I, Hm, Hdot, spring, fpair, tcp, delta, fn,
                       inc, cdamp, csr_start, csr_ent, F, tq, M, law, dt, overlap_frac, has_friction, track,
                       jump_frac, energy, part, first_bad, scr, cdl, ccode, cidx, store, dstart, dlist, pneed, mixed,
                       eterm, bounds, spent):
    """Steps 4-5 in a parallel build. Thread t owns the discs lo <= p < hi of its blocks (bounds[t] <= c <
    bounds[t + 1]: balance.py) and walks them as the serial build does: each block's pairs, scattered into its own
    discs, then the kick of the block's discs whose pairs are all its own. Its other discs (deferred: a pair with a
    first disc below lo reaches them) wait until every thread is done; then the chunks holding them (mixed chunks),
    shared out among all threads, gather those discs' pairs in key order from the stored pair forces
    (_gather_discs) and kick them. Every disc's forces are added in key order from 0.0, and every chunk's
    local-damping energy in particle order (a mixed chunk's terms wait in eterm until its last disc is kicked), so
    results are bit-identical to the serial build's. Race-free: a thread reads the velocities of discs j >= lo only,
    and kicks a disc during its pass only when no other thread's pair reads that disc.
    dstart, dlist, pneed: the partition (_owned_discs) for the split bounds (sets + 1,) int64; spent (sets,) int64:
    the cycles each set spent in its blocks (balance.cycles; 0 without a counter); mixed (n_blocks,) int64, eterm
    (N, 3): scratch. The arrays come as separate arguments: numba 0.68 with parallel=True dropped the last store
    into an array unpacked from a tuple argument. Returns (code, index)."""
    n = s.shape[0]
    n_blocks = part.shape[0]
    sets = scr.shape[0]
    alpha = law[L_ALPHA]
    for t in prange(sets):
        start = cycles()
        c0, c1 = bounds[t], bounds[t + 1]
        lo, hi = c0 * DISC_BLOCK, min(n, c1 * DISC_BLOCK)
        _zero_forces(lo, hi, F, tq)
        for c in range(c0, c1):
            k0, k1 = _block_pairs(pi, npair, c)
            sums = _pair_range(
                k0, k1, pi, pj, pS, s, v, w, r, inv_m, Hm, Hdot, spring, fpair, tcp, delta, fn, inc, cdamp,
                law[L_KN], law[L_KT], law[L_MU], law[L_BN], law[L_BT], dt, overlap_frac, has_friction, True, track,
                F, tq, scr[t], store, hi, pneed)
            first_bad[c] = _store_sums(sums, part, c)
            p0, p1 = c * DISC_BLOCK, min(n, (c + 1) * DISC_BLOCK)
            if dstart[c + 1] == dstart[c]:  # no deferred disc: the whole chunk is done
                cdl[c], ccode[c], cidx[c] = _kick_range(p0, p1, F, tq, v, w, inv_m, inv_I, r, alpha, dt,
                                                        has_friction, track, jump_frac, True)
            else:  # a mixed chunk: its own discs now, the rest after the gather
                own_bad = _kick_some(p0, p1, dlist[dstart[c]:dstart[c + 1]], False, F, tq, v, w, inv_m, inv_I, r,
                                     alpha, dt, has_friction, track, jump_frac, eterm)
                ccode[c] = 1 if own_bad else 0  # provisional, settled after the gather
        spent[t] = cycles() - start
    if sets > 1:
        # the mixed chunks (all in later sets) shared out among all threads: each is finished by one of them
        n_mixed = 0
        for c in range(n_blocks):
            if dstart[c + 1] > dstart[c]:
                mixed[n_mixed] = c
                n_mixed += 1
        for q in prange(n_mixed):
            c = mixed[q]
            cdl[c], ccode[c], cidx[c] = _finish_chunk(
                c * DISC_BLOCK, min(n, (c + 1) * DISC_BLOCK), dlist[dstart[c]:dstart[c + 1]], ccode[c] != 0,
                csr_start, csr_ent, fpair, tcp, F, tq, v, w, inv_m, inv_I, r, alpha, dt, has_friction, track,
                jump_frac, eterm)
    bad_pair = _combine_blocks(part, first_bad, track, M, energy)
    if bad_pair >= 0:
        return ERR_OVERLAP, bad_pair
    for c in range(n_blocks):
        if ccode[c] != OK:
            return ccode[c], cidx[c]
    if ENERGY and track:
        dl = 0.0
        for c in range(n_blocks):
            dl += cdl[c]
        energy[E_LOCAL] += dl
    return OK, -1


def _first_partners(pi, csr_start, csr_ent, first):
    """first (N,) int64: first[p] = the smallest first disc of disc p's pairs (its CSR row is in key order, so
    that of its first entry), or p if it has none (for _owned_discs: disc p of a set is deferred iff first[p] lies
    below the set's first disc). Run after every rebuild."""
    for p in range(first.shape[0]):
        e0 = csr_start[p]
        first[p] = pi[csr_ent[e0] >> 1] if csr_start[p + 1] > e0 else p


def _owned_discs(npair, csr_start, csr_ent, first, bounds, dstart, dlist, pneed, mark):
    """The partition of a parallel build's discs among its sets (threads) for _forces_kick_owned, from the list and
    the split bounds (sets + 1,) (set t: blocks bounds[t] <= c < bounds[t + 1]): disc p of set t is deferred iff
    some pair of p has a first disc below lo_t, the set's first disc (that pair is another set's): first[p] < lo_t
    (_first_partners). The first set (lo = 0) has none.
    dlist[dstart[c]:dstart[c + 1]] = the deferred discs of chunk c (dstart: (n_blocks + 1,)), in order;
    pneed (>= npair + 1,) int64 = the pairs of deferred discs (whose forces their gather reads) in ascending order,
    then contact.NO_PAIR to its end (the pair pass walks it: contact._store_listed); on entry it holds the last
    call's list or is all NO_PAIR, so only the entries up to the longer of the two are written.
    mark (>= npair, a multiple of 8) uint8: zeros on entry and on return (scratch for the needed pairs, read eight
    at a time: a new split costs O(discs of the later sets + deferred pairs + npair / 8), not two passes over the
    pairs; balance.py)."""
    n = dlist.shape[0]
    n_blocks = dstart.shape[0] - 1
    sets = bounds.shape[0] - 1
    m = 0
    for c in range(bounds[1]):
        dstart[c] = 0
    for t in range(1, sets):
        lo = bounds[t] * DISC_BLOCK
        for c in range(bounds[t], bounds[t + 1]):
            dstart[c] = m
            for p in range(c * PARTICLE_CHUNK, min(n, (c + 1) * PARTICLE_CHUNK)):
                if first[p] < lo:
                    dlist[m] = p
                    m += 1
                    for e in range(csr_start[p], csr_start[p + 1]):
                        mark[csr_ent[e] >> 1] = 1
    dstart[n_blocks] = m
    # the marks, in ascending order, into the list, and cleared; the words that hold none (most) cost one load
    listed_before = np.searchsorted(pneed, NO_PAIR)
    words = mark.view(np.uint64)
    q = 0
    for wd in range((npair + 7) >> 3):
        if words[wd] != 0:
            for k in range(wd << 3, (wd << 3) + 8):
                if mark[k] != 0:
                    pneed[q] = k
                    q += 1
            words[wd] = 0
    for k in range(q, listed_before):
        pneed[k] = NO_PAIR


def _list_partition(npair, pi, csr_start, csr_ent, bounds, first, dstart, dlist, pneed, mark, work):
    """What a parallel build derives from a new list: each disc's first partner (_first_partners), the partition
    for the split (_owned_discs) and the blocks' work for the balance (balance.block_work)."""
    _first_partners(pi, csr_start, csr_ent, first)
    _owned_discs(npair, csr_start, csr_ent, first, bounds, dstart, dlist, pneed, mark)
    block_work(npair, pi, first.shape[0], DISC_BLOCK, work)


def _finish_chunk(p0, p1, deferred, own_bad, csr_start, csr_ent, fpair, tcp, F, tq, v, w, inv_m, inv_I, r,
                  alpha, dt, has_friction, track, jump_frac, eterm):
    """The rest of mixed chunk p0 <= p < p1 once every pair is done: its deferred discs gathered (_gather_discs)
    and kicked, then the chunk's local-damping energy; own_bad: one of its other discs failed. Returns
    (energy, code, particle) as _kick_range does."""
    _gather_discs(p0, p1, deferred, True, csr_start, csr_ent, fpair, tcp, F, tq)
    bad = _kick_some(p0, p1, deferred, True, F, tq, v, w, inv_m, inv_I, r, alpha, dt, has_friction, track, jump_frac,
                     eterm) or own_bad
    dl = _damping_energy(p0, p1, eterm, alpha, track)
    if bad:
        code, where = _kick_failure(p0, p1, v.reshape(-1), w, r, jump_frac / dt)
        return dl, code, where
    return dl, OK, np.int64(-1)


def _gather_discs(p0, p1, discs, listed, csr_start, csr_ent, fpair, tcp, F, tq):
    """F, tq of each disc p in discs if listed, else of the discs p0 <= p < p1 = the sum of its pairs' outputs in
    key order from 0.0 (-f where it is i, +f where it is j; n x f either way: the serial scatter's order and
    signs, so the same bits); torques before the -r factor. CSR entry e = 2 k + role (role 1: the disc is j of
    pair k)."""
    fpair_, F_ = fpair.reshape(-1), F.reshape(-1)
    for q in range(discs.shape[0] if listed else p1 - p0):
        p = discs[q] if listed else p0 + q
        fx = 0.0
        fy = 0.0
        t = 0.0
        for e in range(csr_start[p], csr_start[p + 1]):
            ent = csr_ent[e]
            k = ent >> 1
            if ent & 1:
                fx += fpair_[k + k]
                fy += fpair_[k + k + 1]
            else:
                fx -= fpair_[k + k]
                fy -= fpair_[k + k + 1]
            if FRICTION:
                t += tcp[k]
        F_[p + p] = fx
        F_[p + p + 1] = fy
        if FRICTION:
            tq[p] = t


def _kick_some(p0, p1, deferred, listed, F, tq, v, w, inv_m, inv_I, r, alpha, dt, has_friction, track, jump_frac,
               eterm):
    """The kicks (_kick_range's, tq holding the sums of n x f) of the discs in deferred (ascending) if listed,
    else of the discs p0 <= p < p1 not in it; their local-damping energy terms go to eterm[p] (x, y, spin;
    summed by _damping_energy once the chunk is done). Returns True if one fails _kick_fails (the caller
    searches the whole chunk). One loop calling _kick_particle as _kick_range does (a helper per disc with its
    arrays measured 25 ns per disc)."""
    F_, v_ = F.reshape(-1), v.reshape(-1)
    jump_rate = jump_frac / dt
    damp = DAMPING and alpha > 0.0
    spin = FRICTION and has_friction
    n_def = deferred.shape[0]
    m = 0
    bad = False
    for q in range(n_def if listed else p1 - p0):
        if listed:
            p = deferred[q]
        else:
            p = p0 + q
            if m < n_def and deferred[m] == p:
                m += 1
                continue
        pu = np.uint64(p)
        ex, ey, es = _kick_particle(pu, F_, tq, v_, w, inv_m, inv_I, r, alpha, dt, damp, spin, True)
        if ENERGY and damp and track:
            eterm[p, 0] = ex
            eterm[p, 1] = ey
            eterm[p, 2] = es
        bad |= _kick_fails(pu, v_, w, r, jump_rate) != OK
    return bad


def _damping_energy(p0, p1, eterm, alpha, track):
    """The local-damping energy of chunk p0 <= p < p1 from its terms eterm, added as _kick_range adds them."""
    dl = 0.0
    if ENERGY and DAMPING and alpha > 0.0 and track:
        for p in range(p0, p1):
            dl -= eterm[p, 0]
            dl -= eterm[p, 1]
            dl -= eterm[p, 2]
    return dl


def _assemble(csr_start, csr_ent, fpair, tcp, r, F, tq):
    """Net contact force F (N, 2) N and torque tq (N,) N m of every disc from the pair outputs fpair, tcp
    (contact.pair_forces): each disc's pairs gathered in key order (_gather_discs: the same bits as the serial
    build's scatter), in parallel over blocks of DISC_BLOCK discs."""
    n = F.shape[0]
    for c in prange((n + DISC_BLOCK - 1) // DISC_BLOCK):
        p0, p1 = c * DISC_BLOCK, min(n, (c + 1) * DISC_BLOCK)
        _gather_discs(p0, p1, csr_ent[:0], False, csr_start, csr_ent, fpair, tcp, F, tq)
        _finalise_torques(p0, p1, r, tq)


def _forces_kick_scatter(npair, pi, pj, pS, s, v, w, r, inv_m, inv_I, Hm, Hdot, spring, fpair, tcp, delta,
                         fn, inc, cdamp, csr_start, csr_ent, F, tq, M, law, dt, overlap_frac, has_friction, track,
                         jump_frac, energy, part, first_bad, scr, cdl, ccode, cidx, store, dstart, dlist, pneed,
                         mixed, eterm, bounds, spent):
    """Steps 4-5 in a serial (SCATTER) build, one pass: block c's pairs (scattered into F, tq), then chunk c's
    kick. Same arithmetic and order as _forces_kick_owned, and the same error precedence (any bad overlap
    first, then the first kick error in particle order); dstart .. spent are not read. Returns (code,
    index)."""
    n = s.shape[0]
    n_blocks = part.shape[0]
    _zero_forces(0, n, F, tq)
    dl = 0.0
    code = OK
    where = -1
    for c in range(n_blocks):
        k0, k1 = _block_pairs(pi, npair, c)
        sums = _pair_range(
            k0, k1, pi, pj, pS, s, v, w, r, inv_m, Hm, Hdot, spring, fpair, tcp, delta, fn, inc, cdamp,
            law[L_KN], law[L_KT], law[L_MU], law[L_BN], law[L_BT], dt, overlap_frac, has_friction, True, track,
            F, tq, scr[0], store, n, inc)
        first_bad[c] = _store_sums(sums, part, c)
        p0, p1 = c * DISC_BLOCK, min(n, (c + 1) * DISC_BLOCK)
        if code == OK:
            d, code, where = _kick_range(p0, p1, F, tq, v, w, inv_m, inv_I, r, law[L_ALPHA], dt, has_friction,
                                         track, jump_frac, True)
            dl += d
        else:
            _finalise_torques(p0, p1, r, tq)  # a failed step's state is discarded, but tq stays torques
    bad = _combine_blocks(part, first_bad, track, M, energy)
    if bad >= 0:
        return ERR_OVERLAP, bad
    if code != OK:
        return code, where
    if ENERGY and track:
        energy[E_LOCAL] += dl
    return OK, -1


def _run_block(n_steps, s, img, v, w, r, inv_m, inv_I, F, tq, Hm, Hdot, M, H0,
               pi, pj, pS, spring, meta, csr_start, csr_ent, s_ref, img_ref, H_ref, head, nxt,
               old_i, old_j, old_S, old_sp, fpair, tcp, delta, fn, inc, cdamp,
               law, ctrl, has_friction, track, skin, r_max, dt, overlap_frac, jump_frac, energy, out, scr, bounds, rate,
               balance):
    """Advance n_steps steps in place (see module docstring). out (6,) int64 = [code, steps done, index, rebuilds,
    displacement measures (skin tests that the bound could not settle), moves of the split (balance)];
    scr: the pair kernel's scratch (contact.pair_scratch, one set per thread); bounds (sets + 1,) int64: the split
    of the blocks among the sets (set t: bounds[t] <= c < bounds[t + 1]; [0, n_blocks] for a serial build), rate
    (sets,): each set's cycles per unit of work (0: none yet); with balance, a parallel build moves the split toward
    the faster sets after each step (balance.rebalance), and both carry over to the next call. Results do not
    depend on the split.
    Compiled by kernels.step_kernels(features): drift, forces_kick and pair_damping are that
    build's kernels (serial or parallel, with the scene's features). On a nonzero code the state is partly
    advanced and must be discarded by the caller."""
    if not SWITCHES:
        # frozen (kernels.Features.switches): constants, so the compiler drops the tests from every kernel below
        has_friction = FRICTION
        track = ENERGY
    kn = law[L_KN]
    # scratch, allocated once per block of steps (not per step): M^n for the boundary work; per block of
    # DISC_BLOCK discs (= PARTICLE_CHUNK particles): pair sums, first bad pair, drift maximum, kick results
    M_old = np.empty((2, 2))
    n_blocks = (s.shape[0] + DISC_BLOCK - 1) // DISC_BLOCK
    part = np.empty((n_blocks, N_PART))
    first_bad = np.empty(n_blocks, np.int64)
    n_chunks = (s.shape[0] + PARTICLE_CHUNK - 1) // PARTICLE_CHUNK
    cmax = np.empty(n_chunks)  # drift and displacement chunks
    cvel = np.empty((n_chunks, 3), np.int64)
    vmax = np.empty(2)
    bound = np.empty(N_BOUND)  # neighbours.bound_advance: a displacement bound, started by the first measure
    bounded = False
    cdl = np.empty(n_blocks)
    ccode = np.empty(n_blocks, np.int64)
    cidx = np.empty(n_blocks, np.int64)
    # a parallel build's partition of the discs among its threads (_forces_kick_owned), set after every rebuild
    n_own = 0 if SCATTER else s.shape[0]
    dstart = np.empty(n_blocks + 1 if n_own else 0, np.int64)
    dlist = np.empty(n_own, np.int64)
    pneed = np.empty(pi.shape[0] + 1 if n_own else 0, np.int64)
    mixed = np.empty(n_blocks if n_own else 0, np.int64)
    eterm = np.empty((n_own if ENERGY and DAMPING else 0, 3))
    sets = bounds.shape[0] - 1
    cut = np.empty(sets + 1, np.int64)  # balance.rebalance's scratch
    spent = np.zeros(sets, np.int64)  # each set's cycles in the last step's force pass
    work = np.empty(n_blocks + 1, np.int64)
    mark = np.zeros(-(-pi.shape[0] // 8) * 8 if n_own else 0, np.uint8)
    first = np.empty(n_own, np.int64)
    if not SCATTER:
        pneed[:] = NO_PAIR
        list_partition(meta[0], pi, csr_start, csr_ent, bounds, first, dstart, dlist, pneed, mark, work)
    out[0] = OK
    out[2] = -1
    for step in range(n_steps):
        out[1] = step
        cell_rate(Hm, H0, M, ctrl, kn, dt, Hdot)
        if not (np.isfinite(Hdot[0, 0]) and np.isfinite(Hdot[1, 1])):
            # a NaN stress (an infinite one is clipped) would spread to the cell and every position unnoticed
            out[0] = ERR_NONFINITE
            return
        if ENERGY and track:
            for a in range(2):
                for b in range(2):
                    M_old[a, b] = M[a, b]
        Hm[0, 0] += Hdot[0, 0] * dt
        Hm[1, 1] += Hdot[1, 1] * dt
        speed = drift(s, img, v, Hm, dt, cvel, vmax, csr_start, csr_ent, pS, bounds)
        # the skin test measures the displacements only where the bound cannot exclude a rebuild (neighbours)
        u = bound_advance(bound, Hm, speed, dt) if bounded else np.inf
        if not rebuild_excluded(u, Hm, H_ref, skin, r_max):
            m2 = max_displacement2_chunks(s, img, Hm, s_ref, img_ref, cmax)
            out[4] += 1
            bound_reset(bound, Hm, np.sqrt(m2))
            bounded = True
            if rebuild_due(m2, Hm, H_ref, skin, r_max):
                if rebuild(s, img, r, Hm, skin, r_max, pi, pj, pS, spring, meta, csr_start, csr_ent,
                           s_ref, img_ref, H_ref, head, nxt, old_i, old_j, old_S, old_sp):
                    out[0] = ERR_OVERFLOW
                    return
                out[3] += 1
                bound_reset(bound, Hm, 0.0)  # s_ref = s now
                pair_damping(meta[0], pi, pj, inv_m, kn, law[L_BN], cdamp)
                if not SCATTER:
                    list_partition(meta[0], pi, csr_start, csr_ent, bounds, first, dstart, dlist, pneed, mark, work)
        store = step == n_steps - 1  # the pair outputs that only the block's end reads (contact._add_pairs)
        code, p = forces_kick(meta[0], pi, pj, pS, s, v, w, r, inv_m, inv_I, Hm, Hdot, spring, fpair, tcp,
                              delta, fn, inc, cdamp, csr_start, csr_ent, F, tq, M, law, dt, overlap_frac,
                              has_friction, track, jump_frac, energy, part, first_bad, scr, cdl, ccode, cidx,
                              store, dstart, dlist, pneed, mixed, eterm, bounds, spent)
        if code != OK:
            out[0] = code
            out[2] = p
            return
        if not SCATTER and balance and sets > 1:
            if rebalance(spent, rate, bounds, cut, work, BALANCE_WEIGHT, BALANCE_MIN_GAIN):
                owned_discs(meta[0], csr_start, csr_ent, first, bounds, dstart, dlist, pneed, mark)
                out[5] += 1
        if ENERGY and track:
            wk = 0.0
            for a in range(2):
                for b in range(2):
                    wk += Hdot[a, b] * (M_old[a, b] + M[a, b])
            energy[E_WORK] -= 0.5 * dt * wk
    out[1] = n_steps
