"""Three-chamber pneumatic continuum robot driven by stepper-actuated syringes.

Pure plant model (Sec. 3.2.2.2, 3.3.2, 4.3.1, 6.3.1, 6.5.1). Stepper positions slew towards the
command at a bounded speed and are clamped to limits with a lower bound >= 0, so chamber lengths
l_i = l0 + elongation_i never drop below the initial length (Sec. 3.3.2). Two switches:

* ``actuator``: ``"ideal"`` — elongation is the instantaneous ``actuation_map`` of the steps
  (Eq. 6.41 by default); ``"native"`` — ``chamber.py``: syringe volume -> first-order lag ->
  air + saturating chamber -> pressure -> elongation, different per chamber;
  ``"fmu:<path>"`` — the same as ``native`` computed by an FMI 2.0 FMU (``fmu:builtin`` is
  ours, compiled on first use).
* ``body``: ``"cc"`` — the CC arc of the chamber lengths (Eq. 3.15-3.19, what the controllers
  assume); ``"rod"`` — ``soft_rod.py``: the free CC shape bent and twisted by gravity
  (``gravity_m_s2``, any direction), tip mass and forces, solved at ``body_rate_hz`` with a
  warm start.

The realistic plant is ``actuator = "native"`` + ``body = "rod"``; the defaults stay ideal.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from devices.physics import chamber, soft_rod
from devices.physics import disturbances as dist
from devices.physics.actuation_map import ActuationMap
from devices.physics.chamber import ChamberParams, ChamberState
from devices.physics.soft_rod import RodParams, RodSolution
from devices.physics.state import (
    AdvanceCheck,
    RobotState,
    check_limits,
    check_rows,
    read_only,
    reuse_or_new,
    slew_actuators,
    slew_advance,
    slew_scalar,
    value_key,
)
from hil import kinematics

FloatArray = NDArray[np.float64]

__all__ = ["Pneumatic3ChamberParams", "Pneumatic3ChamberRobot", "RobotState", "SoftRobotState"]


@dataclass(frozen=True)
class Pneumatic3ChamberParams:
    """Parameters of the three-chamber robot (mm, rad, steps, s)."""

    length_mm: float = 90.0
    """Initial (unpressurised) chamber/backbone length l0 (mm); 90 mm as in Fig. 3.7."""
    chamber_offset_mm: float = 4.0
    """Distance d from body axis to chamber centres (mm), Eq. 3.11; ~4 mm for a 13 mm body."""
    actuation_map: ActuationMap = field(default_factory=ActuationMap)
    """Stepper steps -> chamber elongation (mm); linear Eq. 6.41 by default."""
    lower_limits: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Lower stepper limits (steps); must be >= 0 so that elongation >= 0."""
    upper_limits: tuple[float, float, float] = (1500.0, 1500.0, 1500.0)
    """Upper stepper limits (steps); 15 mm elongation with the default 100 steps/mm."""
    max_actuator_speed: tuple[float, float, float] = (1000.0, 1000.0, 1000.0)
    """Stepper slew rate per second (steps/s)."""
    actuator: str = "ideal"
    """``"ideal"`` (actuation_map), ``"native"`` (chamber.py) or ``"fmu:<path>"`` /
    ``"fmu:builtin"`` (the chamber model as an FMI 2.0 FMU)."""
    body: Literal["cc", "rod"] = "cc"
    """``"cc"``: CC arc of the chamber lengths; ``"rod"``: loaded discretised rod (soft_rod.py)."""
    chamber: ChamberParams = field(default_factory=ChamberParams)
    """Syringe/chamber figures for ``actuator = "native"`` / ``"fmu:..."``."""
    rod: RodParams = field(default_factory=RodParams)
    """Material, section and mass of the body for ``body = "rod"``."""
    gravity_m_s2: tuple[float, float, float] = (0.0, 0.0, 9.81)
    """Gravity in the base frame (m/s^2), rod body only. The thesis mounts the robot pointing
    down (§4.3.1, §6.3.2), i.e. along +z of the base; [9.81, 0, 0] turns it horizontal."""
    body_rate_hz: float = 100.0
    """How often the rod body is re-solved (Hz); between solves the last shape holds."""

    def __post_init__(self) -> None:
        if not self.length_mm > 0:
            raise ValueError(f"length_mm must be > 0, got {self.length_mm}")
        if not self.chamber_offset_mm > 0:
            raise ValueError(f"chamber_offset_mm must be > 0, got {self.chamber_offset_mm}")
        if self.actuation_map.n_chambers != 3:
            raise ValueError(
                f"actuation_map must have 3 chambers, got {self.actuation_map.n_chambers}"
            )
        check_limits("Pneumatic3ChamberParams", self.lower_limits, self.upper_limits, 3)
        if min(self.lower_limits) < 0:
            raise ValueError(
                f"lower_limits must be >= 0 steps (chambers only elongate), got {self.lower_limits}"
            )
        if len(self.max_actuator_speed) != 3 or min(self.max_actuator_speed) < 0:
            raise ValueError(
                f"max_actuator_speed must be 3 values >= 0, got {self.max_actuator_speed}"
            )
        if self.actuator not in ("ideal", "native") and not (
                self.actuator.startswith("fmu:") and len(self.actuator) > 4):
            raise ValueError(f"actuator must be 'ideal', 'native' or 'fmu:<path>', "
                             f"got {self.actuator!r}")
        if self.body not in ("cc", "rod"):
            raise ValueError(f"body must be 'cc' or 'rod', got {self.body!r}")
        if not self.body_rate_hz > 0:
            raise ValueError(f"body_rate_hz must be > 0, got {self.body_rate_hz}")
        if len(self.gravity_m_s2) != 3:
            raise ValueError(f"gravity_m_s2 must have 3 values, got {self.gravity_m_s2}")
        if self.body == "rod":
            self.rod.section(self.chamber_offset_mm)  # raises if the chambers do not fit
        if self.actuator != "ideal":
            stroke = self.chamber.volume_per_step_mm3 * max(self.upper_limits)
            if stroke >= 0.9 * min(self.chamber.initial_air_volume_mm3):
                raise ValueError(f"upper_limits: a {stroke:.0f} mm^3 syringe stroke would "
                                 "compress the chamber air more than 10x; lower the limits or "
                                 "raise chamber.initial_air_volume_mm3")


