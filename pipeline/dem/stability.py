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
    'energy' when a block created energy, see Simulation._check_energy), servo_loop_gain (float, or None: the
    stress servo's loop gain when it, not the time step, is the likely cause: Simulation.servo_loop_gain).
    """

    def __init__(self, message, *, step, cause, particle=None, contact=None, servo_loop_gain=None):
        super().__init__(message)
        self.step = step
        self.cause = cause
        self.particle = particle
        self.contact = contact
        self.servo_loop_gain = servo_loop_gain


def disc_masses(radii, density, thickness):
    """m = rho pi r^2 thickness (kg), (N,)."""
    r = np.asarray(radii, dtype=np.float64)
    return density * np.pi * r * r * thickness


def critical_time_step(radii, density, thickness, kn, kt, *, max_contacts=5):
    """Critical time step estimate (s) for the linear spring contact model, see module docstring:
    2 sqrt(m_min / (max_contacts (2 kn + 6 kt))), m_min the mass of the smallest disc."""
    m_min = float(disc_masses(radii, density, thickness).min())
    return 2.0 * np.sqrt(m_min / (max_contacts * (2.0 * kn + 6.0 * kt)))


#: a stress servo loop gain from which an instability is put down to the servo (Simulation.servo_loop_gain; 1 is the
#: linear limit, and the contacts, which set the gain, change within a block of steps)
SERVO_SUSPECT_GAIN = 0.9

#: how an instability message put down to the servo names its gain and the damping (Simulation._servo_diagnosis);
#: a caller that knows their config fields replaces them (stages.common.servo_named)
SERVO_GAIN_WORDS, DAMPING_WORDS = "the servo gain", "the contacts' normal damping"

#: contacts per disc and solid fraction the servo estimate assumes (servo_loop_gain_estimate): 5 as in the critical
#: time step's bound, above the 3.7 - 4.3 the pipeline's packings have, which makes up for the grading's larger discs
#: (a contact's dashpot term weighs ~ d^3): the estimate came out 1.02 - 1.15 x the gains the paper run measured, and
#: 0.76 - 1.15 x in the stability study's cases (low for a highly confined packing and a wide grading): a screen
SERVO_COORDINATION, SERVO_SOLID_FRACTION = 5.0, 0.84


def servo_loop_gain_estimate(*, servo_gain, dt, kn, kt, normal_damping, tangential_damping, friction, mass, axes,
                             coordination=SERVO_COORDINATION, solid_fraction=SERVO_SOLID_FRACTION):
    """The stress servo's loop gain G (1) in a dense packing of equal discs of ``mass`` (kg), before any contact
    exists; Simulation.servo_loop_gain measures it in the actual contacts, and says why above 1 the servo's cell
    rate flips sign every step and grows: G = largest eigenvalue of servo_gain thickness / (kn dt) (D + E dt / 2),
    D the dashpots' and E the springs' answer of the stress to the cell rate within a step (measure.servo_response).

    For Z contacts per disc and solid fraction phi, the contacts per area times d^2 are 2 Z phi / pi, and with
    isotropic normals <n_x^4> = 3/8, <n_x^2 n_y^2> = 1/8, with n_part = c_n + kn dt / 2, t_part = c_t + kt dt / 2:
        one stress axis:   (D + E dt / 2) thickness = (2 Z phi / pi) (3/8 n_part + 1/8 t_part)
        two stress axes:   (D + E dt / 2) thickness = (2 Z phi / pi) max(n_part / 2, (n_part + t_part) / 4)
                           (the isotropic and the deviatoric mode)
    c_n = 2 beta_n sqrt(m kn / 2), c_t = 2 beta_t sqrt(m kt / 2); without friction no tangential term (every contact
    slides). So G grows with the disc size (c ~ sqrt(m) ~ d) and with 1 / dt."""
    cn = 2.0 * normal_damping * np.sqrt(mass * kn / 2.0)
    n_part = cn + 0.5 * kn * dt
    t_part = (2.0 * tangential_damping * np.sqrt(mass * kt / 2.0) + 0.5 * kt * dt) if friction > 0 else 0.0
    if axes == 1:
        angular = 3.0 / 8.0 * n_part + 1.0 / 8.0 * t_part
    elif axes == 2:
        angular = max(n_part / 2.0, (n_part + t_part) / 4.0)
    else:
        raise ValueError(f"axes must be 1 or 2 (stress-controlled axes), got {axes!r}")
    return float(servo_gain * 2.0 * coordination * solid_fraction / np.pi * angular / (kn * dt))
