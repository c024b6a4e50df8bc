"""``advance(state, command, n, dt)`` equals n x ``step`` for every plant; the rod body is lazy."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from devices.physics import soft_rod
from devices.physics.catheter_plant import CatheterPlantParams, CatheterRobot
from devices.physics.fmu_build import build_fmu
from devices.physics.pneumatic_3ch import Pneumatic3ChamberParams, Pneumatic3ChamberRobot
from devices.physics.state import RobotState
from devices.physics.tendon_planar import TendonPlanarParams, TendonPlanarRobot

DT = 1e-3


@pytest.fixture(scope="module")
def fmu_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Our actuator FMU built from the sources (into a fresh cache dir)."""
    return build_fmu(tmp_path_factory.mktemp("fmu-cache"))
NS = (0, 1, 2, 7, 10, 11, 50, 137)


def soft(**kw: object) -> Callable[[], Pneumatic3ChamberRobot]:
    return lambda: Pneumatic3ChamberRobot(Pneumatic3ChamberParams(**kw))  # type: ignore[arg-type]


MODELS: dict[str, Callable[[], object]] = {
    "tendon": lambda: TendonPlanarRobot(TendonPlanarParams()),
    "ideal_cc": soft(),
    "ideal_rod": soft(body="rod"),
    "native_cc": soft(actuator="native"),
    "native_rod": soft(actuator="native", body="rod"),
    "catheter": lambda: CatheterRobot(CatheterPlantParams()),
    "catheter_wide_knob": lambda: CatheterRobot(CatheterPlantParams(
        lower_limits=(-2.5, -6.0, -170.0), upper_limits=(2.5, 6.0, 170.0),
        max_actuator_speed=(3.0, 1.5, 10.0))),
}


def commands(model: object, seed: int) -> Iterator[np.ndarray]:
    """Commands inside and well outside the limits (the plants clamp)."""
    lo, hi = model.actuator_limits()  # type: ignore[attr-defined]
    span = hi - lo
    rng = np.random.default_rng(seed)
    while True:
        yield rng.uniform(lo - 0.3 * span, hi + 0.3 * span)


def same_state(model: object, a: RobotState, b: RobotState) -> None:
    np.testing.assert_allclose(a.actuator_position, b.actuator_position, rtol=1e-9, atol=1e-9)
    assert a.time_s == pytest.approx(b.time_s, rel=1e-12, abs=1e-12)
    for name in ("distal",):
        if hasattr(a, name):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-9, atol=1e-9)
    ca, cb = getattr(a, "chamber", None), getattr(b, "chamber", None)
    if ca is not None:
        for name in ("steps", "volume_mm3", "pressure_kpa"):
            np.testing.assert_allclose(getattr(ca, name), getattr(cb, name), rtol=1e-9,
                                       atol=1e-9)
    if getattr(a, "body_elongation_mm", None) is not None:
        assert a.body_time_s == pytest.approx(b.body_time_s, abs=1e-12)
        np.testing.assert_allclose(a.body_elongation_mm, b.body_elongation_mm, rtol=1e-9,
                                   atol=1e-12)


def stepped(model: object, state: RobotState, cmd: np.ndarray, n: int) -> RobotState:
    for _ in range(n):
        state = model.step(state, cmd, DT)  # type: ignore[attr-defined]
    return state


@pytest.mark.parametrize("name", sorted(MODELS))
def test_advance_equals_n_steps(name: str) -> None:
    model = MODELS[name]()
    cmds = commands(model, 5)
    state = model.initial_state()  # type: ignore[attr-defined]
    for k in range(12):
        cmd = next(cmds)
        n = NS[k % len(NS)]
        a = model.advance(state, cmd, n, DT)  # type: ignore[attr-defined]
        b = stepped(model, state, cmd, n)
        same_state(model, a, b)
        if n == 0:
            assert a is state
        np.testing.assert_allclose(model.tip_position_mm(a),  # type: ignore[attr-defined]
                                   model.tip_position_mm(b),  # type: ignore[attr-defined]
                                   atol=1e-6)
        state = a


@pytest.mark.parametrize("name", sorted(MODELS))
def test_advance_from_a_start_outside_the_limits(name: str) -> None:
    model = MODELS[name]()
    lo, hi = model.actuator_limits()  # type: ignore[attr-defined]
    outside = RobotState(hi + 0.2 * (hi - lo))
    for cmd in (lo - 1.0, hi + 1.0, (lo + hi) / 2):
        for n in (1, 2, 30):
            same_state(model, model.advance(outside, cmd, n, DT),  # type: ignore[attr-defined]
                       stepped(model, outside, cmd, n))


