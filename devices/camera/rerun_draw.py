"""How tip-camera frames are drawn (``continuum_hil.drawings`` entry point ``camera``).

``camera/image``: the frame as JPEG (`rr.EncodedImage`), at the recorder's video rate (the
frames are decimated before they are queued), never as raw pixels.
"""

from __future__ import annotations

import cv2
import rerun as rr

from devices.camera.messages import CameraFrame
from hil.dashboard.draw import Canvas, Drawings, Tap, qualified

JPEG_QUALITY = 80


def draw_frame(canvas: Canvas, tap: Tap, msg: CameraFrame) -> None:
    ok, jpeg = cv2.imencode(".jpg", msg.image, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        return
    entity = qualified("camera", tap.component, "camera")
    canvas.state["camera_shape"] = msg.image.shape
    canvas.log(f"{entity}/image", rr.EncodedImage(contents=jpeg.tobytes(),
                                                  media_type="image/jpeg"))


DRAWINGS = Drawings(messages={CameraFrame: draw_frame}, video={CameraFrame})
