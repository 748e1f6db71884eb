"""Pydantic models of the pipeline configuration, and the one loader that reads them.

Every physical field carries its unit in the description and a physical range.  A config
file may ``extends: other.yaml`` (resolved relative to itself) and override a few fields;
``--set section.field=value`` does the same from the command line.  Any problem raises
:class:`ConfigError` with the field's dotted path and what would be valid, before any work.
"""
from __future__ import annotations

import decimal
import math
from pathlib import Path
from typing import Any, Literal, get_args

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator


def round_down(x: float, digits: int = 2) -> float:
    """x > 0 rounded down to ``digits`` significant digits (a suggested limit that, typed back, still passes)."""
    unit = 10.0 ** (math.floor(math.log10(x)) - digits + 1)
    return float(f"{math.floor(x / unit * (1 + 1e-12)) * unit:.{digits}g}")


#: a stage's estimated stress-servo loop gain above which the config is refused: the linear stability limit of the
#: servo loop (pipeline.dem.stability.servo_loop_gain_estimate; the runs measure it too, Simulation.servo_loop_gain)
SERVO_LOOP_GAIN_LIMIT = 1.0


class ConfigError(ValueError):
    """A configuration problem the user must fix; the CLI exits 2 with this message."""


def _number_type(annotation) -> type | None:
    """int or float if a field of this annotation holds numbers (also in a list or with None), else None."""
    if annotation in (int, float):
        return annotation
    for arg in get_args(annotation):
        found = _number_type(arg)
        if found is not None:
            return found
    return None


def _refuse_booleans(value, what: type) -> Any:
    """value for a number field: a boolean refused (YAML reads yes/no/on/off/true/false as booleans, and pydantic
    would take them as 1 and 0), and an integer written with an exponent ('1e5', which YAML leaves a string) read."""
    if isinstance(value, (bool, np.bool_)):
        raise ValueError("must be a number, not a boolean (YAML reads yes, no, on, off, true and false as booleans)")
    if isinstance(value, (list, tuple)):
        return type(value)(_refuse_booleans(v, what) for v in value)
    if what is int and isinstance(value, str):
        try:
            d = decimal.Decimal(value.strip())
        except decimal.InvalidOperation:
            return value  # pydantic's own message
        if d.is_finite() and d == d.to_integral_value():  # exact at any size, unlike a float
            return int(d)
    return value


class Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _numbers_are_numbers(cls, value, info):
        what = _number_type(cls.model_fields[info.field_name].annotation)
        return value if what is None else _refuse_booleans(value, what)


class SceneConfig(Section):
    """The assembly: the paper's 4000 discs, their grading and material."""

    particles: int = Field(4000, ge=16, le=2_000_000, description="number of discs [1]")
    d50: float = Field(4.0e-3, gt=0, le=10.0, description="number-median disc diameter [m]")
    d_min_ratio: float = Field(0.5, gt=0, description="smallest diameter / d50 [1]")
    d_max_ratio: float = Field(1.5, gt=0, description="largest diameter / d50 [1]")
    uniformity_coefficient: float = Field(1.69, gt=1.0, description="Cu = d60/d10 [1]")
    grading_weighting: Literal["area", "number"] = Field(
        "area", description="how Cu is read: 'area' = mass grading curve of 2D discs, 'number' = by count")
    density: float = Field(2.0e3, gt=0, le=1e5, description="solid density [kg/m^3]")
    thickness: float = Field(1.0, gt=0, le=1e3, description="disc thickness, PFC2D convention [m]")
    seed: int = Field(1, ge=0, le=2**63 - 1, description="random seed of the packing [1]")

    @model_validator(mode="after")
    def _sizes(self) -> "SceneConfig":
        if not self.d_min_ratio < 1.0 < self.d_max_ratio:
            raise ValueError("need d_min_ratio < 1 < d_max_ratio (d50 lies inside the size range)")
        if abs(self.d_min_ratio + self.d_max_ratio - 2.0) > 1e-9:
            raise ValueError("d_min_ratio + d_max_ratio must equal 2 so that d50 is the number "
                             "median of the symmetric grading (e.g. 0.5 and 1.5)")
        return self


