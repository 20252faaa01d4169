"""Scenarios: what a headless run simulates, from a TOML file (schema in README "Scenarios").

`load_scenario("paper")` is the paper's Sec. 5.1 (packaged as `app/scenarios/paper.toml`);
`load_scenario("my.toml")` reads a file. Every error is a `ScenarioError` whose message names the
field (`controller.gains.Lambda`) and what is allowed; nothing is run or written.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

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


class ScenarioError(ValueError):
    """A scenario file or value is invalid; the message names the field."""


# ------------------------------------------------------------------------------- small readers
class _Table:
    """A TOML table being read: every key must be taken; leftovers are unknown keys."""

    def __init__(self, data: Any, path: str):
        if not isinstance(data, dict):
            raise ScenarioError(f"{path or 'scenario'} must be a table, got {type(data).__name__}")
        self.data, self.path, self.taken = data, path, set()

    def _name(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default: Any = None) -> Any:
        self.taken.add(key)
        return self.data.get(key, default)

    def number(
        self, key: str, default: float, lo: float, hi: float, *, open_lo: bool = False
    ) -> float:
        value = self.raw(key, default)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ScenarioError(f"{self._name(key)} must be a number, got {value!r}")
        ok = (lo < value if open_lo else lo <= value) and value <= hi and math.isfinite(value)
        if not ok:
            bracket = "(" if open_lo else "["
            raise ScenarioError(
                f"{self._name(key)} must be in {bracket}{lo:g}, {hi:g}], got {value!r}"
            )
        return float(value)

    def integer(self, key: str, default: int, lo: int, hi: int) -> int:
        value = self.raw(key, default)
        if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
            raise ScenarioError(
                f"{self._name(key)} must be an integer in [{lo}, {hi}], got {value!r}"
            )
        return value

    def choice(self, key: str, default: str, allowed: tuple[str, ...]) -> str:
        value = self.raw(key, default)
        if value not in allowed:
            raise ScenarioError(f"{self._name(key)} must be one of {list(allowed)}, got {value!r}")
        return value

    def vector(self, key: str, default=None, *, length: int = 5, rows: bool = False):
        """A list of `length` numbers, or (rows=True) a list of such lists."""
        value = self.raw(key, default)
        if value is None:
            return None
        name = self._name(key)
        try:
            array = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise ScenarioError(f"{name} must be numbers, got {value!r}") from None
        if rows and array.ndim == 1:
            array = array[None, :]
        want = 2 if rows else 1
        if array.ndim != want or array.shape[-1] != length:
            shape = f"a list of lists of {length} numbers" if rows else f"{length} numbers"
            raise ScenarioError(f"{name} must be {shape} (q1 order), got shape {array.shape}")
        if not np.all(np.isfinite(array)):
            raise ScenarioError(f"{name} must be finite, got {value!r}")
        return array

    def table(self, key: str) -> _Table:
        return _Table(self.raw(key, {}), self._name(key))

    def done(self) -> None:
        unknown = sorted(set(self.data) - self.taken)
        if unknown:
            raise ScenarioError(
                f"{self._name(unknown[0])}: unknown key (allowed here: {sorted(self.taken)})"
            )


# ------------------------------------------------------------------------------------ scenario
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
    ) -> Scenario:
        """The command line's --controller, --disturbance on|off, --rate, --substeps."""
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


def _gains(table: _Table) -> Gains:
    value = table.raw("gains", "sim-tuned")
    path = table._name("gains")
    try:
        if isinstance(value, str):
            return preset(value)
        gains_table = _Table(value, path)
        base = preset(gains_table.raw("preset", "sim-tuned"))
        overrides = {}
        for key in ("alpha", "delta", "mu", "K1"):
            if gains_table.has(key):
                overrides[key] = gains_table.number(key, 0.0, 0.0, 1e6, open_lo=True)
        for key in ("Lambda", "P", "K_d"):
            if gains_table.has(key):
                overrides[key] = gains_table.vector(key)
        gains_table.done()
        return base.replace(**overrides)
    except ControllerError as error:
        raise ScenarioError(f"{path}: {error}") from None


def _reference(table: _Table):
    kind = table.choice("kind", "paper", ("paper", "sinusoids"))
    if kind == "paper":
        table.done()
        return PaperReference(), 2.0 * np.pi
    try:
        reference = SinusoidReference(
            amplitude_rad=table.vector("amplitude_rad", rows=True),
            omega_radps=table.vector("omega_radps", rows=True),
            phase_rad=table.vector("phase_rad", rows=True),
            offset_rad=table.vector("offset_rad"),
        )
    except ControllerError as error:
        raise ScenarioError(f"reference.{error}") from None
    period = table.raw("period_s", None)
    table.done()
    if period is not None and not (isinstance(period, int | float) and period > 0):
        raise ScenarioError(f"reference.period_s must be > 0, got {period!r}")
    return reference, (float(period) if period is not None else None)


def _disturbance(table: _Table):
    kind = table.choice("kind", "paper", ("paper", "none", "sinusoids", "steps"))
    try:
        if kind == "paper":
            model = PaperDisturbance()
        elif kind == "none":
            model = NoDisturbance()
        elif kind == "sinusoids":
            model = SinusoidDisturbance(
                amplitude_Nm=table.vector("amplitude_Nm", rows=True),
                omega_radps=table.vector("omega_radps", rows=True),
                phase_rad=table.vector("phase_rad", rows=True),
            )
        else:
            times = table.raw("times_s")
            if not isinstance(times, list):
                raise ScenarioError(f"disturbance.times_s must be a list of times, got {times!r}")
            model = StepDisturbance(times_s=times, values_Nm=table.vector("values_Nm", rows=True))
    except (ValueError, TypeError) as error:
        if isinstance(error, ScenarioError):
            raise
        raise ScenarioError(f"disturbance.{error}") from None
    table.done()
    return model, kind


