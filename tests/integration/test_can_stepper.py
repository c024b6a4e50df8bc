"""Protocol-level: the drives run as `serve` processes behind the socketcand hub process;
stock canopen (`BaseNode402`) and our master connect through python-can's socketcand."""

from __future__ import annotations

import subprocess
import time
from collections.abc import Iterator

import canopen
import pytest
from canopen.profiles.p402 import BaseNode402

from devices.can_stepper.device import Cia402Drives, Cia402Params
from devices.can_stepper.driver import Cia402Master, MasterConfig, run_master_on_bus
from devices.can_stepper.od import EDS_PATH
from hil.clock import WallClock
from hil.device import AssemblyContext
from hil.graph import GraphBuilder
from hil.links.can import open_bus
from hil.messages import ActuatorCommand, ActuatorState, PlantState, frozen_array
from hil.node import Context, Node
from hil.process import spawn_module, stop_process
from hil.runtime import Runtime

START_S = 10.0


class FakePlant(Node):
    """Offers the PlantState output the device's emulator would read (unused here)."""

    def __init__(self) -> None:
        super().__init__("plant")
        self.declare_output("state", PlantState)


class Commander(Node):
    """Fixed targets every 50 ms; records the measured actuator state."""

    def __init__(self, targets: list[float]) -> None:
        super().__init__("ctrl")
        self.targets = targets
        self.declare_output("command", ActuatorCommand)
        self.declare_input("measured", ActuatorState, on_message=lambda c, m: c.state.append(m))
        self.declare_periodic(0.05, self._tick)

    def initial_state(self, rng: object) -> list[ActuatorState]:
        return []

    def _tick(self, ctx: Context) -> None:
        ctx.emit("command", ActuatorCommand(t_sample_s=ctx.time_s,
                                            position=frozen_array(self.targets)))


@pytest.fixture(scope="module")
def hub_url() -> Iterator[str]:
    proc, addr = spawn_module("devices.can_stepper.hub", "--port", "0", deadline_s=START_S)
    try:
        host, _, port = addr.partition(":")
        assert host == "127.0.0.1" and port.isdigit()
        yield f"socketcand://{addr}/can0"
    finally:
        assert stop_process(proc) == 0


def serve(url: str, *extra: str) -> subprocess.Popen[str]:
    proc, line = spawn_module("devices.can_stepper.serve", "--can", url, *extra,
                              deadline_s=START_S)
    assert "CiA 402 drives" in line and url in line
    time.sleep(0.1)  # the hub admits a client after its join grace
    return proc


@pytest.fixture
def network(hub_url: str) -> Iterator[canopen.Network]:
    net = canopen.Network(open_bus(hub_url))
    net.connect()
    time.sleep(0.1)
    try:
        yield net
    finally:
        net.sync.stop()
        net.disconnect()


def bring_up(net: canopen.Network, node_id: int) -> BaseNode402:
    node = BaseNode402(node_id, str(EDS_PATH))
    net.add_node(node)
    node.nmt.state = "PRE-OPERATIONAL"
    node.sdo[0x1017].raw = 100  # heartbeat producer, ms
    node.setup_402_state_machine()  # reads the PDO configuration by SDO
    assert 0x6041 in node.tpdo_values and 0x6040 in node.rpdo_pointers
    node.nmt.state = "OPERATIONAL"
    net.sync.start(0.01)  # the PDOs are SYNC-driven (transmission type 1)
    node.rpdo[1].start(0.01)
    node.rpdo[2].start(0.01)
    node.state = "OPERATION ENABLED"
    assert node.state == "OPERATION ENABLED"
    node.op_mode = "PROFILED POSITION"
    assert node.op_mode == "PROFILED POSITION"
    return node


def test_base_node402_moves_a_drive_to_target(hub_url: str, network: canopen.Network) -> None:
    proc = serve(hub_url, "--nodes", "3")
    try:
        node = bring_up(network, 2)
        window = node.sdo[0x6067].raw
        node.rpdo[2]["Profile velocity"].raw = 2000
        node.sdo[0x6083].raw = 4000
        node.sdo[0x6084].raw = 4000
        target = 1500
        node.rpdo[2]["Target position"].raw = target
        node.controlword = 0x3F  # new set-point, change set immediately
        deadline = time.monotonic() + 5.0
        while not node.statusword & 0x1000:  # set-point acknowledge
            assert time.monotonic() < deadline, "no set-point acknowledge"
            node.tpdo[1].wait_for_reception(0.1)
        node.controlword = 0x2F
        node.tpdo[1].wait_for_reception(0.2)
        node.tpdo[1].wait_for_reception(0.2)
        assert not node.statusword & 0x0400  # moving: target not reached yet
        while True:
            node.tpdo[2].wait_for_reception(0.1)
            pos = node.tpdo[2]["Position actual value"].raw
            if node.statusword & 0x0400:
                break
            assert time.monotonic() < deadline, f"target not reached (position {pos})"
        assert abs(pos - target) <= window
        assert node.sdo[0x6064].raw == pos and node.state == "OPERATION ENABLED"
    finally:
        assert stop_process(proc) == 0  # SIGTERM: clean exit


