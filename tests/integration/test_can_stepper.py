"""Protocol-level: the drives run as `serve` processes behind the socketcand hub process;
stock canopen (`BaseNode402`) and our master connect through python-can's socketcand."""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable, Iterator

import canopen
import numpy as np
import pytest
from canopen.profiles.p402 import BaseNode402

from devices.can_stepper.device import Cia402Drives, Cia402Params
from devices.can_stepper.driver import Cia402Master, MasterConfig, Phase, run_master_on_bus
from devices.can_stepper.od import EDS_PATH
from hil.clock import WallClock
from hil.device import AssemblyContext
from hil.graph import GraphBuilder
from hil.links.can import open_bus
from hil.messages import ActuatorCommand, ActuatorState, PlantState, frozen_array
from hil.node import Context, Node
from hil.process import spawn_module, stop_process
from hil.runtime import Runtime

#: Deadline for a server process to print its address (s): generous for a slow, busy machine.
START_S = 30.0
#: Longest wall time a real-time run may take (s); runs end as soon as their condition holds.
RUN_MAX_S = 60.0
#: Generous bound on SYNC-to-driver latency (s); a few ms here.
LATENCY_MAX_S = 0.5
#: Longest wait for one protocol step (an SDO answer, a state change, a move) (s).
WAIT_S = 20.0


class FakePlant(Node):
    """Offers the PlantState output the device's emulator would read (unused here)."""

    def __init__(self) -> None:
        super().__init__("plant")
        self.declare_output("state", PlantState)


class Commander(Node):
    """Fixed targets every 50 ms; records the measured actuator state; stops the clock once
    the measured positions equal the targets."""

    def __init__(self, targets: list[float], clock: WallClock | None = None) -> None:
        super().__init__("ctrl")
        self.targets = targets
        self.clock = clock
        self.declare_output("command", ActuatorCommand)
        self.declare_input("measured", ActuatorState, on_message=self._on_measured)
        self.declare_periodic(0.05, self._tick)

    def initial_state(self, rng: object) -> list[ActuatorState]:
        return []

    def _on_measured(self, ctx: Context, msg: ActuatorState) -> None:
        ctx.state.append(msg)
        if self.clock is not None and list(msg.position) == self.targets:
            self.clock.stop()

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
    assert "CiA 402 drives" in line and url in line  # printed once it is on the bus
    return proc


@pytest.fixture
def network(hub_url: str) -> Iterator[canopen.Network]:
    net = canopen.Network(open_bus(hub_url))
    net.connect()
    try:
        yield net
    finally:
        net.sync.stop()
        net.disconnect()


def patient(node: BaseNode402) -> BaseNode402:
    """Stock canopen waits 0.3 s for an SDO answer and 0.4-0.8 s for a state change: right for
    a real bus, too short for emulated drives on a slow, busy machine. Wait up to `WAIT_S`."""
    node.sdo.RESPONSE_TIMEOUT = WAIT_S / 4
    node.TIMEOUT_SWITCH_STATE_FINAL = node.TIMEOUT_SWITCH_OP_MODE = WAIT_S
    node.TIMEOUT_SWITCH_STATE_SINGLE = WAIT_S / 2
    # not TIMEOUT_RESET_FAULT: reset_from_fault always waits it out (canopen's FIXME), and the
    # state change after it is bounded by TIMEOUT_SWITCH_STATE_FINAL
    node.TIMEOUT_CHECK_TPDO = 1.0
    return node


