"""What every pose fuser takes in, so that the GTSAM smoother and its baselines are compared on
exactly the same measurements, noise models and process model.

Inputs by scenario name (any subset works):

* ``absolute``: PoseEstimate outputs taken as absolute tip positions with their covariances
  (``em_tip.pose``, the FBG-ELM pose, the FBG shape tip, aligned SLAM);
* ``relative``: PoseEstimate outputs whose consecutive estimates give relative motion (VO /
  SLAM: its short-term motion, without trusting its absolute frame);
* ``command`` (connect with ``inputs = {command = "controller.command"}``) or, better, the
  drives' measured ``actuator_state`` (``inputs = {actuator_state = "drives.state"}``), with a
  nominal ``kinematics`` model: the model's predicted motion between fusion steps, with a
  1-sigma error of ``motion_floor_mm + motion_error_fraction · |motion|`` (the model's known
  error). Commands lead the actuators: with ``actuator_speed_steps_s`` the predicted actuator
  slews towards the command at that nominal speed, and with ``actuator_lag_s`` it follows it
  through a first-order lag (a pneumatic robot's tubing); position actual needs only the lag.
  Without either input the position follows a random walk.

A stream given both as ``absolute`` and ``relative`` is refused: its errors would be counted
twice (an aligned SLAM's absolute pose already carries its motion). Estimator errors that are
correlated in time (a SLAM map error, a learned model's error, steady over a stretch of the
path) are not white: ``absolute_correlation_s`` gives each absolute stream's error correlation
time tau, and a measurement ``dt`` after that stream's previous one is used with its covariance
times ``max(1, tau / dt)``, one independent measurement's worth of information per tau (the
usual treatment of time-correlated measurement noise without a bias state), so that 30
SLAM poses a second with the same map error are not averaged as if independent. With one
tau per base-frame axis the covariance is scaled per axis, ``D^1/2 C D^1/2`` with
``D = diag(max(1, tau_i / dt))``.

The inflation is conservative whenever the fused estimate's memory is shorter than tau: it then
claims the information of a fraction of one independent measurement, where the stream's error
in fact stayed the same. ``absolute_bias_fraction`` models the error instead: a share ``f`` of
the stream's stated covariance ``C`` is a Gauss-Markov bias (a state of each fuser, correlation
time the stream's tau, stationary covariance ``f C``) and the rest ``(1 - f) C`` white, so
the fuser knows which part of the next measurement is news.

"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hil.cc_models import NominalModelParams
from hil.components import AssemblyContext
from hil.messages import ActuatorCommand, ActuatorState, Event, FusedPose, Message, PoseEstimate
from hil.node import Context, Node


@dataclass(frozen=True)
class FuserInputParams:
    """The scenario keys every fuser shares."""

    absolute: tuple[str, ...] = ()
    """PoseEstimate outputs used as absolute positions (``"em_tip.pose"``)."""
    relative: tuple[str, ...] = ()
    """PoseEstimate outputs used for their motion between consecutive estimates."""
    absolute_correlation_s: tuple[float | tuple[float, float, float], ...] = ()
    """Error correlation time (s) of each ``absolute`` stream, in its order, one time or one per
    base-frame axis [x, y, z] (a SLAM's map error lasts seconds across the view and is white
    along it); () = all white."""
    absolute_bias_fraction: tuple[float, ...] = ()
    """Share ``f`` of each ``absolute`` stream's stated covariance that is a slowly varying bias
    (in its order, 0 <= f < 1): f > 0 gives that stream a Gauss-Markov bias state (module doc)
    with its ``absolute_correlation_s`` instead of the inflation; () or 0 = inflation."""
    relative_max_gap_s: float = 0.5
    """No relative motion across a longer gap (a relocalised SLAM restarts its chain)."""
    kinematics: NominalModelParams | None = None
    """The nominal model that predicts motion from the ``command`` input; none = random walk."""
    motion_error_fraction: float = 0.3
    """1-sigma error of the predicted motion, as a fraction of its size (model error)."""
    motion_scale_error: float = 0.0
    """1-sigma per-axis scale error of the predicted motion that is correlated in time (the
    model is wrong the same way over a stretch of the path), a Gauss-Markov state of each
    fuser; on top of the white ``motion_error_fraction``. 0 = none."""
    motion_error_correlation_s: float = 1.0
    """Correlation time of that scale error (s)."""
    motion_floor_mm: float = 0.02
    """1-sigma error of the predicted motion per fusion step even when still (mm)."""
    actuator_speed_steps_s: tuple[float, float, float] | None = None
    """Nominal actuator slew speed (steps/s) the predicted actuator follows the command at;
    None = it is at the command at once."""
    actuator_lag_s: float = 0.0
    """Nominal first-order lag (s) between the actuator and the motion (0 = none)."""
    random_walk_mm_per_sqrt_s: float = 20.0
    """Position random walk when no motion is predicted (mm/√s)."""
    rate_hz: float = 50.0
    """Fusion (and output) rate (Hz)."""
    gate_probability: float = 0.9999
    """Absolute measurements beyond this chi-square quantile of their innovation are rejected."""
    initial_position_mm: tuple[float, float, float] | None = None
    """Initial guess (mm); default: the kinematic model at the plant's initial actuators."""
    initial_sigma_mm: float = 50.0
    """1-sigma of that initial guess (mm, per axis)."""
    latency_s: float = 0.0
    """Declared processing latency of each fused output (s)."""

    def __post_init__(self) -> None:
        for name in ("relative_max_gap_s", "motion_error_fraction", "motion_error_correlation_s",
                     "motion_floor_mm",
                     "random_walk_mm_per_sqrt_s", "rate_hz", "initial_sigma_mm"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")
        for name in ("latency_s", "actuator_lag_s", "motion_scale_error"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be >= 0, got {v}")
        if self.actuator_speed_steps_s is not None and (
                len(self.actuator_speed_steps_s) != 3
                or not all(v > 0 for v in self.actuator_speed_steps_s)):
            raise ValueError("actuator_speed_steps_s: expected 3 speeds > 0 (steps/s), got "
                             f"{self.actuator_speed_steps_s}")
        both = sorted(set(self.absolute) & set(self.relative))
        if both:
            raise ValueError(f"absolute and relative both name {', '.join(both)}: its errors "
                             "would be counted twice; give it as one of them")
        taus = [np.atleast_1d(np.asarray(v, dtype=float)) for v in self.absolute_correlation_s]
        if self.absolute_correlation_s and (
                len(taus) != len(self.absolute)
                or not all(len(t) in (1, 3) and np.all(np.isfinite(t)) and np.all(t >= 0)
                           for t in taus)):
            raise ValueError(f"absolute_correlation_s: expected {len(self.absolute)} times >= 0 "
                             f"(s) or [x, y, z] triples, one per absolute stream, got "
                             f"{self.absolute_correlation_s}")
        fs = self.absolute_bias_fraction
        if fs and (len(fs) != len(self.absolute) or not all(0 <= f < 1 for f in fs)):
            raise ValueError(f"absolute_bias_fraction: expected {len(self.absolute)} fractions in "
                             f"[0, 1), one per absolute stream, got {list(fs)}")
        timed = taus or [np.zeros(1)] * len(fs)
        untimed = [src for src, f, t in zip(self.absolute, fs, timed, strict=False)
                   if f > 0 and not np.all(t > 0)]
        if untimed:
            raise ValueError(f"absolute_bias_fraction: {', '.join(untimed)} has a bias share but "
                             "no absolute_correlation_s > 0 (its bias's correlation time)")
        if not 0.5 < self.gate_probability < 1.0:
            raise ValueError(f"gate_probability must be in (0.5, 1), got {self.gate_probability}")
        if not (self.absolute or self.relative):
            raise ValueError("absolute / relative: name at least one pose estimate output")


    def bias_streams(self) -> dict[str, tuple[float, tuple[float, float, float]]]:
        """Each absolute stream with a bias state: its share f and its per-axis tau (s)."""
        out = {}
        for i, f in enumerate(self.absolute_bias_fraction):
            if f > 0:
                tau = np.broadcast_to(np.asarray(self.absolute_correlation_s[i], float), 3)
                out[self.absolute[i]] = (float(f), (float(tau[0]), float(tau[1]), float(tau[2])))
        return out


@dataclass
class Pending:
    """One measurement waiting for the next fusion step."""

    kind: str  # "abs" or "rel"
    source: str
    msg: PoseEstimate
    previous: PoseEstimate | None = None
    """For "rel": the stream's previous estimate (the motion is msg - previous)."""


@dataclass
class InputState:
    """Measurements waiting, the command in force, and the model's last predicted position."""

    pending: list[Pending] = field(default_factory=list)
    previous: dict[str, PoseEstimate] = field(default_factory=dict)
    command: np.ndarray | None = None
    """Actuator positions the model predicts from: the command, or the measured positions."""
    actuator: np.ndarray | None = None
    """The predicted actuator: the command through the nominal slew and lag."""
    slewed: np.ndarray | None = None
    last_absolute: dict[str, float] = field(default_factory=dict)
    """Sample time of each absolute stream's previous measurement (s)."""
    measured: bool = False
    model_mm: np.ndarray | None = None
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    invalid: dict[str, int] = field(default_factory=dict)
    reported: dict[str, int] = field(default_factory=dict)


class FuserNode(Node):
    """Declares the shared inputs and outputs; subclasses implement ``step(ctx, t_s)``."""

    def __init__(self, name: str, params: FuserInputParams, u0: np.ndarray | None) -> None:
        super().__init__(name)
        self.params = params
        self.model = params.kinematics.build() if params.kinematics else None
        self.biased = params.bias_streams()
        self.u0 = u0
        self.sources: dict[str, str] = {}
        for kind, names in (("absolute", params.absolute), ("relative", params.relative)):
            for i, src in enumerate(names):
                port = f"{kind}{i}"
                self.sources[port] = src
                self.declare_input(port, PoseEstimate, feedthrough=False,
                                   on_message=lambda c, m, k=kind[:3], s=src: self._queue(
                                       c, k, s, m))
        self.declare_input("command", ActuatorCommand, required=False, feedthrough=False,
                           on_message=self._on_command)
        self.declare_input("actuator_state", ActuatorState, required=False, feedthrough=False,
                           on_message=self._on_actuator_state)
        self.declare_output("pose", FusedPose)
        self.declare_output("events", Event)
        self.declare_periodic(1.0 / params.rate_hz, self._tick)

    # ---------------------------------------------------------------- helpers
    def start_position(self) -> np.ndarray:
        p = self.params
        if p.initial_position_mm is not None:
            return np.asarray(p.initial_position_mm, dtype=float)
        if self.model is not None and self.u0 is not None:
            return self.model_mm(self.u0)
        return np.zeros(3)

    def model_mm(self, u: np.ndarray) -> np.ndarray:
        assert self.model is not None
        return np.asarray(self.model.tip_position_mm(u), dtype=float)

    def inputs_state(self) -> InputState:
        st = InputState()
        if self.model is not None and self.u0 is not None:
            st.command = self.u0.copy()
            st.actuator, st.slewed = self.u0.copy(), self.u0.copy()
            st.model_mm = self.model_mm(self.u0)
        return st

    def _actuator(self, st: InputState) -> np.ndarray:
        """Advance the predicted actuator by one fusion step towards the command."""
        assert st.command is not None
        p, dt = self.params, 1.0 / self.params.rate_hz
        slewed = st.command if st.slewed is None else st.slewed
        if p.actuator_speed_steps_s is not None and not st.measured:
            step = np.asarray(p.actuator_speed_steps_s) * dt
            slewed = slewed + np.clip(st.command - slewed, -step, step)
        else:
            slewed = st.command
        st.slewed = slewed
        if p.actuator_lag_s <= 0 or st.actuator is None:
            st.actuator = slewed.copy()
        else:
            st.actuator = slewed + (st.actuator - slewed) * math.exp(-dt / p.actuator_lag_s)
        return st.actuator

    def absolute_cov(self, st: InputState, source: str, msg: PoseEstimate) -> np.ndarray:
        """The covariance an absolute measurement is used with: its own, times
        ``max(1, tau / dt)`` for a stream with error correlation time tau (module doc)."""
        cov = np.asarray(msg.position_cov_mm2, dtype=float)
        taus = self.params.absolute_correlation_s
        if not taus:
            return cov
        tau = np.asarray(taus[self.params.absolute.index(source)], dtype=float)
        prev = st.last_absolute.get(source)
        st.last_absolute[source] = msg.t_sample_s
        dt = float(np.max(tau)) if prev is None else msg.t_sample_s - prev
        if tau.ndim == 0:
            return cov * max(1.0, float(tau) / max(dt, 1e-6))
        root = np.sqrt(np.maximum(1.0, tau / max(dt, 1e-6)))  # per axis: D^1/2 C D^1/2
        return cov * np.outer(root, root)

    def absolute_noise(self, st: InputState, source: str, msg: PoseEstimate
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """(factor covariance, gate covariance, bias covariance or None) of an absolute
        measurement: a bias stream's white ``(1 - f) C`` twice and its bias ``f C``; any other
        stream's `absolute_cov` and its own ``C``."""
        cov = np.asarray(msg.position_cov_mm2, dtype=float)
        biased = self.biased.get(source)
        if biased is None:
            return self.absolute_cov(st, source, msg), cov, None
        f = biased[0]
        return (1.0 - f) * cov, (1.0 - f) * cov, f * cov

    def predicted_motion(self, st: InputState) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The model's motion since the last call (mm) and its covariance, or (None, None)."""
        if self.model is None or st.command is None:
            return None, None
        now = self.model_mm(self._actuator(st))
        before = now if st.model_mm is None else st.model_mm
        st.model_mm = now
        d = now - before
        sigma = self.params.motion_floor_mm + self.params.motion_error_fraction * float(
            np.linalg.norm(d))
        return d, np.eye(3) * sigma ** 2

    def take_pending(self, st: InputState) -> list[Pending]:
        """The queued measurements in sample-time order (the queue is emptied)."""
        out, st.pending = sorted(st.pending, key=lambda p: p.msg.t_sample_s), []
        return out

    def emit_pose(self, ctx: Context, pose: FusedPose) -> None:
        if self.params.latency_s > 0:
            ctx.schedule(self.params.latency_s, lambda c, m=pose: c.emit("pose", m))
        else:
            ctx.emit("pose", pose)

    def report(self, ctx: Context, kind: str, source: str, count: int) -> None:
        """One Event each time a source's count of ``kind`` (rejected, dropped_late) grows."""
        key = f"{kind}:{source}"
        st = self.inputs_of(ctx)
        if count > st.reported.get(key, 0):
            st.reported[key] = count
            ctx.emit("events", Event(t_sample_s=ctx.time_s, kind=kind, source=source,
                                     text=f"{self.name}: {source} measurement "
                                          f"{kind.replace('_', ' ')} ({count} so far)"))

    def inputs_of(self, ctx: Context) -> InputState:
        """The InputState inside this node's run-time state."""
        return ctx.state.inputs

    # ---------------------------------------------------------------- handlers
    def _queue(self, ctx: Context, kind: str, source: str, msg: Message) -> None:
        assert isinstance(msg, PoseEstimate)
        st = self.inputs_of(ctx)
        cov = np.asarray(msg.position_cov_mm2)
        if not (np.isfinite(msg.position_mm).all() and np.isfinite(cov).all()
                and np.all(np.linalg.eigvalsh(0.5 * (cov + cov.T)) > 0)):
            st.invalid[source] = st.invalid.get(source, 0) + 1
            return
        if kind == "abs":
            st.pending.append(Pending("abs", source, msg))
            return
        prev = st.previous.get(source)
        st.previous[source] = msg
        if prev is not None and msg.t_sample_s - prev.t_sample_s <= self.params.relative_max_gap_s:
            st.pending.append(Pending("rel", source, msg, prev))

    def _on_command(self, ctx: Context, msg: Message) -> None:
        assert isinstance(msg, ActuatorCommand)
        st = self.inputs_of(ctx)
        if not st.measured:  # position actual, once it comes, wins over commands
            st.command = np.asarray(msg.position, dtype=float)

    def _on_actuator_state(self, ctx: Context, msg: Message) -> None:
        assert isinstance(msg, ActuatorState)
        st = self.inputs_of(ctx)
        st.measured = True
        st.command = np.asarray(msg.position, dtype=float)

    def _tick(self, ctx: Context) -> None:
        self.step(ctx, ctx.time_s)

    def step(self, ctx: Context, t_s: float) -> None:
        raise NotImplementedError


def connect_fuser(node: FuserNode, name: str, ctx: AssemblyContext) -> dict[str, str]:
    """Add the node, connect its named inputs, return its outputs."""
    ctx.builder.add(node)
    for port, src in node.sources.items():
        ctx.builder.connect(ctx.output(src, f"fusers.{name}.{port}"), f"{name}.{port}")
    return {"pose": f"{name}.pose", "events": f"{name}.events"}


def initial_actuators(ctx: AssemblyContext) -> np.ndarray | None:
    return np.array(ctx.plant.initial_position, dtype=float) if ctx.plant else None


def counter_figures(tables: dict[str, dict[str, int]]) -> dict[str, Any]:
    """``{"accepted": {"em_tip.pose": 3}}`` -> ``{"accepted.em_tip.pose": 3.0}``."""
    return {f"{label}.{src}": float(n) for label, table in tables.items()
            for src, n in sorted(table.items())}


def dead_reckoning_figures(poses: list[Message]) -> dict[str, float]:
    dr = np.array([m.dead_reckoning_s for m in poses if isinstance(m, FusedPose)])
    dr = dr[np.isfinite(dr)]
    return {"dead_reckoning_max_s": float(np.max(dr))} if len(dr) else {}