def test_following_error_fault_emcy_and_reset(hub_url: str, network: canopen.Network) -> None:
    proc = serve(hub_url, "--nodes", "1", "--load", "1.5")  # stalled rotor
    try:
        node = bring_up(network, 1)
        node.sdo[0x6083].raw = 20000
        node.rpdo[2]["Profile velocity"].raw = 5000
        node.rpdo[2]["Target position"].raw = 5000
        node.controlword = 0x3F
        err = node.emcy.wait(0x8611, timeout=3.0)
        assert err is not None and err.register & 0x01
        deadline = time.monotonic() + 2.0
        while node.state != "FAULT":
            assert time.monotonic() < deadline
            node.tpdo[1].wait_for_reception(0.1)
        assert node.sdo[0x603F].raw == 0x8611
        node.reset_from_fault()
        assert node.state == "OPERATION ENABLED"
        assert node.emcy.wait(0x0000, timeout=1.0) is not None or \
            any(e.code == 0 for e in node.emcy.log)
        assert node.sdo[0x603F].raw == 0
    finally:
        assert stop_process(proc) == 0


def test_master_detects_heartbeat_loss(hub_url: str) -> None:
    """Our Cia402Master across processes: bring-up, a move, then the serve process dies."""
    proc = serve(hub_url, "--nodes", "2")
    bus = open_bus(hub_url)
    master = Cia402Master(MasterConfig(node_ids=(1, 2), steps_per_unit=(1.0, 1.0),
                                       profile_velocity_steps_s=4000,
                                       profile_acceleration_steps_s2=20000))
    marks: dict[str, float] = {}

    def on_cycle(now: float) -> None:
        if "enabled" not in marks and master.all_enabled:
            marks["enabled"] = now
            master.set_target(1, 400)
            master.set_target(2, -400)
        reached = all(abs(master.drives[n].position_steps - t) <= 10 and
                      master.drives[n].statusword & 0x0400
                      for n, t in ((1, 400), (2, -400)))
        if "enabled" in marks and "reached" not in marks and reached and \
                now - marks["enabled"] > 0.1:
            marks["reached"] = now
            proc.kill()  # the drives vanish from the bus
            marks["killed"] = now

    def until(now: float) -> bool:
        assert now < 8.0, f"timed out: {marks}, {master.events[-5:]}"
        return all(d.heartbeat_lost for d in master.drives.values())

    try:
        run_master_on_bus(bus, master, 0.01, until, on_cycle=on_cycle)
    finally:
        bus.shutdown()
        stop_process(proc)
    assert "reached" in marks
    lost_at = [t for t, _, what in master.events if what == "heartbeat lost"]
    assert len(lost_at) == 2
    assert all(0.2 < t - marks["killed"] < 0.6 for t in lost_at)
    assert master.stats["emcy"] == 0


def test_base_node402_sees_no_heartbeat_after_kill(hub_url: str,
                                                  network: canopen.Network) -> None:
    proc = serve(hub_url, "--nodes", "1")
    try:
        node = BaseNode402(1, str(EDS_PATH))
        network.add_node(node)
        node.nmt.state = "PRE-OPERATIONAL"
        node.sdo[0x1017].raw = 50
        assert node.nmt.wait_for_heartbeat(1.0) == "PRE-OPERATIONAL"
        proc.kill()
        proc.wait(5)
        time.sleep(0.1)
        with pytest.raises(canopen.nmt.NmtError, match="No boot-up or heartbeat"):
            node.nmt.wait_for_heartbeat(0.3)
    finally:
        stop_process(proc)


def test_driver_node_in_real_time_through_the_hub(hub_url: str) -> None:
    """Swap-in: the same device/driver node, its wire bound to the hub instead of memory."""
    proc = serve(hub_url, "--nodes", "3")
    try:
        b = GraphBuilder()
        b.add(FakePlant())
        b.add(Commander([300.0, -200.0, 100.0]))
        ctx = AssemblyContext(b, "plant.state", ("s1", "s2", "s3"), 1, {}, ".")
        params = Cia402Params(link=hub_url, profile_velocity_steps_s=3000,
                              profile_acceleration_steps_s2=6000)
        outs = Cia402Drives.add("drives", params, ctx)
        assert set(outs) == {"state", "command"}  # no emulator: the drives are another process
        b.connect(outs["state"], "ctrl.measured")
        b.connect("ctrl.command", "drives.command")  # the loop closes through the bus
        rt = Runtime(b.build(), WallClock(), 1)
        rt.run(1.5)
        states = rt.contexts["ctrl"].state
        assert len(states) > 80  # ~100 Hz once enabled
        assert list(states[-1].position) == [300.0, -200.0, 100.0]
        assert 0 < states[-1].t_arrival_s - states[-1].t_sample_s < 0.05
        # a loose bound: real-time scheduling on a loaded 2-core machine may miss a few cycles
        assert rt.contexts["drives"].state.master.stats["tpdo_missed"] <= 0.2 * len(states)
    finally:
        assert stop_process(proc) == 0
