"""2D discrete element engine: discs, linear spring contacts with Coulomb friction, periodic deforming cell.

Public API: ContactLaw, CellControl, Simulation, InstabilityError, critical_time_step.
Modules: space (periodic cell), neighbours (Verlet cell list), contact (contact law kernel),
integrate (step loop, cell control, energy bookkeeping), measure, stability.
"""
from .simulation import CellControl, ContactLaw, Simulation
from .stability import InstabilityError, critical_time_step

__all__ = ["ContactLaw", "CellControl", "Simulation", "InstabilityError", "critical_time_step"]