class ContactConfig(Section):
    """Paper Eq. 2.1: linear springs, Coulomb friction, no rolling resistance."""

    kn: float = Field(2.5e8, gt=0, le=1e14, description="normal contact stiffness [N/m]")
    kt_over_kn: float = Field(0.25, ge=0, le=10.0, description="tangential / normal stiffness [1]")
    friction: float = Field(0.5, ge=0, le=1e6, description="Coulomb friction coefficient mu [1]")
    normal_damping: float = Field(0.1, ge=0, lt=1.0, description="viscous normal damping, fraction of critical [1]")
    tangential_damping: float = Field(0.0, ge=0, lt=1.0, description="viscous tangential damping, fraction of critical [1]")
    local_damping: float = Field(0.0, ge=0, lt=1.0, description="Cundall local damping coefficient [1]")


class IntegrationConfig(Section):
    """Explicit central-difference time integration."""

    dt: float = Field(1.0e-6, gt=0, le=1.0, description="time step [s]")
    max_dt_fraction: float = Field(0.5, gt=0, le=1.0,
                                   description="largest allowed dt / dt_crit (critical estimate) [1]")
    allow_unstable_dt: bool = Field(False, description="run even if dt exceeds max_dt_fraction * dt_crit")
    allow_unstable_servo: bool = Field(False, description="run even if a stage's stress servo has an estimated loop "
                                                          "gain above 1 (PipelineConfig.servo_loop_gains)")
    skin_ratio: float = Field(0.07, gt=0, le=2.0, description="Verlet skin / d50 [1]")
    track_energy: bool = Field(True, description="book the energy balance (work, elastic, dissipation)")


class PackingConfig(Section):
    """Frictionless compaction of a random gas into a dense, disordered, isotropic packing."""

    initial_solid_fraction: float = Field(
        0.45, gt=0.05, le=0.6, description="solid fraction of the random gas (placed without overlap: random "
                                           "placement jams near 0.55) [1]")
    pressure: float = Field(2.5e5, gt=0, description="frictionless compaction stress [Pa]")
    local_damping: float = Field(0.7, ge=0, lt=1.0, description="Cundall damping while compacting [1]")
    servo_gain: float = Field(5e-2, gt=0, le=1.0, description="stress servo gain (see engine) [1]")
    max_strain_rate: float = Field(50.0, gt=0, description="cap on the cell's compaction rate [1/s]")
    stress_tolerance: float = Field(0.02, gt=0, lt=1.0, description="|p - target| / target at equilibrium [1]")
    unbalanced_tolerance: float = Field(1e-2, gt=0, lt=1.0, description="unbalanced force ratio at equilibrium [1]")
    max_steps: int = Field(400_000, ge=100, description="give up after this many steps [1]")
    check_every: int = Field(500, ge=1, description="steps between equilibrium checks [1]")
    morton_numbering_min_particles: int = Field(
        8000, ge=0, description="from this many discs on, the gas is numbered along a Morton curve of the cell, so "
                                "that discs near in space are near in memory (0: always) [1]")


class ConsolidationConfig(Section):
    """Isotropic consolidation to the confining stress, then equilibrium with the paper's friction."""

    confining_stress: float = Field(3.0e6, gt=0, description="isotropic target stress sigma11 = sigma22 [Pa]")
    compaction_friction: float = Field(0.05, ge=0, le=1e6,
                                       description="friction while compressing; the paper's mu is switched on after [1]")
    local_damping: float = Field(0.7, ge=0, lt=1.0, description="Cundall damping while consolidating [1]")
    servo_gain: float = Field(2e-2, gt=0, le=1.0, description="stress servo gain [1]")
    max_strain_rate: float = Field(5.0, gt=0, description="cap on the servo's rate [1/s]")
    stress_tolerance: float = Field(0.005, gt=0, lt=1.0, description="max |sigma_aa - target| / target [1]")
    unbalanced_tolerance: float = Field(1e-4, gt=0, lt=1.0, description="unbalanced force ratio at equilibrium [1]")
    kinetic_tolerance: float = Field(1e-6, gt=0, lt=1.0,
                                     description="kinetic / elastic energy at equilibrium [1]")
    max_steps: int = Field(600_000, ge=100, description="give up after this many steps per phase [1]")
    check_every: int = Field(1000, ge=1, description="steps between equilibrium checks [1]")


