"""Bad values and bad files a user can pass get one clear error naming the key or file, never a
traceback mid-run or a run that ends in garbage (issue 8, section 3). Schema and loaders only:
no run, fast."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.errors import ScenarioError
from hil.scenario import load

ROOT = Path(__file__).resolve().parents[2]


def _scenario(name: str) -> str:
    return str(ROOT / "scenarios" / f"{name}.toml")


@pytest.mark.parametrize(("scenario", "override", "key"), [
    ("ch3-cc-square", "controller.length_mm=0.0", "controller.length_mm"),
    ("ch3-cc-square", "controller.length_mm=-1.0", "controller.length_mm"),
    ("ch3-cc-square", "controller.tendon_spacing_mm=0.0", "controller.tendon_spacing_mm"),
    ("ch3-cc-circle", "controller.chamber_offset_mm=0.0", "controller.chamber_offset_mm"),
    ("ch3-cc-circle", "controller.steps_per_mm=[0.0, 100.0, 100.0]", "controller.steps_per_mm"),
    ("ch6-elephant", "controller.length_mm=0.0", "controller.length_mm"),
    ("ch6-occlusion", "fusers.gtsam.kinematics.length_mm=-1.0",
     "fusers.gtsam.kinematics.length_mm"),
])
def test_a_cc_model_length_must_be_positive(scenario: str, override: str, key: str) -> None:
    """A zero length ran to exit 0 with a frozen robot; a zero tendon spacing raised mid-run."""
    with pytest.raises(ScenarioError) as info:
        load(_scenario(scenario), [override], quick=True)
    assert info.value.key == key
    assert "> 0" in info.value.expected