def wait_until(condition: Callable[[], bool], what: str, timeout_s: float = WAIT_S) -> None:
    """Poll ``condition`` every 10 ms; fail naming ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"{what}: not within {timeout_s} s"
        time.sleep(0.01)


def bring_up(net: canopen.Network, node_id: int) -> BaseNode402:
    node = patient(BaseNode402(node_id, str(EDS_PATH)))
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
        node.rpdo[2]["Profile velocity"].raw = 1000
        node.sdo[0x6083].raw = 4000
        node.sdo[0x6084].raw = 4000
        target = 1500  # a move of ~1.75 s: still running when the first statuswords come
        node.rpdo[2]["Target position"].raw = target
        node.rpdo[2].transmit()  # on the wire before the new set-point bit (another thread)
        node.controlword = 0x3F  # new set-point, change set immediately
        deadline = time.monotonic() + WAIT_S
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
        node.rpdo[2].transmit()
        node.controlword = 0x3F
        # the log, not emcy.wait(): that one misses an EMCY that came before the call
        wait_until(lambda: any(e.code == 0x8611 for e in node.emcy.log), "EMCY 0x8611")
        err = next(e for e in node.emcy.log if e.code == 0x8611)
        assert err.register & 0x01
        deadline = time.monotonic() + WAIT_S
        while node.state != "FAULT":
            assert time.monotonic() < deadline
            node.tpdo[1].wait_for_reception(0.1)
        assert node.sdo[0x603F].raw == 0x8611
        node.reset_from_fault()
        assert node.state == "OPERATION ENABLED"
        wait_until(lambda: any(e.code == 0 for e in node.emcy.log), "EMCY 0x0000 (error reset)")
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
        assert now < RUN_MAX_S, f"timed out: {marks}, {master.events[-5:]}"
        return "killed" in marks and all(d.heartbeat_lost for d in master.drives.values())

    try:
        run_master_on_bus(bus, master, 0.01, until, on_cycle=on_cycle)
    finally:
        bus.shutdown()
        stop_process(proc)
    assert "reached" in marks
    # after the kill, each drive is declared lost once, by the master's own rule: no heartbeat
    # for heartbeat_timeout_s (a loaded machine may run that check late, never early). A busy
    # machine may also delay a heartbeat past the timeout before the kill ("heartbeat back").
    timeout_s = master.config.heartbeat_timeout_s
    for n, d in master.drives.items():
        lost_at = [t for t, node, what in master.events
                   if node == n and what == "heartbeat lost" and t >= marks["killed"]]
        assert len(lost_at) == 1, master.events
        assert d.last_heartbeat_s is not None
        assert timeout_s < lost_at[0] - d.last_heartbeat_s < timeout_s + 2.0
        assert lost_at[0] - marks["killed"] < RUN_MAX_S
    assert master.stats["emcy"] == 0


def test_base_node402_sees_no_heartbeat_after_kill(hub_url: str,
                                                  network: canopen.Network) -> None:
    proc = serve(hub_url, "--nodes", "1")
    try:
        node = patient(BaseNode402(1, str(EDS_PATH)))
        network.add_node(node)
        node.nmt.state = "PRE-OPERATIONAL"
        node.sdo[0x1017].raw = 50
        assert node.nmt.wait_for_heartbeat(WAIT_S) == "PRE-OPERATIONAL"
        proc.kill()
        proc.wait(WAIT_S)

        def silent() -> bool:
            """No heartbeat for 0.3 s (6 periods); the hub may still pass on a few sent before
            the kill, on a busy machine."""
            try:
                node.nmt.wait_for_heartbeat(0.3)
            except canopen.nmt.NmtError as exc:
                assert "No boot-up or heartbeat" in str(exc)
                return True
            return False

        wait_until(silent, "heartbeats stop after the kill")
    finally:
        stop_process(proc)


def test_driver_node_in_real_time_through_the_hub(hub_url: str) -> None:
    """Swap-in: the same device/driver node, its wire bound to the hub instead of memory.

    Runs until the measured positions reach the targets (at most `RUN_MAX_S`), not for a fixed
    time; checks what the master reports, not how many cycles this machine managed.
    """
    proc = serve(hub_url, "--nodes", "3")
    targets = [300.0, -200.0, 100.0]
    try:
        b = GraphBuilder()
        b.add(FakePlant())
        clock = WallClock()
        b.add(Commander(targets, clock))
        ctx = AssemblyContext(b, "plant.state", ("s1", "s2", "s3"), 1, {}, ".")
        params = Cia402Params(link=hub_url, profile_velocity_steps_s=3000,
                              profile_acceleration_steps_s2=6000)
        outs = Cia402Drives.add("drives", params, ctx)
        assert set(outs) == {"state", "command"}  # no emulator: the drives are another process
        b.connect(outs["state"], "ctrl.measured")
        b.connect("ctrl.command", "drives.command")  # the loop closes through the bus
        rt = Runtime(b.build(), clock, 1)
        rt.run(RUN_MAX_S)
        states = rt.contexts["ctrl"].state
        master = rt.contexts["drives"].state.master
        assert states and list(states[-1].position) == targets, master.events[-5:]
        assert all(d.phase is Phase.RUN and d.state == "OPERATION ENABLED"
                   for d in master.drives.values())
        # every sample is stamped with its SYNC time, in order, and arrives after it
        t_sample = np.array([s.t_sample_s for s in states])
        latency = np.array([s.t_arrival_s for s in states]) - t_sample
        assert np.all(np.diff(t_sample) > 0) and np.all(latency > 0)
        assert np.median(latency) < LATENCY_MAX_S
        # each TPDO2 answers one SYNC (tpdo_missed counts TPDOs later than the next SYNC:
        # a property of this machine's scheduling, not of the bus, so it is not bounded here)
        assert 0 < master.stats["sync_to_tpdo_count"] <= 3 * master.sync_count
        assert master.stats["emcy"] == 0 and master.stats["bad_frames"] == 0
    finally:
        assert stop_process(proc) == 0
