"""Step loop (explicit central difference / leapfrog) on the deforming periodic cell, and cell control.

State between steps n and n+1: s^n, img^n, H^n, springs^n, M^n (contact moment of the last force
evaluation), v^{n+1/2}, w^{n+1/2} (fluctuation velocity and spin, half step ahead). One step:

1. cell rate Hdot^{n+1/2} from the control, using sigma^n = M^n H^nT / V^n (stress axes), then
   H^{n+1} = H^n + Hdot dt (only diagonal entries move);
2. drift  s^{n+1} = s^n + (H^{n+1})^-1 v^{n+1/2} dt, wrapped into [0, 1) with the image counter;
   (so x^{n+1} - x^n = Hdot dt s^n + v dt: particles follow the affine field through s);
3. neighbour list rebuilt if the skin could have been closed (neighbours.needs_rebuild);
4. contact forces at n+1 (the contact law of contact._pair_range; tangential increments and dashpots use
   v^{n+1/2});
5. net force per particle, added in key order, Cundall local damping, kick
   v^{n+3/2} = v^{n+1/2} + (F + F_local) / m dt, same for spins with I = m r^2 / 2.
Steps 4-5 (forces_kick): parallel builds compute all pairs, then gather per particle (no races);
serial builds scatter each pair's force as it is computed and kick a chunk of particles as soon as the
pairs of its block are done (a pair (i, j) has i <= j, so no later pair touches the chunk). Both add
every particle's forces in the same order, so results are bit-identical.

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
                      ERR_OVERLAP, FRICTION, N_PART, OK)
from .neighbours import displacement2, rebuild, rebuild_due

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


def _drift(s, img, v, Hm, dt, s_ref, img_ref):
    """s += H^-1 v dt, wrapped into [0, 1) with the image counter (N, 2), over particle chunks; returns the
    largest squared displacement (m^2) since the last rebuild (neighbours.needs_rebuild's measure; a max,
    exact in any order), for neighbours.rebuild_due."""
    n = s.shape[0]
    n_chunks = (n + PARTICLE_CHUNK - 1) // PARTICLE_CHUNK
    cmax = np.zeros(n_chunks)
    for c in prange(n_chunks):
        p0, p1 = c * PARTICLE_CHUNK, min(n, (c + 1) * PARTICLE_CHUNK)
        cmax[c] = _drift_range(p0, p1, s, img, v, Hm, dt, s_ref, img_ref)
    m2 = 0.0
    for c in range(n_chunks):
        if cmax[c] > m2:
            m2 = cmax[c]
    return m2


def _drift_range(p0, p1, s, img, v, Hm, dt, s_ref, img_ref):
    """The drift of particles p0 <= p < p1; returns their largest squared displacement since the rebuild
    (neighbours.max_displacement2's arithmetic, in the same pass)."""
    det = Hm[0, 0] * Hm[1, 1] - Hm[0, 1] * Hm[1, 0]
    i00 = Hm[1, 1] / det
    i01 = -Hm[0, 1] / det
    i10 = -Hm[1, 0] / det
    i11 = Hm[0, 0] / det
    m2 = 0.0
    for p in range(p0, p1):
        vx = v[p, 0] * dt
        vy = v[p, 1] * dt
        s[p, 0] += i00 * vx + i01 * vy
        s[p, 1] += i10 * vx + i11 * vy
        for a in range(2):
            x = s[p, a]
            if x < 0.0 or x >= 1.0:
                k = np.floor(x)
                x -= k
                img[p, a] += np.int64(k)
                # x - floor(x) may round to 1.0 for tiny negative x
                if x >= 1.0:
                    x = 0.0
                    img[p, a] += 1
                s[p, a] = x
        u2 = displacement2(p, s, img, Hm, s_ref, img_ref)
        if u2 > m2:
            m2 = u2
    return m2


def _gather(csr_start, csr_ent, fpair, tcp, r, F, tq):
    """Net contact force F (N, 2) and torque tq (N,) per particle: a gather over its pairs in key order.
    Entry e = 2 k + role (role 1: particle is j, force +f_k; role 0: particle is i, force -f_k); pairs
    not in contact contribute their zero force (contact.pair_forces writes it).
    Parallel over particle chunks (each particle writes only its own entries: no races)."""
    n = F.shape[0]
    for c in prange((n + PARTICLE_CHUNK - 1) // PARTICLE_CHUNK):
        _gather_range(c * PARTICLE_CHUNK, min(n, (c + 1) * PARTICLE_CHUNK), csr_start, csr_ent, fpair, tcp,
                      r, F, tq)


def _gather_range(p0, p1, csr_start, csr_ent, fpair, tcp, r, F, tq):
    for p in range(p0, p1):
        fx = 0.0
        fy = 0.0
        t = 0.0
        for e in range(csr_start[p], csr_start[p + 1]):
            # branch-free (the role is a coin flip for the branch predictor): open pairs hold exact zeros,
            # and x + (-1.0 * f) == x - f exactly, so the sum is the same as with branches
            ent = csr_ent[e]
            k = ent >> 1
            sign = np.float64(2 * (ent & 1) - 1)
            fx += sign * fpair[k, 0]
            fy += sign * fpair[k, 1]
            if FRICTION:
                t += tcp[k]
        F[p, 0] = fx
        F[p, 1] = fy
        if FRICTION:
            tq[p] = -r[p] * t


def _kick_range(p0, p1, F, tq, v, w, inv_m, inv_I, r, alpha, dt, has_friction, track, jump_frac):
    """v += (F + F_local)/m dt (and spins), F_local = -alpha |F| sign(v), for particles p0 <= p < p1;
    returns (local-damping energy, code, particle)."""
    dl = 0.0
    for p in range(p0, p1):
        for a in range(2):
            f = F[p, a]
            vo = v[p, a]
            fl = 0.0
            if DAMPING and alpha > 0.0:
                fl = -alpha * abs(f) * np.sign(vo)
            vn = vo + (f + fl) * inv_m[p] * dt
            v[p, a] = vn
            if ENERGY and DAMPING and track and alpha > 0.0:
                dl -= fl * 0.5 * (vo + vn) * dt
        if FRICTION and has_friction:
            t = tq[p]
            wo = w[p]
            tl = 0.0
            if DAMPING and alpha > 0.0:
                tl = -alpha * abs(t) * np.sign(wo)
            wn = wo + (t + tl) * inv_I[p] * dt
            w[p] = wn
            if ENERGY and DAMPING and track and alpha > 0.0:
                dl -= tl * 0.5 * (wo + wn) * dt
        if not (np.isfinite(v[p, 0]) and np.isfinite(v[p, 1]) and np.isfinite(w[p])):
            return dl, ERR_NONFINITE, p
        lim = jump_frac * r[p] / dt
        if v[p, 0] * v[p, 0] + v[p, 1] * v[p, 1] > lim * lim or abs(w[p]) * r[p] > lim:
            return dl, ERR_JUMP, p
    return dl, OK, -1


def _gather_kick(csr_start, csr_ent, fpair, tcp, r, F, tq, v, w, inv_m, inv_I, alpha, dt, has_friction, track,
                 jump_frac, energy):
    """gather() then kick() chunk by chunk in one parallel region (same arithmetic as the two calls)."""
    n = F.shape[0]
    n_chunks = (n + PARTICLE_CHUNK - 1) // PARTICLE_CHUNK
    cdl = np.zeros(n_chunks)
    ccode = np.zeros(n_chunks, np.int64)
    cidx = np.full(n_chunks, -1, np.int64)
    for c in prange(n_chunks):
        p0, p1 = c * PARTICLE_CHUNK, min(n, (c + 1) * PARTICLE_CHUNK)
        _gather_range(p0, p1, csr_start, csr_ent, fpair, tcp, r, F, tq)
        cdl[c], ccode[c], cidx[c] = _kick_range(p0, p1, F, tq, v, w, inv_m, inv_I, r, alpha, dt, has_friction,
                                                track, jump_frac)
    for c in range(n_chunks):
        if ccode[c] != OK:
            return ccode[c], cidx[c]
    if ENERGY and track:
        dl = 0.0
        for c in range(n_chunks):
            dl += cdl[c]
        energy[E_LOCAL] += dl
    return OK, -1


def _forces_kick_gather(npair, pi, pj, pT, s, img, v, w, r, inv_m, inv_I, Hm, Hdot, spring, fpair, tcp, delta, fn,
                        inc, cdamp, csr_start, csr_ent, F, tq, M, law, dt, overlap_frac, has_friction, track,
                        jump_frac, energy):
    """Steps 4-5 in a parallel build: pair_forces, then gather_kick. Returns (code, index)."""
    bad = pair_forces(npair, pi, pj, pT, s, img, v, w, r, inv_m, Hm, Hdot, spring, fpair, tcp, delta, fn, inc,
                      cdamp, law[L_KN], law[L_KT], law[L_MU], law[L_BN], law[L_BT], dt, overlap_frac, has_friction,
                      True, track, F, tq, M, energy)
    if bad >= 0:
        return ERR_OVERLAP, bad
    return gather_kick(csr_start, csr_ent, fpair, tcp, r, F, tq, v, w, inv_m, inv_I, law[L_ALPHA], dt,
                       has_friction, track, jump_frac, energy)


def _forces_kick_scatter(npair, pi, pj, pT, s, img, v, w, r, inv_m, inv_I, Hm, Hdot, spring, fpair, tcp, delta,
                         fn, inc, cdamp, csr_start, csr_ent, F, tq, M, law, dt, overlap_frac, has_friction, track,
                         jump_frac, energy):
    """Steps 4-5 in a serial (SCATTER) build, one pass: block c's pairs (scattered into F, tq), then chunk c's
    kick. Same arithmetic and order as _forces_kick_gather, and the same error precedence (any bad overlap
    first, then the first kick error in particle order). Returns (code, index)."""
    n = s.shape[0]
    n_blocks = (n + DISC_BLOCK - 1) // DISC_BLOCK
    part = np.zeros((n_blocks, N_PART))
    first_bad = np.full(n_blocks, -1, np.int64)
    _zero_forces(F, tq)
    dl = 0.0
    code = OK
    where = -1
    for c in range(n_blocks):
        k0, k1 = _block_pairs(pi, npair, c)
        sums = _pair_range(
            k0, k1, pi, pj, pT, s, img, v, w, r, inv_m, Hm, Hdot, spring, fpair, tcp, delta, fn, inc, cdamp,
            law[L_KN], law[L_KT], law[L_MU], law[L_BN], law[L_BT], dt, overlap_frac, has_friction, True, track,
            F, tq)
        first_bad[c] = _store_sums(sums, part, c)
        p0, p1 = c * DISC_BLOCK, min(n, (c + 1) * DISC_BLOCK)
        if FRICTION:
            for p in range(p0, p1):
                tq[p] = -r[p] * tq[p]
        if code == OK:
            d, code, where = _kick_range(p0, p1, F, tq, v, w, inv_m, inv_I, r, law[L_ALPHA], dt, has_friction,
                                         track, jump_frac)
            dl += d
    bad = _combine_blocks(part, first_bad, track, M, energy)
    if bad >= 0:
        return ERR_OVERLAP, bad
    if code != OK:
        return code, where
    if ENERGY and track:
        energy[E_LOCAL] += dl
    return OK, -1


def _run_block(n_steps, s, img, v, w, r, inv_m, inv_I, F, tq, Hm, Hdot, M, H0,
               pi, pj, pT, spring, meta, csr_start, csr_ent, s_ref, img_ref, H_ref, head, nxt,
               old_i, old_j, old_T, old_sp, fpair, tcp, delta, fn, inc, cdamp,
               law, ctrl, has_friction, track, skin, r_max, dt, overlap_frac, jump_frac, energy, out):
    """Advance n_steps steps in place (see module docstring). out (4,) int64 = [code, steps done, index, rebuilds].
    Compiled by kernels.step_kernels(features): drift, forces_kick and pair_damping are that
    build's kernels (serial or parallel, with the scene's features). On a nonzero code the state is partly
    advanced and must be discarded by the caller."""
    kn = law[L_KN]
    M_old = np.empty((2, 2))  # one tiny allocation per block, not per step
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
        m2 = drift(s, img, v, Hm, dt, s_ref, img_ref)
        if rebuild_due(m2, Hm, H_ref, skin, r_max):
            if rebuild(s, img, r, Hm, skin, r_max, pi, pj, pT, spring, meta, csr_start, csr_ent,
                       s_ref, img_ref, H_ref, head, nxt, old_i, old_j, old_T, old_sp):
                out[0] = ERR_OVERFLOW
                return
            out[3] += 1
            pair_damping(meta[0], pi, pj, inv_m, kn, law[L_BN], cdamp)
        code, p = forces_kick(meta[0], pi, pj, pT, s, img, v, w, r, inv_m, inv_I, Hm, Hdot, spring, fpair, tcp,
                              delta, fn, inc, cdamp, csr_start, csr_ent, F, tq, M, law, dt, overlap_frac,
                              has_friction, track, jump_frac, energy)
        if code != OK:
            out[0] = code
            out[2] = p
            return
        if ENERGY and track:
            wk = 0.0
            for a in range(2):
                for b in range(2):
                    wk += Hdot[a, b] * (M_old[a, b] + M[a, b])
            energy[E_WORK] -= 0.5 * dt * wk
    out[1] = n_steps
