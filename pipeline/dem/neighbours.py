"""Verlet neighbour list on a deforming periodic cell: allocate / update, half list.

A pair (i, j, S) is stored with i <= j (i == j only for a distinct self-image, S != 0 and
S lexicographically positive) and the integer image shift S of the wrapped positions:

    d = s_j - s_i + S   (reduced branch),   b = H d   (m).

When a disc wraps (its s component leaves [0, 1) and its image counter img moves by k), the drift moves S
of each of its pairs by -k (as i) or +k (as j), through the CSR table below (integrate._wrap_range), so
T = S - img_j + img_i (the unwrapped shift) stays the same for a pair all its life. Histories given to
``allocate`` carry S for the positions they come with (Simulation converts contacts given for unwrapped
positions on entry). The pair kernel reads one shift per pair instead of T and both discs' image counters
(measured: pipeline/bench/ENGINE.md); the sum (s_j - s_i) + S is the same number, bit for bit, as
(s_j - s_i) + (T + img_j - img_i) (small integers, exact).
Pairs are kept sorted by the key (i, j, S) at each rebuild (equivalently (i, j, T): the two differ by a
constant per (i, j)), so the order in which contact forces are summed is independent of when the list was
rebuilt. A CSR table ``csr_start``/``csr_ent`` lists, per particle, its pairs in key order
(entry e = 2 k + role, role 1 when the particle is j): a parallel build's step sums from it the pairs of
the discs that another thread's pairs reach (integrate._owned_discs), integrate._assemble sums every disc's
pairs from it (a one-off evaluation in a parallel build), and measure.contact_stats reads it.

Rebuild criterion (decided every step in the step loop, see :func:`needs_rebuild`; the step loop measures
the displacements only where the speed bound of :func:`bound_advance` cannot settle it): a pair outside
the list had |b_ref| >= R + skin (R = r_i + r_j <= 2 r_max); after fluctuation displacements u
(|u| <= m for every particle, Cartesian, measured with the current cell) and a cell change
H = H_ref + dH, |b| >= |b_ref| (1 - e) - 2 m with e = ||dH H_ref^-1|| (Frobenius, >= spectral).
No contact can be missed while 2 m + e (2 r_max + skin) < skin.
"""
from dataclasses import dataclass

import numpy as np
from numba import njit

from .space import face_heights


_SCRATCH = ("head", "nxt", "old_i", "old_j", "old_S", "old_sp")  # NeighbourList fields a rebuild sets before use
_PAIR_FIELDS = ("i", "j", "S", "spring")  # (capacity, ...) arrays whose first n_pairs entries are the list
# dtype of the pair indices i, j: the pair kernel streams them every step, and 32 bits (2^31 discs) halve those
# 16 of its ~100 bytes per pair (measured: pipeline/bench/ENGINE.md)
PAIR_INT = np.int32
# dtype of the image shifts S: 8 bits, 2 bytes per pair instead of 8 (the step 0.88 - 0.90 x at 64000 discs,
# 0.86 x at 256000, the same at 4000: pipeline/bench/ENGINE.md); exact in the branch's float sum. A shift is at
# most ceil(cutoff / face height) + 1 cells (a small cell's images) plus the wraps between rebuilds, and allocate
# refuses a cell that could need more than SHIFT_MAX
SHIFT_INT = np.int8
SHIFT_MAX = int(np.iinfo(SHIFT_INT).max)


