"""Scenarios: what a headless run simulates, from a TOML file (README "File formats").

`load_scenario("paper")` is the paper's Sec. 5.1 (packaged as `app/scenarios/paper.toml`);
`load_scenario("my.toml")` reads a file. The format is `ScenarioFile` (`ductbot schema
scenario`). Every error is a `ScenarioError` whose message names the field
(`controller.gains.Lambda`), what is allowed and the value received; nothing is run or written.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BeforeValidator, Discriminator, Field, Tag, ValidationError

from bridge.disturbance import (
    NoDisturbance,
    PaperDisturbance,
    SinusoidDisturbance,
    StepDisturbance,
)
from bridge.friction import CoulombViscousFriction, NoFriction, PaperFriction
from controller.exceptions import ControllerError
from controller.gains import Gains, preset
from controller.law import DISCRETISATIONS
from controller.reference import PaperReference, SinusoidReference
from robot_description import DuctRobot
from robot_description.schema import (
    COORDINATE_LIMIT,
    FileContentError,
    FileModel,
    Name,
    numbers,
    out_of_range,
    read_bytes,
    refusal,
    refused_whole,
    toml_document,
)


class ScenarioError(ValueError):
    """A scenario file or value is invalid; the message names the field."""


# ------------------------------------------------------------------------------ scenario
@dataclass(frozen=True)
class UncertaintyChange:
    time_s: float
    payload_kg: float
    mass_scale: float


@dataclass(frozen=True)
class NetworkConfig:
    n_hidden: int = 32
    width_factor: float = 2.0
    inputs: str = "reference"  # reference | paper | paper-sigmoid


@dataclass(frozen=True)
class Scenario:
    """Everything a headless run needs. Build with `load_scenario`."""

    name: str
    duration_s: float
    rate_hz: float
    transient_s: float
    seed: int
    plant_substeps: int
    controller: str  # arc | baseline
    gains: Gains
    discretisation: str
    network: NetworkConfig
    reference: Any
    reference_period_s: float | None
    disturbance: Any
    disturbance_kind: str
    friction_kind: str
    friction: Any  # a friction model, or None for "paper" (needs the plant's robot)
    initial_base_pose: np.ndarray | None
    initial_q1: np.ndarray | None
    initial_dq1: np.ndarray | None
    payload_kg: float
    mass_scale: float
    changes: tuple[UncertaintyChange, ...] = ()
    noise: tuple[float, float] = (0.0, 0.0)
    divergence_bound_rad: float = 5.0
    command_delay_periods: int = 0  # each torque acts this many periods late (bridge.command_delay)
    predict_delay: bool = True  # ...and the law runs on the state predicted for then
    source: str = field(default="", compare=False)

    def friction_model(self, robot: DuctRobot):
        return PaperFriction.from_robot(robot) if self.friction_kind == "paper" else self.friction

    def with_overrides(
        self,
        *,
        controller: str | None = None,
        disturbance: str | None = None,
        rate_hz: float | None = None,
        plant_substeps: int | None = None,
        command_delay_periods: int | None = None,
        predict_delay: bool | None = None,
    ) -> Scenario:
        """The command line's --controller, --disturbance on|off, --rate, --substeps,
        --command-delay, --no-delay-prediction; a value outside the scenario file's ranges is a
        ScenarioError naming the option ("--rate must be in [10, 100000] Hz, got nan (not
        finite)")."""
        _check_option("--rate", "rate_hz", rate_hz)
        _check_option("--substeps", "plant_substeps", plant_substeps)
        _check_option("--command-delay", "plant_command_delay_periods", command_delay_periods)
        changes: dict[str, Any] = {}
        if controller is not None:
            changes["controller"] = controller
        if disturbance == "off":
            changes["disturbance"], changes["disturbance_kind"] = NoDisturbance(), "none"
        elif disturbance == "on" and self.disturbance_kind == "none":
            changes["disturbance"], changes["disturbance_kind"] = PaperDisturbance(), "paper"
        if rate_hz is not None:
            changes["rate_hz"] = rate_hz
        if plant_substeps is not None:
            changes["plant_substeps"] = plant_substeps
        if command_delay_periods is not None:
            changes["command_delay_periods"] = command_delay_periods
        if predict_delay is not None:
            changes["predict_delay"] = bool(predict_delay)
        return dataclasses.replace(self, **changes)

    def with_path(self, path, *, settle_s: float = 1.0) -> Scenario:
        """Run a planned path (`controller.planning.PlannedPath`) instead of the scenario's
        reference: from the path's start, at rest, for its duration plus `settle_s`; errors
        counted after the first second."""
        sketch = path.sketch
        return dataclasses.replace(
            self,
            name=sketch.name,
            reference=path,
            reference_period_s=None,
            duration_s=float(path.duration_s + settle_s),
            transient_s=1.0,
            initial_base_pose=sketch.start_pose.copy(),
            initial_q1=sketch.start_q1.copy(),
            initial_dq1=np.zeros(5),
        )


