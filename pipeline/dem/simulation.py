"""Python-facing DEM simulation of discs in a deforming periodic cell (arrays in, arrays out)."""
import dataclasses
import math
import os
from contextlib import contextmanager
from dataclasses import dataclass

import numba
import numpy as np

from . import integrate as _int
from .balance import balances, equal_split
from .contact import (DISC_BLOCK, ERR_NONFINITE, ERR_OVERFLOW, ERR_OVERLAP, E_FRICTION, E_LOCAL, E_VISC_N,
                      E_VISC_T, E_WORK, N_ENERGY, OK, pair_scratch)
from .kernels import Features, step_kernels
from .measure import (contact_stats, kinetic_energy, rotational_kinetic_energy, servo_response,
                      stress as _stress)
from .memory import pack
from .neighbours import allocate, grow
from .space import to_cartesian, to_reduced, wrap
from .stability import (DAMPING_WORDS, SERVO_GAIN_WORDS, SERVO_SUSPECT_GAIN, InstabilityError,
                        critical_time_step, disc_masses)


@dataclass(frozen=True)
class ContactLaw:
    """Linear contact law (see contact.py). kn, kt N/m; friction mu >= 0; dashpots as fractions of
    critical damping; local_damping = Cundall coefficient alpha in [0, 1)."""
    kn: float
    kt: float
    friction: float
    normal_damping: float = 0.0
    tangential_damping: float = 0.0
    local_damping: float = 0.0

    def __post_init__(self):
        for name in ("kn", "kt", "friction", "normal_damping", "tangential_damping", "local_damping"):
            if not np.isfinite(getattr(self, name)):  # NaN passes every comparison below
                raise ValueError(f"ContactLaw.{name} must be a finite number (got {getattr(self, name)!r})")
        if self.kn <= 0 or self.kt < 0 or self.friction < 0:
            raise ValueError("need kn > 0, kt >= 0, friction >= 0")
        if self.friction > 0 and self.kt <= 0:
            raise ValueError("friction > 0 needs kt > 0")
        if self.normal_damping < 0 or self.tangential_damping < 0:
            raise ValueError("damping fractions must be >= 0")
        if not 0.0 <= self.local_damping < 1.0:
            raise ValueError("local_damping must be in [0, 1)")

    def as_array(self):
        return np.array([self.kn, self.kt, self.friction, self.normal_damping, self.tangential_damping,
                         self.local_damping], dtype=np.float64)


@dataclass(frozen=True)
class CellControl:
    """Per-axis cell control (axis 0 = x, 1 = y), compression-positive.

    "strain": Hdot_aa = -strain_rate_a * H0_aa (engineering rate, H0 = reference cell, see Simulation.run).
    "stress": Hdot_aa / H_aa = clip(servo_gain (sigma_aa - target_a) / (kn / thickness) / dt, +-max_strain_rate).
    """
    mode: tuple
    strain_rate: tuple = (0.0, 0.0)
    target_stress: tuple = (0.0, 0.0)
    servo_gain: float = 1e-3
    max_strain_rate: float = 1.0

    def __post_init__(self):
        if len(self.mode) != 2 or any(m not in ("strain", "stress") for m in self.mode):
            raise ValueError("mode must be a pair of 'strain' / 'stress'")
        for name in ("strain_rate", "target_stress"):
            v = np.asarray(getattr(self, name), float)
            if v.shape != (2,) or not np.all(np.isfinite(v)):
                raise ValueError(f"CellControl.{name} must be two finite numbers (got {getattr(self, name)!r})")
        if not (np.isfinite(self.servo_gain) and self.servo_gain > 0):
            raise ValueError(f"CellControl.servo_gain must be positive and finite (got {self.servo_gain!r})")
        if not self.max_strain_rate > 0:  # +inf: no cap
            raise ValueError(f"CellControl.max_strain_rate must be positive, in 1/s (got {self.max_strain_rate!r})")

    def signature(self):
        """Float array identifying the control (used to keep the strain reference cell across runs)."""
        return np.array([0.0 if m == "strain" else 1.0 for m in self.mode] + list(map(float, self.strain_rate))
                        + list(map(float, self.target_stress)) + [float(self.servo_gain),
                                                                  float(self.max_strain_rate)])


_ENERGY_KEYS = {"boundary_work": E_WORK, "friction_dissipation": E_FRICTION,
                "viscous_dissipation_normal": E_VISC_N, "viscous_dissipation_tangential": E_VISC_T,
                "local_damping_dissipation": E_LOCAL}

_OVERLAP_FRACTION = 0.5  # overlap beyond this fraction of the smaller radius = instability
_JUMP_FRACTION = 0.5     # a disc moving more than this fraction of its radius in one step = instability
_ENERGY_TOLERANCE = 0.1  # energy created in one block, as a fraction of the energy scale = instability


#: a block of steps runs on fewer threads than Simulation.threads if each would get fewer discs than this (a
#: parallel region costs more than it saves on a small scene; public: the benchmarks size their scenes by it)
MIN_PARTICLES_PER_THREAD = 4096
# the Simulation's arrays (as _<name>) that _pack moves into one block with the neighbour list's: those of every step
_PACKED = ("s", "img", "v", "w", "r", "inv_m", "inv_I", "F", "tq", "fpair", "tcp", "delta", "fn", "inc", "cdamp",
           "pair_scratch")