class _CcOutputs:
    """The CC body's outputs for one set of chamber elongations (each computed on first use)."""

    __slots__ = ("key", "elongation", "state", "config", "tip", "rotation", "backbone")

    def __init__(self, key: tuple[float, ...], elongation: tuple[float, ...]) -> None:
        self.key, self.elongation = key, elongation
        self.state: RobotState | None = None
        self.config: tuple[float, float, float] | None = None
        self.tip: FloatArray | None = None
        self.rotation: FloatArray | None = None
        self.backbone: tuple[int, FloatArray] | None = None


def _read_only(arr: FloatArray) -> FloatArray:
    arr.setflags(write=False)
    return arr


class RodMemo:
    """Warm start and per-tick cache of the rod body, shared by the states of one run.

    ``last`` is the most recent solution computed (the next solve's warm start); ``key`` /
    ``solution`` the body tick it was solved for, so repeated reads in one tick cost nothing.
    Created by ``initial_state``: the warm start depends only on the sequence of calls.
    """

    __slots__ = ("last", "key", "solution")

    def __init__(self) -> None:
        self.last: RodSolution | None = None
        self.key: tuple[float, tuple[float, ...]] | None = None
        self.solution: RodSolution | None = None


@dataclass(frozen=True, eq=False)
class SoftRobotState(RobotState):
    """RobotState plus the actuator and body state of the realistic plant."""

    chamber: ChamberState | None = None
    """Chamber volumes/pressures (native/FMU actuator); None for the ideal actuator."""
    actuator_handle: Any = None
    """The FMU instance of an ``fmu:`` actuator (stateful; freed by ``close``)."""
    body_time_s: float = -np.inf
    """Time of the latest rod body tick <= ``time_s`` (s); the shape holds from there."""
    body_elongation_mm: tuple[float, ...] | None = None
    """Chamber elongations (mm) at that tick: what the (lazy) rod solve needs."""
    body_memo: RodMemo | None = None
    """Warm start / cache of the rod solves of this run (body = "rod")."""

    def __post_init__(self) -> None:
        pos = self.actuator_position
        if not (isinstance(pos, np.ndarray) and pos.dtype == np.float64
                and not pos.flags.writeable):  # read-only arrays are shared, not copied
            super().__post_init__()