# ------------------------------------------------------------------------------ the TOML format
Vector5 = numbers(5)  # q1 order (θL, θR, θ1, θ2, θ3)
Terms5 = Annotated[
    Vector5 | list[Vector5],
    refused_whole("must be 5 numbers or a list of lists of 5 numbers (q1 order)"),
]  # one sinusoid term, or one per row
PositiveGain = Annotated[float, Field(gt=0, le=1e6)]


class GainsTable(FileModel):
    """[controller.gains]: a preset ("paper-sim", "paper-exp", "sim-tuned") and the gains that
    replace its own (`controller.gains.Gains`: alpha [1/s], delta, mu, K1, and the diagonals of
    Lambda [N·m·s/rad], P [N·m/rad] and K_d [N·m], 5 numbers each)."""

    preset: str = "sim-tuned"
    alpha: PositiveGain | None = None
    delta: PositiveGain | None = None
    mu: PositiveGain | None = None
    K1: PositiveGain | None = None
    Lambda: Vector5 | None = None
    P: Vector5 | None = None
    K_d: Vector5 | None = None


def _preset_name_or_table(value: Any) -> str:
    return "preset" if isinstance(value, str) else "GainsTable"


class ControllerTable(FileModel):
    """[controller]: the law ("arc" or the "baseline"), its gains (a preset's name or a
    [controller.gains] table) and how it is sampled."""

    kind: Literal["arc", "baseline"] = "arc"
    gains: Annotated[
        Annotated[str, Tag("preset")] | Annotated[GainsTable, Tag("GainsTable")],
        Discriminator(_preset_name_or_table),
    ] = "sim-tuned"
    discretisation: Literal[DISCRETISATIONS] = "gain-limited"
    # with a command delay, the law runs on the state predicted for when its torque acts
    # (`bridge.delay_prediction`, as the agent does); false: on the state measured
    predict_delay: bool = True


class NetworkTable(FileModel):
    """[network]: the RBF network's n_hidden neurons, their width_factor, and its inputs."""

    n_hidden: Annotated[int, Field(ge=1, le=5000)] = NetworkConfig.n_hidden
    width_factor: Annotated[float, Field(gt=0, le=100)] = NetworkConfig.width_factor
    inputs: Literal["reference", "paper", "paper-sigmoid"] = NetworkConfig.inputs


def _kind_paper_unless_given(value: Any) -> Any:
    if isinstance(value, dict) and "kind" not in value:
        return {"kind": "paper", **value}
    return value


def _by_kind(tables: Any) -> Any:
    """One of the `tables` (a union), chosen by its `kind` key: "paper" when there is none."""
    return Annotated[tables, Field(discriminator="kind"), BeforeValidator(_kind_paper_unless_given)]


class PaperReferenceTable(FileModel):
    """[reference] kind = "paper": the paper's q1d(t), Sec. 5.1."""

    kind: Literal["paper"] = "paper"


class SinusoidReferenceTable(FileModel):
    """[reference] kind = "sinusoids": q1d = offset_rad + Σ amplitude_rad sin(omega_radps t +
    phase_rad) [rad, rad/s], one term per row; the network's centres are placed over
    period_s [s]."""

    kind: Literal["sinusoids"]
    amplitude_rad: Terms5
    omega_radps: Terms5
    phase_rad: Terms5 | None = None
    offset_rad: Vector5 | None = None
    period_s: Annotated[float, Field(gt=0)] | None = None


