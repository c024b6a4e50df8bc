"""How EM sensor poses are drawn (``continuum_hil.drawings`` entry point ``em_tracker``).

``world/em/sensor_k``: the sensor frame as the driver reports it, in the robot base frame (the
frame of the backbone; the driver registers the field-generator reading by its own
``base_in_field_mm``, never by the emulator's truth), with its RMS error as a time series
``metrics/em/sensor_k/rms_error_mm``; a missing or out-of-volume reading leaves the last frame
and puts a line in ``events``.
"""

from __future__ import annotations

import numpy as np
import rerun as rr

from devices.em_tracker.messages import EmSensorPose
from hil.dashboard.draw import Canvas, Drawings, Tap, index_suffix, qualified


def draw_sensor(canvas: Canvas, tap: Tap, msg: EmSensorPose) -> None:
    sensor = index_suffix(tap.port)
    entity = f"{qualified('world/em', tap.component, 'em')}/{sensor}"
    bad = bool(msg.missing or msg.out_of_volume)
    key = f"em_bad/{tap.prefix}"
    if bad != canvas.state.get(key, False):
        canvas.state[key] = bad
        what = "missing / out of volume" if bad else "back in volume"
        canvas.log("events", rr.TextLog(f"[em] {tap.component}.{tap.port}: {what}",
                                        level="WARN" if bad else "INFO"))
    if bad or not np.all(np.isfinite(msg.position_mm)):
        return
    canvas.scalar(f"metrics/em/{sensor}/rms_error_mm", msg.rms_error_mm)
    if not canvas.scene_due(entity):
        return
    w, x, y, z = np.asarray(msg.quaternion_wxyz, dtype=float)
    canvas.rec.log(entity, rr.Transform3D(translation=msg.position_mm,
                                          quaternion=rr.Quaternion(xyzw=[x, y, z, w])),
                   rr.Points3D([[0.0, 0.0, 0.0]], radii=0.7, colors=[(255, 200, 0)]))


DRAWINGS = Drawings(messages={EmSensorPose: draw_sensor})