class BiaxialConfig(Section):
    """Strain-controlled axis 2, stress-controlled axis 1 (paper Sec. 3)."""

    inertial_number: float = Field(2e-4, gt=0, le=1.0,
                                   description="loading rate as I = eps_rate d50 sqrt(rho/p) [1]")
    final_axial_strain: float = Field(0.25, gt=0, lt=1.0, description="stop at this eps22 [1]")
    servo_gain: float = Field(0.1, gt=0, le=1.0, description="sigma11 servo gain [1]")
    max_strain_rate_factor: float = Field(10.0, gt=0, description="servo rate cap / axial rate [1]")
    local_damping: float = Field(0.0, ge=0, lt=1.0, description="Cundall damping during loading [1]")
    record_every_strain: float = Field(5e-4, gt=0, lt=0.1, description="time series interval in eps22 [1]")
    snapshot_every_strain: float = Field(0.005, gt=0, lt=1.0, description="strain grid of snapshot pairs [1]")
    snapshot_increment: float = Field(2e-4, gt=0, lt=0.05,
                                      description="eps22 between the two snapshots of a pair [1]")
    critical_state_fraction: float = Field(
        0.6, gt=0, lt=1.0, description="critical state = mean over eps22 >= this fraction of final_axial_strain [1]")
    energy_closure_tolerance: float = Field(
        0.01, gt=0, le=1.0,
        description="flag the run (metrics energy_balance_closed, log) when |W - dE - D| / W exceeds this at any "
                    "record where |W| >= 1 % of its final value [1]; 1 % is the accuracy goal, the paper run "
                    "closes to ~1e-4")

    @model_validator(mode="after")
    def _increments(self) -> "BiaxialConfig":
        if self.snapshot_increment >= self.snapshot_every_strain:
            raise ValueError(f"snapshot_increment ({self.snapshot_increment:g}) must be smaller than "
                             f"snapshot_every_strain ({self.snapshot_every_strain:g})")
        return self


class VoidcellsConfig(Section):
    """Particle graph and its faces (void cells) at each snapshot pair's first snapshot."""

    min_overlap: float = Field(0.0, ge=0, description="a contact is an edge when overlap > min_overlap * d50 [1]")


class SlipConfig(Section):
    """Slip field (paper Eq. 4.1) at initial loading, peak and softening."""

    beta_deg: float = Field(45.0, gt=0, lt=90, description="slip plane angle beta [deg]")
    initial_loading_fraction: float = Field(
        0.4, gt=0, lt=1.0, description="stage (a): first snapshot where q/q_peak reaches this, q = stress ratio - 1 [1]")
    softening_fraction: float = Field(
        0.5, gt=0, lt=1.0,
        description="stage (c): first snapshot after peak where the ratio has dropped this fraction of the way to critical [1]")
    strains: list[float] | None = Field(None, description="explicit eps22 for (a), (b), (c); overrides the rules [1]")
    band_pixel: float = Field(0.5, gt=0.05, le=2.0,
                              description="raster pixel of the band spectrum / mean void-cell size [1]")
    band_null_samples: int = Field(99, ge=0, le=9999,
                                   description="isotropic spectra drawn for each band's significance p (0: no test) [1]")
    band_clip_quantile: float = Field(
        0.98, gt=0.5, le=1.0,
        description="phi clipped to +/- this quantile of |phi| before the band spectrum, so that a few extreme "
                    "cells do not set the band angle (1: not clipped) [1]")

    @field_validator("strains")
    @classmethod
    def _three(cls, v):
        if v is not None and (len(v) != 3 or any(not 0 <= s < 1 for s in v)):
            raise ValueError("strains must list exactly three axial strains in [0, 1)")
        if v is not None and not v[0] < v[1] < v[2]:
            raise ValueError(f"strains {v} must be in loading order, (a) < (b) < (c)")
        return v


class FiguresConfig(Section):
    dpi: int = Field(150, ge=50, le=600, description="raster resolution [dots/inch]")
    formats: list[Literal["png", "pdf"]] = Field(["png", "pdf"], description="file formats written")