@dataclass
class NeighbourList:
    """Arrays of a half pair list with capacity ``capacity`` (all preallocated, mutated in place).

    i, j (cap,) int32 (PAIR_INT); S (cap, 2) int8 image shifts of the wrapped positions (SHIFT_INT); spring (cap,) N tangential spring
    (force on j along t = (-n_y, n_x), n from i to j; history carried through rebuilds); meta (4,) int64 = [n_pairs, overflow, n_rebuilds, brute];
    csr_start (N+1,), csr_ent (2 cap,) int64; s_ref, img_ref (N, 2), H_ref (2, 2) positions at the
    last rebuild; head (bin_capacity,), nxt (N,) cell-list scratch; old_* scratch for the spring merge.
    """
    i: np.ndarray
    j: np.ndarray
    S: np.ndarray
    spring: np.ndarray
    meta: np.ndarray
    csr_start: np.ndarray
    csr_ent: np.ndarray
    s_ref: np.ndarray
    img_ref: np.ndarray
    H_ref: np.ndarray
    head: np.ndarray
    nxt: np.ndarray
    old_i: np.ndarray
    old_j: np.ndarray
    old_S: np.ndarray
    old_sp: np.ndarray
    skin: float
    r_max: float

    @property
    def n_pairs(self):
        return int(self.meta[0])

    @property
    def overflow(self):
        return bool(self.meta[1])

    @property
    def capacity(self):
        return self.i.shape[0]

    def arrays(self):
        """The array fields in the order the kernels take them."""
        return (self.i, self.j, self.S, self.spring, self.meta, self.csr_start, self.csr_ent,
                self.s_ref, self.img_ref, self.H_ref, self.head, self.nxt,
                self.old_i, self.old_j, self.old_S, self.old_sp)

    def copy_into(self, dst):
        """Copy this list into ``dst`` (a list of the same shapes, e.g. an earlier copy()), in place: of the
        per-pair arrays only the n_pairs entries in use (and of csr_ent 2 n_pairs; nothing reads beyond them
        before a rebuild writes them), and, like copy(), no scratch array."""
        k = self.n_pairs
        for name, v in self.__dict__.items():
            if not isinstance(v, np.ndarray):
                setattr(dst, name, v)
            elif name in _PAIR_FIELDS:
                np.copyto(getattr(dst, name)[:k], v[:k])
            elif name == "csr_ent":
                np.copyto(dst.csr_ent[:2 * k], v[:2 * k])
            elif name not in _SCRATCH:
                np.copyto(getattr(dst, name), v)

    def same_shapes(self, other):
        """True if every array field of ``other`` has this list's shape and dtype (copy_into can fill it)."""
        return all(not isinstance(v, np.ndarray) or (v.shape == getattr(other, k).shape
                                                      and v.dtype == getattr(other, k).dtype)
                   for k, v in self.__dict__.items())

    def copy(self):
        """An independent copy. The scratch arrays (head, nxt, old_*) come new and zeroed, not copied: a rebuild
        writes them before it reads them, and a backup taken every block need not copy ~40 % of the list."""
        kw = {k: (np.zeros(v.shape, v.dtype) if k in _SCRATCH else v.copy()) if isinstance(v, np.ndarray) else v
              for k, v in self.__dict__.items()}
        return NeighbourList(**kw)


def _bin_capacity(H, cutoff):
    h = face_heights(H)
    # room for the cell to grow ~2x per axis before bins get coarser (coarser bins stay correct)
    return int(max(1, 2 * (h[0] / cutoff + 2)) * max(1, 2 * (h[1] / cutoff + 2)))


def _empty(n, cap, bcap, skin, r_max):
    return NeighbourList(
        i=np.zeros(cap, PAIR_INT), j=np.zeros(cap, PAIR_INT), S=np.zeros((cap, 2), SHIFT_INT),
        spring=np.zeros(cap), meta=np.zeros(4, np.int64),
        csr_start=np.zeros(n + 1, np.int64), csr_ent=np.zeros(2 * cap, np.int64),
        s_ref=np.zeros((n, 2)), img_ref=np.zeros((n, 2), np.int64), H_ref=np.zeros((2, 2)),
        head=np.zeros(bcap, np.int64), nxt=np.zeros(n, np.int64),
        old_i=np.zeros(cap, PAIR_INT), old_j=np.zeros(cap, PAIR_INT), old_S=np.zeros((cap, 2), SHIFT_INT),
        old_sp=np.zeros(cap), skin=float(skin), r_max=float(r_max))