class PaperOrNoneTable(FileModel):
    """[disturbance] or [friction] kind = "paper" (the paper's d(t), F(q̇) as printed) or
    "none"."""

    kind: Literal["paper", "none"] = "paper"


class SinusoidDisturbanceTable(FileModel):
    """[disturbance] kind = "sinusoids": d = Σ amplitude_Nm sin(omega_radps t + phase_rad)
    [N·m, rad/s, rad], one term per row."""

    kind: Literal["sinusoids"]
    amplitude_Nm: Terms5
    omega_radps: Terms5
    phase_rad: Terms5 | None = None


class StepDisturbanceTable(FileModel):
    """[disturbance] kind = "steps": at each of times_s [s] the row of values_Nm [N·m] is
    added."""

    kind: Literal["steps"]
    times_s: list[Annotated[float, Field(ge=0)]]
    values_Nm: Terms5


class CoulombViscousFrictionTable(FileModel):
    """[friction] kind = "coulomb-viscous": coulomb_Nm [N·m] smoothed over ±smoothing_radps
    [rad/s] and viscous_Nms [N·m·s/rad] per joint (defaults: `CoulombViscousFriction`'s)."""

    kind: Literal["coulomb-viscous"]
    coulomb_Nm: Vector5 | None = None
    viscous_Nms: Vector5 | None = None
    smoothing_radps: Annotated[float, Field(ge=1e-4, le=10)] = (
        CoulombViscousFriction.smoothing_radps
    )


INITIAL_RATE_LIMIT_RADPS = 1000.0
"""The largest |dq1| [rad/s] a scenario may start with: 50 to 200 times the URDF's velocity
limits (5–20 rad/s). At 1e4 rad/s the plant's first period already fails (a singular mass
matrix): no start a run can be measured from."""


class InitialTable(FileModel):
    """[initial]: the platform's base_pose (x, y, θ) [m, m, rad], q1 [rad] and dq1 [rad/s];
    by default at rest at q1 = q1d(0) at the origin. Positions and angles within
    ±COORDINATE_LIMIT, rates within ±INITIAL_RATE_LIMIT_RADPS: a start 1e308 m away is no
    start a run can measure errors from."""

    base_pose: numbers(3, limit=COORDINATE_LIMIT) | None = None
    q1: numbers(5, limit=COORDINATE_LIMIT) | None = None
    dq1: numbers(5, limit=INITIAL_RATE_LIMIT_RADPS) | None = None


class UncertaintyChangeTable(FileModel):
    """[[uncertainty.changes]]: from time_s [s] (within the run) on, payload_kg [kg] at the
    brush and mass_scale (default: the [uncertainty] table's)."""

    time_s: Annotated[float, Field(ge=0)] = 0.0
    payload_kg: Annotated[float, Field(ge=0, le=20)] | None = None
    mass_scale: Annotated[float, Field(gt=0, le=10)] | None = None


class UncertaintyTable(FileModel):
    """[uncertainty]: payload_kg [kg] at the brush and mass_scale of the plant against the
    model the controller knows, and when they change."""

    payload_kg: Annotated[float, Field(ge=0, le=20)] = 0.0
    mass_scale: Annotated[float, Field(gt=0, le=10)] = 1.0
    changes: list[UncertaintyChangeTable] = Field([])


class NoiseTable(FileModel):
    """[noise]: standard deviations of the measurement noise on q [rad] and q̇ [rad/s]."""

    q_rad: Annotated[float, Field(ge=0, le=1)] = 0.0
    dq_radps: Annotated[float, Field(ge=0, le=10)] = 0.0