def _friction(table: _Table):
    kind = table.choice("kind", "paper", ("paper", "none", "coulomb-viscous"))
    model = None
    if kind == "none":
        model = NoFriction()
    elif kind == "coulomb-viscous":
        defaults = CoulombViscousFriction()
        try:
            model = CoulombViscousFriction(
                coulomb_Nm=table.vector("coulomb_Nm", defaults.coulomb_Nm),
                viscous_Nms=table.vector("viscous_Nms", defaults.viscous_Nms),
                smoothing_radps=table.number(
                    "smoothing_radps", defaults.smoothing_radps, 1e-4, 10.0
                ),
            )
        except ValueError as error:
            if isinstance(error, ScenarioError):
                raise
            raise ScenarioError(f"friction.{error}") from None
    table.done()
    return kind, model


def parse_scenario(data: dict, *, name: str, source: str = "") -> Scenario:
    top = _Table(data, "")
    scenario_name = top.raw("name", name)
    if not isinstance(scenario_name, str):
        raise ScenarioError(f"name must be a string, got {scenario_name!r}")
    duration = top.number("duration_s", 20.0, 0.0, 3600.0, open_lo=True)
    rate = top.number("rate_hz", 1000.0, 10.0, 100_000.0)
    transient = top.number("transient_s", 5.0, 0.0, 3600.0)
    if transient >= duration:
        raise ScenarioError(f"transient_s must be < duration_s = {duration:g}, got {transient:g}")
    seed = top.integer("seed", 0, 0, 2**32 - 1)
    substeps = top.integer("plant_substeps", 2, 1, 64)
    bound = top.number("divergence_bound_rad", 5.0, 0.0, 1e3, open_lo=True)

    ctl = top.table("controller")
    kind = ctl.choice("kind", "arc", ("arc", "baseline"))
    gains = _gains(ctl)
    discretisation = ctl.choice("discretisation", "gain-limited", DISCRETISATIONS)
    ctl.done()

    net = top.table("network")
    network = NetworkConfig(
        n_hidden=net.integer("n_hidden", NetworkConfig.n_hidden, 1, 5000),
        width_factor=net.number(
            "width_factor", NetworkConfig.width_factor, 0.0, 100.0, open_lo=True
        ),
        inputs=net.choice("inputs", "reference", ("reference", "paper", "paper-sigmoid")),
    )
    net.done()

    reference, period = _reference(top.table("reference"))
    disturbance, disturbance_kind = _disturbance(top.table("disturbance"))
    friction_kind, friction = _friction(top.table("friction"))

    initial = top.table("initial")
    base_pose = initial.vector("base_pose", length=3)
    q1 = initial.vector("q1")
    dq1 = initial.vector("dq1")
    initial.done()

    unc = top.table("uncertainty")
    payload = unc.number("payload_kg", 0.0, 0.0, 20.0)
    scale = unc.number("mass_scale", 1.0, 0.0, 10.0, open_lo=True)
    raw_changes = unc.raw("changes", [])
    if not isinstance(raw_changes, list):
        raise ScenarioError("uncertainty.changes must be a list of [[uncertainty.changes]] tables")
    changes = []
    for i, raw in enumerate(raw_changes):
        change = _Table(raw, f"uncertainty.changes[{i}]")
        changes.append(
            UncertaintyChange(
                time_s=change.number("time_s", 0.0, 0.0, duration),
                payload_kg=change.number("payload_kg", payload, 0.0, 20.0),
                mass_scale=change.number("mass_scale", scale, 0.0, 10.0, open_lo=True),
            )
        )
        change.done()
    unc.done()

    noise_table = top.table("noise")
    noise = (
        noise_table.number("q_rad", 0.0, 0.0, 1.0),
        noise_table.number("dq_radps", 0.0, 0.0, 10.0),
    )
    noise_table.done()
    top.done()
    return Scenario(
        name=scenario_name,
        duration_s=duration,
        rate_hz=rate,
        transient_s=transient,
        seed=seed,
        plant_substeps=substeps,
        controller=kind,
        gains=gains,
        discretisation=discretisation,
        network=network,
        reference=reference,
        reference_period_s=period,
        disturbance=disturbance,
        disturbance_kind=disturbance_kind,
        friction_kind=friction_kind,
        friction=friction,
        initial_base_pose=base_pose,
        initial_q1=q1,
        initial_dq1=dq1,
        payload_kg=payload,
        mass_scale=scale,
        changes=tuple(sorted(changes, key=lambda c: c.time_s)),
        noise=noise,
        divergence_bound_rad=bound,
        source=source,
    )


def packaged_scenario_path(name: str) -> Path:
    return Path(str(resources.files("app") / "scenarios" / f"{name}.toml"))


def load_scenario(name_or_path: str) -> Scenario:
    """A packaged scenario by name ("paper") or a TOML file."""
    path = Path(name_or_path)
    if not name_or_path.endswith(".toml"):
        packaged = packaged_scenario_path(name_or_path)
        if not packaged.exists():
            raise ScenarioError(f"unknown scenario {name_or_path!r}: give 'paper' or a .toml file")
        path = packaged
    try:
        text = path.read_text()
    except OSError as error:
        raise ScenarioError(f"cannot read scenario {path}: {error.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ScenarioError(f"{path}: not valid TOML: {error}") from None
    return parse_scenario(data, name=path.stem, source=str(path))
