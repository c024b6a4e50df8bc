"""Tasks: what the controller pursues, and the metrics that judge it (from the trace only).

A task is a component (``continuum_hil.tasks``) like a plant or a controller: ``add`` puts its
node into the graph and returns ``{"target": node.port}``; ``metrics`` scores a run's trace
against ground truth. The scenario's ``[task]`` table names one; without it the ``path`` task
follows ``[reference]`` (the tracking tasks of §3.3, §6.6.3).

* ``path``: a target moving along a polyline (or waypoints), `hil.nodes.ReferenceNode`.
* ``lesions``: discrete 3D targets (ablation lesions, §5.6.3, §5.7.5, §5.7.8), one at a time.
  The task moves on when the *measured* tip (the controller's feedback, never ground truth)
  has stayed within ``tolerance_mm`` for ``dwell_s``, or after ``timeout_s`` (missed).
  With ``impedance_max_ohm`` it is the RF generator of §5.6.3: the ablation fires only while
  the measured tip is within the tolerance AND the tissue contact (the plant's ``contact``)
  has an impedance below it; the published ``LesionTarget.phase`` tells the controller to
  hold still while it burns, for ``dwell_s``. With ``reset_timeout_s`` the robot is sent back
  to its start between targets (§5.7.8). ``Event``s ``ablation`` / ``ablation_interrupted`` /
  ``ablated`` / ``missed`` go out on ``events``.
* ``teleop``: a scripted operator (§5.4.4): it sees the measured tip ``reaction_s`` late, moves
  a hand-held set-point towards the current lesion at a bounded hand speed, with tremor, and
  holds it there for the dwell, as a subject does with the 3D input device.
* ``image_targets``: targets in pixels for eye-in-hand visual servoing (§4.3.3): the target is a
  pixel where a scene point must appear; scored by projecting the scene point through the true
  tip camera pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from hil import paths
from hil.components import AssemblyContext, Component
from hil.errors import ScenarioError
from hil.messages import Event, Message, Target, TipPose, TissueContact, frozen_array
from hil.metrics import Table, compute, xyz
from hil.node import Context, Node
from hil.nodes import ReferenceNode
from hil.scenario.model import MetricsSpec, ReferenceSpec

FloatArray = NDArray[np.float64]


class Task(Component):
    """Base of a task factory: ``add`` returns ``{"target": path[, "feedback": input]}``;
    ``metrics`` scores a run's trace against ground truth."""

    #: The target message type the task publishes (the controller's ``target`` input).
    target_type: ClassVar[type[Message]] = Target

    @classmethod
    def metrics(cls, table: Table, params: Any, spec: MetricsSpec, path_mm: FloatArray,
                closed: bool) -> dict[str, float]:
        raise NotImplementedError

    @classmethod
    def path_mm(cls, params: Any, scenario_dir: str, file: str = "") -> tuple[FloatArray, bool]:
        """Points to draw and to measure path deviation against, and whether they close."""
        return np.zeros((0, 3)), False

    @classmethod
    def series(cls, table: Table, params: Any) -> TaskSeries | None:
        """The task's error at every trace row, on ground truth (for plots); None without a
        3-D target. Image tasks override it with the pixel error of the true projection."""
        if "target.position_mm[0]" not in table:
            return None
        actual, goal = xyz(table, "gt.tip_position_mm"), xyz(table, "target.position_mm")
        return TaskSeries("tracking error", "mm", np.linalg.norm(actual - goal, axis=1),
                          actual, goal)


@dataclass(frozen=True)
class TaskSeries:
    """A task's error over a run (one value per trace row), and what it compares."""

    what: str
    """What the error is ("tracking error", "pixel error")."""
    unit: str
    """Its unit ("mm", "px")."""
    error: FloatArray
    """(n,) distance of ``actual`` to ``goal``; NaN where undefined."""
    actual: FloatArray
    """(n, 2 | 3) where the task's point truly was (tip mm, or the feature's pixel)."""
    goal: FloatArray
    """(n, 2 | 3) where it should have been (the current target)."""