class ExecutionConfig(Section):
    """How stages run; nothing here changes a result, so no cache key reads it."""

    checkpoint_every_steps: int = Field(20_000, ge=100, description="steps between checkpoints of long stages [1]")


class PipelineConfig(Section):
    """The whole scene and every stage's settings."""

    # not starting with '.': not '.', '..' (outside results/) or '.shared' (the sweeps' stage cache)
    name: str = Field(..., pattern=r"^[A-Za-z0-9_=-][A-Za-z0-9_.=-]*$",
                      description="results folder name (letters, digits, _ . = -, not starting with '.')")
    scene: SceneConfig = SceneConfig()
    contact: ContactConfig = ContactConfig()
    integration: IntegrationConfig = IntegrationConfig()
    packing: PackingConfig = PackingConfig()
    consolidation: ConsolidationConfig = ConsolidationConfig()
    biaxial: BiaxialConfig = BiaxialConfig()
    voidcells: VoidcellsConfig = VoidcellsConfig()
    slip: SlipConfig = SlipConfig()
    figures: FiguresConfig = FiguresConfig()
    execution: ExecutionConfig = ExecutionConfig()

    @model_validator(mode="after")
    def _cross_checks(self) -> "PipelineConfig":
        from pipeline.grading import achievable_cu
        s = self.scene
        if self.contact.kt_over_kn == 0 and (self.contact.friction > 0 or self.consolidation.compaction_friction > 0):
            raise ValueError("contact.kt_over_kn = 0 leaves friction nothing to act through (no tangential "
                             "spring): set kt_over_kn > 0, or contact.friction and "
                             "consolidation.compaction_friction to 0")
        late = [e for e in (self.slip.strains or ()) if e >= self.biaxial.final_axial_strain]
        if late:
            raise ValueError(f"slip.strains {self.slip.strains} ask for eps22 = {late[0]:g}, at or past "
                             f"biaxial.final_axial_strain = {self.biaxial.final_axial_strain:g}: no snapshot pair lies "
                             "there; lower the strains or raise final_axial_strain")
        if self.consolidation.confining_stress < self.packing.pressure:  # e.g. 3 for 3 MPa
            raise ValueError(
                f"consolidation.confining_stress = {self.consolidation.confining_stress:g} Pa is below "
                f"packing.pressure = {self.packing.pressure:g} Pa: the consolidation would have to unload the packing "
                f"(give both in Pa, the paper's 3.0e6 and 2.5e5), or lower packing.pressure below it")
        lo, hi = achievable_cu(s.d_min_ratio, s.d_max_ratio, s.grading_weighting)
        if not lo < s.uniformity_coefficient < hi:
            raise ValueError(
                f"scene.uniformity_coefficient = {s.uniformity_coefficient} cannot be produced with sizes "
                f"{s.d_min_ratio}..{s.d_max_ratio} d50 ({s.grading_weighting} weighting): "
                f"choose {lo:.3f} < Cu < {hi:.3f}")
        try:
            ratio = self.dt_ratio
        except ArithmeticError:  # e.g. a d50 so small that the disc mass underflows
            ratio = float("nan")
        i = self.integration
        if not ratio >= 0:
            raise ValueError(f"scene.d50 = {s.d50:g} m, scene.density = {s.density:g} kg/m^3 and contact.kn = "
                             f"{self.contact.kn:g} N/m give no finite critical time step: use physical values")
        if ratio > i.max_dt_fraction and not i.allow_unstable_dt:
            raise ValueError(
                f"integration.dt = {i.dt:.3g} s is {ratio:.2f} x the critical estimate "
                f"{self.dt_critical:.3g} s (limit {i.max_dt_fraction}): lower dt below "
                f"{i.max_dt_fraction * self.dt_critical:.3g} s, raise scene.d50, or set "
                f"integration.allow_unstable_dt: true")
        unstable = {k: g for k, g in self.servo_loop_gains.items() if g > SERVO_LOOP_GAIN_LIMIT}
        if unstable and not i.allow_unstable_servo:
            each = "; ".join(f"{k}.servo_gain = {getattr(self, k).servo_gain:g} gives {g:.2f}: lower it to "
                             f"{round_down(getattr(self, k).servo_gain * SERVO_LOOP_GAIN_LIMIT / g)} or less"
                             for k, g in unstable.items())
            raise ValueError(
                f"the stress servo's loop gain (estimated, limit {SERVO_LOOP_GAIN_LIMIT:g}) is too high: {each} (the "
                f"loop gain is proportional to it). Above 1 the servo's cell rate flips sign every step: the stress it "
                f"reads answers the rate within a step, mostly through the contact dashpots, whose part also grows "
                f"with contact.normal_damping, the disc size (scene.d50 = {s.d50:g} m) and 1 / integration.dt. Or "
                f"lower contact.normal_damping, or set integration.allow_unstable_servo: true")
        return self

    @property
    def servo_loop_gains(self) -> dict[str, float]:
        """Each servo-controlled stage's estimated stress-servo loop gain (1; pipeline.dem.servo_loop_gain_estimate
        for a d50 disc): packing and consolidation servo both axes, biaxial axis 1 only."""
        from pipeline.dem import servo_loop_gain_estimate
        from pipeline.dem.stability import disc_masses
        s, c = self.scene, self.contact
        mass = float(disc_masses(0.5 * s.d50, s.density, s.thickness))
        common = dict(dt=self.integration.dt, kn=c.kn, kt=c.kn * c.kt_over_kn, normal_damping=c.normal_damping,
                      tangential_damping=c.tangential_damping, mass=mass)
        friction = {"packing": 0.0, "consolidation": max(self.consolidation.compaction_friction, c.friction),
                    "biaxial": c.friction}
        return {k: servo_loop_gain_estimate(servo_gain=getattr(self, k).servo_gain, friction=friction[k],
                                            axes=1 if k == "biaxial" else 2, **common)
                for k in ("packing", "consolidation", "biaxial")}

    @property
    def dt_critical(self) -> float:
        """Critical time step estimate of the smallest disc [s]."""
        from pipeline.dem import critical_time_step
        s, c = self.scene, self.contact
        r_min = 0.5 * s.d_min_ratio * s.d50
        return float(critical_time_step(np.array([r_min]), s.density, s.thickness, c.kn, c.kn * c.kt_over_kn))

    @property
    def dt_ratio(self) -> float:
        return self.integration.dt / self.dt_critical