class ScenarioFile(FileModel):
    """A scenario file (README "File formats"); every key is optional, the defaults are the
    paper's Sec. 5.1. name (default: the file's stem), duration_s [s], the control rate_hz
    [Hz], transient_s [s] (errors "after transient" count from here, before duration_s), the
    noise seed, plant_substeps (RK4 steps per control period), plant_command_delay_periods
    (each torque acts this many periods after it was commanded: the in-process baseline of a
    loop behind a link, `bridge.command_delay`) and divergence_bound_rad [rad] (a tracking
    error beyond it ends the run as diverged)."""

    name: Name | None = None
    duration_s: Annotated[float, Field(gt=0, le=3600)] = 20.0
    rate_hz: Annotated[float, Field(ge=10, le=100_000)] = 1000.0
    transient_s: Annotated[float, Field(ge=0, le=3600)] = 5.0
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] = 0
    plant_substeps: Annotated[int, Field(ge=1, le=64)] = 2
    plant_command_delay_periods: Annotated[int, Field(ge=0, le=50)] = 0
    divergence_bound_rad: Annotated[float, Field(gt=0, le=1000)] = 5.0
    controller: ControllerTable = ControllerTable()
    network: NetworkTable = NetworkTable()
    reference: _by_kind(PaperReferenceTable | SinusoidReferenceTable) = PaperReferenceTable()
    disturbance: _by_kind(PaperOrNoneTable | SinusoidDisturbanceTable | StepDisturbanceTable) = (
        PaperOrNoneTable()
    )
    friction: _by_kind(PaperOrNoneTable | CoulombViscousFrictionTable) = PaperOrNoneTable()
    initial: InitialTable = InitialTable()
    uncertainty: UncertaintyTable = UncertaintyTable()
    noise: NoiseTable = NoiseTable()


def _check_option(option: str, key: str, value: Any) -> None:
    """A command-line value for a scenario file's `key` within the file's range for it (one
    declaration of the range: `ScenarioFile`), else a ScenarioError naming the option."""
    if value is None:
        return
    try:
        ScenarioFile.model_validate({key: value})
    except ValidationError as error:
        why = refusal(error, ScenarioFile, {key: value})
        raise ScenarioError(f"{option} {why.reason}") from None


# ------------------------------------------------------------------------------ reading
def _rows(terms) -> np.ndarray | None:
    """Sinusoid terms or steps as a (K, 5) array."""
    return None if terms is None else np.atleast_2d(np.asarray(terms, dtype=float))


def _vector(values) -> np.ndarray | None:
    return None if values is None else np.asarray(values, dtype=float)


def _given(table: FileModel, *, exclude: set[str]) -> dict[str, Any]:
    """The values a table gives (vectors as arrays), for the keyword arguments of a model."""
    values = table.model_dump(exclude=exclude, exclude_none=True)
    return {
        key: _vector(value) if isinstance(value, list) else value for key, value in values.items()
    }


def _refused_in(table: str, error: Exception) -> ScenarioError:
    """A model's refusal ("Lambda must be …") in the file's style, under its table:
    "controller.gains.Lambda: must be …" (any other message after "controller.gains: ")."""
    name, predicate, reason = str(error).partition(" must be ")
    if predicate and name.replace(".", "").replace("_", "").isalnum():
        return ScenarioError(f"{table}.{name}: must be {reason}")
    return ScenarioError(f"{table}: {error}")


def _gains(gains: str | GainsTable) -> Gains:
    try:
        if isinstance(gains, str):
            return preset(gains)
        return preset(gains.preset).replace(**_given(gains, exclude={"preset"}))
    except ControllerError as error:
        raise _refused_in("controller.gains", error) from None


def _reference(table):
    if isinstance(table, PaperReferenceTable):
        return PaperReference(), 2.0 * np.pi
    try:
        reference = SinusoidReference(
            amplitude_rad=_rows(table.amplitude_rad),
            omega_radps=_rows(table.omega_radps),
            phase_rad=_rows(table.phase_rad),
            offset_rad=_vector(table.offset_rad),
        )
    except ControllerError as error:
        raise _refused_in("reference", error) from None
    return reference, table.period_s


def _disturbance(table):
    try:
        if isinstance(table, SinusoidDisturbanceTable):
            return SinusoidDisturbance(
                amplitude_Nm=_rows(table.amplitude_Nm),
                omega_radps=_rows(table.omega_radps),
                phase_rad=_rows(table.phase_rad),
            )
        if isinstance(table, StepDisturbanceTable):
            return StepDisturbance(times_s=table.times_s, values_Nm=_rows(table.values_Nm))
    except (ValueError, TypeError) as error:
        raise _refused_in("disturbance", error) from None
    return NoDisturbance() if table.kind == "none" else PaperDisturbance()


