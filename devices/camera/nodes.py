"""Graph nodes of the tip camera: the emulator (plant -> MJPEG bytes) and the driver.

Simulated time: `CameraEmulatorNode` runs at ``rate_hz``, renders the scene at the latest
``PlantState`` tip pose, and sends the stream bytes on its ``wire`` link (a response head when a
connection starts, then one part per frame, exactly as on the TCP stream). `CameraDriverNode`
decodes whatever arrives on ``wire`` (memory link or `HttpStreamLink`) and emits ``frames``.
All state lives in the contexts; noise and drops come from ``ctx.rng``.
"""

from __future__ import annotations

import time
from typing import Literal

import numpy as np

from devices.camera import codec
from devices.camera.driver import CameraDriver
from devices.camera.emulator import CameraEmulator, EmulatorState
from devices.camera.messages import CameraFrame
from hil.messages import PlantState
from hil.node import Context, Node


class CameraEmulatorNode(Node):
    """Emulated tip camera: renders the scene at the tip pose, streams MJPEG parts."""

    def __init__(self, name: str, emulator: CameraEmulator) -> None:
        super().__init__(name)
        self.emulator = emulator
        self.declare_input("plant", PlantState)
        self.declare_link("wire", self._on_wire)
        self.declare_periodic(1.0 / emulator.config.rate_hz, self._capture, name="capture")

    def initial_state(self, rng: np.random.Generator) -> EmulatorState:
        return self.emulator.initial_state()

    def _on_wire(self, ctx: Context, data: bytes) -> None:
        """Requests from the client side are not needed: the stream starts by itself."""

    def _capture(self, ctx: Context) -> None:
        plant = ctx.latest("plant")
        if not isinstance(plant, PlantState):
            return  # no pose yet (the plant's first state arrives right after t = 0)
        cap = self.emulator.capture(ctx.state, ctx.time_s, plant.tip_position_mm,
                                    plant.tip_rotation, ctx.rng)
        if cap.part is None:
            return
        chunks = [codec.encode_response_head(self.emulator.config.boundary)] \
            if cap.new_connection else []
        chunks.append(cap.part)
        latency = self.emulator.config.faults.latency_s

        def send(c: Context, data: list[bytes] = chunks) -> None:
            for chunk in data:
                c.send("wire", chunk)

        if latency > 0:
            ctx.schedule(latency, send)
        else:
            send(ctx)


class CameraDriverNode(Node):
    """Tip-camera driver: MJPEG stream bytes -> CameraFrame (BGR image, counter, sample time).

    ``device_clock = "utc"``: X-Timestamp is Unix time (a real camera server or ``hil serve
    camera``), mapped to graph time with the offset taken at start, as the FBG driver does;
    ``"graph"``: it already is graph time (our emulator in simulated time).
    """

    def __init__(self, name: str, boundary: str = codec.BOUNDARY,
                 device_clock: Literal["graph", "utc"] = "graph") -> None:
        super().__init__(name)
        self.boundary = boundary
        self.device_clock = device_clock
        self.declare_output("frames", CameraFrame)
        self.declare_link("wire", self._on_wire)

    def initial_state(self, rng: np.random.Generator) -> CameraDriver:
        return CameraDriver(self.boundary)

    def start(self, ctx: Context) -> None:
        if self.device_clock == "utc":
            ctx.state.clock_offset_s = time.time() - ctx.time_s

    def _on_wire(self, ctx: Context, data: bytes) -> None:
        for frame in ctx.state.feed(data, ctx.time_s):
            ctx.emit("frames", frame)