# ---------------------------------------------------------------------------- loading

class _UniqueKeyLoader(yaml.SafeLoader):
    """YAML's safe loader, refusing a key given twice in one mapping (plain YAML keeps the last silently, so a
    second ``scene:`` block would drop the first one's fields)."""

    def construct_mapping(self, node, deep=False):
        from collections.abc import Hashable
        seen = {}
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":  # `<<: *anchor`: SafeLoader merges it, keys may repeat
                continue
            key = self.construct_object(key_node, deep=True)
            if not isinstance(key, Hashable):  # SafeLoader says "found unhashable key" itself
                continue
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {key!r} (first on line {seen[key] + 1}): give it once, merging the "
                    "two", key_node.start_mark)
            seen[key] = key_node.start_mark.line
        return super().construct_mapping(node, deep=deep)


def read_yaml_mapping(path: Path, what: str = "config file", example: str = "configs/paper.yaml",
                      top: str = "sections") -> dict[str, Any]:
    """A YAML file whose top level is a mapping; ConfigError for a missing file, bad syntax or another shape."""
    if not path.is_file():
        found = "is a folder, not a file" if path.is_dir() else "not found"
        raise ConfigError(f"{what} {found}: {path} (give an existing YAML file, e.g. {example})")
    try:
        data = yaml.load(path.read_text(), Loader=_UniqueKeyLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        raise ConfigError(f"YAML syntax error in {path}: {exc}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: the top level must be a mapping of {top}, got {type(data).__name__}")
    return data


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _resolve(path: Path, seen: tuple[Path, ...] = ()) -> dict[str, Any]:
    path = path.resolve()
    if path in seen:
        raise ConfigError(f"config extends itself in a cycle: {' -> '.join(map(str, seen + (path,)))}")
    data = read_yaml_mapping(path)
    parent = data.pop("extends", None)
    if seen:  # a parent's name is never inherited: each file names its own results folder
        data.pop("name", None)
    if parent is None:
        return data
    if not isinstance(parent, str):
        raise ConfigError(f"{path}: 'extends' must be a file name, got {parent!r}")
    parent_path = (path.parent / parent)
    if not parent_path.is_file():
        raise ConfigError(f"{path}: extends a missing file {parent_path} (fix the 'extends' path)")
    return _merge(_resolve(parent_path, seen + (path,)), data)


def parse_override(text: str) -> tuple[list[str], Any]:
    """'section.field=value' -> (['section', 'field'], value parsed as YAML)."""
    if "=" not in text:
        raise ConfigError(f"--set {text!r}: expected section.field=value, e.g. --set scene.seed=2")
    key, raw = text.split("=", 1)
    parts = key.strip().split(".")
    if not all(parts):
        raise ConfigError(f"--set {text!r}: empty name in {key!r} (expected section.field=value, e.g. "
                          f"--set scene.seed=2)")
    try:
        value = yaml.load(raw, Loader=_UniqueKeyLoader)  # noqa: S506 - a SafeLoader subclass: a key twice is refused
    except yaml.YAMLError as exc:
        raise ConfigError(f"--set {text!r}: value is not valid YAML: {exc}") from None
    if value == {}:
        raise ConfigError(f"--set {text!r}: an empty mapping sets nothing (give the fields, e.g. "
                          f"--set '{key.strip()}={{field: value}}', or section.field=value)")
    return parts, value


def _leaves(parts: list[str], value: Any) -> list[tuple[list[str], Any]]:
    """An override's single-field assignments: a mapping (``--set 'contact={friction: 0.3}'``) sets each field it
    names, merged into the section as ``extends:`` merges, never replacing the section (whose other fields would
    fall back to the models' defaults)."""
    if not isinstance(value, dict):
        return [(parts, value)]
    return [leaf for k, v in value.items() for leaf in _leaves([*parts, str(k)], v)]


def _apply_override(data: dict, parts: list[str], value: Any) -> None:
    node = data
    for p in parts[:-1]:
        nxt = node.setdefault(p, {})
        if not isinstance(nxt, dict):
            raise ConfigError(f"--set {'.'.join(parts)}: {p!r} is not a section")
        node = nxt
    node[parts[-1]] = value


def format_errors(exc: ValidationError, header: str,
                  unknown_hint: str = "check the spelling; see the models in pipeline/config.py") -> str:
    """One line per bad field: its dotted path, what is wrong and what was given."""
    lines = [header]
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"])  # empty for the cross-checks, whose messages name their fields
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = f"unknown field ({unknown_hint})"
        elif err["type"] == "too_short":
            msg = "must not be empty"
        else:
            if err["type"] == "value_error":  # our validators' own messages, without pydantic's "Value error, "
                msg = msg.removeprefix("Value error, ")
            if "input" in err and err["type"] != "missing" and not isinstance(err["input"], dict):
                msg = f"{msg} (got {err['input']!r})"  # not a whole section or config: the message names the fields
        lines.append(f"  {loc}: {msg}" if loc else f"  {msg}")
    return "\n".join(lines)


def build_config(data: dict[str, Any], source: str = "<dict>") -> PipelineConfig:
    """Validate a merged mapping; ConfigError names every bad field."""
    try:
        return PipelineConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_errors(exc, f"invalid config {source}:")) from None
    except (ValueError, TypeError, OverflowError) as exc:  # raised outside a field, e.g. in a property
        raise ConfigError(f"invalid config {source}: {exc}") from None


def load_config(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> PipelineConfig:
    """Read, extend, override and validate a YAML config. The name defaults to the file stem."""
    path = Path(path)
    data = _resolve(path)
    data.setdefault("name", path.stem)
    given: dict[str, str] = {}
    for text in overrides:
        for parts, value in _leaves(*parse_override(text)):
            key = ".".join(parts)
            if key in given:  # the later would silently win
                raise ConfigError(f"--set {key} is given twice ({given[key]!r} and {text!r}): give it once")
            given[key] = text
            _apply_override(data, parts, value)
    source = f"{path} with {' '.join('--set ' + o for o in overrides)}" if overrides else str(path)
    return build_config(data, source)