def pixel_series(table: Table, project: Any) -> TaskSeries:
    """Pixel error of the true projection of the tracked feature (``project(tip, R)``)."""
    tip = xyz(table, "gt.tip_position_mm")
    rot = np.stack([table[f"gt.tip_rotation[{i}]"] for i in range(9)], axis=1)
    seen = project(tip, rot.reshape(-1, 3, 3))
    goal = np.column_stack([table["target.pixel_uv[0]"], table["target.pixel_uv[1]"]])
    return TaskSeries("pixel error", "px", np.linalg.norm(seen - goal, axis=1), seen, goal)


# -- path following ----------------------------------------------------------------------------
def reference_polyline(ref: ReferenceSpec, scenario_dir: str,
                       file: str = "") -> tuple[FloatArray, bool]:
    """The reference polyline (n, 3) mm of ``[reference]`` and whether it is closed.

    A relative CSV path resolves from the scenario's directory (``--set`` makes it absolute
    from the working directory first).
    """
    if ref.path.endswith(".csv"):
        pts = paths.csv_path(Path(scenario_dir) / ref.path, ref.scale, ref.offset_mm,
                             plane=ref.plane, size_mm=ref.size_mm)
        return pts, bool(np.allclose(pts[0], pts[-1]))
    if ref.path not in paths.BUILTIN:
        raise ScenarioError(file, "reference.path", f"one of {', '.join(paths.BUILTIN)} or a "
                            ".csv file", ref.path)
    return paths.builtin_path(ref.path, ref.points, ref.size_mm * ref.scale, ref.plane,
                              ref.offset_mm), True


class PathTask(Task):
    """Follow ``[reference]``: a target moving along a path, or waypoints (§3.3, §6.6.3).

    Metrics: tracking error to the current target and deviation from the path (§6.6.3), per
    cycle, and reach times with a reach tolerance (`hil.metrics.compute`).
    """

    Params: ClassVar[type] = ReferenceSpec

    @classmethod
    def add(cls, name: str, params: Any, ctx: AssemblyContext) -> dict[str, str]:
        pts, closed = reference_polyline(params, ctx.scenario_dir)
        ctx.builder.add(ReferenceNode(name, pts, closed, params))
        return {"target": f"{name}.target"}

    @classmethod
    def metrics(cls, table: Table, params: Any, spec: MetricsSpec, path_mm: FloatArray,
                closed: bool) -> dict[str, float]:
        return compute(table, path_mm, closed, spec)

    @classmethod
    def path_mm(cls, params: Any, scenario_dir: str, file: str = "") -> tuple[FloatArray, bool]:
        return reference_polyline(params, scenario_dir, file)