def test_advance_checks_its_arguments() -> None:
    model = MODELS["native_rod"]()
    state = model.initial_state()  # type: ignore[attr-defined]
    with pytest.raises(ValueError, match="actuator_command"):
        model.advance(state, [1.0, 2.0], 3, DT)  # type: ignore[attr-defined]
    with pytest.raises(ValueError, match="actuator_command"):
        model.advance(state, [1.0, np.nan, 2.0], 3, DT)  # type: ignore[attr-defined]
    with pytest.raises(ValueError, match="n_steps"):
        model.advance(state, [1.0, 2.0, 3.0], -1, DT)  # type: ignore[attr-defined]
    with pytest.raises(ValueError, match="dt_s"):
        model.advance(state, [1.0, 2.0, 3.0], 2, -DT)  # type: ignore[attr-defined]


def test_fmu_actuator_advance_equals_steps(fmu_path: Path) -> None:
    model = Pneumatic3ChamberRobot(Pneumatic3ChamberParams(actuator=f"fmu:{fmu_path}",
                                                           body="rod"))
    twin = Pneumatic3ChamberRobot(Pneumatic3ChamberParams(actuator=f"fmu:{fmu_path}",
                                                          body="rod"))
    a, b = model.initial_state(), twin.initial_state()  # two FMU instances, same inputs
    try:
        cmds = commands(model, 2)
        for n in (1, 0, 13, 50, 7, 100):
            cmd = next(cmds)
            a = model.advance(a, cmd, n, DT)
            b = stepped(twin, b, cmd, n)
            same_state(model, a, b)
        np.testing.assert_allclose(model.tip_position_mm(a), twin.tip_position_mm(b),
                                   atol=1e-6)
    finally:
        model.close(a)
        twin.close(b)


class CountingSolve:
    """Wraps the real soft_rod.solve and counts the calls."""

    def __init__(self) -> None:
        self.calls = 0
        self.real = soft_rod.solve

    def __call__(self, *args: object, **kw: object) -> soft_rod.RodSolution:
        self.calls += 1
        return self.real(*args, **kw)  # type: ignore[arg-type]


def test_rod_body_is_lazy_and_cached_per_tick(monkeypatch: pytest.MonkeyPatch) -> None:
    counter = CountingSolve()
    monkeypatch.setattr(soft_rod, "solve", counter)
    model = Pneumatic3ChamberRobot(Pneumatic3ChamberParams(actuator="native", body="rod"))
    state = model.initial_state()
    for _ in range(100):  # stepping and advancing never solve the rod
        state = model.step(state, [900.0, 300.0, 0.0], DT)
    state = model.advance(state, [900.0, 300.0, 0.0], 250, DT)
    assert counter.calls == 0
    first = model.tip_position_mm(state)
    assert counter.calls == 1
    for _ in range(9):  # a 1 kHz reader within the same 100 Hz body tick
        model.backbone_mm(state, 20)
        model.tip_rotation(state)
        state = model.advance(state, [900.0, 300.0, 0.0], 1, DT)
        np.testing.assert_array_equal(model.tip_position_mm(state), first)
    assert counter.calls == 1
    state = model.advance(state, [900.0, 300.0, 0.0], 1, DT)  # the next tick
    model.tip_position_mm(state)
    assert counter.calls == 2 and model.rod_solves == 2


def test_lazy_rod_body_equals_a_fresh_solve_at_the_tick() -> None:
    model = Pneumatic3ChamberRobot(Pneumatic3ChamberParams(actuator="native", body="rod"))
    state = model.initial_state()
    for cmd, n in (([1200.0, 0.0, 300.0], 437), ([100.0, 900.0, 700.0], 95)):
        state = model.advance(state, cmd, n, DT)
        assert state.body_time_s == pytest.approx(0.43 if n == 437 else 0.53)
        q0, length = model._free_q(state.body_elongation_mm)
        p = model.params
        fresh = soft_rod.solve(p.rod, q0, length, p.chamber_offset_mm, model._gravity_only)
        np.testing.assert_allclose(model.tip_position_mm(state), fresh.tip_mm, atol=1e-5)
        np.testing.assert_allclose(model.backbone_mm(state, 12),
                                   soft_rod.backbone(fresh.q, fresh.segment_length_mm, 12),
                                   atol=1e-5)


