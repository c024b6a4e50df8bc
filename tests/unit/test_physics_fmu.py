"""Chamber actuator physics, our source FMU (build + validate) and the fmpy FMU adapters."""

from __future__ import annotations

import math
import zipfile
from pathlib import Path

import numpy as np
import pytest

from devices.physics import chamber
from devices.physics.fmu_build import build_fmu, validate
from devices.physics.fmu_plant import CHAMBER_INPUTS, FmuChamberActuator, FmuError, FmuSlave
from devices.physics.pneumatic_3ch import Pneumatic3ChamberParams, Pneumatic3ChamberRobot
from hil.run import run_scenario
from hil.scenario.loader import validate as validate_scenario

P = chamber.ChamberParams()
LIMITS = ((1000.0,) * 3, (0.0,) * 3, (1500.0,) * 3)


@pytest.fixture(scope="module")
def fmu_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Built from the sources into a fresh cache dir, as on a fresh machine."""
    path = build_fmu(tmp_path_factory.mktemp("fmu-cache"))
    assert path.is_file() and path.suffix == ".fmu"
    return path


# ----------------------------------------------------------------------- chamber physics


def test_elongation_is_nonlinear_saturating_and_differs_per_chamber() -> None:
    steps = np.linspace(0.0, 1500.0, 31)
    e = np.array([chamber.elongation_mm(P, chamber.equilibrium(P, [s] * 3).pressure_kpa)
                  for s in steps])
    assert np.all(np.diff(e, axis=0) > 0)  # monotone in volume
    assert np.all(e < np.asarray(P.max_elongation_mm))  # saturating law
    secant = e[1:] / steps[1:, None]  # steps -> mm is not the constant 1/alpha of Eq. 6.41
    assert np.ptp(secant[:, 0]) / secant[:, 0].mean() > 0.05
    assert len({round(float(v), 6) for v in e[-1]}) == 3  # manufacturing spread
    big = chamber.solve_pressure_kpa(1500.0, P.chamber_area_mm2, 16.0, 30.0, 1500.0, 101.325)
    assert math.isfinite(big) and big > 10 * P.atmospheric_pressure_kpa
    with pytest.raises(ValueError, match="exceeds"):
        chamber.solve_pressure_kpa(1e9, P.chamber_area_mm2, 16.0, 30.0, 1500.0, 101.325)
    with pytest.raises(ValueError, match="upper_limits"):
        Pneumatic3ChamberParams(actuator="native", upper_limits=(4000.0, 1500.0, 1500.0))


def test_volume_pressure_and_energy_bounds() -> None:
    rng = np.random.default_rng(7)
    state = chamber.equilibrium(P, [0.0, 0.0, 0.0])
    for _ in range(400):
        state = chamber.step(P, state, rng.uniform(-500, 2500, 3), 0.01, *LIMITS)
        e = chamber.elongation_mm(P, state.pressure_kpa)
        v_max = P.volume_per_step_mm3 * 1500.0
        assert np.all(state.steps >= 0) and np.all(state.steps <= 1500.0)
        assert np.all(state.volume_mm3 >= -1e-12) and np.all(state.volume_mm3 <= v_max + 1e-9)
        assert np.all(state.pressure_kpa >= 0)
        # the delivered air goes into the chamber's length or compresses the air: A e <= v
        assert np.all(P.chamber_area_mm2 * e <= state.volume_mm3 + 1e-9)
        # the air's compression work is bounded by p_abs_max * (compressed volume)
        work = chamber.air_work_bound_mj(P, state)
        compressed = state.volume_mm3 - P.chamber_area_mm2 * e
        p_abs = P.atmospheric_pressure_kpa + state.pressure_kpa
        assert np.all(work >= -1e-12) and np.all(work <= p_abs * compressed * 1e-3 + 1e-12)


def test_first_order_lag_settles_with_tau() -> None:
    tau = P.time_constant_s
    state = chamber.equilibrium(P, [1000.0, 1000.0, 1000.0])
    state = chamber.ChamberState(state.steps, np.zeros(3), np.zeros(3))  # volume still to come
    target = P.volume_per_step_mm3 * 1000.0
    for _ in range(int(round(tau / 1e-3))):
        state = chamber.step(P, state, [1000.0] * 3, 1e-3, *LIMITS)
    np.testing.assert_allclose(state.volume_mm3, target * (1 - math.exp(-1)), rtol=1e-9)


def test_stepper_speed_saturates() -> None:
    state = chamber.equilibrium(P, [0.0, 0.0, 0.0])
    state = chamber.step(P, state, [1e6, -10.0, 50.0], 0.02, *LIMITS)
    np.testing.assert_allclose(state.steps, [20.0, 0.0, 20.0])
    with pytest.raises(ValueError, match="actuator_command"):
        chamber.step(P, state, [1.0, 2.0], 0.01, *LIMITS)
    with pytest.raises(ValueError, match="saturation_pressure_kpa"):
        chamber.ChamberParams(saturation_pressure_kpa=(1.0, 0.0, 1.0))


# --------------------------------------------------------------------------------- FMU


def test_fmu_builds_and_validates_from_sources(fmu_path: Path) -> None:
    validate(fmu_path)  # raises on any fmpy.validate_fmu problem
    with zipfile.ZipFile(fmu_path) as zf:
        names = zf.namelist()
    assert "modelDescription.xml" in names and "sources/syringe_chamber.c" in names
    assert any(n.startswith("binaries/") and n.endswith(".so") for n in names)
    assert build_fmu(fmu_path.parent.parent) == fmu_path  # cached by source hash


def test_native_and_fmu_actuator_agree(fmu_path: Path) -> None:
    act = FmuChamberActuator(str(fmu_path), P, *LIMITS)
    slave, f_state = act.open((0.0, 0.0, 0.0))
    n_state = chamber.equilibrium(P, (0.0, 0.0, 0.0))
    rng = np.random.default_rng(11)
    worst = 0.0
    try:
        cmd = np.zeros(3)
        for k in range(3000):
            if k % 50 == 0:  # a 20 Hz controller
                cmd = rng.uniform(0.0, 1600.0, 3)
            n_state = chamber.step(P, n_state, cmd, 1e-3, *LIMITS)
            f_state = act.step(slave, cmd, 1e-3)
            for name in ("steps", "volume_mm3", "pressure_kpa"):
                worst = max(worst, float(np.max(np.abs(getattr(n_state, name)
                                                       - getattr(f_state, name)))))
    finally:
        slave.close()
    assert worst <= 1e-6


def test_fmu_errors_name_the_problem(fmu_path: Path, tmp_path: Path) -> None:
    with pytest.raises(FmuError, match="no Real variable 'nope'"):
        FmuSlave(fmu_path, ["nope"], [])
    with pytest.raises(FmuError, match="causality 'output'"):
        FmuSlave(fmu_path, ["stepper1_steps"], [])

    def rewrite(dest: Path, old: str, new: str) -> Path:
        with zipfile.ZipFile(fmu_path) as zi, zipfile.ZipFile(dest, "w") as zo:
            for item in zi.infolist():
                data = zi.read(item.filename)
                if item.filename == "modelDescription.xml":
                    data = data.replace(old.encode(), new.encode())
                zo.writestr(item, data)
        return dest

    v3 = rewrite(tmp_path / "v3.fmu", 'fmiVersion="2.0"', 'fmiVersion="3.0"')
    with pytest.raises(FmuError, match="FMI version 3.0 is not supported"):
        FmuSlave(v3, list(CHAMBER_INPUTS), [])
    bad_guid = rewrite(tmp_path / "guid.fmu", "c0ffee000641", "c0ffee000642")
    with pytest.raises(FmuError, match="instantiation failed"):
        FmuSlave(bad_guid, list(CHAMBER_INPUTS), [])
    with pytest.raises(FmuError, match="not found"):
        Pneumatic3ChamberRobot(Pneumatic3ChamberParams(actuator="fmu:/nonexistent.fmu"))
    (tmp_path / "junk.fmu").write_bytes(b"not a zip")
    with pytest.raises(FmuError, match="not a readable FMU"):
        FmuSlave(tmp_path / "junk.fmu", [], [])


def _scenario(plant: dict, duration_s: float = 12.0) -> dict:
    return {
        "name": "fmu-vs-native", "seed": 1, "duration_s": duration_s,
        "physics_rate_hz": 1000.0,
        "plant": {"type": "soft_pneumatic_3ch", "length_mm": 90.0, **plant},
        "controller": {"type": "cc_model", "model": "pneumatic_3ch", "length_mm": 90.0,
                       "kp": 1.0, "max_step": [50.0, 50.0, 50.0]},
        "reference": {"path": "circle", "size_mm": 30.0, "plane": "xy",
                      "offset_mm": [-15.0, 0.0, 95.0], "period_s": 60.0, "rate_hz": 20.0},
        "metrics": {"start_s": 6.0},
    }


def test_scenario_with_fmu_actuator_equals_native(fmu_path: Path) -> None:
    native = run_scenario(validate_scenario(_scenario({"body": "rod", "actuator": "native"})))
    fmu = run_scenario(validate_scenario(_scenario({"body": "rod",
                                                    "actuator": f"fmu:{fmu_path}"})))
    for key, value in native.metrics.items():
        assert fmu.metrics[key] == pytest.approx(value, abs=1e-6), key
    assert native.metrics["tracking_error_mean_mm"] < 5.0  # converged onto the circle


def test_generic_fmu_plant_runs_in_a_scenario(fmu_path: Path) -> None:
    sc = _scenario({}, duration_s=3.0)
    sc["plant"] = {"type": "fmu", "path": str(fmu_path)}
    sc["controller"] = {"type": "cc_model", "model": "pneumatic_3ch", "length_mm": 90.0}
    sc["metrics"] = {"start_s": 1.0}
    result = run_scenario(validate_scenario(sc))
    assert result.metrics["control_steps"] > 10
    assert math.isfinite(result.metrics["tracking_error_mean_mm"])


def test_relative_fmu_path_resolves_from_the_scenario_file(fmu_path: Path, tmp_path: Path,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    import shutil
    import tomllib

    (tmp_path / "models").mkdir()
    shutil.copy(fmu_path, tmp_path / "models" / "chamber.fmu")
    scenario = tmp_path / "s.toml"
    scenario.write_text("""
name = "rel-fmu"
duration_s = 0.5
[plant]
type = "soft_pneumatic_3ch"
body = "rod"
actuator = "fmu:models/chamber.fmu"
[controller]
type = "cc_model"
model = "pneumatic_3ch"
length_mm = 90.0
[reference]
path = "circle"
plane = "xy"
""")
    assert tomllib.loads(scenario.read_text())["plant"]["actuator"].startswith("fmu:models")
    monkeypatch.chdir(tmp_path / "models")  # not where the scenario is
    from hil.scenario import load

    result = run_scenario(load(str(scenario)))
    assert result.metrics["control_steps"] >= 9