# -- lesion targets ----------------------------------------------------------------------------
@dataclass(frozen=True)
class LesionParams:
    """Discrete targets held until reached (dwell) or missed (timeout)."""

    targets_mm: tuple[tuple[float, float, float], ...] = ((0.0, 0.0, 60.0),)
    """Target positions in the robot base frame (mm), visited in this order."""
    tolerance_mm: float = 2.0
    """A target counts as reached while the tip is within this distance (mm), §5.7.8: 2 mm."""
    dwell_s: float = 1.0
    """How long the tip must stay within tolerance (s): the ablation time."""
    timeout_s: float = 30.0
    """After this long on one target without completing the dwell it is missed (s)."""
    rate_hz: float = 20.0
    """How often the task publishes the target and checks the feedback (Hz)."""

    def __post_init__(self) -> None:
        if not self.targets_mm or any(len(p) != 3 for p in self.targets_mm):
            raise ValueError("targets_mm must be a non-empty list of [x, y, z] points")
        if not np.all(np.isfinite(np.asarray(self.targets_mm, dtype=float))):
            raise ValueError("targets_mm must be finite")
        for name in ("tolerance_mm", "dwell_s", "timeout_s", "rate_hz"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")


@dataclass
class _Progress:
    index: int = 0
    since_s: float = 0.0
    """When the current target appeared."""
    inside_since_s: float | None = None
    """When the measured tip entered the tolerance (None: outside)."""
    done: bool = False


def _step_progress(p: _Progress, params: LesionParams, n: int, t_s: float,
                   distance_mm: float | None) -> None:
    """Advance the lesion sequence at time ``t_s`` given the measured distance to the target."""
    if p.done:
        return
    if distance_mm is not None and distance_mm <= params.tolerance_mm:
        if p.inside_since_s is None:
            p.inside_since_s = t_s
    else:
        p.inside_since_s = None
    dwelt = p.inside_since_s is not None and t_s - p.inside_since_s >= params.dwell_s
    if dwelt or t_s - p.since_s >= params.timeout_s:
        if p.index + 1 >= n:
            p.done = True
        else:
            p.index, p.since_s, p.inside_since_s = p.index + 1, t_s, None


class LesionTargetsNode(Node):
    """Publishes the current lesion; moves on when the measured tip dwelt on it (or timeout)."""

    target_type: ClassVar[type[Target]] = Target

    def __init__(self, name: str, params: LesionParams) -> None:
        super().__init__(name)
        self.params = params
        self.targets = np.asarray(params.targets_mm, dtype=float)
        self.declare_input("feedback", TipPose, required=False)
        self.declare_output("target", self.target_type)
        self.declare_periodic(1.0 / params.rate_hz, self._tick)

    def initial_state(self, rng: np.random.Generator) -> Any:
        return _Progress()

    def _tick(self, ctx: Context) -> None:
        """Publish the current target, then judge the measured tip against it: a target that
        is done is replaced at the next tick, so the trace shows its whole dwell."""
        p: _Progress = ctx.state
        goal = self.targets[p.index]
        ctx.emit("target", Target(t_sample_s=ctx.time_s, position_mm=frozen_array(goal),
                                  index=p.index, cycle=0))
        fb = ctx.latest("feedback")
        dist = float(np.linalg.norm(np.asarray(fb.position_mm) - goal)) \
            if isinstance(fb, TipPose) else None
        _step_progress(p, self.params, len(self.targets), ctx.time_s, dist)


#: ``LesionTarget.phase``: moving to the lesion, RF on (the robot holds still), back to start.
APPROACH, ABLATING, RESET = 0, 1, 2


@dataclass(frozen=True, kw_only=True, eq=False)
class LesionTarget(Target):
    """The current lesion and where the ablation stands on it (traced as ``target.*``)."""

    phase: int = APPROACH
    """APPROACH (0), ABLATING (1: RF on, the controller holds still), RESET (2: ``position_mm``
    is the start position the robot returns to)."""
    ablated: int = 0
    """Lesions ablated so far (the RF generator's count, on measured data)."""
    impedance_ohm: float = math.nan
    """The contact impedance the current phase was decided on, at the previous tick (Ω; NaN
    without a contact input): while ABLATING it is below the limit."""


@dataclass(frozen=True)
class LesionTaskParams(LesionParams):
    """Lesions, optionally ablated with a contact condition and a reset between them."""

    impedance_max_ohm: float = 0.0
    """Ablate only with tissue contact below this impedance (Ω; §5.6.3: 200), read from the
    ``contact`` input (``inputs = { contact = "plant.contact" }``); 0: no contact needed."""
    reset_timeout_s: float = 0.0
    """Between targets, send the robot back to its start for at most this long (s, §5.7.8);
    0: go straight on to the next target."""
    reset_tolerance_mm: float = 3.0
    """The reset ends once the measured tip is this close to its start position (mm)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("impedance_max_ohm", "reset_timeout_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")
        if not (math.isfinite(self.reset_tolerance_mm) and self.reset_tolerance_mm > 0):
            raise ValueError(f"reset_tolerance_mm must be finite and > 0, got "
                             f"{self.reset_tolerance_mm}")


@dataclass
class _Ablation:
    progress: _Progress = field(default_factory=_Progress)
    phase: int = APPROACH
    ablated: int = 0
    reset_since_s: float = 0.0
    home_mm: FloatArray | None = None
    """The measured start position of the tip (the first feedback)."""
    judged_impedance_ohm: float = math.nan
    """The impedance of the last judgement (Ω)."""


def contact_ok(contact: object, impedance_max_ohm: float) -> bool:
    """Tissue contact good enough to ablate: in contact with impedance < the limit (§5.6.3);
    always true when the limit is 0 (no contact needed)."""
    if impedance_max_ohm <= 0:
        return True
    return isinstance(contact, TissueContact) and contact.in_contact \
        and contact.impedance_ohm < impedance_max_ohm


def step_ablation(st: _Ablation, params: LesionTaskParams, n: int, t_s: float,
                  distance_mm: float | None, home_distance_mm: float | None,
                  contact_good: bool) -> list[tuple[str, str]]:
    """Advance the lesion sequence at ``t_s``; returns the (kind, text) events that happened.

    The RF fires when the measured tip is within the tolerance with good contact, stops if
    either is lost, and the lesion is ablated after ``dwell_s`` of it (§5.6.3); a lesion not
    ablated ``timeout_s`` after its approach began is missed. Without a contact limit and a
    reset this is exactly ``_step_progress``.
    """
    p, events = st.progress, []
    if p.done:
        return events
    k = p.index
    if st.phase == RESET:
        home = home_distance_mm is not None and home_distance_mm <= params.reset_tolerance_mm
        if home or t_s - st.reset_since_s >= params.reset_timeout_s:
            p.index, p.since_s, p.inside_since_s, st.phase = k + 1, t_s, None, APPROACH
        return events
    ready = distance_mm is not None and distance_mm <= params.tolerance_mm and contact_good
    finished = False
    if st.phase == ABLATING:
        if not ready:
            st.phase, p.inside_since_s = APPROACH, None
            events.append(("ablation_interrupted", f"lesion {k}: contact or position lost"))
        elif p.inside_since_s is not None and t_s - p.inside_since_s >= params.dwell_s:
            st.ablated += 1
            events.append(("ablated", f"lesion {k} ablated ({params.dwell_s:g} s)"))
            finished = True
    elif ready:
        st.phase, p.inside_since_s = ABLATING, t_s
        events.append(("ablation", f"lesion {k}: RF on at {distance_mm:.2f} mm"))
    if not finished and t_s - p.since_s >= params.timeout_s:
        events.append(("missed", f"lesion {k} missed after {params.timeout_s:g} s"))
        finished = True
    if finished:
        st.phase, p.inside_since_s = APPROACH, None
        if k + 1 >= n:
            p.done = True
        elif params.reset_timeout_s > 0:
            st.phase, st.reset_since_s = RESET, t_s
        else:
            p.index, p.since_s = k + 1, t_s
    return events


class AblationTargetsNode(LesionTargetsNode):
    """The lesion sequence as the RF generator sees it: contact, dwell, reset (§5.6.3, §5.7.8).

    Publishes a `LesionTarget` each tick, then judges the measured tip (and the contact)
    against it; ``events`` carries an `Event` per ablation start, interruption, completion and
    miss.
    """

    params: LesionTaskParams
    target_type: ClassVar[type[Target]] = LesionTarget

    def __init__(self, name: str, params: LesionTaskParams) -> None:
        super().__init__(name, params)
        self.declare_input("contact", TissueContact, required=params.impedance_max_ohm > 0)
        self.declare_output("events", Event)

    def initial_state(self, rng: np.random.Generator) -> Any:
        return _Ablation()

    def _tick(self, ctx: Context) -> None:
        st: _Ablation = ctx.state
        fb = ctx.latest("feedback")
        tip = np.asarray(fb.position_mm, dtype=float) if isinstance(fb, TipPose) else None
        if st.home_mm is None and tip is not None:
            st.home_mm = tip.copy()
        contact = ctx.latest("contact") if self.params.impedance_max_ohm > 0 else None
        goal = self.targets[st.progress.index]
        shown = st.home_mm if st.phase == RESET and st.home_mm is not None else goal
        ctx.emit("target", LesionTarget(
            t_sample_s=ctx.time_s, position_mm=frozen_array(shown), index=st.progress.index,
            cycle=0, phase=st.phase, ablated=st.ablated, impedance_ohm=st.judged_impedance_ohm))
        dist = None if tip is None else float(np.linalg.norm(tip - goal))
        home = None if tip is None or st.home_mm is None else \
            float(np.linalg.norm(tip - st.home_mm))
        for kind, text in step_ablation(st, self.params, len(self.targets), ctx.time_s, dist,
                                        home, contact_ok(contact, self.params.impedance_max_ohm)):
            ctx.emit("events", Event(t_sample_s=ctx.time_s, kind=kind, source=self.name,
                                     text=text))
        st.judged_impedance_ohm = contact.impedance_ohm if isinstance(contact, TissueContact) \
            else math.nan


def lesion_metrics(table: Table, targets_mm: FloatArray, tolerance_mm: float, dwell_s: float,
                   start_s: float, ablation: bool = False) -> dict[str, float]:
    """Accuracy and efficiency indices of §5.4.4 (Table 5.1) from the trace, on ground truth.

    A lesion is *ablated* if the true tip stayed within ``tolerance_mm`` of it for ``dwell_s``
    while it was the current target. Reported: targets total / reached / missed fraction, the
    longest run of consecutive misses, mean time to complete a lesion (from its appearance), the
    mean true distance to the target while within tolerance (ablation proximity), and the true
    tip's travel distance.

    With a `LesionTarget` trace (``target.phase``) the reset rows are left out of each lesion
    (its time runs from the start of its approach); with ``ablation`` (a contact condition)
    the RF generator's own record is scored too: ``targets_ablated``,
    ``time_per_ablation_mean_s`` (approach start to ablated), the true tip error and the
    highest impedance while the RF was on.
    """
    t = table["t_s"]
    keep = t >= start_s
    tip_all = xyz(table, "gt.tip_position_mm")[keep]
    phase = table.get("target.phase")
    if phase is not None:
        keep = keep & (phase != RESET)
    t, index = t[keep], table["target.index"][keep].astype(int)
    tip = xyz(table, "gt.tip_position_mm")[keep]
    if len(t) == 0:
        return {"targets_total": float(len(targets_mm)), "targets_reached": 0.0}
    dist = np.linalg.norm(tip - targets_mm[index], axis=1)
    reached: list[bool] = []
    times: list[float] = []
    proximity: list[float] = []
    for k in range(len(targets_mm)):
        rows = np.flatnonzero(index == k)
        ok, inside_since = False, None
        for r in rows:
            if dist[r] <= tolerance_mm:
                proximity.append(float(dist[r]))
                inside_since = t[r] if inside_since is None else inside_since
                if not ok and t[r] - inside_since >= dwell_s - 1e-9:
                    ok = True
                    times.append(float(t[r] - t[rows[0]]))
            else:
                inside_since = None
        reached.append(ok)
    run = longest = 0
    for ok in reached:
        run = 0 if ok else run + 1
        longest = max(longest, run)
    n = len(targets_mm)
    out = {"targets_total": float(n), "targets_reached": float(sum(reached)),
           "missed_fraction": 1.0 - sum(reached) / n,
           "max_consecutive_missed": float(longest),
           "travel_distance_mm": float(np.sum(np.linalg.norm(np.diff(tip_all, axis=0),
                                                              axis=1)))}
    if times:
        out["time_per_target_mean_s"] = float(np.mean(times))
    if proximity:
        out["ablation_distance_mean_mm"] = float(np.mean(proximity))
    if phase is not None and ablation:
        out |= _ablation_metrics(table, keep, t, index, dist, len(targets_mm))
    return out


def tip_speed_metrics(table: Table, start_s: float, window_s: float = 0.5) -> dict[str, float]:
    """Highest true tip speed (mm/s) over ``window_s`` windows: the safety speed limit of
    §5.7.5 as the tip really moved (flow and wall included)."""
    t = table["t_s"]
    keep = t >= start_s
    t, tip = t[keep], xyz(table, "gt.tip_position_mm")[keep]
    if len(t) < 2:
        return {}
    j = np.searchsorted(t, t + window_s)
    ok = j < len(t)
    if not np.any(ok):
        return {}
    i, j = np.flatnonzero(ok), j[ok]
    speed = np.linalg.norm(tip[j] - tip[i], axis=1) / (t[j] - t[i])
    return {"tip_speed_max_mm_s": float(np.max(speed))}


def _ablation_metrics(table: Table, keep: NDArray[np.bool_], t: FloatArray,
                      index: NDArray[np.intp], dist: FloatArray, n: int) -> dict[str, float]:
    """The RF generator's record from an ablation trace (rows ``keep``, resets left out)."""
    phase = table["target.phase"][keep]
    t_all = table["t_s"]
    count_all = np.nan_to_num(table["target.ablated"]).astype(int)
    ablated = count_all[keep]
    times, moves = [], []
    tip = xyz(table, "gt.tip_position_mm")[keep]
    step = np.r_[0.0, np.linalg.norm(np.diff(tip, axis=0), axis=1)]
    for k in range(n):
        rows = np.flatnonzero(index == k)
        if rows.size == 0:
            continue
        # the count rises in the row after the tick that completed the dwell (maybe a reset
        # row): that tick is the row before it
        t0 = t[rows[0]]
        later = np.flatnonzero((t_all >= t0) & (count_all > ablated[rows[0]]))
        if later.size and later[0] > 0 and (k + 1 >= n or not np.any(
                (index == k + 1) & (t < t_all[later[0]]))):
            times.append(float(t_all[later[0] - 1] - t0))
        moves.append(float(np.sum(step[rows[1:]])))
    out = {"targets_ablated": float(ablated.max(initial=0)),
           "travel_per_target_mean_mm": float(np.mean(moves)) if moves else 0.0}
    if times:
        out["time_per_ablation_mean_s"] = float(np.mean(times))
    burning = phase == ABLATING
    if np.any(burning):
        out["ablation_true_error_mean_mm"] = float(np.mean(dist[burning]))
        out["ablation_true_error_max_mm"] = float(np.max(dist[burning]))
        seen = table["target.impedance_ohm"][keep][burning]
        if np.any(np.isfinite(seen)):
            out["ablation_impedance_max_ohm"] = float(np.nanmax(seen))
    return out


class LesionTask(Task):
    """Discrete lesion targets with a dwell, autonomous (§5.7.5 targeting, §5.7.8 PVI)."""

    Params: ClassVar[type] = LesionTaskParams

    @classmethod
    def add(cls, name: str, params: Any, ctx: AssemblyContext) -> dict[str, str]:
        ctx.builder.add(AblationTargetsNode(name, params))
        return {"target": f"{name}.target", "feedback": f"{name}.feedback",
                "contact": f"{name}.contact", "events": f"{name}.events"}

    @classmethod
    def metrics(cls, table: Table, params: Any, spec: MetricsSpec, path_mm: FloatArray,
                closed: bool) -> dict[str, float]:
        out = lesion_metrics(table, np.asarray(params.targets_mm, dtype=float),
                             params.tolerance_mm, params.dwell_s, spec.start_s,
                             ablation=getattr(params, "impedance_max_ohm", 0.0) > 0)
        if isinstance(params, LesionTaskParams):
            out |= tip_speed_metrics(table, spec.start_s)
        return out

    @classmethod
    def path_mm(cls, params: Any, scenario_dir: str, file: str = "") -> tuple[FloatArray, bool]:
        return np.asarray(params.targets_mm, dtype=float), False


# -- scripted teleoperator ---------------------------------------------------------------------
@dataclass(frozen=True)
class TeleopParams(LesionParams):
    """A scripted operator working through the lesions with a 3D input device (§5.4.4)."""

    reaction_s: float = 0.25
    """The operator acts on what the view showed this long ago (s): human visuomotor delay."""
    hand_speed_mm_s: float = 10.0
    """Fastest set-point motion the operator makes (mm/s)."""
    gain_per_s: float = 2.0
    """How hard the operator corrects the seen error (1/s): set-point speed = gain x error."""
    tremor_mm: float = 0.1
    """Hand tremor: Gaussian noise on each set-point increment (mm, 1 sigma)."""
    start_s: float = 0.0
    """The operator starts (and the first lesion's clock) at this time (s); before it the
    set-point is the measured tip (hold), so a controller can initialise (§5.4.2.2)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("reaction_s", "tremor_mm", "start_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")
        for name in ("hand_speed_mm_s", "gain_per_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")


@dataclass
class _Operator:
    progress: _Progress = field(default_factory=_Progress)
    setpoint: FloatArray | None = None
    seen: list[tuple[float, FloatArray]] = field(default_factory=list)


class TeleoperatorNode(LesionTargetsNode):
    """The scripted operator: delayed view of the measured tip in, hand set-point out."""

    params: TeleopParams

    def initial_state(self, rng: np.random.Generator) -> Any:
        return _Operator()

    def _tick(self, ctx: Context) -> None:
        op: _Operator = ctx.state
        p, t = self.params, ctx.time_s
        fb = ctx.latest("feedback")
        if t < p.start_s:  # not started: hold the tip where it is
            op.progress.since_s = t
            if isinstance(fb, TipPose):
                ctx.emit("target", Target(t_sample_s=t, position_mm=frozen_array(
                    np.asarray(fb.position_mm, dtype=float)), index=0, cycle=0))
            return
        if isinstance(fb, TipPose):
            op.seen.append((t, np.asarray(fb.position_mm, dtype=float)))
        while len(op.seen) > 1 and op.seen[1][0] <= t - p.reaction_s:
            op.seen.pop(0)  # keep the newest view at least reaction_s old
        view = op.seen[0][1] if op.seen and op.seen[0][0] <= t - p.reaction_s else None
        goal = self.targets[op.progress.index]
        if view is not None:
            if op.setpoint is None:
                op.setpoint = view.copy()
            dt = 1.0 / p.rate_hz
            step = p.gain_per_s * dt * (goal - view)
            norm = float(np.linalg.norm(step))
            if norm > p.hand_speed_mm_s * dt:
                step *= p.hand_speed_mm_s * dt / norm
            op.setpoint = op.setpoint + step + ctx.rng.normal(0.0, p.tremor_mm, 3)
        if op.setpoint is not None:
            ctx.emit("target", Target(t_sample_s=t, position_mm=frozen_array(op.setpoint),
                                      index=op.progress.index, cycle=0))
        if view is not None:  # the operator judges the dwell on what the view shows
            _step_progress(op.progress, p, len(self.targets), t,
                           float(np.linalg.norm(view - goal)))


class TeleopTask(LesionTask):
    """A scripted operator ablating lesions through the controller (ch5-teleop, Table 5.1).

    The controller follows the operator's set-point; metrics score the true tip against the
    lesions (not against the set-point), as the thesis scores the subjects.
    """

    Params: ClassVar[type] = TeleopParams

    @classmethod
    def add(cls, name: str, params: Any, ctx: AssemblyContext) -> dict[str, str]:
        ctx.builder.add(TeleoperatorNode(name, params))
        return {"target": f"{name}.target", "feedback": f"{name}.feedback"}


# -- image-space targets -------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True, eq=False)
class ImageTarget(Message):
    """Where a scene point should appear in the tip camera image (px, u right, v down)."""

    pixel_uv: FloatArray
    index: int
    cycle: int


@dataclass(frozen=True)
class ImageTargetParams:
    """Image targets for eye-in-hand visual servoing (§4.3.3.1: 5 targets, < 10 px)."""

    targets_px: tuple[tuple[float, float], ...] = ((200.0, 200.0),)
    """Pixel positions (u, v) the tracked feature must reach, in order."""
    feature_mm: tuple[float, float, float] = (0.0, 0.0, 150.0)
    """The tracked scene point in the robot base frame (mm): ground truth for the metric."""
    dwell_s: float = 5.0
    """Each target is held for this long (s)."""
    rate_hz: float = 20.0
    width_px: int = 400
    height_px: int = 400
    fov_diag_deg: float = 90.0
    """Pinhole model of the true tip camera (400 x 400, 90° diagonal), for scoring only."""

    def __post_init__(self) -> None:
        if not self.targets_px or any(len(p) != 2 for p in self.targets_px):
            raise ValueError("targets_px must be a non-empty list of [u, v] pixels")
        if not np.all(np.isfinite(np.asarray(self.targets_px, dtype=float))):
            raise ValueError("targets_px must be finite")
        if not (self.dwell_s > 0 and self.rate_hz > 0 and 0 < self.fov_diag_deg < 180):
            raise ValueError("dwell_s and rate_hz must be > 0, fov_diag_deg in (0, 180)")

    def project(self, tip_mm: FloatArray, rotation: FloatArray) -> FloatArray:
        """Pixels (n, 2) of ``feature_mm`` seen from tip poses (n, 3), (n, 3, 3); NaN behind."""
        f = 0.5 * math.hypot(self.width_px, self.height_px) / math.tan(
            math.radians(self.fov_diag_deg) / 2)
        rel = np.asarray(self.feature_mm, dtype=float) - tip_mm
        cam = np.einsum("nji,nj->ni", rotation, rel)  # R^T (p - c): base -> tip/camera frame
        z = np.where(cam[:, 2] > 1e-9, cam[:, 2], np.nan)
        return np.column_stack([f * cam[:, 0] / z + self.width_px / 2,
                                f * cam[:, 1] / z + self.height_px / 2])


class ImageTargetsNode(Node):
    """Publishes the current pixel target, each held for ``dwell_s``."""

    def __init__(self, name: str, params: ImageTargetParams) -> None:
        super().__init__(name)
        self.params = params
        self.declare_output("target", ImageTarget)
        self.declare_periodic(1.0 / params.rate_hz, self._tick)

    def _tick(self, ctx: Context) -> None:
        n = len(self.params.targets_px)
        k = min(int(ctx.time_s // self.params.dwell_s), n - 1)
        ctx.emit("target", ImageTarget(t_sample_s=ctx.time_s,
                                       pixel_uv=frozen_array(self.params.targets_px[k]),
                                       index=k, cycle=0))


class ImageTargetTask(Task):
    """Pixel targets for visual servoing; metric: pixel error of the true feature projection."""

    Params: ClassVar[type] = ImageTargetParams
    target_type: ClassVar[type[Message]] = ImageTarget

    @classmethod
    def add(cls, name: str, params: Any, ctx: AssemblyContext) -> dict[str, str]:
        ctx.builder.add(ImageTargetsNode(name, params))
        return {"target": f"{name}.target"}

    @classmethod
    def series(cls, table: Table, params: Any) -> TaskSeries | None:
        return pixel_series(table, params.project)

    @classmethod
    def metrics(cls, table: Table, params: Any, spec: MetricsSpec, path_mm: FloatArray,
                closed: bool) -> dict[str, float]:
        keep = table["t_s"] >= spec.start_s
        px = pixel_series(table, params.project)
        seen, err = px.actual[keep], px.error[keep]
        visible = np.isfinite(err)  # in front of the camera: the error is defined
        in_image = visible & (seen[:, 0] >= 0) & (seen[:, 0] < params.width_px) \
            & (seen[:, 1] >= 0) & (seen[:, 1] < params.height_px)
        out = {"control_steps": float(np.count_nonzero(keep)),
               "feature_visible_fraction": float(np.mean(in_image)) if len(err) else 0.0}
        if np.any(visible):
            e = err[visible]
            out |= {"pixel_error_mean_px": float(np.mean(e)),
                    "pixel_error_rmse_px": float(np.sqrt(np.mean(e ** 2))),
                    "pixel_error_max_px": float(np.max(e))}
            index = table["target.index"][keep][visible]
            for k in np.unique(index):
                tail = e[index == k][-max(1, int(params.rate_hz)):]  # the last second on it
                out[f"target{int(k) + 1}.final_pixel_error_px"] = float(np.mean(tail))
        return out