@pytest.mark.parametrize("name", ["tendon", "ideal_cc", "ideal_rod", "native_rod", "catheter"])
def test_stepped_and_advanced_trajectories_agree(name: str) -> None:
    """A 20 Hz controller's schedule: step 50 x with the body read every step (the rod then
    solves at every 100 Hz tick, as the eager plant did) vs advance 50 + lazy outputs."""
    stepper, lazy = MODELS[name](), MODELS[name]()
    a, b = stepper.initial_state(), lazy.initial_state()  # type: ignore[attr-defined]
    cmds = commands(stepper, 9)
    worst = 0.0
    for _ in range(60):
        cmd = next(cmds)
        for _ in range(50):
            a = stepper.step(a, cmd, DT)  # type: ignore[attr-defined]
            stepper.tip_position_mm(a)  # type: ignore[attr-defined]
        b = lazy.advance(b, cmd, 50, DT)  # type: ignore[attr-defined]
        tip_a = stepper.tip_position_mm(a)  # type: ignore[attr-defined]
        tip_b = lazy.tip_position_mm(b)  # type: ignore[attr-defined]
        worst = max(worst, float(np.max(np.abs(tip_a - tip_b))))
    # rod: Newton stops at a curvature update of tolerance_per_mm; over the ~100 mm body that
    # moves the tip by up to ~L^2 * tol (~1e-3 mm); the CC/closed forms agree to rounding
    tol = Pneumatic3ChamberParams().rod.tolerance_per_mm * 100.0**2 if "rod" in name else 1e-6
    assert worst < tol


@pytest.mark.parametrize("actuator", ["native", "fmu"])
def test_one_step_path_is_bit_identical_to_the_general_one(actuator: str,
                                                           request: pytest.FixtureRequest
                                                           ) -> None:
    """The rod plant's lean 1-step path (chamber.OneStep, or one FMU step) gives exactly the
    floats and body ticks of the general ``advance`` path, limits and held steppers included."""
    spec = "native" if actuator == "native" else f"fmu:{request.getfixturevalue('fmu_path')}"
    fast_model, general_model = soft(actuator=spec, body="rod")(), soft(actuator=spec,
                                                                         body="rod")()
    general_model._lean_rod = False  # the general path for every call
    cmds = commands(fast_model, 11)
    fast, general = fast_model.initial_state(), general_model.initial_state()
    ticks = 0
    for k in range(400):
        if k % 37 == 0:  # held commands in between: the steppers reach and hold them
            cmd = next(cmds)
        fast = fast_model.advance(fast, cmd, 1, DT)
        general = general_model.advance(general, cmd, 1, DT)
        assert fast.actuator_position.tolist() == general.actuator_position.tolist()
        assert (fast.chamber.steps_t, fast.chamber.volume_t) == (
            general.chamber.steps_t, general.chamber.volume_t)
        assert fast.time_s == general.time_s
        assert (fast.body_time_s, fast.body_elongation_mm) == (
            general.body_time_s, general.body_elongation_mm)
        ticks += fast.body_time_s == fast.time_s
    assert ticks == 40  # 100 Hz body ticks in 0.4 s
    fast_model.close(fast)
    general_model.close(general)


@pytest.mark.parametrize("name", ["catheter", "catheter_wide_knob", "ideal_cc", "native_cc"])
def test_advance_rows_equals_advance_row_by_row(name: str) -> None:
    """``advance_rows`` (how the plant node follows a drives' track) gives the floats of
    ``advance`` called once per row, from a start outside the limits too."""
    model = MODELS[name]()
    cmds = commands(model, 7)
    lo, hi = model.actuator_limits()  # type: ignore[attr-defined]
    for start in (model.initial_state(), RobotState(hi + 0.2 * (hi - lo))):  # type: ignore
        for counts in ([1] * 40, [3, 1, 0, 17, 1, 1, 250, 2], [1]):
            rows = np.array([next(cmds) for _ in counts])
            many = model.advance_rows(start, rows, counts, DT)  # type: ignore[attr-defined]
            one = start
            for row, n in zip(rows, counts, strict=True):
                one = model.advance(one, row, n, DT)  # type: ignore[attr-defined]
            assert many.time_s == one.time_s
            np.testing.assert_array_equal(many.actuator_position, one.actuator_position)
            if hasattr(one, "distal"):
                np.testing.assert_array_equal(many.distal, one.distal)  # type: ignore
            if getattr(one, "chamber", None) is not None:
                for f in ("steps", "volume_mm3", "pressure_kpa"):
                    np.testing.assert_array_equal(getattr(many.chamber, f),  # type: ignore
                                                  getattr(one.chamber, f))  # type: ignore
    with pytest.raises(ValueError, match="finite"):
        model.advance_rows(start, np.full((1, 3), np.nan), [1], DT)  # type: ignore[attr-defined]
    with pytest.raises(ValueError, match="shape"):
        model.advance_rows(start, np.zeros((2, 3)), [1], DT)  # type: ignore[attr-defined]
