"""Shared by the simulation stages: engine objects from the config, state <-> dataset."""
from __future__ import annotations

import json
from contextlib import contextmanager

import numpy as np
import xarray as xr

from pipeline.artefacts import var
from pipeline.config import PipelineConfig
from pipeline.dem import CellControl, ContactLaw, InstabilityError, Simulation
from pipeline.dem.stability import DAMPING_WORDS, SERVO_GAIN_WORDS
from pipeline.graph import StageError
from pipeline.progress import Progress

#: (units, long_name) of each entry of Simulation.state(); dims follow from the shape.
STATE_META: dict[str, tuple[str, str]] = {
    "positions": ("m", "disc centre position, wrapped into the cell"),
    "reduced": ("1", "disc centre in reduced (cell) coordinates"),
    "images": ("1", "periodic images crossed: unwrapped position = H (reduced + images)"),
    "velocities": ("m s-1", "fluctuation velocity (relative to the cell's affine field)"),
    "spins": ("rad s-1", "angular velocity"),
    "radii": ("m", "disc radius"),
    "cell": ("m", "cell matrix H, columns are the cell vectors"),
    "cell_rate": ("m s-1", "cell matrix rate dH/dt"),
    "contact_i": ("1", "first disc of the contact"),
    "contact_j": ("1", "second disc of the contact"),
    "contact_shift": ("1", "image shift S: branch = x_j + H S - x_i"),
    "contact_spring": ("N", "tangential spring force on disc j along t = (-n_y, n_x), n the unit branch from i to j "
                              "(disc i gets minus it)"),
    "contact_normal_force": ("N", "normal contact force"),
    "contact_moment": ("N m", "sum over contacts of force (x) branch: stress times volume"),
    "reference_cell": ("m", "cell at the start of the current strain control"),
    "control_signature": ("1", "cell control in force (mode, rates, targets, gain, cap)"),
    "energy": ("J", "engine energy counters (cumulative)"),
    "step": ("1", "time step count"),
    "time": ("s", "simulated time"),
    "time_origin": ("s", "simulated time at the start of the engine's run"),
    "step_origin": ("1", "step at the start of the engine's run"),
    "boundary_work": ("J", "cumulative work done by the cell on the assembly"),
    "friction_dissipation": ("J", "cumulative frictional dissipation"),
    "viscous_dissipation_normal": ("J", "cumulative normal dashpot dissipation"),
    "viscous_dissipation_tangential": ("J", "cumulative tangential dashpot dissipation"),
    "local_damping_dissipation": ("J", "cumulative local damping dissipation"),
}
#: dims of state entries that are neither per disc nor per contact
STATE_DIMS = {"cell": ("row", "col"), "cell_rate": ("row", "col"), "contact_moment": ("row", "col"),
              "reference_cell": ("row", "col"), "control_signature": ("control_field",),
              "energy": ("energy_term",)}


def contact_law(cfg: PipelineConfig, *, friction: float | None = None, local_damping: float | None = None) -> ContactLaw:
    c = cfg.contact
    return ContactLaw(kn=c.kn, kt=c.kn * c.kt_over_kn, friction=c.friction if friction is None else friction,
                      normal_damping=c.normal_damping, tangential_damping=c.tangential_damping,
                      local_damping=c.local_damping if local_damping is None else local_damping)


def simulation_kwargs(cfg: PipelineConfig) -> dict:
    s, i = cfg.scene, cfg.integration
    return dict(density=s.density, thickness=s.thickness, dt=i.dt, skin=i.skin_ratio * s.d50,
                track_energy=i.track_energy)


def _dims(key: str, value: np.ndarray, prefix: str = "") -> tuple[str, ...]:
    if value.ndim == 0:
        return ()
    if key in STATE_DIMS:
        return STATE_DIMS[key]
    first = f"{prefix}contact" if key.startswith("contact") else f"{prefix}particle"
    return (first,) if value.ndim == 1 else (first, "axis")


def state_to_dataset(state: dict[str, np.ndarray], prefix: str = "") -> dict[str, xr.Variable]:
    """Engine state -> described variables named ``prefix + key``."""
    out = {}
    for key, value in state.items():
        value = np.asarray(value)
        if key not in STATE_META:
            raise KeyError(f"engine state entry {key!r} has no units in stages/common.py STATE_META")
        units, long_name = STATE_META[key]
        out[prefix + key] = var(_dims(key, value, prefix), value, units, long_name)
    return out


def dataset_to_state(ds: xr.Dataset, keys, prefix: str = "") -> dict[str, np.ndarray]:
    return {k: np.asarray(ds[prefix + k].values) for k in keys if prefix + k in ds}