def allocate(s, img, radii, H, skin, *, capacity=None, history=None):
    """Build a neighbour list with room to spare.

    s (N, 2) reduced in [0, 1); img (N, 2) int; radii (N,) m; H (2, 2) m; skin m.
    history: optional (i, j, S, spring) sorted by key (S: image shifts for these s, img) whose springs are carried
    into the new list.
    Returns a NeighbourList (overflow False).
    """
    s = np.ascontiguousarray(s, dtype=np.float64)
    img = np.ascontiguousarray(img, dtype=np.int64)
    radii = np.ascontiguousarray(radii, dtype=np.float64)
    H = np.ascontiguousarray(H, dtype=np.float64)
    n = s.shape[0]
    r_max = float(radii.max())
    _check_shift_range(H, 2 * r_max + skin, skin, history)
    bcap = _bin_capacity(H, 2 * r_max + skin)
    cap = capacity or max(64, 4 * n)
    while True:
        nl = _empty(n, cap, bcap, skin, r_max)
        if history is not None:
            hi, hj, hT, hsp = history
            _load_history(nl, hi, hj, hT, hsp)
        update(nl, s, img, radii, H)
        if not nl.overflow:
            break
        cap *= 2
    if capacity is None and nl.n_pairs * 3 // 2 + 64 < cap:
        # shrink to 1.5x the current need: a compact list is faster to stream
        cap2 = nl.n_pairs * 3 // 2 + 64
        hist = (nl.i[:nl.n_pairs].copy(), nl.j[:nl.n_pairs].copy(), nl.S[:nl.n_pairs].copy(),
                nl.spring[:nl.n_pairs].copy())
        nl2 = _empty(n, cap2, bcap, skin, r_max)
        _load_history(nl2, *hist)
        update(nl2, s, img, radii, H)
        if not nl2.overflow:
            nl2.meta[2] = 1
            return nl2
    nl.meta[2] = 1
    return nl


def _check_shift_range(H, cutoff, skin, history):
    """ValueError if an image shift of this cell (m), cutoff (m, 2 r_max + skin) and skin (m) could leave
    SHIFT_INT's range: a small cell's pairs reach ceil(cutoff / h) + 1 cells (h: the smallest face height), and
    between rebuilds each disc moves up to skin / 2, so wraps add up to ceil(skin / h) + 2; the bound is taken
    for h / 2, so the cell may halve its thickness during a run (rebuilds inside the step loop do not check)."""
    h = min(face_heights(H)) / 2.0
    reach = int(np.ceil(cutoff / h)) + 1 + int(np.ceil(skin / h)) + 2
    if reach > SHIFT_MAX:
        raise ValueError(f"the periodic cell is too thin for the neighbour cutoff ({cutoff:.3g} m, 2 r_max + skin) "
                         f"and skin ({skin:.3g} m): its image shifts could pass {SHIFT_MAX}; use a cell at least "
                         f"{2.0 * (cutoff + skin) / (SHIFT_MAX - 5):.3g} m across, or a smaller skin")
    if history is not None and len(history[2]) and int(np.abs(np.asarray(history[2], np.int64)).max()) > SHIFT_MAX:
        raise ValueError(f"a contact's image shift exceeds {SHIFT_MAX} cells: the contacts given do not "
                         "belong to these wrapped positions (shifts are those of the wrapped positions)")


def _load_history(nl, hi, hj, hS, hsp):
    k = len(hi)
    if k > nl.capacity:
        raise ValueError("history larger than capacity")
    nl.i[:k] = hi
    nl.j[:k] = hj
    nl.S[:k] = hS
    nl.spring[:k] = hsp
    nl.meta[0] = k


def grow(nl, s, img, radii, H, factor=2):
    """A copy of ``nl`` with ``factor`` x the pair capacity (springs carried), rebuilt now."""
    k = nl.n_pairs
    hist = (nl.i[:k].copy(), nl.j[:k].copy(), nl.S[:k].copy(), nl.spring[:k].copy())
    return allocate(s, img, radii, H, nl.skin, capacity=max(64, factor * nl.capacity), history=hist)