#: A tip-dependent load (air jet) is solved to a consistent tip within this (mm) ...
LOAD_POINT_TOLERANCE_MM = 1e-3
#: ... in at most this many rod solves per body tick (else `load_point_misses` counts it).
LOAD_POINT_ITERATIONS = 60


class Pneumatic3ChamberRobot:
    """Three-chamber pneumatic plant; actuators are the three stepper positions (steps).

    ``events`` are the scheduled disturbances (``disturbances.parse``); they load the rod body.
    ``step``/``advance`` never solve the rod: they record the chamber elongations at each body
    tick, and the body is solved when an output is first asked for (``body_solution``). The
    outputs are read-only arrays, returned again (not rebuilt) while what they depend on holds.
    """

    actuator_names: tuple[str, ...] = ("stepper1_steps", "stepper2_steps", "stepper3_steps")

    def __init__(self, params: Pneumatic3ChamberParams,
                 events: Sequence[dist.Event] = ()) -> None:
        self.params = params
        self.events = tuple(events)
        self._fmu = None
        if params.actuator.startswith("fmu:"):
            from devices.physics.fmu_plant import FmuChamberActuator

            self._fmu = FmuChamberActuator(params.actuator[4:], params.chamber,
                                           params.max_actuator_speed, params.lower_limits,
                                           params.upper_limits)
        self._backbone_cache: tuple[Any, int, FloatArray] | None = None
        self._cc_memo: _CcOutputs | None = None
        self._check = AdvanceCheck(3)
        self._one_step: tuple[float, tuple[float, ...]] = (math.nan, ())
        self._cold_memo: tuple[Any, RodSolution] | None = None
        self._body_memo: tuple[Any, RodSolution] | None = None
        self._gravity_only = soft_rod.RodLoad(tuple(params.gravity_m_s2))  # type: ignore[arg-type]
        self._tick_s = (1.0 - 1e-9) / params.body_rate_hz
        self._limits = (tuple(map(float, params.max_actuator_speed)),
                        tuple(map(float, params.lower_limits)),
                        tuple(map(float, params.upper_limits)))
        self._lean_rod = params.actuator != "ideal" and params.body == "rod"
        self._one_native: chamber.OneStep | None = None
        self.rod_solves = 0
        """How many rod solves this model ran (tests check the lazy body with it)."""
        self.load_point_misses = 0
        """Body ticks whose tip-dependent load (an air jet) found no consistent tip within
        `LOAD_POINT_ITERATIONS`; the last iterate is used (see `_solve`)."""

    def actuator_limits(self) -> tuple[FloatArray, FloatArray]:
        """(lower (3,), upper (3,)) stepper limits in steps."""
        lower = np.array(self.params.lower_limits, dtype=float)
        upper = np.array(self.params.upper_limits, dtype=float)
        lower.setflags(write=False)
        upper.setflags(write=False)
        return lower, upper

    def initial_state(self) -> RobotState:
        """Steppers at their lower limits (unpressurised when 0), t = 0, body tick at t = 0.

        With an ``fmu:`` actuator this instantiates the FMU; free it with ``close``.
        """
        return self._settled(self.actuator_limits()[0], 0.0)

    def _settled(self, steps: FloatArray, time_s: float) -> RobotState:
        p = self.params
        if p.actuator == "ideal" and p.body == "cc":
            return RobotState(steps, time_s)
        handle, cham = None, None
        if self._fmu is not None:
            handle, cham = self._fmu.open(steps)
        elif p.actuator == "native":
            cham = chamber.equilibrium(p.chamber, steps)
        state = SoftRobotState(steps, time_s, chamber=cham, actuator_handle=handle)
        if p.body != "rod":
            return state
        return SoftRobotState(state.actuator_position, time_s, chamber=cham,
                              actuator_handle=handle, body_time_s=time_s,
                              body_elongation_mm=self._elongation_t(state), body_memo=RodMemo())

    def close(self, state: RobotState) -> None:
        """Free an FMU actuator instance held by ``state`` (no-op otherwise)."""
        handle = getattr(state, "actuator_handle", None)
        if handle is not None:
            handle.close()

    def step(self, state: RobotState, actuator_command: ArrayLike, dt_s: float) -> RobotState:
        """Advance dt_s seconds: steppers slew and clamp; chambers follow; body tick recorded."""
        p = self.params
        if p.actuator == "ideal":
            steps = slew_actuators(
                state.actuator_position,
                actuator_command,
                dt_s,
                np.asarray(p.max_actuator_speed),
                self.actuator_limits(),
            )
            if p.body == "cc":
                return RobotState(steps, state.time_s + dt_s)
            steps.setflags(write=False)
            return self._next(state, steps, state.time_s + dt_s, None, None)
        if not isinstance(state, SoftRobotState):
            state = self._settled(np.asarray(state.actuator_position), state.time_s)
        assert isinstance(state, SoftRobotState)
        if self._fmu is not None:
            if state.actuator_handle is None:
                raise ValueError("an fmu: actuator needs a state from initial_state()")
            cham = self._fmu.step(state.actuator_handle, actuator_command, dt_s)
        else:
            assert state.chamber is not None
            cham = chamber.step(p.chamber, state.chamber, actuator_command, dt_s,
                                p.max_actuator_speed, p.lower_limits, p.upper_limits)
        return self._next(state, cham.steps, state.time_s + dt_s, cham, state.actuator_handle)

    def _next(self, prev: RobotState, steps: FloatArray, time_s: float,
              cham: ChamberState | None, handle: Any) -> SoftRobotState:
        """The state after one step; a body tick if ``body_rate_hz`` says one is due."""
        last = getattr(prev, "body_time_s", -np.inf)
        elong = getattr(prev, "body_elongation_mm", None)
        memo = getattr(prev, "body_memo", None)
        if self.params.body == "rod" and (elong is None or time_s - last >= self._tick_s):
            new = SoftRobotState(steps, time_s, chamber=cham, actuator_handle=handle)
            return SoftRobotState(new.actuator_position, time_s, chamber=cham,
                                  actuator_handle=handle, body_time_s=time_s,
                                  body_elongation_mm=self._elongation_t(new),
                                  body_memo=memo if memo is not None else RodMemo())
        return SoftRobotState(steps, time_s, chamber=cham, actuator_handle=handle,
                              body_time_s=last, body_elongation_mm=elong, body_memo=memo)

    def advance_rows(self, state: RobotState, commands: FloatArray, counts: list[int],
                     dt_s: float) -> RobotState:
        """``advance`` with ``commands[i]`` held for ``counts[i]`` steps, row after row (how the
        plant node follows a drives' track): the same floats as those calls one by one. The
        ideal actuator on the CC body slews on floats without a state per row; the others
        take ``advance`` per row."""
        rows = check_rows(commands, counts, 3, dt_s)
        if not any(counts):
            return state
        p = self.params
        if not (p.actuator == "ideal" and p.body == "cc"):
            for cmd, n in zip(rows, counts, strict=True):
                state = self.advance(state, cmd, n, dt_s)
            return state
        _, lower, upper = self._limits
        d = self._step_sizes(dt_s)  # max_actuator_speed * dt_s per stepper
        pos = state.actuator_position.tolist()
        q, t = pos, state.time_s
        for cmd, n in zip(rows.tolist(), counts, strict=True):
            if n == 1:  # ``advance``'s one-step slew, inline
                q = [min(max(q[i] + min(max(cmd[i] - q[i], -d[i]), d[i]), lower[i]), upper[i])
                     for i in range(3)]
            elif n > 1:
                q = [slew_scalar(q[i], cmd[i], n, d[i], lower[i], upper[i]) for i in range(3)]
            t = t + n * dt_s
        return RobotState.trusted(actuator_position=reuse_or_new(state.actuator_position, pos, q),
                                  time_s=t)

    def advance(self, state: RobotState, actuator_command: ArrayLike, n_steps: int,
                dt_s: float) -> RobotState:
        """``n_steps`` x ``step(state, actuator_command, dt_s)`` with the command held.

        Steppers in closed form; the chamber lag step by step while a stepper moves, closed
        form while it holds; pressures deferred; the rod only records its last body tick.
        """
        cmd = self._check(actuator_command, n_steps, dt_s)
        if n_steps == 0:
            return state
        if (n_steps == 1 and self._lean_rod and type(state) is SoftRobotState
                and state.chamber is not None and state.body_elongation_mm is not None):
            return self._one_rod_step(state, cmd, dt_s)
        p = self.params
        speed, lower, upper = self._limits
        t_end = state.time_s + n_steps * dt_s
        if p.actuator == "ideal":
            pos = state.actuator_position
            if n_steps == 1:  # one step (1 kHz sampling): slew_advance for n = 1, inline
                d = self._step_sizes(dt_s)
                q = pos.tolist()
                steps = reuse_or_new(pos, q, [
                    min(max(q[i] + min(max(cmd[i] - q[i], -d[i]), d[i]), lower[i]), upper[i])
                    for i in range(3)])
            else:
                steps = read_only(slew_advance(pos, cmd, n_steps, dt_s, speed, lower, upper))
            if p.body == "cc":
                return RobotState.trusted(actuator_position=steps, time_s=t_end)
            if n_steps == 1 and type(state) is SoftRobotState:
                tick, t_tick = self._last_tick(state, 1, dt_s)
                if tick == 0:
                    return self._soft(steps, t_end, None, None, state.body_time_s,
                                      state.body_elongation_mm, state.body_memo)
                return self._soft(steps, t_end, None, None, t_tick,
                                  self._map_elongation_t(steps.tolist()), self._memo_of(state))
            tick, t_tick = self._last_tick(state, n_steps, dt_s)
            if tick == 0:
                return self._carry(state, steps, t_end, None, None)
            at_tick = slew_advance(pos, cmd, tick, dt_s, speed, lower, upper)
            return SoftRobotState(steps, t_end, body_time_s=t_tick,
                                  body_elongation_mm=self._map_elongation_t(at_tick),
                                  body_memo=self._memo_of(state))
        if not isinstance(state, SoftRobotState):
            state = self._settled(np.asarray(state.actuator_position), state.time_s)
        assert isinstance(state, SoftRobotState)
        tick, t_tick = self._last_tick(state, n_steps, dt_s) if p.body == "rod" else (0, 0.0)
        if self._fmu is not None:
            if state.actuator_handle is None:
                raise ValueError("an fmu: actuator needs a state from initial_state()")
            cham, cham_tick = self._fmu.advance(state.actuator_handle, cmd, n_steps, dt_s,
                                                tick)
        else:
            assert state.chamber is not None
            cham, cham_tick = chamber.advance(p.chamber, state.chamber, cmd, n_steps, dt_s,
                                              speed, lower, upper, tick)
        prev = state.actuator_position
        steps = reuse_or_new(prev, prev.tolist(), list(cham.steps_t))
        if cham_tick is None:
            if p.body == "rod" and state.body_elongation_mm is not None:
                return self._soft(steps, t_end, cham, state.actuator_handle, state.body_time_s,
                                  state.body_elongation_mm, state.body_memo)
            return self._carry(state, steps, t_end, cham, state.actuator_handle)
        return SoftRobotState(steps, t_end, chamber=cham, actuator_handle=state.actuator_handle,
                              body_time_s=t_tick,
                              body_elongation_mm=cham_tick.elongation_t(p.chamber),
                              body_memo=self._memo_of(state))

    def _one_rod_step(self, state: SoftRobotState, cmd: tuple[float, ...], dt_s: float
                      ) -> SoftRobotState:
        """``advance`` by one step of the native or FMU actuator with the rod body (1 kHz
        sampling): the general path's arithmetic and body-tick rule, without its branches."""
        if self._fmu is not None:
            if state.actuator_handle is None:
                raise ValueError("an fmu: actuator needs a state from initial_state()")
            cham = self._fmu.advance(state.actuator_handle, cmd, 1, dt_s)[0]
        else:
            one = self._one_native
            if one is None or one.dt_s != dt_s:
                p = self.params
                one = self._one_native = chamber.OneStep(p.chamber, dt_s, *self._limits)
            assert state.chamber is not None
            cham = one(state.chamber, cmd)
        prev = state.actuator_position
        steps = reuse_or_new(prev, prev.tolist(), list(cham.steps_t))
        t_end = state.time_s + dt_s  # = time_s + n_steps * dt_s of the general path
        handle = state.actuator_handle
        if t_end - state.body_time_s >= self._tick_s:  # a body tick (see _last_tick)
            return self._soft(steps, t_end, cham, handle, t_end,
                              cham.elongation_t(self.params.chamber), self._memo_of(state))
        return self._soft(steps, t_end, cham, handle, state.body_time_s,
                          state.body_elongation_mm, state.body_memo)

    def _step_sizes(self, dt_s: float) -> tuple[float, ...]:
        """max_actuator_speed * dt_s per stepper (cached for the last dt_s)."""
        dt, sizes = self._one_step
        if dt != dt_s:
            sizes = tuple(v * dt_s for v in self._limits[0])
            self._one_step = (dt_s, sizes)
        return sizes

    @staticmethod
    def _soft(steps: FloatArray, time_s: float, cham: ChamberState | None, handle: Any,
              body_time_s: float, elongation: tuple[float, ...] | None, memo: RodMemo | None
              ) -> SoftRobotState:
        """A SoftRobotState from valid fields (``steps`` own read-only), without re-checks."""
        return SoftRobotState.trusted(actuator_position=steps, time_s=time_s, chamber=cham,
                                      actuator_handle=handle, body_time_s=body_time_s,
                                      body_elongation_mm=elongation, body_memo=memo)

    def _carry(self, prev: RobotState, steps: FloatArray, time_s: float,
               cham: ChamberState | None, handle: Any) -> SoftRobotState:
        return SoftRobotState(steps, time_s, chamber=cham, actuator_handle=handle,
                              body_time_s=getattr(prev, "body_time_s", -np.inf),
                              body_elongation_mm=getattr(prev, "body_elongation_mm", None),
                              body_memo=getattr(prev, "body_memo", None))

    @staticmethod
    def _memo_of(state: RobotState) -> RodMemo:
        memo = getattr(state, "body_memo", None)
        return memo if memo is not None else RodMemo()

    def _last_tick(self, state: RobotState, n_steps: int, dt_s: float) -> tuple[int, float]:
        """(index 1..n, time) of the last body tick in the next n steps, or (0, 0.0).

        The same rule as ``step``: a tick at step k when t_k - t_last >= (1 - 1e-9)/rate, with
        t_k = t_0 + k dt; the first step is a tick when the state records none.
        """
        t0, thr = state.time_s, self._tick_s
        if getattr(state, "body_elongation_mm", None) is None:
            first = 1
        elif n_steps == 1 and dt_s > 0:  # one step (1 kHz sampling): the rule below for k = 1
            t1 = t0 + 1 * dt_s
            return (1, t1) if t1 - state.body_time_s >= thr else (0, 0.0)
        else:
            last = state.body_time_s
            if dt_s <= 0:
                return (1, t0) if t0 - last >= thr else (0, 0.0)
            first = max(1, math.ceil((last + thr - t0) / dt_s))
            while first > 1 and t0 + (first - 1) * dt_s - last >= thr:
                first -= 1
            while first <= n_steps and t0 + first * dt_s - last < thr:
                first += 1
        if first > n_steps:
            return 0, 0.0
        if dt_s <= 0:
            return 1, t0
        period = max(1, math.ceil(thr / dt_s))
        while period > 1 and (period - 1) * dt_s >= thr:
            period -= 1
        while period * dt_s < thr:
            period += 1
        k = first + period * ((n_steps - first) // period)
        return k, t0 + k * dt_s

    # ------------------------------------------------------------------ chambers and body

    def elongation_mm(self, state: RobotState) -> FloatArray:
        """Chamber elongations (3,) mm, >= 0."""
        return np.array(self._elongation_t(state))

    def _elongation_t(self, state: RobotState) -> tuple[float, ...]:
        cham = getattr(state, "chamber", None)
        if self.params.actuator != "ideal" and cham is None:
            state = self._settled(np.asarray(state.actuator_position), state.time_s)
            self.close(state)
            cham = getattr(state, "chamber", None)
        if cham is not None:
            return cham.elongation_t(self.params.chamber)
        return self._map_elongation_t(state.actuator_position.tolist())

    def _map_elongation_t(self, steps: list[float]) -> tuple[float, ...]:
        return tuple(max(e, 0.0) for e in self.params.actuation_map.elongation_t(steps))

    def chamber_lengths_mm(self, state: RobotState) -> FloatArray:
        """Chamber lengths u (3,) mm = l0 + elongation."""
        return self.params.length_mm + self.elongation_mm(state)

    def configuration(self, state: RobotState) -> tuple[float, float, float]:
        """(curvature_per_mm, phi_rad, length_mm) of the free CC arc, Eq. 3.15-3.19."""
        return self._config(self._cc_outputs(state))

    def _config(self, out: _CcOutputs) -> tuple[float, float, float]:
        if out.config is None:
            l0 = self.params.length_mm
            out.config = kinematics.chamber_lengths_to_config(
                [l0 + e for e in out.elongation], self.params.chamber_offset_mm)
        return out.config

    def _cc_outputs(self, state: RobotState) -> _CcOutputs:
        """The CC outputs of ``state``: they depend on the chamber elongations alone, so they
        are kept while those do not change (the last state, then the last elongations)."""
        out = self._cc_memo
        if out is not None and out.state is not None and (
                out.state is state or (self.params.actuator == "ideal"
                                       and out.state.actuator_position is state.actuator_position)):
            out.state = state  # the same state, or the same (held) steps of the ideal map
            return out
        elong = self._elongation_t(state)
        key = value_key(elong)
        if out is None or out.key != key:
            out = _CcOutputs(key, elong)
            self._cc_memo = out
        out.state = state
        return out

    def free_curvature(self, state: RobotState) -> tuple[FloatArray, float]:
        """Free body-frame curvature (3,) 1/mm (CC bend + fibre twist) and length (mm).

        (a, b) = (theta cos phi, theta sin phi) of Eq. 3.15-3.19, bending about
        (-sin phi, cos phi, 0); the twist grows with the summed elongation.
        """
        return self._free_q(self._elongation_t(state))

    def _free_q(self, elongation: tuple[float, ...]) -> tuple[FloatArray, float]:
        e1, e2, e3 = elongation
        d = self.params.chamber_offset_mm
        a = (e2 - e3) / (math.sqrt(3.0) * d)
        b = (e2 + e3 - 2.0 * e1) / (3.0 * d)
        length = self.params.length_mm + (e1 + e2 + e3) / 3.0
        twist = self.params.rod.twist_rad_per_mm * (e1 + e2 + e3)
        return np.array([-b / length, a / length, twist / length]), length

    def loads(self, state: RobotState, tip_mm: FloatArray) -> tuple[soft_rod.RodLoad, float]:
        """Rod loads at the state's time (gravity + scheduled disturbances), stiffness scale."""
        return self._loads_at(state.time_s, tip_mm)

    def _loads_at(self, time_s: float, tip_mm: FloatArray) -> tuple[soft_rod.RodLoad, float]:
        if not self.events:
            return self._gravity_only, 1.0
        ext = dist.soft_robot_loads(self.events, time_s, tip_mm)
        load = soft_rod.RodLoad(self.params.gravity_m_s2, ext.tip_mass_g,
                                tuple(float(v) for v in ext.tip_force_n))
        return load, ext.stiffness_scale

    def _solve(self, elongation: tuple[float, ...], time_s: float,
               guess: RodSolution | None) -> RodSolution:
        """Rod equilibrium for the chamber elongations and the loads at ``time_s``."""
        p = self.params
        q0, length = self._free_q(elongation)
        tip = guess.tip_mm if guess is not None else np.array([0.0, 0.0, length])
        load, scale = self._loads_at(time_s, tip)
        rod = p.rod
        if scale != 1.0:  # material fatigue (stiffness_drift)
            rod = replace(rod, youngs_modulus_mpa=rod.youngs_modulus_mpa * scale)
        self.rod_solves += 1
        sol = soft_rod.solve(rod, q0, length, p.chamber_offset_mm, load, guess)
        if not any(ev.kind in dist.TIP_DEPENDENT_KINDS and ev.active(time_s)
                   for ev in self.events):
            return sol
        # A load that depends on where the tip is (an air jet: its force falls off across the
        # jet) must be evaluated at the tip it produces. Taken at the previous tick's tip, a
        # quasi-static rod jumps between two shapes every tick (in the jet: pushed out; out of
        # it: springs back), 80 mm apart in ch6-wind. So solve tip = T(tip), T the equilibrium
        # tip under the load at tip, by damped fixed-point iteration from the last tip; the
        # damping halves whenever the residual grows.
        point, omega, last = tip, 0.5, math.inf
        for _ in range(LOAD_POINT_ITERATIONS):
            residual = sol.tip_mm - point
            size = float(np.linalg.norm(residual))
            if size <= LOAD_POINT_TOLERANCE_MM:
                return sol
            if size > last:
                omega = max(0.5 * omega, 1.0 / 64.0)
            last = size
            point = point + omega * residual
            load, _ = self._loads_at(time_s, point)
            self.rod_solves += 1
            sol = soft_rod.solve(rod, q0, length, p.chamber_offset_mm, load, sol)
        self.load_point_misses += 1
        if self.load_point_misses == 1:  # said once per run, counted always
            warnings.warn(f"soft robot: the air jet's force found no consistent tip within "
                          f"{LOAD_POINT_ITERATIONS} rod solves at t = {time_s:.3f} s (residual "
                          f"{last:.3g} mm); the last iterate is used, and such ticks are "
                          "counted in load_point_misses", RuntimeWarning, stacklevel=2)
        return sol

    def body_solution(self, state: RobotState) -> RodSolution:
        """The rod shape of ``state``: the equilibrium at its last body tick (zero-order hold).

        Solved on first use for that tick, warm-started from the run's latest solution, and
        cached, so further reads in the same tick cost nothing. A state that records no tick
        (a bare ``RobotState``) is solved cold for itself.
        """
        last = self._body_memo  # pure memo of the last state asked (3 outputs per sample)
        if last is not None and last[0] is state:
            return last[1]
        sol = self._body_solution(state)
        self._body_memo = (state, sol)
        return sol

    def _body_solution(self, state: RobotState) -> RodSolution:
        elong = getattr(state, "body_elongation_mm", None)
        memo = getattr(state, "body_memo", None)
        if elong is None or memo is None:
            cold = self._cold_memo
            if cold is not None and cold[0] is state:
                return cold[1]
            sol = self._solve(self._elongation_t(state), state.time_s, None)
            self._cold_memo = (state, sol)
            return sol
        key = (state.body_time_s, elong)
        if memo.key == key and memo.solution is not None:
            return memo.solution
        sol = self._solve(elong, state.body_time_s, memo.last)
        memo.last = memo.solution = sol
        memo.key = key
        return sol

    def tip_position_mm(self, state: RobotState) -> FloatArray:
        """Tip position (3,) mm: Eq. 3.19 into Eq. 3.2 (cc) or the loaded rod's tip (rod).

        Read-only and shared while it cannot change (a body tick of the rod; the same chamber
        elongations of the CC body)."""
        if self.params.body == "rod":  # constant within a body tick: shared, read-only
            return self.body_solution(state).tip_mm
        out = self._cc_outputs(state)
        if out.tip is None:
            l0 = self.params.length_mm
            out.tip = _read_only(kinematics.chamber_lengths_tip_position(
                [l0 + e for e in out.elongation], self.params.chamber_offset_mm))
        return out.tip

    def tip_rotation(self, state: RobotState) -> FloatArray:
        """Tip frame (3,3): torsion-free Rz(phi) Ry(theta) Rz(-phi) (cc), material frame (rod).

        Read-only, shared like ``tip_position_mm``."""
        if self.params.body == "rod":  # constant within a body tick: shared, read-only
            return self.body_solution(state).tip_rotation
        out = self._cc_outputs(state)
        if out.rotation is None:
            out.rotation = _read_only(kinematics.cc_tip_rotation(*self._config(out)))
        return out.rotation

    def backbone_mm(self, state: RobotState, n_points: int = 20) -> FloatArray:
        """Backbone (n_points, 3) mm from base to tip (read-only; kept while the body holds)."""
        if self.params.body == "rod":
            cache = self._backbone_cache  # pure memo of the last (solution, n) pair
            body = self.body_solution(state)
            if cache is not None and cache[0] is body and cache[1] == n_points:
                return cache[2]
            pts = _read_only(soft_rod.solution_backbone(body, n_points))
            self._backbone_cache = (body, n_points, pts)
            return pts
        out = self._cc_outputs(state)
        if out.backbone is None or out.backbone[0] != n_points:
            out.backbone = (n_points, _read_only(
                kinematics.cc_backbone(*self._config(out), n_points)))
        return out.backbone[1]
