"""A varying tip load as a schedule, and how an image task held up under it (§4.3.3.4).

The water balloon of thesis §4.3.3.4 loads the robot tip with 6 g, then water fast and slowly,
then empties. The scenario states that as ``tip_mass`` disturbances (``mass_g`` reached from
``from_g`` over ``ramp_s`` after ``start_s``, removed at ``end_s``; several add up), the rule
of `devices.physics.disturbances.soft_robot_loads`, restated here because ``hil`` imports no
device module (a unit test checks both agree). The task evaluates that schedule, never the
plant: the load and its rate go into the trace with the target (`LoadedImageTarget`), and
`load_metrics` scores the pixel error against them:

* ``load.slow_max_px``: the largest true pixel error while the load changes at a rate
  ``0 < |rate| <= max_rate_pct_s`` (% of the robot's own mass per second; the thesis: < 12 px
  at <= 9.6 %/s), and ``load.slow_s``, how long the load changed that slowly;
* ``load.fast_max_px``: the same while it changes faster;
* ``load.recovery_s``: from the end of the last unloading (the first row after the load last
  fell: the balloon empty) until the error is below ``bound_px`` and stays there for
  ``hold_s`` (NaN if it never does).

A jump (``ramp_s`` = 0, or an event removed at ``end_s`` with mass on it) has no finite rate
and belongs to no window; a fall still counts as an unloading for ``load.recovery_s``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hil.tasks.base import FloatArray
from hil.tasks.image import ImageTarget


@dataclass(frozen=True, kw_only=True, eq=False)
class LoadedImageTarget(ImageTarget):
    """An image target with the scheduled extra tip load at its time (for scoring only)."""

    tip_load_g: float
    """Extra tip mass of the scenario's ``tip_mass`` schedule (g)."""
    load_rate_g_s: float
    """Its rate of change (g/s); 0 at a jump."""


@dataclass(frozen=True)
class LoadRamp:
    """One ``tip_mass`` event: ``from_g`` -> ``mass_g`` over ``ramp_s`` from ``start_s``."""

    start_s: float
    end_s: float
    from_g: float
    mass_g: float
    ramp_s: float

    def mass_at(self, t_s: float, *, left: bool = False) -> float:
        """Its mass at ``t_s`` (g); ``left``: the limit from before ``t_s`` (what a drop at
        ``t_s`` drops from)."""
        inside = (self.start_s < t_s <= self.end_s) if left else (
            self.start_s <= t_s < self.end_s)
        if not inside:
            return 0.0
        if self.ramp_s <= 0:
            return self.mass_g
        frac = min((t_s - self.start_s) / self.ramp_s, 1.0)
        return self.from_g + (self.mass_g - self.from_g) * frac

    def rate_at(self, t_s: float) -> float:
        ramping = self.ramp_s > 0 and self.start_s <= t_s < min(self.start_s + self.ramp_s,
                                                                self.end_s)
        return (self.mass_g - self.from_g) / self.ramp_s if ramping else 0.0


@dataclass(frozen=True)
class TipLoadSchedule:
    """The scenario's extra tip mass over time: the sum of its ``tip_mass`` events."""

    ramps: tuple[LoadRamp, ...] = ()

    @classmethod
    def from_disturbances(cls, disturbances: Mapping[str, Sequence[Any]]) -> TipLoadSchedule:
        """From the scenario's time line (kind -> disturbances with start_s, end_s, params)."""
        ramps = []
        for d in disturbances.get("tip_mass", []):
            p = d.params
            try:
                mass = float(p.get("mass_g", 0.0))
                start = mass if p.get("from_g") is None else float(p["from_g"])
                ramp = float(p.get("ramp_s", 0.0))
            except (TypeError, ValueError) as exc:
                raise ValueError(f"disturbance 'tip_mass' (start_s = {d.start_s}): mass_g, "
                                 f"from_g and ramp_s must be numbers ({exc})") from None
            ramps.append(LoadRamp(float(d.start_s), float(d.end_s), start, mass, ramp))
        return cls(tuple(ramps))

    def mass_g(self, t_s: float) -> float:
        return sum(r.mass_at(t_s) for r in self.ramps)

    def rate_g_s(self, t_s: float) -> float:
        return sum(r.rate_at(t_s) for r in self.ramps)


def unloaded_s(t_s: FloatArray, load_g: FloatArray) -> float:
    """When the load last fell (s): the first row after the last decrease; NaN if never."""
    falls = np.flatnonzero(np.diff(load_g) < -1e-9)
    return float(t_s[falls[-1] + 1]) if len(falls) else math.nan


def load_metrics(t_s: FloatArray, error_px: FloatArray, load_g: FloatArray,
                 rate_g_s: FloatArray, robot_mass_g: float, max_rate_pct_s: float,
                 bound_px: float, hold_s: float = 1.0) -> dict[str, float]:
    """The ``load.*`` metrics (module docstring) from rows of time, pixel error, scheduled
    load (g) and its rate (g/s)."""
    rate_pct = 100.0 * np.abs(rate_g_s) / robot_mass_g
    ok = np.isfinite(error_px)
    slow = ok & (rate_pct > 0) & (rate_pct <= max_rate_pct_s)
    fast = ok & (rate_pct > max_rate_pct_s)
    dt = float(np.median(np.diff(t_s))) if len(t_s) > 1 else 0.0
    out = {"load.max_rate_pct_s": float(np.max(rate_pct)) if len(rate_pct) else 0.0,
           "load.slow_s": float(np.count_nonzero(slow)) * dt,
           "load.slow_max_px": float(np.max(error_px[slow])) if np.any(slow) else math.nan,
           "load.fast_max_px": float(np.max(error_px[fast])) if np.any(fast) else math.nan}
    out["load.recovery_s"] = recovery_s(t_s, error_px, unloaded_s(t_s, load_g), bound_px,
                                        hold_s)
    return out


def recovery_s(t_s: FloatArray, error_px: FloatArray, after_s: float, bound_px: float,
               hold_s: float) -> float:
    """Time from ``after_s`` until the error is below ``bound_px`` for ``hold_s`` (s); NaN
    if it never is (or there is no ``after_s``)."""
    if not math.isfinite(after_s):
        return math.nan
    idx = np.flatnonzero(t_s >= after_s)
    below = error_px[idx] < bound_px  # NaN (feature behind the camera) is not below
    for j, i in enumerate(idx):
        if not below[j]:
            continue
        later = idx[j:][t_s[idx[j:]] <= t_s[i] + hold_s]
        if t_s[idx[-1]] >= t_s[i] + hold_s and np.all(error_px[later] < bound_px):
            return float(t_s[i] - after_s)
    return math.nan
