"""``lesions``: discrete 3-D targets with a dwell, and the RF ablation logic (§5.6.3, §5.7.5,
§5.7.8); the Table 5.1 indices."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from hil.components import AssemblyContext
from hil.messages import Event, Target, TipPose, TissueContact, frozen_array
from hil.metrics import Table, xyz
from hil.node import Context, Node
from hil.scenario.model import MetricsSpec
from hil.tasks.base import FloatArray, Task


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
