"""Critical time step estimate and the instability error.

Bound. In mass-normalised coordinates X_p = (sqrt(m_p) u_p, sqrt(I_p) theta_p) the stiffness of one
contact is kn g_n g_n^T + kt g_t g_t^T with g_n . X = n . (u_j - u_i) and
g_t . X = t . (u_j - u_i) - r_i theta_i - r_j theta_j. Using (A + B)^2 <= 2 A^2 + 2 B^2 to split a contact
between its two particles, and (t.u/sqrt(m) + r theta/sqrt(I))^2 <= (1/m + r^2/I) |X_p|^2 = (3/m) |X_p|^2
for a disc (I = m r^2 / 2), the Rayleigh quotient obeys

    lambda_max <= max_p  Z_p (2 kn + 6 kt) / m_p

(a Gershgorin-type per-particle bound, Z_p = contacts of p). The leapfrog is stable for
omega_max dt < 2, hence

    dt_crit = 2 sqrt(m_min / (Z (2 kn + 6 kt)))

with Z = max_contacts (default 5) bounding Z_p m_min / m_p for every particle: true for the lightest
discs of a dense 2D packing (they have <= 4-5 contacts), and heavier discs have more contacts but
proportionally more mass. For kt = 0 (frictionless) this is 2 sqrt(m_min / (2 Z kn)), i.e. the suggested
2 sqrt(m_min / (10 kn)). Paper values (d50 = 3 mm, rho = 2000, kn = 2.5e8, kt = kn/4, 1 m thick) give
1.8e-6 s, so the paper's dt = 1e-6 s is 0.56 x the estimate. The bound is conservative: a real
packing is typically unstable only above ~1.5-2.5 x dt_crit.
"""
import numpy as np


class InstabilityError(RuntimeError):
    """Raised by Simulation.run when the integration blows up.

    Attributes: step (int, global step number), particle (int or None), contact (int or None,
    index into the pair list at that step), cause (str: 'overlap', 'non-finite', 'jump', or
    'energy' when a block created energy, see Simulation._check_energy).
    """

    def __init__(self, message, *, step, cause, particle=None, contact=None):
        super().__init__(message)
        self.step = step
        self.cause = cause
        self.particle = particle
        self.contact = contact


def disc_masses(radii, density, thickness):
    """m = rho pi r^2 thickness (kg), (N,)."""
    r = np.asarray(radii, dtype=np.float64)
    return density * np.pi * r * r * thickness


def critical_time_step(radii, density, thickness, kn, kt, *, max_contacts=5):
    """Critical time step estimate (s) for the linear spring contact model, see module docstring:
    2 sqrt(m_min / (max_contacts (2 kn + 6 kt))), m_min the mass of the smallest disc."""
    m_min = float(disc_masses(radii, density, thickness).min())
    return 2.0 * np.sqrt(m_min / (max_contacts * (2.0 * kn + 6.0 * kt)))
