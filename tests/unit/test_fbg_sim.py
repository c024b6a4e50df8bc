"""Simulated time: stub plant -> FBG emulator -> bytes on a memory link -> driver -> FbgPeaks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from devices.fbg import codec
from devices.fbg.device import FbgInterrogator, FbgParams
from devices.fbg.messages import FbgPeaks
from devices.physics.fiber import CurvatureProfile, make_fiber
from hil.clock import SimClock
from hil.device import AssemblyContext
from hil.graph import GraphBuilder
from hil.kinematics import cc_backbone
from hil.messages import PlantState
from hil.node import Context, Node
from hil.runtime import Runtime

LENGTH_MM = 90.0


def bend(t_s: float) -> tuple[float, float]:
    """Stub plant motion: curvature 1/mm and bending direction rad at time t."""
    return math.radians(70.0) * math.sin(2 * math.pi * t_s) / LENGTH_MM, 0.4 + t_s


class StubPlant(Node):
    """Emits a CC-arc PlantState at 200 Hz."""

    def __init__(self) -> None:
        super().__init__("plant")
        self.declare_output("state", PlantState)
        self.declare_periodic(1 / 200, self._step)

    def _step(self, ctx: Context) -> None:
        kappa, phi = bend(ctx.time_s)
        bb = cc_backbone(kappa, phi, LENGTH_MM, 30)
        ctx.emit("state", PlantState(t_sample_s=ctx.time_s, actuator_position=np.zeros(3),
                                     tip_position_mm=bb[-1], tip_rotation=np.eye(3),
                                     backbone_mm=bb))


class Collector(Node):
    def __init__(self) -> None:
        super().__init__("sink")
        self.declare_input("peaks", FbgPeaks, on_message=self._on)

    def initial_state(self, rng: np.random.Generator) -> list[FbgPeaks]:
        return []

    def _on(self, ctx: Context, msg: object) -> None:
        assert isinstance(msg, FbgPeaks)
        ctx.state.append(msg)


def run(seed: int, duration_s: float = 0.25, **params: object) -> tuple[Runtime, list[FbgPeaks]]:
    b = GraphBuilder()
    b.add(StubPlant())
    b.add(Collector())
    ctx = AssemblyContext(builder=b, plant_state="plant.state", plant_actuators=("a", "b", "c"),
                          seed=seed, disturbances={}, scenario_dir=".")
    outputs = FbgInterrogator.add("fbg", FbgParams(**params), ctx)  # type: ignore[arg-type]
    assert outputs == {"peaks": "fbg.peaks"}
    b.connect(outputs["peaks"], "sink.peaks")
    rt = Runtime(b.build(), SimClock(), seed)
    rt.run(duration_s)
    return rt, rt.contexts["sink"].state


def test_bytes_go_through_the_codec_and_match_the_physics() -> None:
    rt, peaks = run(seed=1)
    driver = rt.contexts["fbg"].state.driver
    emu = rt.contexts["fbg_emulator"].state.emu
    # 1 kHz, 44 scans per datagram: 251 scans in [0, 0.25] -> 5 full datagrams
    assert driver.stats.datagrams == 5 and emu.datagrams_sent == 5
    assert len(peaks) == 5 * 44
    link = rt.links[("fbg_emulator", "wire")]
    assert link.bytes_sent == 5 * 1444 + len(codec.encode_maintenance(emu_status(rt)))
    assert driver.stats.maintenance_replies == 1  # start-up configuration was answered
    assert driver.stats.device_state == codec.STATE_OPERATIONAL
    assert driver.stats.lost_frames == 0
    t = np.array([p.t_sample_s for p in peaks])
    np.testing.assert_allclose(t, np.arange(220) * 1e-3, atol=1e-9)  # from the packet stamps
    assert [p.frame_counter for p in peaks] == list(range(220))
    # every scan is the physics of the plant state the emulator saw, +-1 pm noise + codes
    fiber = make_fiber("helical_16")
    errs = []
    for p in peaks:
        # the newest plant state delivered before the scan (same-instant events queue after it)
        t_plant = (math.ceil(p.t_sample_s * 200 - 1e-9) - 1) / 200
        if t_plant < 0:
            expect = fiber.lambda0_nm()  # no plant state yet: straight fiber
        else:
            kappa, phi = bend(t_plant)
            expect = fiber.wavelengths_nm(CurvatureProfile.constant(kappa, phi, LENGTH_MM))
        errs.append((p.wavelength_nm - expect) * 1e3)
        assert p.wavelength_nm.shape == (1, 16)
    err_pm = np.array(errs)
    assert np.sqrt(np.mean(err_pm**2)) < 1.5
    assert np.abs(err_pm).max() < 6.0


def emu_status(rt: Runtime) -> codec.MaintenanceMessage:
    node = rt.graph.nodes["fbg_emulator"]
    return node.emulator.status(rt.contexts["fbg_emulator"].state.emu)  # type: ignore[attr-defined]


def test_same_seed_same_wavelengths() -> None:
    _, a = run(seed=7, duration_s=0.1)
    _, b = run(seed=7, duration_s=0.1)
    _, c = run(seed=8, duration_s=0.1)
    wa = np.stack([p.wavelength_nm for p in a])
    wb = np.stack([p.wavelength_nm for p in b])
    wc = np.stack([p.wavelength_nm for p in c])
    assert wa.shape == (88, 1, 16)
    np.testing.assert_array_equal(wa, wb)
    assert not np.array_equal(wa, wc)


def test_multicore_and_faults_in_simulated_time() -> None:
    rt, peaks = run(seed=2, duration_s=0.5, rate_hz=5000.0, fiber="multicore_3x21",
                    drop_probability=0.2, duplicate_probability=0.2, reorder_probability=0.2)
    emu = rt.contexts["fbg_emulator"].state.emu
    stats = rt.contexts["fbg"].state.driver.stats
    assert emu.scans_per_datagram == 11 and peaks[0].wavelength_nm.shape == (4, 16)
    assert np.isnan(peaks[0].wavelength_nm[3, 15])
    assert stats.newest_frame is not None
    trailing = emu.frame_count - 1 - stats.newest_frame  # dropped after the last one received
    assert stats.lost_frames == emu.dropped - trailing > 0
    assert stats.duplicated_frames == emu.duplicated > 0
    assert stats.out_of_order_frames == emu.reordered - (emu.held is not None) > 0


def test_params_are_validated() -> None:
    with pytest.raises(ValueError, match="scan rate"):
        FbgParams(rate_hz=10000.0)
    with pytest.raises(ValueError, match="scans_per_datagram"):
        FbgParams(scans_per_datagram=45)
    with pytest.raises(ValueError, match="drop_probability"):
        FbgParams(drop_probability=2.0)
