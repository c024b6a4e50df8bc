"""The shared controller checks: a plant is there, its actuators are the model's, and
per-actuator parameters have one value per actuator (each error names what is wrong)."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from hil.components import Controller, PlantInfo
from hil.errors import HilError

CATHETER = PlantInfo(("knob_rad", "rotation_rad", "insertion_mm"), (-1, -1, -1), (1, 1, 1),
                     (0, 0, 0), 1000.0)


def test_require_plant_returns_it_or_names_the_controller_and_both_actuator_sets() -> None:
    ctx = SimpleNamespace(plant=CATHETER)
    assert Controller.require_plant(ctx, "c", CATHETER.actuator_names) is CATHETER  # type: ignore[arg-type]
    with pytest.raises(HilError, match="controller 'x' needs a plant"):
        Controller.require_plant(SimpleNamespace(plant=None), "controller 'x'")  # type: ignore[arg-type]
    with pytest.raises(HilError, match=r"drives s1, s2, s3; the plant has knob_rad, rotation_rad"):
        Controller.require_plant(ctx, "controller 'x'", ("s1", "s2", "s3"))  # type: ignore[arg-type]


def test_per_actuator_values_need_one_each_and_empty_means_unset() -> None:
    Controller.check_per_actuator((), CATHETER, "controller.max_step")
    Controller.check_per_actuator((1.0, 2.0, 3.0), CATHETER, "controller.max_step")
    with pytest.raises(HilError, match=r"controller.max_step: expected 3 values .* got 2"):
        Controller.check_per_actuator((1.0, 2.0), CATHETER, "controller.max_step")