def update(nl, s, img, radii, H):
    """Rebuild ``nl`` in place for the current positions; sets nl.meta[1] (overflow) if capacity was short.

    On overflow the pair arrays are invalid: rebuild from a copy with :func:`grow` (or ``allocate``).
    """
    rebuild(s, img, radii, H, nl.skin, nl.r_max, *nl.arrays())
    return nl


@njit(cache=True)
def needs_rebuild(s, img, H, s_ref, img_ref, H_ref, skin, r_max):
    """True when the accumulated fluctuation + affine displacement since the last rebuild could
    close the skin (see module docstring). s, img, s_ref, img_ref (N, 2) C-contiguous; H, H_ref (2, 2)."""
    return rebuild_due(max_displacement2(0, s.shape[0], s, img, H, s_ref, img_ref), H, H_ref, skin, r_max)


@njit(cache=True)
def max_displacement2(p0, p1, s, img, H, s_ref, img_ref):
    """Largest squared Cartesian displacement (m^2, current cell H) of particles p0..p1-1 since the rebuild;
    s, img, s_ref, img_ref (N, 2) C-contiguous (read through flat views)."""
    s_, img_, sr_, ir_ = s.reshape(-1), img.reshape(-1), s_ref.reshape(-1), img_ref.reshape(-1)
    m2 = 0.0
    for p in range(np.uint64(p0), np.uint64(p1)):
        u2 = displacement2(np.uint64(p) + np.uint64(p), s_, img_, H, sr_, ir_)
        if u2 > m2:
            m2 = u2
    return m2


@njit(cache=True, inline="always")
def displacement2(x, s_, img_, H, s_ref_, img_ref_):
    """Squared Cartesian displacement (m^2, current cell H) of a particle since the rebuild; s_, img_, s_ref_,
    img_ref_ are flat (2 N,) views of the (N, 2) arrays, x = 2 p (unsigned) the particle's x entry."""
    y = x + np.uint64(1)
    dx = (s_[x] - s_ref_[x]) + (img_[x] - img_ref_[x])
    dy = (s_[y] - s_ref_[y]) + (img_[y] - img_ref_[y])
    ux = H[0, 0] * dx + H[0, 1] * dy
    uy = H[1, 0] * dx + H[1, 1] * dy
    return ux * ux + uy * uy


@njit(cache=True)
def rebuild_due(m2, H, H_ref, skin, r_max):
    """The skin test of needs_rebuild given m2 = the largest squared particle displacement (m^2)."""
    det = H_ref[0, 0] * H_ref[1, 1] - H_ref[0, 1] * H_ref[1, 0]
    inv_norm = np.sqrt(H_ref[0, 0] ** 2 + H_ref[0, 1] ** 2 + H_ref[1, 0] ** 2 + H_ref[1, 1] ** 2) / abs(det)
    dh = np.sqrt((H[0, 0] - H_ref[0, 0]) ** 2 + (H[0, 1] - H_ref[0, 1]) ** 2
                 + (H[1, 0] - H_ref[1, 0]) ** 2 + (H[1, 1] - H_ref[1, 1]) ** 2)
    return 2.0 * np.sqrt(m2) + dh * inv_norm * (2.0 * r_max + skin) >= skin


# The skin bound (integrate._run_block): rebuild_due needs every disc's displacement since the rebuild, a sweep
# over s, img, s_ref and img_ref that costs about a tenth of a step; a bound from the discs' speeds proves on most
# steps that no rebuild is due, and only the others measure (the same decisions, so the same results:
# pipeline/bench/ENGINE.md).
# Entries of the bound array: the measured displacement u0 (m) and the walk since (m), the range of H_00, H_11.
B_U0, B_WALK, B_LO0, B_LO1, B_HI0, B_HI1 = range(6)
N_BOUND = 6
# rounding allowances: the drift's s update and wrap round by at most 2^-52 per component and step (reduced
# units: 2^-50 H per step is 4 x that, and also covers the two measures' own rounding); the speed, the cell
# factor and the products by a few ulps (1e-9 relative); the walk's running sum rounds by at most 2^-53 of the
# walk per step, below the skin, which the per-step allowance covers while the skin is below the cell size
_BOUND_STEP_ULPS = 2.0 ** -50
_BOUND_REL = 1e-9


