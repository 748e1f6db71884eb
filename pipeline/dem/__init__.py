"""2D discrete element engine: discs, linear spring contacts with Coulomb friction, periodic deforming cell.

Public API: ContactLaw, CellControl, Simulation, InstabilityError, critical_time_step,
servo_loop_gain_estimate, SERVO_SUSPECT_GAIN.
Modules: space (periodic cell), neighbours (Verlet cell list), contact (contact law kernel),
integrate (step loop, cell control, energy bookkeeping), kernels (the step loop compiled for the
features a scene uses: friction, damping, energy bookkeeping; serial or parallel), balance (the split of
the disc blocks among a parallel build's threads, moved toward the faster ones), memory (prefetch, huge
pages), measure, stability, cache (where numba keeps the compiled code: one folder per version of the
sources, shared by every copy).
Threads: Simulation.threads (default $DEM_THREADS or 1); results are bit-identical for any thread count.
"""
import numba as _numba

from . import cache as _cache

_cache.install()  # before any module with numba functions is imported: they pick their cache folder then

from .simulation import CellControl, ContactLaw, Simulation  # noqa: E402
from .simulation import default_threads as _default_threads  # noqa: E402
from .stability import (SERVO_SUSPECT_GAIN, InstabilityError, critical_time_step,  # noqa: E402
                        servo_loop_gain_estimate)

# direct kernel calls outside a Simulation block also default to $DEM_THREADS or 1 thread
_numba.set_num_threads(_default_threads())

__all__ = ["ContactLaw", "CellControl", "Simulation", "InstabilityError", "critical_time_step",
           "servo_loop_gain_estimate", "SERVO_SUSPECT_GAIN"]
