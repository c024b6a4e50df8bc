"""Graph nodes: the emulated interrogator (plant -> bytes) and the driver (bytes -> FbgPeaks).

Both keep their run-time state in the node Context (`initial_state`), and the emulator's noise
and fault draws come from ``ctx.rng``, so a run is bit-reproducible from its seed.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from devices.fbg import codec
from devices.fbg.driver import FbgDriver
from devices.fbg.emulator import FbgEmulator, FbgEmulatorConfig, FbgEmulatorState
from devices.fbg.messages import FbgPeaks
from devices.physics.fiber import CurvatureProfile
from hil.errors import LinkError
from hil.messages import PlantState
from hil.node import Context, Node


@dataclass
class EmulatorNodeState:
    """The interrogator state plus the noise-free wavelengths of the latest plant state."""

    emu: FbgEmulatorState
    clean_nm: NDArray[np.float64]
    plant: PlantState | None = None
    backbone_mm: NDArray[np.float64] | None = None
    """The backbone the clean wavelengths were computed for (a still robot reuses them)."""


class FbgEmulatorNode(Node):
    """SmartScan emulator: scans the fiber on the plant's backbone, sends datagrams on ``wire``.

    The first scan is at t = 0, then one every scan period (which a maintenance message may
    change); before the first PlantState the fiber is straight.
    """

    def __init__(self, name: str, config: FbgEmulatorConfig) -> None:
        super().__init__(name)
        self.emulator = FbgEmulator(config)  # immutable logic; run-time state is in the context
        self.declare_input("plant", PlantState)
        self.declare_link("wire", self._on_bytes)

    def initial_state(self, rng: np.random.Generator) -> EmulatorNodeState:
        return EmulatorNodeState(self.emulator.initial_state(),
                                 self.emulator.clean_wavelengths_nm(None))

    def start(self, ctx: Context) -> None:
        ctx.schedule(0.0, self._tick)

    def _tick(self, ctx: Context) -> None:
        st: EmulatorNodeState = ctx.state
        plant = ctx.latest("plant")
        if isinstance(plant, PlantState) and plant is not st.plant:
            st.plant = plant
            if st.backbone_mm is None or not np.array_equal(plant.backbone_mm, st.backbone_mm):
                profile = CurvatureProfile.from_backbone(plant.backbone_mm)
                st.clean_nm = self.emulator.clean_wavelengths_nm(profile)
                st.backbone_mm = plant.backbone_mm
        for data in self.emulator.scan(st.emu, ctx.time_s, st.clean_nm, ctx.rng):
            ctx.send("wire", data)
        ctx.schedule(st.emu.scan_interval_us * 1e-6, self._tick)

    def _on_bytes(self, ctx: Context, data: bytes) -> None:
        st: EmulatorNodeState = ctx.state
        if not codec.looks_like_maintenance(data):
            st.emu.bad_maintenance += 1
            st.emu.last_error = f"{len(data)} bytes on the maintenance port without the cookie"
            return
        reply = self.emulator.handle_maintenance(st.emu, data)
        if reply is not None:
            ctx.send("wire", reply)


@dataclass
class DriverNodeState:
    """The driver (with its statistics) and the UTC -> graph time offset."""

    driver: FbgDriver
    utc0_s: float = 0.0
    pending_config: bytes | None = None
    sent_config: list[bytes] = field(default_factory=list)


class FbgDriverNode(Node):
    """SmartScan client: decodes datagrams on ``wire`` and emits one FbgPeaks per scan.

    ``device_clock="graph"``: the device stamps graph time (the in-memory emulator);
    ``"utc"``: it stamps UTC (a real device or ``hil serve fbg``), mapped to graph time with the
    offset taken at start. ``configure`` (maintenance bytes) is sent at start, or with the first
    datagram when the link does not know its remote yet.
    """

    def __init__(self, name: str, *, device_clock: Literal["graph", "utc"] = "graph",
                 configure: bytes | None = None, emit_late: bool = False) -> None:
        super().__init__(name)
        self.device_clock = device_clock
        self.configure = configure
        self.emit_late = emit_late
        self.declare_output("peaks", FbgPeaks)
        self.declare_link("wire", self._on_bytes)

    def initial_state(self, rng: np.random.Generator) -> DriverNodeState:
        return DriverNodeState(FbgDriver(emit_late=self.emit_late))

    def start(self, ctx: Context) -> None:
        st: DriverNodeState = ctx.state
        if self.device_clock == "utc":
            st.utc0_s = time.time() - ctx.time_s
        if self.configure is not None:
            self._send_config(ctx, self.configure)

    def _send_config(self, ctx: Context, data: bytes) -> None:
        st: DriverNodeState = ctx.state
        try:
            ctx.send("wire", data)
            st.sent_config.append(data)
            st.pending_config = None
        except LinkError:
            st.pending_config = data  # UDP link without ?remote=: send once a datagram arrives

    def _on_bytes(self, ctx: Context, data: bytes) -> None:
        st: DriverNodeState = ctx.state
        if st.pending_config is not None:
            self._send_config(ctx, st.pending_config)
        batch = st.driver.feed(data)
        if batch is None:
            return
        t = batch.t_device_s - st.utc0_s
        for f in range(batch.t_device_s.shape[0]):
            ctx.emit("peaks", FbgPeaks(t_sample_s=float(t[f]),
                                       wavelength_nm=batch.wavelength_nm[f],
                                       frame_counter=int(batch.scan_counter[f])))