@njit(cache=True)
def bound_reset(bd, H, u0):
    """Start the displacement bound bd (N_BOUND,) at u0 (m): the largest displacement since the rebuild,
    measured (max_displacement2) in the cell H now."""
    bd[B_U0] = u0
    bd[B_WALK] = 0.0
    bd[B_LO0] = bd[B_HI0] = H[0, 0]
    bd[B_LO1] = bd[B_HI1] = H[1, 1]


@njit(cache=True)
def bound_advance(bd, H, speed, dt):
    """Advance the bound bd by one drift s += H^-1 v dt in the (new) cell H, with |v_p| <= speed (m/s) for every
    disc; returns u (m) >= every disc's displacement since the rebuild as displacement2 measures it in H, or inf
    where the bound does not apply (a cell with off-diagonal entries or a diagonal entry <= 0 since the
    measure, dt <= 0, or a non-finite speed).

    For a diagonal cell the displacement is u_p = H (s_p - s_ref_p + img_p - img_ref_p) and every drift since
    the measure (in the cells H_k) adds H_k^-1 v_p dt to it in reduced units, so
      |u_p| <= rho (u0 + sum_k |v_p| dt),   rho = max_a (largest H_aa / smallest H_aa since the measure),
    since ||H H'^-1|| <= rho for any two of those cells (diagonal, positive)."""
    if H[0, 1] != 0.0 or H[1, 0] != 0.0 or not (H[0, 0] > 0.0 and H[1, 1] > 0.0 and dt > 0.0):
        return np.inf
    if not (bd[B_LO0] > 0.0 and bd[B_LO1] > 0.0):  # started in a cell that was not positive: no bound
        return np.inf
    bd[B_LO0] = min(bd[B_LO0], H[0, 0])
    bd[B_HI0] = max(bd[B_HI0], H[0, 0])
    bd[B_LO1] = min(bd[B_LO1], H[1, 1])
    bd[B_HI1] = max(bd[B_HI1], H[1, 1])
    bd[B_WALK] += speed * dt + _BOUND_STEP_ULPS * max(H[0, 0], H[1, 1])
    rho = max(bd[B_HI0] / bd[B_LO0], bd[B_HI1] / bd[B_LO1])
    u = rho * (bd[B_U0] + bd[B_WALK]) * (1.0 + _BOUND_REL)
    return u if u < np.inf else np.inf  # NaN (a NaN speed) -> inf: measure


@njit(cache=True)
def rebuild_excluded(u, H, H_ref, skin, r_max):
    """True when u (m) >= every disc's displacement proves that rebuild_due is false (rounding is monotone, so
    the measured test cannot come out True where this one with a larger displacement is False); False for
    u = inf or NaN."""
    return u < np.inf and not rebuild_due(u * u, H, H_ref, skin, r_max)


@njit(cache=True)
def _key_less(i1, j1, a1, b1, i2, j2, a2, b2):
    if i1 != i2:
        return i1 < i2
    if j1 != j2:
        return j1 < j2
    if a1 != a2:
        return a1 < a2
    return b1 < b2


@njit(cache=True)
def _emit(n, i, j, sx, sy, s, r, H, skin, pi, pj, pS, cap):
    """Append pair (i, j, S) if within r_i + r_j + skin; returns the new count (cap + 1 = overflow)."""
    dx = s[j, 0] + sx - s[i, 0]
    dy = s[j, 1] + sy - s[i, 1]
    bx = H[0, 0] * dx + H[0, 1] * dy
    by = H[1, 0] * dx + H[1, 1] * dy
    rc = r[i] + r[j] + skin
    if bx * bx + by * by < rc * rc:
        if n >= cap:
            return cap + 1
        pi[n] = i
        pj[n] = j
        pS[n, 0] = sx
        pS[n, 1] = sy
        return n + 1
    return n


