"""The scenario schema: frozen dataclasses that a TOML file is validated against.

Component tables (``[plant]``, ``[controller]``, ``[devices.NAME]``, ...) hold a ``type`` (a
registry name) plus that component's own parameters, which are checked against the
component's ``Params`` dataclass by the loader.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal


@dataclass(frozen=True)
class ComponentSpec:
    """A registry ``type`` and its validated parameters (a ``Params`` instance)."""

    type: str
    params: Any
    key: str  # where it was declared, e.g. "devices.fbg"


@dataclass(frozen=True)
class Disturbance:
    """An event on the time line: ``kind`` between ``start_s`` and ``end_s`` with parameters.

    The components that model a kind read their own parameters from ``params``.
    """

    kind: str
    start_s: float = 0.0
    end_s: float = float("inf")
    params: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ReferenceSpec:
    """The reference: a built-in path name or a CSV file, placed and timed.

    ``mode = "moving"`` moves the target along the path at constant speed, one cycle per
    ``period_s`` (the tracking tasks of §3.3, §6.6.3); ``"waypoints"`` visits the points one by
    one and holds each for ``dwell_s`` (point-to-point tasks of §4.3.3.1, §5.7.5).
    """

    path: str = "square"
    size_mm: float = 10.0
    scale: float = 1.0
    plane: Literal["xy", "xz", "yz"] = "xz"
    offset_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    points: int = 400
    mode: Literal["moving", "waypoints"] = "moving"
    period_s: float = 40.0
    dwell_s: float = 5.0
    cycles: int = 1
    rate_hz: float = 20.0

    def __post_init__(self) -> None:
        for name in ("size_mm", "scale", "period_s", "dwell_s", "rate_hz"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.points < 2 or self.cycles < 1:
            raise ValueError("points must be >= 2 and cycles >= 1")


@dataclass(frozen=True)
class MetricsSpec:
    """Which metrics to report. Tracking error and path deviation follow §6.6.3."""

    tracking_error: bool = True
    path_deviation: bool = True
    per_cycle: bool = True
    start_s: float = 0.0
    reach_tolerance_mm: float = 0.0


@dataclass(frozen=True)
class OutputsSpec:
    """Files to write (paths relative to the working directory)."""

    json: str = ""
    trace: str = ""
    plot: str = ""


@dataclass(frozen=True, kw_only=True)
class ScenarioHeader:
    """The plain top-level keys (schema for the part that is not a component table)."""

    name: str
    duration_s: float
    description: str = ""
    seed: int = 0
    physics_rate_hz: float = 1000.0
    actuation_delay_s: float = -1.0
    """Delay of the controller's command reaching the plant (s); -1 = one physics step."""
    feedback: str = "ground_truth"
    """What the controller sees: "ground_truth", or an output of an estimator / fuser / device
    by scenario name ("fusion.pose") or node path ("NODE.PORT"); its type must be a TipPose."""

    def __post_init__(self) -> None:
        if not self.duration_s > 0:
            raise ValueError(f"duration_s must be > 0, got {self.duration_s}")
        if not self.physics_rate_hz > 0:
            raise ValueError(f"physics_rate_hz must be > 0, got {self.physics_rate_hz}")


@dataclass(frozen=True, kw_only=True)
class Scenario(ScenarioHeader):
    """A validated scenario: the header keys plus its component tables."""

    plant: ComponentSpec
    controller: ComponentSpec
    file: str = ""
    devices: dict[str, ComponentSpec] = field(default_factory=dict)
    estimators: dict[str, ComponentSpec] = field(default_factory=dict)
    fusion: ComponentSpec | None = None
    disturbances: tuple[Disturbance, ...] = ()
    reference: ReferenceSpec = field(default_factory=ReferenceSpec)
    metrics: MetricsSpec = field(default_factory=MetricsSpec)
    outputs: OutputsSpec = field(default_factory=OutputsSpec)
    variants: dict[str, Scenario] = field(default_factory=dict)
    """Comparison runs: the same scenario and seed with some keys overridden (baseline vs
    proposed). Written under ``comparisons`` in the JSON."""
