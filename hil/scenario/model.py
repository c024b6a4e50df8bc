"""The scenario schema: frozen dataclasses that a TOML file is validated against.

Component tables (``[plant]``, ``[controller]``, ``[devices.NAME]``, ...) hold a ``type`` (a
registry name) plus that component's own parameters, which are checked against the
component's ``Params`` dataclass by the loader.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

from hil.clock import MAX_DURATION_S
from hil.errors import ParamError


@dataclass(frozen=True)
class ComponentSpec:
    """A registry ``type`` and its validated parameters (a ``Params`` instance).

    ``inputs`` (the table's ``inputs = {port = "name.output"}``) connects inputs the component
    declares to outputs of other components, by their scenario names.
    """

    type: str
    params: Any
    key: str  # where it was declared, e.g. "devices.fbg"
    inputs: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class Disturbance:
    """An event on the time line: ``kind`` between ``start_s`` and ``end_s`` with parameters.

    The components that model a kind read their own parameters from ``params``.
    """

    kind: str
    """What happens (payload, external_force, occlusion, ...): a kind one of the scenario's
    components handles."""
    start_s: float = 0.0
    """Simulated time the disturbance starts (s)."""
    end_s: float = float("inf")
    """Simulated time it ends (s); inf = never."""
    params: dict[str, Any] = field(default_factory=dict)
    """Every other key of the ``[[disturbances]]`` table, read by the component that models it."""


#: Size of a built-in path when ``reference.size_mm`` is not given (mm).
BUILTIN_SIZE_MM = 10.0


@dataclass(frozen=True)
class ReferenceSpec:
    """The reference: a built-in path name or a CSV file, placed and timed.

    ``mode = "moving"`` moves the target along the path at constant speed, one cycle per
    ``period_s`` (the tracking tasks of §3.3, §6.6.3); ``"waypoints"`` visits the points one by
    one and holds each for ``dwell_s`` (point-to-point tasks of §4.3.3.1, §5.7.5).

    A CSV path has 3 columns (x, y, z in mm, in the robot base frame) or 2 (the two in-plane
    coordinates of ``plane``); a first row of names (``x_mm,y_mm,z_mm`` or ``x,y,z``, any order)
    says which column is which. Its points are scaled about the file's origin, then offset.
    """

    path: str = "square"
    """A built-in shape (square, circle, infinity, pentagram) or a .csv file of points; a
    relative file name resolves from the scenario file's folder (from ``--set``: from the
    current directory)."""
    size_mm: float | None = None
    """Size of the path (mm): a built-in's side or diameter (default 10); a CSV is rescaled so
    that its largest extent is size_mm (default: the file's own size)."""
    scale: float = 1.0
    """Factor multiplying the path after size_mm (1 = as is)."""
    plane: Literal["xy", "xz", "yz"] = "xz"
    """Plane a built-in (or a 2-column CSV) is drawn in, in the robot base frame."""
    offset_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Translation added to every point (mm); a built-in starts here."""
    points: int = 400
    """Number of points a built-in is sampled with."""
    mode: Literal["moving", "waypoints"] = "moving"
    """moving: constant speed along the path; waypoints: hold each point for dwell_s."""
    period_s: float = 40.0
    """Time of one cycle along the path, mode moving (s)."""
    dwell_s: float = 5.0
    """Time the target holds each point, mode waypoints (s)."""
    cycles: int = 1
    """Number of times the path is followed."""
    approach_s: float = 0.0
    """Mode moving: cycle 1 lasts this much longer (s), for the approach onto the path. The
    target walks from t = 0 as always; cycles are counted from approach_s on, so each later
    cycle is one full lap starting approach_s into the path, and the walk ends after
    approach_s + cycles x period_s (§6.6.4: cycle 1 = 1500 path steps + 200 more)."""
    rate_hz: float = 20.0
    """Rate the target is published at (Hz); each new target triggers a control step."""

    def __post_init__(self) -> None:
        if self.size_mm is None and not self.path.endswith(".csv"):
            object.__setattr__(self, "size_mm", BUILTIN_SIZE_MM)
        for name in ("size_mm", "scale", "period_s", "dwell_s", "rate_hz"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                raise ParamError(name, "a number > 0", value)
        if self.points < 2:
            raise ParamError("points", "an integer >= 2", self.points)
        if self.cycles < 1:
            raise ParamError("cycles", "an integer >= 1", self.cycles)
        if not (self.approach_s >= 0 and math.isfinite(self.approach_s)):
            raise ParamError("approach_s", "a time >= 0 s", self.approach_s)


@dataclass(frozen=True)
class MetricsSpec:
    """Which metrics to report. Tracking error and path deviation follow §6.6.3."""

    tracking_error: bool = True
    """Report the distance of the tip to the current target (mean, RMS, max; mm)."""
    path_deviation: bool = True
    """Report the distance of the tip to the nearest point of the path (mm)."""
    per_cycle: bool = True
    """Also report each path cycle on its own (keys ``cycleN.*``)."""
    start_s: float = 0.0
    """Rows before this simulated time are not scored (s): the approach onto the path."""
    reach_tolerance_mm: float = 0.0
    """> 0: also report when and how often the tip came this close to its target (mm)."""
    truth_rate_hz: float = 100.0
    """Rate at which ground truth is sampled to score estimators at their sample times (Hz);
    only in scenarios with estimators or fusers."""

    def __post_init__(self) -> None:
        if not (self.truth_rate_hz > 0 and math.isfinite(self.truth_rate_hz)):
            raise ParamError("truth_rate_hz", "a rate > 0 Hz", self.truth_rate_hz)
        if self.start_s < 0:
            raise ParamError("start_s", "a time >= 0 s", self.start_s)
        if self.reach_tolerance_mm < 0:
            raise ParamError("reach_tolerance_mm", "a distance >= 0 mm", self.reach_tolerance_mm)


@dataclass(frozen=True)
class OutputsSpec:
    """Files to write (paths relative to the working directory)."""

    json: str = ""
    """Metrics JSON file ("" = none; ``--json`` overrides)."""
    trace: str = ""
    """Per-control-step trace, .csv or .parquet ("" = none; ``--trace`` overrides)."""
    plot: str = ""
    """PNG of path vs tip, tracking error and actuators ("" = none; ``--plot`` overrides)."""


@dataclass(frozen=True, kw_only=True)
class ScenarioHeader:
    """The plain top-level keys (schema for the part that is not a component table)."""

    name: str
    """Scenario name, written to the JSON."""
    duration_s: float
    """Simulated time to run (s)."""
    description: str = ""
    """One line on what the scenario shows (``hil list scenarios``)."""
    seed: int = 0
    """Seed of every random generator (noise, faults); same seed = same bytes."""
    physics_rate_hz: float = 1000.0
    """Rate the plant's physics is stepped at (Hz)."""
    actuation_delay_s: float = -1.0
    """Delay of the controller's command reaching the plant (s); -1 = one physics step."""
    feedback: str = "ground_truth"
    """What the controller sees: "ground_truth", or an output of an estimator / fuser / device
    by scenario name ("fusion.pose") or node path ("NODE.PORT"); its type must be a TipPose."""
    plant_stepping: Literal["lazy", "eager"] = "lazy"
    """"lazy": physics steps run when the plant is read or a set-point arrives (fast);
    "eager": every physics period, as a fixed-step simulator does (same physics, for checking)."""

    def __post_init__(self) -> None:
        if not 0 < self.duration_s <= MAX_DURATION_S:
            raise ParamError("duration_s", f"a duration > 0 s and <= {MAX_DURATION_S:g} s",
                             self.duration_s)
        if not self.physics_rate_hz > 0:
            raise ParamError("physics_rate_hz", "a rate > 0 Hz", self.physics_rate_hz)
        if self.seed < 0:
            raise ParamError("seed", "an integer >= 0 (random generators take no negative "
                             "seeds)", self.seed)
        if self.actuation_delay_s < 0 and self.actuation_delay_s != -1.0:
            raise ParamError("actuation_delay_s", "a delay >= 0 s, or -1 (one physics step)",
                             self.actuation_delay_s)


@dataclass(frozen=True, kw_only=True)
class Scenario(ScenarioHeader):
    """A validated scenario: the header keys plus its component tables."""

    plant: ComponentSpec
    controller: ComponentSpec
    file: str = ""
    devices: dict[str, ComponentSpec] = field(default_factory=dict)
    estimators: dict[str, ComponentSpec] = field(default_factory=dict)
    fusers: dict[str, ComponentSpec] = field(default_factory=dict)
    """``[fusers.NAME]`` tables (``[fusion]`` is the fuser named "fusion"); several can run
    side by side, ``feedback`` picks the one the controller sees."""
    task: ComponentSpec | None = None
    """``[task]``: what the controller pursues (``lesions``, ``teleop``, ``image_targets``...);
    without it the ``path`` task follows ``[reference]``."""
    disturbances: tuple[Disturbance, ...] = ()
    reference: ReferenceSpec = field(default_factory=ReferenceSpec)
    metrics: MetricsSpec = field(default_factory=MetricsSpec)
    outputs: OutputsSpec = field(default_factory=OutputsSpec)
    variants: dict[str, Scenario] = field(default_factory=dict)
    """Comparison runs: the same scenario and seed with some keys overridden (baseline vs
    proposed). Written under ``comparisons`` in the JSON."""