@njit(cache=True)
def _build_pairs(s, r, H, skin, r_max, pi, pj, pS, head, nxt):
    """Candidate pairs sorted by key into pi/pj/pS; returns count or -1 on overflow, and brute flag."""
    n_part = s.shape[0]
    cap = pi.shape[0]
    cut = 2.0 * r_max + skin
    det = abs(H[0, 0] * H[1, 1] - H[0, 1] * H[1, 0])
    h0 = det / np.sqrt(H[0, 1] ** 2 + H[1, 1] ** 2)
    h1 = det / np.sqrt(H[0, 0] ** 2 + H[1, 0] ** 2)
    nb0 = int(h0 / cut)
    nb1 = int(h1 / cut)
    # fewer bins than the capacity allows are always valid (bins only get wider)
    while nb0 * nb1 > head.shape[0]:
        if nb0 >= nb1:
            nb0 -= 1
        else:
            nb1 -= 1
    n = 0
    if nb0 < 3 or nb1 < 3:
        # small cell: all pairs and all images that can reach the cutoff, already in key order
        k0 = int(np.ceil(cut / h0)) + 1
        k1 = int(np.ceil(cut / h1)) + 1
        for i in range(n_part):
            for j in range(i, n_part):
                for sx in range(-k0, k0 + 1):
                    for sy in range(-k1, k1 + 1):
                        if j == i and (sx < 0 or (sx == 0 and sy <= 0)):
                            continue
                        n = _emit(n, i, j, sx, sy, s, r, H, skin, pi, pj, pS, cap)
                        if n > cap:
                            return -1, 1
        return n, 1
    for b in range(nb0 * nb1):
        head[b] = -1
    for p in range(n_part - 1, -1, -1):
        b0 = min(int(s[p, 0] * nb0), nb0 - 1)
        b1 = min(int(s[p, 1] * nb1), nb1 - 1)
        b = b0 * nb1 + b1
        nxt[p] = head[b]
        head[b] = p
    for i in range(n_part):
        start = n
        b0 = min(int(s[i, 0] * nb0), nb0 - 1)
        b1 = min(int(s[i, 1] * nb1), nb1 - 1)
        for d0 in range(-1, 2):
            c0 = b0 + d0
            sx = 0
            if c0 < 0:
                c0 += nb0
                sx = -1
            elif c0 >= nb0:
                c0 -= nb0
                sx = 1
            for d1 in range(-1, 2):
                c1 = b1 + d1
                sy = 0
                if c1 < 0:
                    c1 += nb1
                    sy = -1
                elif c1 >= nb1:
                    c1 -= nb1
                    sy = 1
                j = head[c0 * nb1 + c1]
                while j >= 0:
                    if j > i:
                        n = _emit(n, i, j, sx, sy, s, r, H, skin, pi, pj, pS, cap)
                        if n > cap:
                            return -1, 0
                    j = nxt[j]
        # insertion sort of this particle's segment by (j, S): a few entries each
        for a in range(start + 1, n):
            tj = pj[a]
            t0 = pS[a, 0]
            t1 = pS[a, 1]
            c = a - 1
            while c >= start and _key_less(i, tj, t0, t1, i, pj[c], pS[c, 0], pS[c, 1]):
                pj[c + 1] = pj[c]
                pS[c + 1, 0] = pS[c, 0]
                pS[c + 1, 1] = pS[c, 1]
                c -= 1
            pj[c + 1] = tj
            pS[c + 1, 0] = t0
            pS[c + 1, 1] = t1
    return n, 0


