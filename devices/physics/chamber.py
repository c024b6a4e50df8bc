"""Stepper -> syringe -> chamber air volume -> pressure -> elongation (the "native" actuator).

Thesis §4.3.1, §6.3.1, §6.5.1: each chamber's air volume is set by a stepper-driven syringe;
Eq. 6.41 treats steps -> elongation as linear, which the thesis notes is wrong. Here, per
chamber i (all pure functions, explicit state, no globals):

* stepper: slews towards the command at ``max_speed`` steps/s, clamped to its limits (saturation);
* syringe: displaced volume ``v_syr = volume_per_step_mm3 * steps``;
* tubing/viscoelastic lag: the volume delivered to the chamber follows first order,
  ``dv/dt = (v_syr - v)/tau``, discretised exactly: ``v' = v_syr + (v - v_syr) exp(-dt/tau)``;
* isothermal air + saturating elastic chamber: the delivered volume goes partly into
  elongating the chamber (``A e``) and partly into compressing the air (``V0 p/(p_atm + p)``),
  with the saturating law ``e = e_max tanh(p/p_s)``::

      v = A e_max tanh(p/p_s) + V0 p/(p_atm + p)            (solved for p >= 0 by Newton)

The FMU in ``devices/physics/fmu/`` implements exactly the same equations and algorithm in C.
Units: steps, mm, mm^3, kPa (kPa * mm^2 = mN), s.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

NEWTON_MAX_ITER = 60
NEWTON_RTOL = 1e-7  # on the step: Newton is quadratic, so the result is ~1e-14


def _triple(name: str, value: Sequence[float], positive: bool = True) -> None:
    if len(value) != 3:
        raise ValueError(f"{name} must have 3 values (one per chamber), got {len(value)}")
    if any(not math.isfinite(v) for v in value):
        raise ValueError(f"{name} must be finite, got {list(value)}")
    if positive and min(value) <= 0:
        raise ValueError(f"{name} must be > 0, got {list(value)}")


@dataclass(frozen=True)
class ChamberParams:
    """Syringe + tubing + chamber of each of the three chambers (per-chamber spread).

    Defaults: a 5 mL syringe (bore 12.06 mm) on an M4 lead screw (0.7 mm/rev, 200 steps/rev)
    gives 0.40 mm^3/step; Ø3 mm Kevlar-constrained chambers (§4.3.1); ~1.5 mL of air in syringe,
    tube and chamber at rest. The elastic figures (p_s, e_max) are typical of Ecoflex chambers
    (assumed; the thesis gives none) and differ between chambers (manufacturing spread).
    """

    syringe_bore_mm: float = 12.06
    """Syringe inner diameter (mm)."""
    lead_mm_per_rev: float = 0.7
    """Lead-screw advance per motor revolution (mm)."""
    steps_per_rev: float = 200.0
    """Stepper steps per revolution."""
    chamber_diameter_mm: float = 3.0
    """Chamber bore (mm); Kevlar winding keeps it constant, so only length changes."""
    initial_air_volume_mm3: tuple[float, float, float] = (1500.0, 1450.0, 1560.0)
    """Air in syringe + tubing + chamber at rest, V0 (mm^3), per chamber (tube lengths differ)."""
    saturation_pressure_kpa: tuple[float, float, float] = (30.0, 27.0, 33.0)
    """Gauge pressure scale p_s of e = e_max tanh(p/p_s) (kPa), per chamber."""
    max_elongation_mm: tuple[float, float, float] = (16.0, 14.5, 17.5)
    """Elongation e_max the chamber saturates at (mm), per chamber."""
    time_constant_s: float = 0.15
    """First-order lag tau of volume delivery (tubing restriction, silicone creep) (s)."""
    atmospheric_pressure_kpa: float = 101.325
    """Ambient pressure p_atm (kPa)."""

    def __post_init__(self) -> None:
        for name in ("syringe_bore_mm", "lead_mm_per_rev", "steps_per_rev",
                     "chamber_diameter_mm", "atmospheric_pressure_kpa"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not self.time_constant_s >= 0:
            raise ValueError(f"time_constant_s must be >= 0, got {self.time_constant_s}")
        _triple("initial_air_volume_mm3", self.initial_air_volume_mm3)
        _triple("saturation_pressure_kpa", self.saturation_pressure_kpa)
        _triple("max_elongation_mm", self.max_elongation_mm)

    @functools.cached_property
    def volume_per_step_mm3(self) -> float:
        """Syringe volume displaced per step (mm^3/step)."""
        area = math.pi * self.syringe_bore_mm**2 / 4.0
        return area * self.lead_mm_per_rev / self.steps_per_rev

    @functools.cached_property
    def chamber_area_mm2(self) -> float:
        """Chamber cross-section A (mm^2)."""
        return math.pi * self.chamber_diameter_mm**2 / 4.0

    def small_signal_steps_per_mm(self) -> FloatArray:
        """d(steps)/d(elongation) at rest (3,) steps/mm: what alpha of Eq. 6.41 would be."""
        a, p_atm = self.chamber_area_mm2, self.atmospheric_pressure_kpa
        out = []
        for v0, ps, em in zip(self.initial_air_volume_mm3, self.saturation_pressure_kpa,
                              self.max_elongation_mm, strict=True):
            dv_dp = a * em / ps + v0 / p_atm
            out.append(dv_dp / (em / ps) / self.volume_per_step_mm3)
        return np.array(out)


class ChamberState:
    """Stepper positions, delivered volumes and gauge pressures, each (3,) (read-only arrays).

    Immutable. Holds plain floats (``steps_t``, ``volume_t``, ``pressure_t``) and builds the
    arrays on first access. ``deferred`` states leave the pressure to be solved from the volume
    on first use (Newton from 0: the same root to ~1e-14), so ``advance`` pays for it only
    when someone reads it.
    """

    __slots__ = ("steps_t", "volume_t", "_pressure", "_params", "_arrays")

    def __init__(self, steps: ArrayLike, volume_mm3: ArrayLike, pressure_kpa: ArrayLike) -> None:
        self.steps_t = _floats(steps)
        self.volume_t = _floats(volume_mm3)
        self._pressure: tuple[float, ...] | None = _floats(pressure_kpa)
        self._params: ChamberParams | None = None
        self._arrays: dict[str, FloatArray] = {}

    @classmethod
    def of_floats(cls, steps: tuple[float, ...], volume_mm3: tuple[float, ...],
                  pressure_kpa: tuple[float, ...]) -> ChamberState:
        """A state from tuples of 3 Python floats, taken as they are (the per-step hot path
        of the FMU actuator; ``__init__`` checks and converts any array-like)."""
        out = cls.__new__(cls)
        out.steps_t, out.volume_t, out._pressure = steps, volume_mm3, pressure_kpa
        out._params, out._arrays = None, {}
        return out

    @classmethod
    def deferred(cls, params: ChamberParams, steps: tuple[float, ...],
                 volume_mm3: tuple[float, ...]) -> ChamberState:
        """A state whose pressures are solved (by ``params``) on first use."""
        out = cls.__new__(cls)
        out.steps_t, out.volume_t = steps, volume_mm3
        out._pressure, out._params, out._arrays = None, params, {}
        return out

    @property
    def pressure_t(self) -> tuple[float, ...]:
        """Gauge pressures (kPa) as floats (solved now if deferred)."""
        if self._pressure is None:
            assert self._params is not None
            self._pressure = tuple(_pressure(self._params, i, v, 0.0)
                                   for i, v in enumerate(self.volume_t))
        return self._pressure

    def _array(self, name: str, values: tuple[float, ...]) -> FloatArray:
        arr = self._arrays.get(name)
        if arr is None:
            arr = np.array(values, dtype=float)
            arr.setflags(write=False)
            self._arrays[name] = arr
        return arr

    @property
    def steps(self) -> FloatArray:
        """Stepper positions (3,) steps."""
        return self._array("steps", self.steps_t)

    @property
    def volume_mm3(self) -> FloatArray:
        """Volume delivered to each chamber (3,) mm^3."""
        return self._array("volume", self.volume_t)

    @property
    def pressure_kpa(self) -> FloatArray:
        """Gauge pressure of each chamber (3,) kPa."""
        return self._array("pressure", self.pressure_t)

    def elongation_t(self, params: ChamberParams) -> tuple[float, ...]:
        """Chamber elongations (mm) as floats: e = e_max tanh(p/p_s)."""
        return tuple(em * math.tanh(p / ps) for em, p, ps in zip(
            params.max_elongation_mm, self.pressure_t, params.saturation_pressure_kpa,
            strict=True))

    def __repr__(self) -> str:
        return (f"ChamberState(steps={list(self.steps_t)}, volume_mm3={list(self.volume_t)}, "
                f"pressure_kpa={list(self.pressure_t)})")


def _floats(values: ArrayLike) -> tuple[float, ...]:
    if isinstance(values, tuple) and all(type(v) is float for v in values):
        return values
    if isinstance(values, list) and all(type(v) is float for v in values):
        return tuple(values)
    return tuple(np.asarray(values, dtype=float).ravel().tolist())


def solve_pressure_kpa(volume_mm3: float, area_mm2: float, max_elongation_mm: float,
                       saturation_kpa: float, initial_air_mm3: float, p_atm_kpa: float,
                       guess_kpa: float = 0.0) -> float:
    """Gauge pressure p >= 0 (kPa) with A e_max tanh(p/p_s) + V0 p/(p_atm + p) = v.

    g(p) is increasing and concave, so Newton converges (from below monotonically). The C
    FMU uses the same iteration; ``v <= 0`` gives 0.
    """
    if volume_mm3 <= 0.0:
        return 0.0
    ae = area_mm2 * max_elongation_mm
    if volume_mm3 >= ae + initial_air_mm3:
        raise ValueError(f"delivered volume {volume_mm3:.6g} mm^3 exceeds what the chamber and "
                         f"its {initial_air_mm3:.6g} mm^3 of air can take (infinite pressure)")
    p = max(guess_kpa, 0.0)
    for _ in range(NEWTON_MAX_ITER):
        t = math.tanh(p / saturation_kpa)
        q = p_atm_kpa + p
        g = ae * t + initial_air_mm3 * p / q - volume_mm3
        dg = ae * (1.0 - t * t) / saturation_kpa + initial_air_mm3 * p_atm_kpa / (q * q)
        p_new = max(p - g / dg, 0.0)
        if abs(p_new - p) <= NEWTON_RTOL * (1.0 + p):
            return p_new
        p = p_new
    return p


def elongation_mm(params: ChamberParams, pressure_kpa: ArrayLike) -> FloatArray:
    """Chamber elongation e = e_max tanh(p/p_s) (3,) mm."""
    p = np.asarray(pressure_kpa, dtype=float)
    return np.asarray(params.max_elongation_mm) * np.tanh(p / np.asarray(
        params.saturation_pressure_kpa))


def equilibrium(params: ChamberParams, steps: ArrayLike) -> ChamberState:
    """Settled state (lag done) for stepper positions (3,) steps."""
    s = np.asarray(steps, dtype=float)
    v = params.volume_per_step_mm3 * s
    p = [_pressure(params, i, float(v[i]), 0.0) for i in range(3)]
    return ChamberState(s, v, np.array(p))


def _pressure(params: ChamberParams, i: int, v: float, guess: float) -> float:
    return solve_pressure_kpa(v, params.chamber_area_mm2, params.max_elongation_mm[i],
                              params.saturation_pressure_kpa[i],
                              params.initial_air_volume_mm3[i],
                              params.atmospheric_pressure_kpa, guess)


def step(params: ChamberParams, state: ChamberState, command_steps: ArrayLike, dt_s: float,
         max_speed: Sequence[float], lower: Sequence[float], upper: Sequence[float]
         ) -> ChamberState:
    """Advance dt_s: slew + clamp the steppers, lag the volume, solve the pressure.

    ``command_steps`` (3,) steps; max_speed steps/s; lower/upper stepper limits (steps).
    """
    if not (math.isfinite(dt_s) and dt_s >= 0):
        raise ValueError(f"dt_s must be finite and >= 0, got {dt_s}")
    cmd = (command_steps.tolist() if isinstance(command_steps, np.ndarray)
           else [float(c) for c in np.asarray(command_steps, dtype=float).ravel()])
    if len(cmd) != 3 or not all(math.isfinite(c) for c in cmd):
        raise ValueError(f"actuator_command must be 3 finite values, got {cmd}")
    tau = params.time_constant_s
    decay = math.exp(-dt_s / tau) if tau > 0 else 0.0
    vps = params.volume_per_step_mm3
    area, p_atm = params.chamber_area_mm2, params.atmospheric_pressure_kpa
    pos0, vol0, p0 = state.steps_t, state.volume_t, state.pressure_t
    steps, vols, press = [0.0] * 3, [0.0] * 3, [0.0] * 3
    for i in range(3):
        pos = pos0[i]
        d = max_speed[i] * dt_s
        pos = min(max(pos + min(max(cmd[i] - pos, -d), d), lower[i]), upper[i])
        v_syr = vps * pos
        v = v_syr + (vol0[i] - v_syr) * decay
        steps[i], vols[i] = pos, v
        press[i] = solve_pressure_kpa(v, area, params.max_elongation_mm[i],
                                      params.saturation_pressure_kpa[i],
                                      params.initial_air_volume_mm3[i], p_atm, p0[i])
    return ChamberState(tuple(steps), tuple(vols), tuple(press))


def advance(params: ChamberParams, state: ChamberState, command_steps: Sequence[float],
            n_steps: int, dt_s: float, max_speed: Sequence[float], lower: Sequence[float],
            upper: Sequence[float], tick: int = 0
            ) -> tuple[ChamberState, ChamberState | None]:
    """``n_steps`` x ``step`` with a constant command; (end state, state after step ``tick``).

    ``command_steps``: 3 finite floats (checked by the caller). The stepper slews step by step
    while it moves; once it holds, the lag is closed form (v_syr constant). Pressures are
    deferred (solved on first use). ``tick`` in 1..n_steps also returns the state after that
    step (for the rod body's zero-order hold), else None.
    """
    tau = params.time_constant_s
    decay = math.exp(-dt_s / tau) if tau > 0 else 0.0
    vps = params.volume_per_step_mm3
    if n_steps == 1:  # one step (the 1 kHz sampling case): the loop below, unrolled
        pos_t, vol_t = state.steps_t, state.volume_t
        one_s, one_v = [0.0] * 3, [0.0] * 3
        for i in range(3):
            pos, d = pos_t[i], max_speed[i] * dt_s
            pos = min(max(pos + min(max(command_steps[i] - pos, -d), d), lower[i]), upper[i])
            v_syr = vps * pos
            one_s[i], one_v[i] = pos, v_syr + (vol_t[i] - v_syr) * decay
        end = ChamberState.deferred(params, tuple(one_s), tuple(one_v))
        return end, (end if tick == 1 else None)
    steps, vols, t_steps, t_vols = [0.0] * 3, [0.0] * 3, [0.0] * 3, [0.0] * 3
    for i in range(3):
        pos, v, c = state.steps_t[i], state.volume_t[i], command_steps[i]
        lo, hi, d = lower[i], upper[i], max_speed[i] * dt_s
        goal = min(max(c, lo), hi)
        k = 0
        while k < n_steps and pos != goal:
            pos = min(max(pos + min(max(c - pos, -d), d), lo), hi)
            v_syr = vps * pos
            v = v_syr + (v - v_syr) * decay
            k += 1
            if k == tick:
                t_steps[i], t_vols[i] = pos, v
        if k < n_steps:  # holding: v_syr constant, exact geometric decay
            v_syr = vps * pos
            if tick > k:
                t_steps[i], t_vols[i] = pos, v_syr + (v - v_syr) * decay ** (tick - k)
            v = v_syr + (v - v_syr) * decay ** (n_steps - k)
        steps[i], vols[i] = pos, v
    end = ChamberState.deferred(params, tuple(steps), tuple(vols))
    at_tick = ChamberState.deferred(params, tuple(t_steps), tuple(t_vols)) if tick > 0 else None
    return end, at_tick


class OneStep:
    """``advance(..., n_steps=1, ...)`` for one time step and set of limits, with its constants
    (lag decay, step sizes) computed once: the 1 kHz sampling hot path. Same arithmetic."""

    __slots__ = ("params", "dt_s", "decay", "limits")

    def __init__(self, params: ChamberParams, dt_s: float, max_speed: Sequence[float],
                 lower: Sequence[float], upper: Sequence[float]) -> None:
        tau = params.time_constant_s
        self.params, self.dt_s = params, dt_s
        self.decay = math.exp(-dt_s / tau) if tau > 0 else 0.0
        self.limits = tuple(zip([v * dt_s for v in max_speed], lower, upper, strict=True))

    def __call__(self, state: ChamberState, command_steps: Sequence[float]) -> ChamberState:
        """The state one step on (pressures deferred), the command 3 finite floats."""
        vps, decay = self.params.volume_per_step_mm3, self.decay
        steps, vols = [], []
        for pos, vol, c, (d, lo, hi) in zip(state.steps_t, state.volume_t, command_steps,
                                            self.limits, strict=True):
            # min(max(pos + min(max(c - pos, -d), d), lo), hi) of `advance`, as comparisons:
            # the same floats (signed zeros too, as min/max keep the first of equals), without
            # six builtin calls per chamber
            move = c - pos
            if move > d:
                move = d
            elif move < -d:
                move = -d
            pos = pos + move
            if pos < lo:
                pos = lo
            elif pos > hi:
                pos = hi
            v_syr = vps * pos
            steps.append(pos)
            vols.append(v_syr + (vol - v_syr) * decay)
        return ChamberState.deferred(self.params, tuple(steps), tuple(vols))


def air_work_bound_mj(params: ChamberParams, state: ChamberState) -> FloatArray:
    """Upper bound of the work done on the air (3,) mJ: p_abs V0 ln(V0/V_gas) (isothermal).

    With V_gas = V0 - (v - A e) the air's compressed volume. Non-negative by construction;
    tests use it for the energy bounds (the chamber's own elastic energy is on top).
    """
    e = elongation_mm(params, state.pressure_kpa)
    compressed = np.asarray(state.volume_mm3) - params.chamber_area_mm2 * e
    v0 = np.asarray(params.initial_air_volume_mm3)
    return params.atmospheric_pressure_kpa * v0 * np.log(v0 / (v0 - compressed)) * 1e-3