# the Simulation's arrays (as _<name>) that a block's backup holds, besides the neighbour list
_BACKUP = ("s", "img", "v", "w", "H", "Hdot", "M", "energy", "F", "tq", "fpair", "tcp", "delta", "fn", "inc", "cdamp")
_PAIR_OUTPUTS = ("fpair", "tcp", "delta", "fn", "inc", "cdamp")  # (list capacity, ...) arrays


@contextmanager
def _numba_threads(n):
    """numba's thread count set to n for the duration (restored after)."""
    before = numba.get_num_threads()
    numba.set_num_threads(n)
    try:
        yield
    finally:
        numba.set_num_threads(before)


def default_threads():
    """Numba threads a new Simulation uses: $DEM_THREADS, else 1 (the pipeline's stages run side by side;
    set Simulation.threads or DEM_THREADS to use more). Results do not depend on it (fixed chunks)."""
    return max(1, min(int(os.environ.get("DEM_THREADS", "1")), numba.config.NUMBA_NUM_THREADS))


class Simulation:
    """Discs in a periodic cell with linear spring contacts; leapfrog time integration (integrate.py)."""

    def __init__(self, positions, radii, cell, *, density, thickness, law, dt, skin=None,
                 velocities=None, spins=None, cell_rate=None, contacts=None, images=None, track_energy=True):
        """positions (N,2) Cartesian m (wrapped into the cell on entry); radii (N,) m; cell (2,2) m
        (columns = cell vectors); velocities (N,2) m/s fluctuation (relative to the affine field);
        spins (N,) rad/s; cell_rate (2,2) m/s (informational: the control sets it every step);
        images (N,2) int image counters of the given positions (default 0; wrapping on entry adds to them);
        contacts: optional dict with 'i','j' (K,) int, 'shift' (K,2) int (b = x_j + H shift - x_i for the
        positions as given), 'spring' N to restore tangential history: (K,) the
        tangential spring force on j along t = (-n_y, n_x) (n = b / |b|), or (K, 2) that force as a vector (its
        component along t is kept)."""
        H = np.array(cell, dtype=np.float64).reshape(2, 2)
        x = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
        s, wr = wrap(to_reduced(x, H))
        img0 = np.zeros_like(wr) if images is None else np.asarray(images, np.int64).reshape(-1, 2)
        hist = None
        if contacts is not None:
            ci = np.asarray(contacts["i"], np.int64)
            cj = np.asarray(contacts["j"], np.int64)
            S = np.asarray(contacts["shift"], np.int64).reshape(-1, 2)
            # the list's shifts are for the wrapped positions: the wrap on entry moved disc p by -wr_p cells
            hist = (ci, cj, S + wr[cj] - wr[ci],
                    _spring_along_tangent(contacts["spring"], len(ci), lambda: x[cj] + S @ H.T - x[ci]))
        self._setup(s, img0 + wr, radii, H, velocities, spins, cell_rate, hist, None, density, thickness,
                    law, dt, skin, track_energy)

    # ------------------------------------------------------------------ setup
    def _setup(self, s, img, radii, H, velocities, spins, cell_rate, hist, M, density, thickness, law, dt,
               skin, track_energy):
        n = s.shape[0]
        self._r = np.ascontiguousarray(radii, dtype=np.float64).reshape(n)
        if not np.all(np.isfinite(self._r) & (self._r > 0)):
            p = int(np.flatnonzero(~(np.isfinite(self._r) & (self._r > 0)))[0])
            raise ValueError(f"radii must be positive and finite, in m (disc {p}: {float(self._r[p])})")
        for name, value in (("density", density), ("thickness", thickness)):
            if not (np.isfinite(float(value)) and float(value) > 0):
                raise ValueError(f"{name} must be positive and finite (got {value!r}; kg/m^3 and m)")
        self.density = float(density)
        self.thickness = float(thickness)
        self.dt = float(dt)
        if not (np.isfinite(self.dt) and self.dt > 0.0):
            raise ValueError(f"dt must be a positive, finite time step in s (got {dt!r})")
        self.track_energy = bool(track_energy)
        self._m = disc_masses(self._r, density, thickness)
        self._I = 0.5 * self._m * self._r ** 2
        self._inv_m = 1.0 / self._m
        self._inv_I = 1.0 / self._I
        self._s = np.ascontiguousarray(s, dtype=np.float64)
        self._img = np.ascontiguousarray(img, dtype=np.int64)
        # C-contiguous copies: the kernels index flat views of the (n, 2) arrays
        self._v = np.zeros((n, 2)) if velocities is None else np.ascontiguousarray(
            np.array(velocities, np.float64).reshape(n, 2))
        self._w = np.zeros(n) if spins is None else np.array(spins, np.float64).reshape(n)
        self._H = np.ascontiguousarray(H, dtype=np.float64)
        self._Hdot = np.zeros((2, 2)) if cell_rate is None else np.array(cell_rate, np.float64).reshape(2, 2)
        self._H0 = self._H.copy()
        _require_finite(s=self._s, velocities=self._v, spins=self._w, cell=self._H, cell_rate=self._Hdot)
        self._ctrl_sig = None
        self._energy = np.zeros(N_ENERGY)
        self._F = np.zeros((n, 2))
        self._tq = np.zeros(n)
        self._out = np.zeros(6, np.int64)
        self._pair_scratch = pair_scratch(1)
        self._backup = None  # _snapshot's arrays, reused from block to block
        self.step = 0
        # skin tests that measured every disc's displacement (the speed bound could not settle them: integrate)
        self.displacement_measures = 0
        self.split_moves = 0  # moves of the split of the blocks among the threads (balance_threads)
        self._time_origin = 0.0
        self._step_origin = 0
        self.d50 = 2.0 * float(np.median(self._r))
        self.skin = 0.1 * self.d50 if skin is None else float(skin)
        self.converged = False
        self.threads = default_threads()
        # on several threads, move the split of the disc blocks toward the faster threads after each step (the
        # cores of a shared machine run at different speeds; where balance.balances()); results do not depend on it
        self.balance_threads = True
        self._split = (np.zeros(0, np.int64), np.zeros(0))  # _split_of
        # True: the step loop compiled for the features this scene uses (kernels.py); False: the general
        # build; a kernels.Features: that build (it must be able to run the law; parallel is set per block)
        self.specialise = True
        if hist is not None:
            hist = self._sorted_history(*hist)
        self._nl = allocate(self._s, self._img, self._r, self._H, self.skin, history=hist)
        self._alloc_pair_work()
        self._pack()
        self._law = law
        self._law_arr = law.as_array()
        M_static = self._static_forces()
        if not np.all(np.isfinite(M_static)):
            raise ValueError(self._non_finite_input())
        self._M = M_static if M is None else np.array(M, np.float64).reshape(2, 2)
        self._residual_ref = None

    def _non_finite_input(self):
        """What makes the forces of the initial configuration non-finite (for the error message)."""
        nl = self._nl
        k = nl.n_pairs
        for what, a in (("positions", self._s), ("velocities", self._v), ("spins", self._w),
                        ("contact springs", nl.spring[:k])):
            rows = ~np.isfinite(a).reshape(len(a), -1).all(1)
            if rows.any():
                return f"the initial {what} are not all finite (the first at row {int(np.flatnonzero(rows)[0])})"
        bad = np.flatnonzero((self._inc[:k] > 0) & ~np.all(np.isfinite(self._fpair[:k]), axis=1))
        if bad.size:
            i, j = int(nl.i[bad[0]]), int(nl.j[bad[0]])
            b = self._H @ (self._s[j] - self._s[i] + nl.S[bad[0]])
            dist = float(np.hypot(b[0], b[1]))
            if dist <= 1e-12 * (self._r[i] + self._r[j]):
                return (f"discs {i} and {j} sit on the same spot (centre distance {dist:.3g} m): the contact "
                        f"normal is undefined; move or remove one of them")
            return (f"the force between discs {i} and {j} (centre distance {dist:.3g} m) is not finite: check the "
                    f"contact law's values")
        return "the initial forces are not finite: check positions, radii, velocities and contact springs for NaN/inf"

    @staticmethod
    def _sorted_history(ci, cj, S, sp):
        """Contacts (i, j, S, spring) as the list keeps them: i <= j (S lexicographically positive for i == j),
        sorted by key."""
        ci, cj, S, sp = ci.copy(), cj.copy(), S.copy(), sp.copy()
        swap = (ci > cj) | ((ci == cj) & ((S[:, 0] < 0) | ((S[:, 0] == 0) & (S[:, 1] < 0))))
        ci[swap], cj[swap] = cj[swap], ci[swap].copy()
        S[swap] = -S[swap]
        # sp unchanged: the force on the new j is minus the old one, and so is the new t
        order = np.lexsort((S[:, 1], S[:, 0], cj, ci))
        return ci[order], cj[order], S[order], sp[order]

    def _alloc_pair_work(self):
        cap = self._nl.capacity
        self._fpair = np.zeros((cap, 2))
        self._tcp = np.zeros(cap)
        self._delta = np.zeros(cap)
        self._fn = np.zeros(cap)
        self._inc = np.zeros(cap, np.uint8)
        self._cdamp = np.zeros(cap)

    def _pack(self):
        """Move the arrays the step loop reads and writes (_PACKED and the list's) into one block of memory
        (memory.pack: contiguous, on 2 MB pages where the system gives them; every value stays as it was). Called
        wherever they are allocated anew."""
        nl = self._nl
        fields = [f.name for f in dataclasses.fields(nl) if isinstance(getattr(nl, f.name), np.ndarray)]
        packed = pack([getattr(self, "_" + k) for k in _PACKED] + [getattr(nl, f) for f in fields])
        for k, a in zip(_PACKED, packed):
            setattr(self, "_" + k, a)
        self._nl = dataclasses.replace(nl, **dict(zip(fields, packed[len(_PACKED):])))

    def _static_forces(self):
        """Forces of the current configuration with the stored springs (no increments, no dashpots)."""
        with _numba_threads(self._threads_used()):
            return self._static_forces_now()

    def _static_forces_now(self):
        nl = self._nl
        M = np.zeros((2, 2))
        la = self._law_arr
        k = self.kernels()
        k.pair_damping(nl.meta[0], nl.i, nl.j, self._inv_m, la[0], la[3], self._cdamp)
        k.pair_forces(nl.meta[0], nl.i, nl.j, nl.S, self._s, self._v, self._w, self._r, self._inv_m,
                      self._H, self._Hdot, nl.spring, self._fpair, self._tcp, self._delta, self._fn, self._inc,
                      self._cdamp,
                      la[0], la[1], la[2], la[3], la[4], self.dt, np.inf, la[2] > 0, False, False, self._F, self._tq, M,
                      self._energy)
        if k.features.parallel:  # a serial build's pair_forces has already scattered F and tq (same values)
            k.assemble(nl.csr_start, nl.csr_ent, self._fpair, self._tcp, self._r, self._F, self._tq)
        return M

    def features(self):
        """The kernels.Features of the next block: the scene's (or all, with specialise=False) and
        parallel iff more than one thread is used."""
        parallel = self._threads_used() > 1
        if isinstance(self.specialise, Features):
            f = self.specialise
            if not f.can_run(self._law):
                lacks = not dataclasses.replace(f, switches=True).can_run(self._law)
                what = "it lacks a feature the law uses" if lacks else "its frozen friction switch differs"
                raise ValueError(f"the {f.tag} build cannot run {self._law}: {what} (set Simulation.specialise = "
                                 f"True to pick the scene's build)")
            if not f.switches and f.energy != bool(self.track_energy):
                raise ValueError(f"the {f.tag} build has its energy switch frozen to {f.energy}, but track_energy "
                                 f"is {bool(self.track_energy)}: set Features(switches=True) or match track_energy")
            return dataclasses.replace(f, parallel=parallel)
        if not self.specialise:
            return Features.general(parallel=parallel)
        return Features.of_scene(self._law, track_energy=self.track_energy, parallel=parallel,
                                 n_particles=self.n_particles)

    def kernels(self):
        """The kernels.Kernels build for features()."""
        return step_kernels(self.features())

    # ------------------------------------------------------------------ properties
    @property
    def n_particles(self):
        return self._s.shape[0]

    @property
    def neighbour_rebuilds(self):
        """Builds of the neighbour list so far: the first (at construction), then every rebuild of a run."""
        return int(self._nl.meta[2])

    @property
    def listed_pairs(self):
        """Pairs in the neighbour list now: the contacts and the pairs within the skin."""
        return self._nl.n_pairs

    @property
    def time(self):
        return self._time_origin + (self.step - self._step_origin) * self.dt

    @property
    def cell(self):
        return self._H.copy()

    @property
    def law(self):
        return self._law

    @law.setter
    def law(self, law):
        self.set_law(law)

    def set_law(self, law):
        """Switch the contact law. Switching friction off drops the tangential springs (their elastic
        energy is booked as friction dissipation so that the energy balance still closes). A new kn or kt
        changes the elastic energy of every contact at once, which is no work of the boundary: the contact
        moment (the stress) is recomputed for the new law and the engine's energy check starts afresh from
        the switch (cumulative counters carry on; the stored energy jumps)."""
        stiffness = (law.kn, law.kt) != (self._law.kn, self._law.kt)
        if law.friction == 0.0 and self._law.friction > 0.0:
            nl = self._nl
            k = nl.n_pairs
            if self._law.kt > 0:
                # fsum: correctly rounded, so the open pairs' zeros (which depend on the skin) change nothing
                self._energy[E_FRICTION] += math.fsum((nl.spring[:k] ** 2).tolist()) / (2.0 * self._law.kt)
            nl.spring[:] = 0.0
        self._law = law
        self._law_arr = law.as_array()
        nl = self._nl
        self.kernels().pair_damping(nl.meta[0], nl.i, nl.j, self._inv_m, law.kn, law.normal_damping, self._cdamp)
        if stiffness:
            self._M = self._static_forces()
            self._residual_ref = None

    @property
    def reference_cell(self):
        """H0 of the strain control (cell at the start of the first run with the current control)."""
        return self._H0.copy()

    def reset_reference(self):
        """Make the current cell the strain-control reference H0 now."""
        self._H0 = self._H.copy()

    def critical_time_step(self):
        """critical_time_step() for this assembly and law (kt counted only with friction)."""
        kt = self._law.kt if self._law.friction > 0 else 0.0
        return critical_time_step(self._r, self.density, self.thickness, self._law.kn, kt)

    def servo_loop_gain(self, control=None):
        """The stress servo's loop gain G (1) in the current contacts, for ``control`` (a CellControl; default: the
        last one run); 0 without a stress-controlled axis. The servo sets the rate x_n of step n + 1/2 from the
        stress of step n, x_n = g (sigma^n - target), g = servo_gain thickness / (kn dt), and within a step the stress
        answers the rate by -(D + E dt) x_n (measure.servo_response: D the dashpots', E the springs'), so
        x_{n+1} - x_n = -g E dt x_n - g D (x_n - x_{n-1}). Its mode that flips sign every step (discs too heavy to
        follow it: the affine E applies) grows iff G = largest eigenvalue of g (D + E dt / 2), over the stress
        axes, exceeds 1 (lambda = -1 in lambda^2 - (1 - g E dt - g D) lambda - g D = 0). Above 1 the cell rate
        flips sign every step and grows until the rate cap or the clipped dashpots stop it, and the energy balance
        breaks."""
        sig = control.signature() if control is not None else self._ctrl_sig
        if sig is None:
            return 0.0
        axes = [a for a in range(2) if sig[a] != 0.0]
        if not axes:
            return 0.0
        law, nl = self._law, self._nl
        D, E = servo_response(nl.meta[0], nl.i, nl.j, nl.S, self._s, self._H, self._inv_m, self._inc, self._delta,
                              nl.spring, law.kn, law.kt, law.friction, law.normal_damping, law.tangential_damping,
                              self.thickness)
        G = sig[6] * self.thickness / (law.kn * self.dt) * (D + 0.5 * self.dt * E)[np.ix_(axes, axes)]
        return float(np.max(np.linalg.eigvalsh(G)))

    # ------------------------------------------------------------------ running
    def _snapshot(self):
        """The state a failed block rolls back to (_restore): copied into the previous block's backup where every
        shape still fits (a backup is read only within its block), else into new arrays, so a run call does not
        allocate (and fault in) ~600 bytes per disc for it."""
        b = self._backup
        if (b is None or not self._nl.same_shapes(b["nl"])
                or any(b[k].shape != getattr(self, "_" + k).shape for k in _BACKUP)):
            b = {k: getattr(self, "_" + k).copy() for k in _BACKUP}
            b["nl"] = self._nl.copy()
            self._backup = b
            return b
        k = self._nl.n_pairs
        for name in _BACKUP:
            a = getattr(self, "_" + name)
            if name in _PAIR_OUTPUTS:  # the pairs in use only, as the list's own arrays (NeighbourList.copy_into)
                np.copyto(b[name][:k], a[:k])
            else:
                np.copyto(b[name], a)
        self._nl.copy_into(b["nl"])
        return b

    def _restore(self, b):
        # the packed arrays are copied once, by _pack, into a new block; the backup keeps its own
        for k in _BACKUP:
            setattr(self, "_" + k, b[k] if k in _PACKED else b[k].copy())
        self._nl = b["nl"]
        self._pack()

    def _ctrl_array(self, control):
        sig = control.signature()
        if self._ctrl_sig is None or not np.array_equal(sig, self._ctrl_sig):
            self._H0 = self._H.copy()
            self._ctrl_sig = sig
        c = np.zeros(_int.N_CTRL)
        c[_int.C_MODE0:_int.C_MODE1 + 1] = sig[0:2]
        c[_int.C_RATE0:_int.C_RATE1 + 1] = sig[2:4]
        c[_int.C_TARGET0:_int.C_TARGET1 + 1] = sig[4:6]
        c[_int.C_GAIN] = sig[6]
        c[_int.C_MAXRATE] = sig[7]
        c[_int.C_THICK] = self.thickness
        return c

    def _block(self, n, ctrl):
        """Advance n steps (one engine call) and check the energy balance; returns the measures at the end."""
        self._last_block = n
        if self.track_energy and self._residual_ref is None:
            self._check_energy(None)
        backup = self._snapshot()
        with _numba_threads(self._threads_used()):
            backup = self._run_block(n, ctrl, backup)
        self.step += n
        # the energy check measures the state anyway: its measures are the block's record (nothing changes between)
        return self._check_energy(backup) if self.track_energy else self.measure()

    def _threads_used(self):
        """Numba threads for the next block: self.threads, but 1 below MIN_PARTICLES_PER_THREAD discs per
        thread, where a parallel region (microseconds; far more on a busy machine) costs more than it saves.
        Results do not depend on it."""
        t = min(int(self.threads), numba.config.NUMBA_NUM_THREADS, self.n_particles // MIN_PARTICLES_PER_THREAD)
        return max(1, t)

    def _split_of(self, sets):
        """(bounds (sets + 1,) int64, rate (sets,)): the split of the disc blocks among ``sets`` sets that the last
        block of steps left (balance.py), or the equal one, with no rates, if it was for another number of sets or
        is not a split of this scene's blocks."""
        n_blocks = -(-self.n_particles // DISC_BLOCK)
        bounds, rate = self._split
        if not (bounds.dtype == np.int64 and bounds.shape == (sets + 1,) and bounds[0] == 0 and bounds[-1] == n_blocks
                and np.all(np.diff(bounds) >= 0) and rate.dtype == np.float64 and rate.shape == (sets,)):
            bounds = np.empty(sets + 1, np.int64)
            equal_split(bounds, n_blocks)
            rate = np.zeros(sets)
            self._split = bounds, rate
        return bounds, rate

    def _run_block(self, n, ctrl, backup):
        """One engine call (retried with a bigger list on overflow); returns the backup of the block start."""
        while True:
            out = self._out
            out[:] = 0
            la = self._law_arr
            sets = self._threads_used()  # the pair kernel's scratch: one set per thread
            if self._pair_scratch.shape[0] != sets:
                self._pair_scratch = pair_scratch(sets)
                self._pack()  # new arrays for all of them, the list's too: take nl after it
            nl = self._nl
            self.kernels().run_block(n, self._s, self._img, self._v, self._w, self._r, self._inv_m, self._inv_I,
                                     self._F, self._tq, self._H, self._Hdot, self._M, self._H0, *nl.arrays(),
                                     self._fpair, self._tcp, self._delta, self._fn, self._inc, self._cdamp, la, ctrl,
                                     bool(la[2] > 0), self.track_energy, nl.skin, nl.r_max, self.dt,
                                     _OVERLAP_FRACTION, _JUMP_FRACTION, self._energy, out, self._pair_scratch,
                                     *self._split_of(sets), bool(self.balance_threads) and balances())
            code = int(out[0])
            if code == OK:
                self.displacement_measures += int(out[4])
                self.split_moves += int(out[5])
                return backup
            at = self.step + int(out[1]) + 1
            idx = int(out[2])
            self._restore(backup)
            if code == ERR_OVERFLOW:
                # redo the block with a bigger list: the same results as a run that started with it (sums run
                # over blocks of first discs and open pairs add nothing, so the list's capacity does not matter)
                builds = self.neighbour_rebuilds
                self._nl = grow(self._nl, self._s, self._img, self._r, self._H)
                self._nl.meta[2] += builds  # grow's build is one more, not the first
                self._alloc_pair_work()
                self._pack()
                self._static_forces()
                backup = self._snapshot()
                continue
            raise self._instability(code, at, idx, nl)

    def _energy_residual(self):
        """(W - E_elastic - E_kinetic - D, energy scale) in J for the current state, and its measures."""
        m = self.measure()
        stored = m["elastic_normal"] + m["elastic_tangential"] + m["kinetic_energy"] + m["rotational_kinetic_energy"]
        diss = sum(float(self._energy[k]) for k in (E_FRICTION, E_VISC_N, E_VISC_T, E_LOCAL))
        return float(self._energy[E_WORK]) - stored - diss, stored, m

    def _check_energy(self, backup):
        """Energy created by the integrator over a block (the balance W = dE + D broken by more than
        _ENERGY_TOLERANCE of the stored + exchanged energy) means a (slow) numerical instability. Returns the
        measures of the current state."""
        res, stored, m = self._energy_residual()
        ref = self._residual_ref
        self._residual_ref = (res, stored, float(self._energy[E_WORK]))
        if ref is None:
            return m
        created = ref[0] - res
        totals = abs(float(self._energy[E_WORK])) + float(np.sum(np.abs(self._energy[1:])))
        # floor: round-off of the cumulative counters must not count as created energy
        scale = max(stored, ref[1]) + abs(float(self._energy[E_WORK]) - ref[2]) + 1e-8 * totals
        if created > _ENERGY_TOLERANCE * scale and created > 0:
            step = self.step
            G, servo = self._servo_diagnosis()  # in the state that broke the balance, before the rollback
            self._restore(backup)
            self.step = backup_step = step - self._last_block
            self._residual_ref = ref
            msg = (f"steps {backup_step}..{step}: the integrator created {created:.3g} J "
                   f"({created / scale:.2g} of the energy scale {scale:.3g} J); " + (servo or self._dt_statement()))
            raise InstabilityError(msg, step=step, cause="energy", servo_loop_gain=G)
        return m

    def _servo_diagnosis(self):
        """(G, message) if the stress servo's loop gain G (servo_loop_gain) is SERVO_SUSPECT_GAIN or more, else
        (None, ""): a servo that rings makes the cell rate flip sign every step, which no time step estimate shows.
        The message names the servo gain and the damping in SERVO_GAIN_WORDS and DAMPING_WORDS (a caller that knows
        their config fields puts those in: stages.common.servo_named), and dt only where it is near its limit."""
        G = self.servo_loop_gain() if np.all(np.isfinite(self._s)) else 0.0
        if not G >= SERVO_SUSPECT_GAIN:
            return None, ""
        gain = float(self._ctrl_sig[6])
        return G, (f"the stress servo's loop gain is {G:.2f}: above 1 its cell rate flips sign every step and grows "
                   f"(the stress it reads answers the rate within a step, mostly through the contact dashpots); lower "
                   f"{SERVO_GAIN_WORDS} (now {gain:.3g}) to {0.5 * gain / G:.2g} or less (the loop gain is "
                   f"proportional to it), or {DAMPING_WORDS}"
                   + (f"; {self._dt_statement(also=True)}" if self.dt > 0.8 * self.critical_time_step() else ""))

    def _dt_statement(self, also=False):
        """'dt ... s is [also] r x the critical estimate ... s', for the instability messages."""
        dtc = self.critical_time_step()
        return f"dt {self.dt:.2e} s is {'also ' if also else ''}{self.dt / dtc:.2g} x the critical estimate {dtc:.2e} s"

    def _instability(self, code, step, idx, nl):
        G, servo = self._servo_diagnosis()  # of the rolled-back state: the failed step's is partly advanced
        hint = servo or (self._dt_statement() + ("" if self.dt > 0.8 * self.critical_time_step() else
                                                 "; check the loading/servo rate and initial overlaps"))
        if code == ERR_OVERLAP:
            i, j = int(nl.i[idx]), int(nl.j[idx])
            msg = (f"step {step}: contact {idx} (discs {i}, {j}) overlap exceeded {_OVERLAP_FRACTION} x the "
                   f"smaller radius; {hint}")
            return InstabilityError(msg, step=step, cause="overlap", contact=idx, particle=i, servo_loop_gain=G)
        if code == ERR_NONFINITE and idx < 0:
            msg = (f"step {step}: the servo's cell rate is NaN: the stress it reads (the contact moment) is NaN, "
                   f"from a NaN force; check positions, velocities and contact springs for NaN")
            return InstabilityError(msg, step=step, cause="non-finite")
        cause = "non-finite" if code == ERR_NONFINITE else "jump"
        what = ("non-finite velocity or spin" if code == ERR_NONFINITE else
                f"moved more than {_JUMP_FRACTION} x its radius in one step")
        msg = f"step {step}: disc {idx} {what}; {hint}"
        return InstabilityError(msg, step=step, cause=cause, particle=idx, servo_loop_gain=G)

    def run(self, n_steps, control, *, record_every, progress=None):
        """Advance n_steps in blocks of record_every steps (one numba call per block); returns records
        (T = number of blocks; the last block may be shorter) with the keys of :meth:`measure`
        (scalars -> (T,), 'stress'/'cell' -> (T, 2, 2)).

        The strain-control reference H0 is the cell at the start of the first run with this control:
        consecutive runs with an equal CellControl (also across state()/from_state()) continue with
        the same H0, so run(a); run(b) == run(a + b). Raises InstabilityError (state is rolled back to
        the start of the failing block)."""
        n_steps = int(n_steps)
        record_every = int(record_every)
        if record_every <= 0:
            raise ValueError("record_every must be positive")
        ctrl = self._ctrl_array(control)
        recs = []
        done = 0
        while done < n_steps:
            n = min(record_every, n_steps - done)
            recs.append(self._block(n, ctrl))
            done += n
            if progress is not None:
                progress(done, n_steps)
        return _stack(recs)

    def run_until(self, control, *, done, check_every, max_steps, progress=None):
        """Run blocks of check_every steps until done(measures) is True at a check point or max_steps
        steps were taken; returns the records and sets self.converged."""
        ctrl = self._ctrl_array(control)
        recs = []
        steps = 0
        self.converged = False
        while steps < max_steps:
            n = min(int(check_every), int(max_steps) - steps)
            m = self._block(n, ctrl)
            steps += n
            recs.append(m)
            if progress is not None:
                progress(steps, max_steps)
            if done(m):
                self.converged = True
                break
        return _stack(recs)

    # ------------------------------------------------------------------ measuring
    def measure(self):
        """Current measures: stress (2,2) Pa compression-positive (contact part only), coordination
        Z = 2 Nc / N, coordination_no_rattlers, unbalanced_force_ratio, kinetic_energy (fluctuation),
        rotational_kinetic_energy, mean_overlap, max_overlap (m), n_contacts, void_ratio
        ((A_cell - A_solid)/A_solid, overlaps not subtracted), inertial_number (|Hdot_yy / H_yy| d50
        sqrt(rho / p), p = (s11 + s22)/2), step, time, cell, the current elastic energies elastic_normal,
        elastic_tangential (J), and with track_energy the cumulative energy counters (J)."""
        nl = self._nl
        la = self._law_arr
        nc, mov, xov, en, et, ratio, znr = contact_stats(nl.meta[0], nl.i, nl.j, self._inc, self._delta,
                                                         self._fpair, nl.spring, self._F, la[0], la[1], la[2],
                                                         nl.csr_start, nl.csr_ent)
        sig = _stress(self._M, self._H, self.thickness)
        area = abs(np.linalg.det(self._H))
        solid = float(np.sum(np.pi * self._r ** 2))
        p = 0.5 * (sig[0, 0] + sig[1, 1])
        rate = self._Hdot[1, 1] / self._H[1, 1]
        out = dict(step=self.step, time=self.time, cell=self._H.copy(), stress=sig,
                   kinetic_energy=kinetic_energy(self._v, self._m),
                   rotational_kinetic_energy=rotational_kinetic_energy(self._w, self._I),
                   unbalanced_force_ratio=ratio, coordination=2.0 * nc / self.n_particles,
                   coordination_no_rattlers=znr, n_contacts=nc, mean_overlap=mov, max_overlap=xov,
                   void_ratio=(area - solid) / solid,
                   inertial_number=(abs(rate) * self.d50 * np.sqrt(self.density / p)) if p > 0 else float("nan"))
        out["elastic_normal"] = en  # stored energy, with or without the counters (equilibrium tests read it)
        out["elastic_tangential"] = et
        if self.track_energy:
            for k, idx in _ENERGY_KEYS.items():
                out[k] = float(self._energy[idx])
        return out

    # ------------------------------------------------------------------ state
    def state(self):
        """Full state for an exact restart (see from_state). Contacts: pairs with overlap > 0 or a
        nonzero spring; contact_shift S is for the wrapped positions (b = x_j + H S - x_i);
        contact_spring (K,) N is the tangential spring force on disc j along t = (-n_y, n_x), n = b / |b|
        (disc i gets minus it);
        contact_normal_force (K,) N the last normal force (dashpot included, 0 for open pairs);
        contact_moment (2, 2) = sum_c f_c (x) d_c (reduced branch d, V sigma = M H^T) is the servo state;
        reference_cell / control_signature keep the strain-control H0 across restarts; energy (5,) J =
        [boundary_work, friction, viscous normal, viscous tangential, local damping]."""
        nl = self._nl
        k = nl.n_pairs
        sp = nl.spring[:k]
        keep = (self._inc[:k] > 0) | (sp != 0)
        ci, cj = nl.i[:k][keep].astype(np.int64), nl.j[:k][keep].astype(np.int64)  # int32 in the list
        S = nl.S[:k][keep]
        st = dict(positions=to_cartesian(self._s, self._H), reduced=self._s.copy(), images=self._img.copy(),
                  velocities=self._v.copy(), spins=self._w.copy(), radii=self._r.copy(), cell=self._H.copy(),
                  cell_rate=self._Hdot.copy(), contact_moment=self._M.copy(), reference_cell=self._H0.copy(),
                  control_signature=(np.zeros(0) if self._ctrl_sig is None else self._ctrl_sig.copy()),
                  contact_i=ci.copy(), contact_j=cj.copy(), contact_shift=S.astype(np.int64),
                  contact_spring=sp[keep].copy(),
                  contact_normal_force=np.where(self._inc[:k][keep] > 0, self._fn[:k][keep], 0.0),
                  energy=self._energy.copy(), step=np.array(self.step, np.int64),
                  time=np.array(self.time), time_origin=np.array(self._time_origin),
                  step_origin=np.array(self._step_origin, np.int64))
        for key, idx in _ENERGY_KEYS.items():
            st[key] = np.array(self._energy[idx])
        return st

    @classmethod
    def from_state(cls, state, *, density, thickness, law, dt, skin=None, track_energy=True):
        """Rebuild a Simulation from state(): reduced coordinates, images, springs and the servo state
        (contact_moment, reference cell, control signature) are taken as stored, so continuing gives
        bit-identical results (for the same dt, law and control)."""
        self = cls.__new__(cls)
        img = np.asarray(state["images"], np.int64)
        ci = np.asarray(state["contact_i"], np.int64)
        cj = np.asarray(state["contact_j"], np.int64)
        S = np.asarray(state["contact_shift"], np.int64).reshape(-1, 2)  # for the stored (wrapped) positions
        red = np.asarray(state["reduced"], np.float64).reshape(-1, 2)
        H = np.asarray(state["cell"], np.float64).reshape(2, 2)
        hist = (ci, cj, S, _spring_along_tangent(state["contact_spring"], len(ci),
                                                 lambda: (red[cj] - red[ci] + S) @ H.T))
        self._setup(np.array(state["reduced"], np.float64), img.copy(), state["radii"], np.array(state["cell"]),
                    state["velocities"], state["spins"], state["cell_rate"], hist, state["contact_moment"],
                    density, thickness, law, dt, skin, track_energy)
        self._H0 = np.array(state["reference_cell"], np.float64)
        sig = np.asarray(state["control_signature"], np.float64)
        self._ctrl_sig = sig.copy() if sig.size else None
        if "energy" in state:
            self._energy = np.array(state["energy"], np.float64)
        else:
            for key, idx in _ENERGY_KEYS.items():
                self._energy[idx] = float(state[key])
        self.step = int(state["step"])
        self._time_origin = float(state.get("time_origin", state["time"]))
        self._step_origin = int(state.get("step_origin", state["step"]))
        return self


def _require_finite(**arrays):
    """ValueError naming the first array (and entry) that holds a NaN or inf: a non-finite position or
    velocity would reach the neighbour search's binning, which cannot place it."""
    for name, a in arrays.items():
        bad = np.argwhere(~np.isfinite(a))
        if bad.size:
            what = "positions (reduced coordinates)" if name == "s" else name
            raise ValueError(f"{what} hold a non-finite value at index {tuple(int(x) for x in bad[0])}: "
                             f"give finite values")


def _spring_along_tangent(spring, n_contacts, branch):
    """Tangential springs (K,) N along t = (-n_y, n_x), n = b / |b|: a (K,) input as given, a (K, 2) force
    vector by its component along t (exact for a vector along t, up to rounding). branch() gives the (K, 2)
    branch vectors b (m); it is called only for vector input."""
    sp = np.asarray(spring, np.float64)
    if sp.shape == (n_contacts,):
        return sp.copy()
    if sp.shape != (n_contacts, 2):
        raise ValueError(f"contact springs have shape {sp.shape}; give one per contact: ({n_contacts},) N, the "
                         f"tangential force on j along t = (-n_y, n_x), or ({n_contacts}, 2) N, that force as a vector")
    b = np.asarray(branch(), np.float64).reshape(-1, 2)
    d = np.hypot(b[:, 0], b[:, 1])
    d = np.where(d > 0, d, 1.0)  # coincident discs are refused later, with their indices
    return (sp[:, 1] * b[:, 0] - sp[:, 0] * b[:, 1]) / d


def _stack(recs):
    if not recs:
        return {}
    return {k: np.array([r[k] for r in recs]) for k in recs[0]}