@njit(cache=True)
def rebuild(s, img, r, H, skin, r_max, pi, pj, pS, spring, meta, csr_start, csr_ent,
            s_ref, img_ref, H_ref, head, nxt, old_i, old_j, old_S, old_sp):
    """Rebuild the list in place (no allocation). Springs of pairs present before and after are kept
    (matched by key); new pairs start with zero spring. Returns True on overflow (list invalid)."""
    n_old = meta[0]
    # keep the history of pairs with a nonzero spring; they are sorted by key already
    m = 0
    for k in range(n_old):
        if spring[k] != 0.0:
            old_i[m] = pi[k]
            old_j[m] = pj[k]
            old_S[m, 0] = pS[k, 0]
            old_S[m, 1] = pS[k, 1]
            old_sp[m] = spring[k]
            m += 1
    n, brute = _build_pairs(s, r, H, skin, r_max, pi, pj, pS, head, nxt)
    if n < 0:
        # pair arrays are now partly overwritten: caller must grow from a copy taken before the rebuild
        meta[1] = 1
        return True
    meta[0] = n
    meta[1] = 0
    meta[2] += 1
    meta[3] = brute
    # merge springs by key (two sorted sequences)
    a = 0
    for k in range(n):
        spring[k] = 0.0
        while a < m and _key_less(old_i[a], old_j[a], old_S[a, 0], old_S[a, 1], pi[k], pj[k], pS[k, 0], pS[k, 1]):
            a += 1
        if a < m and old_i[a] == pi[k] and old_j[a] == pj[k] and old_S[a, 0] == pS[k, 0] and old_S[a, 1] == pS[k, 1]:
            spring[k] = old_sp[a]
            a += 1
    # CSR of pairs per particle, in key order
    n_part = s.shape[0]
    for p in range(n_part + 1):
        csr_start[p] = 0
    for k in range(n):
        csr_start[pi[k] + 1] += 1
        csr_start[pj[k] + 1] += 1
    for p in range(n_part):
        csr_start[p + 1] += csr_start[p]
    for p in range(n_part):
        nxt[p] = csr_start[p]
    for k in range(n):
        csr_ent[nxt[pi[k]]] = 2 * k
        nxt[pi[k]] += 1
        csr_ent[nxt[pj[k]]] = 2 * k + 1
        nxt[pj[k]] += 1
    for p in range(n_part):
        s_ref[p, 0] = s[p, 0]
        s_ref[p, 1] = s[p, 1]
        img_ref[p, 0] = img[p, 0]
        img_ref[p, 1] = img[p, 1]
    for a0 in range(2):
        for a1 in range(2):
            H_ref[a0, a1] = H[a0, a1]
    return False


@njit(cache=True)
def shift_pairs(p, a, cells, csr_start, csr_ent, pS):
    """Disc p's image counter along axis a (0 or 1) has moved by ``cells`` (its s by -cells): move the image
    shift S of each of its pairs to match, -cells where p is the pair's i and +cells where it is j (a pair of a
    disc with its own image has both entries, which cancel), so that d = s_j - s_i + S is the same branch.
    csr_start, csr_ent: the CSR table of the list (rebuild); pS (cap, 2) int8 (SHIFT_INT)."""
    for e in range(csr_start[p], csr_start[p + 1]):
        ent = csr_ent[e]
        k = ent >> 1
        pS[k, a] += cells if ent & 1 else -cells


def brute_force_pairs(s, radii, H, skin):
    """Reference: set of (i, j, S0, S1) within r_i + r_j + skin, all images, pure numpy (S: the image shift of
    the wrapped positions s).

    Same half-list convention as the kernels (i < j, or i == j with S lexicographically > 0).
    """
    s = np.asarray(s, float)
    r = np.asarray(radii, float)
    n = len(s)
    h = face_heights(H)
    cut = 2 * r.max() + skin
    k0 = int(np.ceil(cut / h[0])) + 1
    k1 = int(np.ceil(cut / h[1])) + 1
    out = set()
    for sx in range(-k0, k0 + 1):
        for sy in range(-k1, k1 + 1):
            d = s[None, :, :] + np.array([sx, sy]) - s[:, None, :]
            b = d @ np.asarray(H).T
            dist = np.sqrt((b ** 2).sum(-1))
            ok = dist < (r[:, None] + r[None, :] + skin)
            for i, j in zip(*np.nonzero(ok)):
                if j < i or (j == i and (sx < 0 or (sx == 0 and sy <= 0))):
                    continue
                out.add((int(i), int(j), int(sx), int(sy)))
    return out