def _friction(table):
    if table.kind == "none":
        return NoFriction()
    if table.kind == "paper":
        return None  # built from the plant's robot: Scenario.friction_model
    try:
        return CoulombViscousFriction(**_given(table, exclude={"kind"}))
    except ValueError as error:
        raise _refused_in("friction", error) from None


def parse_scenario(data: dict, *, name: str, source: str = "") -> Scenario:
    """A `Scenario` from a scenario file's content (`ScenarioFile`); a ScenarioError names the
    field."""
    try:
        file = ScenarioFile.model_validate(data)
    except ValidationError as error:
        raise ScenarioError(str(refusal(error, ScenarioFile, data, mapping="a table"))) from None
    duration = file.duration_s
    if file.transient_s >= duration:
        raise ScenarioError(
            f"transient_s: must be < duration_s = {duration:g}, got {file.transient_s:g}"
        )
    uncertainty = file.uncertainty
    changes = []
    for i, change in enumerate(uncertainty.changes):
        if change.time_s > duration:
            why = out_of_range(f"uncertainty.changes[{i}].time_s", change.time_s, 0, duration)
            raise ScenarioError(str(why))
        changes.append(
            UncertaintyChange(
                time_s=change.time_s,
                payload_kg=(
                    uncertainty.payload_kg if change.payload_kg is None else change.payload_kg
                ),
                mass_scale=(
                    uncertainty.mass_scale if change.mass_scale is None else change.mass_scale
                ),
            )
        )
    reference, period = _reference(file.reference)
    network = file.network
    return Scenario(
        name=name if file.name is None else file.name,
        duration_s=duration,
        rate_hz=file.rate_hz,
        transient_s=file.transient_s,
        seed=file.seed,
        plant_substeps=file.plant_substeps,
        command_delay_periods=file.plant_command_delay_periods,
        predict_delay=file.controller.predict_delay,
        controller=file.controller.kind,
        gains=_gains(file.controller.gains),
        discretisation=file.controller.discretisation,
        network=NetworkConfig(network.n_hidden, network.width_factor, network.inputs),
        reference=reference,
        reference_period_s=period,
        disturbance=_disturbance(file.disturbance),
        disturbance_kind=file.disturbance.kind,
        friction_kind=file.friction.kind,
        friction=_friction(file.friction),
        initial_base_pose=_vector(file.initial.base_pose),
        initial_q1=_vector(file.initial.q1),
        initial_dq1=_vector(file.initial.dq1),
        payload_kg=uncertainty.payload_kg,
        mass_scale=uncertainty.mass_scale,
        changes=tuple(sorted(changes, key=lambda c: c.time_s)),
        noise=(file.noise.q_rad, file.noise.dq_radps),
        divergence_bound_rad=file.divergence_bound_rad,
        source=source,
    )


def packaged_scenario_path(name: str) -> Path:
    return Path(str(resources.files("app") / "scenarios" / f"{name}.toml"))


def load_scenario(name_or_path: str) -> Scenario:
    """A packaged scenario by name ("paper") or a TOML file; a ScenarioError names the field, or
    says why the file is no scenario (unreadable, larger than 16 MB, not UTF-8 TOML)."""
    path = Path(name_or_path)
    if not name_or_path.endswith(".toml"):
        packaged = packaged_scenario_path(name_or_path)
        if not packaged.exists():
            raise ScenarioError(f"unknown scenario {name_or_path!r}: give 'paper' or a .toml file")
        path = packaged
    try:
        raw = read_bytes(path)
    except OSError as error:
        raise ScenarioError(f"cannot read scenario {path}: {error.strerror}") from None
    except FileContentError as error:
        raise ScenarioError(f"{path}: {error}") from None
    return scenario_from_bytes(raw, name=path.stem, source=str(path))


def scenario_from_bytes(raw: bytes, *, name: str, source: str = "") -> Scenario:
    """The scenario a TOML file's bytes hold (`load_scenario` without the reading); every
    refusal is a one-line ScenarioError "SOURCE: field: why" (or "SOURCE: not a TOML file: …"
    if they are not UTF-8 TOML)."""
    try:
        return parse_scenario(toml_document(raw), name=name, source=source)
    except (FileContentError, ScenarioError) as error:
        raise ScenarioError(f"{source or name}: {error}") from None