def simulation_from_dataset(ds: xr.Dataset, cfg: PipelineConfig, law: ContactLaw) -> Simulation:
    keys = json.loads(ds.attrs["state_keys"])
    return Simulation.from_state(dataset_to_state(ds, keys), law=law, **simulation_kwargs(cfg))


def state_dataset(sim: Simulation, extra: dict[str, xr.Variable], attrs: dict) -> xr.Dataset:
    """The full engine state plus ``extra`` variables, ready for the next stage."""
    state = sim.state()
    ds = xr.Dataset({**state_to_dataset(state), **extra})
    ds.attrs.update(attrs)
    ds.attrs["state_keys"] = json.dumps(list(state.keys()))
    return ds


def void_ratio(radii: np.ndarray, cell: np.ndarray) -> float:
    """e = (A_cell - A_solid) / A_solid, overlaps not subtracted."""
    solid = float(np.sum(np.pi * radii * radii))
    return (abs(float(np.linalg.det(cell))) - solid) / solid


def dt_attrs(cfg: PipelineConfig) -> dict:
    return {"dt": cfg.integration.dt, "dt_critical_estimate": cfg.dt_critical, "dt_over_dt_critical": cfg.dt_ratio}


@contextmanager
def servo_named(section: str):
    """An InstabilityError that the engine puts down to the stress servo (its ``servo_loop_gain``) names the config
    fields to lower, ``<section>.servo_gain`` and ``contact.normal_damping``, where the engine's message has words."""
    try:
        yield
    except InstabilityError as exc:
        if exc.servo_loop_gain is not None:
            exc.args = (str(exc).replace(SERVO_GAIN_WORDS, f"{section}.servo_gain", 1)
                        .replace(DAMPING_WORDS, "contact.normal_damping", 1),)
        raise


def compact(sim: Simulation, target: float, *, gain: float, max_rate: float, stress_tol: float,
            unbalanced_tol: float, kinetic_tol: float | None = None, check_every: int, max_steps: int, label: str,
            section: str, steps_done: int = 0, on_chunk=None, chunk_steps: int | None = None) -> int:
    """Servo both axes to an isotropic ``target`` stress (Pa) until in equilibrium; returns the steps taken.

    ``section`` names the config section of the gain and the step budget, for the message when it runs out.
    Runs in chunks of whole check intervals (the result does not depend on the chunking);
    ``on_chunk(steps)`` is called after each unconverged chunk (checkpoints, Ctrl-C), and
    ``steps_done`` resumes the step budget of an interrupted phase.
    """
    control = CellControl(mode=("stress", "stress"), target_stress=(target, target),
                          servo_gain=gain, max_strain_rate=max_rate)

    def kinetic_and_elastic(m) -> tuple[float, float]:
        return (m["kinetic_energy"] + m.get("rotational_kinetic_energy", 0.0),
                max(m["elastic_normal"] + m["elastic_tangential"], 1e-300))

    def done(m) -> bool:
        s = np.asarray(m["stress"])
        kinetic, elastic = kinetic_and_elastic(m)
        return bool(max(abs(s[0, 0] - target), abs(s[1, 1] - target)) <= stress_tol * target
                    and m["unbalanced_force_ratio"] <= unbalanced_tol
                    and (kinetic_tol is None or kinetic <= kinetic_tol * elastic))

    progress = Progress(label, max_steps, budget=True)
    chunk = max_steps if chunk_steps is None else max(check_every, chunk_steps // check_every * check_every)
    steps = steps_done
    while steps < max_steps:
        n = min(chunk, max_steps - steps)
        before = sim.step
        with servo_named(section):
            sim.run_until(control, done=done, check_every=check_every, max_steps=n,
                          progress=lambda d, t, s0=steps: progress(s0 + d, max_steps))
        steps += sim.step - before
        if sim.converged:
            return steps
        if on_chunk is not None:
            on_chunk(steps)
    m = sim.measure()
    s11, s22 = np.diag(m["stress"])
    kinetic = ""
    if kinetic_tol is not None:
        k, e = kinetic_and_elastic(m)
        kinetic = f", kinetic / elastic energy {k / e:.2e} ({section}.kinetic_tolerance = {kinetic_tol:g})"
    raise StageError(
        f"[{label}] no equilibrium after {max_steps} steps: sigma11 {s11:.8g} Pa and sigma22 {s22:.8g} Pa against "
        f"the target {target:.8g} Pa (relative {s11 / target - 1:+.2e} and {s22 / target - 1:+.2e}; "
        f"{section}.stress_tolerance = {stress_tol:g}), unbalanced force ratio "
        f"{m['unbalanced_force_ratio']:.2e} ({section}.unbalanced_tolerance = {unbalanced_tol:g}){kinetic}; raise "
        f"{section}.max_steps (now {max_steps}) or {section}.servo_gain (now {gain:g})")
