"""``em_tip``: the robot tip pose from one EM sensor (NDI Aurora), with its covariance.

The sensor is glued near the tip (§6.6.1 uses the EM tracker as the reference of the SLAM
pose). Its pose arrives from the Aurora driver in the robot base frame; the tip is the sensor
position moved by the sensor-to-tip lever arm in the sensor frame:
``p_tip = p_sensor - R_sensor · offset``. The lever arm is the *nominal* mounting offset
(the lab's drawing, not the emulator's value), so its error shows up in the estimate, as it
would on the bench. The covariance is isotropic: the datasheet RMS (0.48-0.8 mm, REFERENCE.md)
is the 3-D RMS, so each axis has variance ``rms² / 3``, plus the lever-arm uncertainty per axis.
Readings flagged missing or out of volume give no estimate: a pose outside the field is never
passed on as a good one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from scipy.spatial.transform import Rotation

from devices.em_tracker.messages import EmSensorPose
from hil.components import AssemblyContext, Estimator
from hil.messages import Message, PoseEstimate, frozen_array
from hil.node import Context, Node


@dataclass(frozen=True)
class EmTipParams:
    """Which sensor, its nominal mounting, and the datasheet accuracy."""

    sensor: str = "em.sensor0"
    """The EM sensor output by scenario name (``<device>.sensor<k>``)."""
    sensor_offset_mm: tuple[float, float, float] = (0.0, 0.0, -5.0)
    """Nominal sensor position in the tip frame (mm), from the mounting drawing."""
    offset_std_mm: float = 0.2
    """Uncertainty of that mounting offset (mm, 1 sigma per axis): a pivot-calibrated mount;
    raise it for an offset taken from the drawing alone."""
    position_rms_mm: float = 0.7
    """Datasheet position RMS of the tracker (mm); 0.48-0.8 mm for a 6-DoF Aurora sensor."""

    def __post_init__(self) -> None:
        for name in ("offset_std_mm", "position_rms_mm"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")


class EmTipNode(Node):
    """EmSensorPose in, PoseEstimate of the tip out (same sample time, no added latency)."""

    def __init__(self, name: str, params: EmTipParams) -> None:
        super().__init__(name)
        self.offset = np.asarray(params.sensor_offset_mm, dtype=float)
        var = params.position_rms_mm ** 2 / 3.0 + params.offset_std_mm ** 2
        self.cov = frozen_array(np.eye(3) * var)
        self.declare_input("sensor", EmSensorPose, on_message=self._on_sensor)
        self.declare_output("pose", PoseEstimate)

    def _on_sensor(self, ctx: Context, msg: Message) -> None:
        assert isinstance(msg, EmSensorPose)
        if msg.missing or msg.out_of_volume:
            return
        w, x, y, z = msg.quaternion_wxyz
        rot = Rotation.from_quat([x, y, z, w]).as_matrix()
        tip = np.asarray(msg.position_mm) - rot @ self.offset
        ctx.emit("pose", PoseEstimate(t_sample_s=msg.t_sample_s, position_mm=frozen_array(tip),
                                      rotation=frozen_array(rot), position_cov_mm2=self.cov))


class EmTip(Estimator):
    """Tip pose from one EM sensor with a nominal lever arm (registered as ``em_tip``)."""

    Params: ClassVar[type] = EmTipParams

    @classmethod
    def add(cls, name: str, params: Any, ctx: AssemblyContext) -> dict[str, str]:
        ctx.builder.add(EmTipNode(name, params))
        ctx.builder.connect(ctx.output(params.sensor, f"estimators.{name}.sensor"),
                            f"{name}.sensor")
        return {"pose": f"{name}.pose"}
