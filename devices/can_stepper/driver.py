"""Host side: a CiA 402 master for N drives on one bus.

Two ways in, both speaking only CANopen, so they work unchanged against real drives:

* `Cia402Master`: a non-blocking master, frames in / frames out, driven by explicit time. It is
  what the graph's driver node runs, over a memory link in simulated time or a ``CanLink`` in
  real time. It uses canopen's object dictionary (the shipped EDS) for the PDO mappings and
  canopen's CiA 402 transition table (``canopen.profiles.p402.State402``, as ``BaseNode402``
  walks it) for the state machine, and adds what a blocking master cannot do inside an event
  loop: NMT reset + boot-up wait, SDO configuration (heartbeat producer time 0x1017, profile
  acceleration / deceleration, the PDO mapping and SYNC transmission type), NMT start, then
  every cycle RPDO1 (controlword + mode) and
  RPDO2 (target + profile velocity) followed by SYNC; TPDO1 (statusword + mode display) and
  TPDO2 (position actual + velocity actual) come back. Profile position uses the new-set-point
  / set-point-acknowledge handshake with change-set-immediately. EMCY and heartbeat loss are
  recorded.
* `connect_node402`: stock ``canopen.Network`` + ``BaseNode402`` on a python-can bus (blocking,
  for scripts, benches and the protocol tests): SDO setup, ``setup_402_state_machine``, SYNC and
  cyclic RPDOs, ``state = 'OPERATION ENABLED'``, ``op_mode = 'PROFILED POSITION'``.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum

import can
import canopen
from canopen.profiles.p402 import BaseNode402, State402

from devices.can_stepper import codec
from devices.can_stepper.codec import CanFrame, CanFrameError, NmtCommand, NmtState
from devices.can_stepper.od import EDS_PATH, default_cob_id, default_mapping, load_od

SW_SETPOINT_ACK = 1 << 12
SW_TARGET_REACHED = 1 << 10
CW_ENABLE = 0x0F
CW_NEW_SETPOINT = 0x10
CW_IMMEDIATE = 0x20
CW_FAULT_RESET = 0x80
PP_MODE = 1


def state_name(statusword: int) -> str:
    """CiA 402 state of a statusword, by canopen's ``State402.SW_MASK``."""
    for name, (mask, value) in State402.SW_MASK.items():
        if statusword & mask == value:
            return name
    return "UNKNOWN"


def next_controlword(statusword: int, target: str = "OPERATION ENABLED") -> int | None:
    """Controlword for the next step towards ``target`` (BaseNode402's path), None if there."""
    current = state_name(statusword)
    if current == target:
        return None
    step = target if (current, target) in State402.TRANSITIONTABLE else \
        State402.next_state_indirect(current)
    return State402.TRANSITIONTABLE.get((current, step))


@dataclass(frozen=True)
class MasterConfig:
    """What the master sets up. Positions in steps; ``steps_per_unit`` scales to plant units."""

    node_ids: tuple[int, ...] = (1, 2, 3)
    steps_per_unit: tuple[float, ...] = (1.0, 1.0, 1.0)
    profile_velocity_steps_s: int = 500
    profile_acceleration_steps_s2: int = 500
    heartbeat_ms: int = 100
    #: Heartbeat loss after this long without one (s); CiA 301 consumers use ~1.5-3 periods.
    heartbeat_timeout_s: float = 0.3
    sdo_timeout_s: float = 0.5
    boot_timeout_s: float = 1.0
    #: NMT reset-communication attempts before a silent drive is marked failed.
    boot_attempts: int = 3
    #: Write the PDO configuration by SDO at start-up (else trust the drive's defaults).
    configure_pdos: bool = True
    #: Send a fault reset this long after a FAULT is seen (None: stay in FAULT).
    fault_reset_after_s: float | None = None

    def __post_init__(self) -> None:
        if len(self.steps_per_unit) != len(self.node_ids):
            raise ValueError(f"steps_per_unit needs {len(self.node_ids)} values, got "
                             f"{len(self.steps_per_unit)}")
        if any(s == 0 for s in self.steps_per_unit):
            raise ValueError("steps_per_unit must be non-zero")


class Phase(Enum):
    BOOT = "waiting for boot-up"
    CONFIGURE = "SDO configuration"
    RUN = "operational"
    FAILED = "failed"


@dataclass
class DriveView:
    """What the master knows about one drive."""

    node_id: int
    phase: Phase = Phase.BOOT
    nmt: NmtState | None = None
    statusword: int = 0
    mode_display: int = 0
    position_steps: int = 0
    velocity_steps_s: int = 0
    last_heartbeat_s: float | None = None
    heartbeat_lost: bool = False
    sdo_queue: list[tuple[int, int, bytes]] = field(default_factory=list)
    sdo_sent_s: float = 0.0
    controlword: int = 0
    target_steps: int | None = None
    sent_target_steps: int | None = None
    handshake: str = "idle"  # idle -> set (bit 4 up) -> clear (bit 4 down) -> idle
    fault_seen_s: float | None = None
    tpdo_seen: bool = False
    error: str = ""

    @property
    def state(self) -> str:
        return state_name(self.statusword)


@dataclass(frozen=True)
class EmcyEvent:
    t_s: float
    node_id: int
    code: int
    register: int


class Cia402Master:
    """The non-blocking master: ``start``/``cycle`` send, ``on_frame`` receives."""

    def __init__(self, config: MasterConfig, eds_path: str = str(EDS_PATH)) -> None:
        self.config = config
        self.drives = {n: DriveView(n) for n in config.node_ids}
        self.stats: Counter[str] = Counter()
        self.emcy: list[EmcyEvent] = []
        self.events: list[tuple[float, int, str]] = []
        self._maps = {}
        for n in config.node_ids:
            od = load_od(n, eds_path)
            self._maps[n] = {
                "rpdo1": (default_cob_id(od, 0x1400), default_mapping(od, 0x1600)),
                "rpdo2": (default_cob_id(od, 0x1401), default_mapping(od, 0x1601)),
                "tpdo1": (default_cob_id(od, 0x1800), default_mapping(od, 0x1A00)),
                "tpdo2": (default_cob_id(od, 0x1801), default_mapping(od, 0x1A01)),
            }
        self._tpdo_ids = {}
        for n, m in self._maps.items():
            for key in ("tpdo1", "tpdo2"):
                cob = m[key][0]
                if cob is not None:
                    self._tpdo_ids[cob] = (n, key)
        self._t_start = 0.0
        self._boot_attempt = 0
        self.sync_count = 0
        self.last_sync_s = 0.0
        self._fresh: set[int] = set()
        self._expected: set[int] = set()

    # -- outputs ---------------------------------------------------------------------------
    def start(self, t_s: float) -> list[CanFrame]:
        """Reset communication of every drive; configuration follows their boot-up."""
        self._t_start = t_s
        self._boot_attempt = 1
        for d in self.drives.values():
            d.phase = Phase.BOOT
        self._log(t_s, 0, "NMT reset communication")
        return self._sent([codec.nmt_frame(NmtCommand.RESET_COMMUNICATION, 0)])

    def _retry_boot(self, t_s: float) -> list[CanFrame]:
        waiting = [d for d in self.drives.values() if d.phase is Phase.BOOT]
        if not waiting or t_s - self._t_start <= self.config.boot_timeout_s:
            return []
        if self._boot_attempt >= self.config.boot_attempts:
            for d in waiting:
                d.phase = Phase.FAILED
                d.error = f"no boot-up after {self._boot_attempt} NMT resets"
                self._log(t_s, d.node_id, d.error)
            return []
        self._boot_attempt += 1
        self._t_start = t_s
        self._log(t_s, 0, f"NMT reset communication (attempt {self._boot_attempt})")
        return [codec.nmt_frame(NmtCommand.RESET_COMMUNICATION, d.node_id) for d in waiting]

    def set_target(self, node_id: int, target_steps: int) -> None:
        """Profile-position target (steps) for one drive; sent with the next cycles."""
        self.drives[node_id].target_steps = int(target_steps)

    def set_targets_units(self, positions: list[float] | tuple[float, ...]) -> None:
        """Targets in plant units, one per drive (scaled by ``steps_per_unit``)."""
        if len(positions) != len(self.config.node_ids):
            self.stats["bad_command"] += 1
            return
        for n, x, k in zip(self.config.node_ids, positions, self.config.steps_per_unit,
                           strict=True):
            self.set_target(n, round(float(x) * k))

    def reset_fault(self, node_id: int) -> None:
        """Request a fault reset (rising edge of controlword bit 7) with the next cycle."""
        self.drives[node_id].fault_seen_s = -float("inf")

    def cycle(self, t_s: float) -> list[CanFrame]:
        """One bus cycle: SDO/NMT housekeeping, RPDOs of every running drive, then SYNC."""
        out: list[CanFrame] = self._retry_boot(t_s)
        for d in self.drives.values():
            out += self._housekeeping(d, t_s)
        running = [d for d in self.drives.values() if d.phase is Phase.RUN]
        for d in running:
            out += self._rpdos(d, t_s)
        if running:
            self.stats["tpdo_missed"] += len(self._expected - self._fresh)
            self._expected = {d.node_id for d in running}
            self._fresh = set()
            self.sync_count += 1
            self.last_sync_s = t_s
            out.append(codec.sync_frame())
        return self._sent(out)

    def positions_units(self) -> list[float]:
        return [self.drives[n].position_steps / k
                for n, k in zip(self.config.node_ids, self.config.steps_per_unit, strict=True)]

    def velocities_units(self) -> list[float]:
        return [self.drives[n].velocity_steps_s / k
                for n, k in zip(self.config.node_ids, self.config.steps_per_unit, strict=True)]

    @property
    def all_enabled(self) -> bool:
        return all(d.state == "OPERATION ENABLED" for d in self.drives.values())

    @property
    def sample_complete(self) -> bool:
        """True once every running drive's TPDO2 for the last SYNC arrived."""
        running = {d.node_id for d in self.drives.values() if d.phase is Phase.RUN}
        return bool(running) and running <= self._fresh

    # -- internals -------------------------------------------------------------------------
    def _sent(self, frames: list[CanFrame]) -> list[CanFrame]:
        self.stats["frames_out"] += len(frames)
        return frames

    def _log(self, t_s: float, node: int, what: str) -> None:
        self.events.append((t_s, node, what))

    def _housekeeping(self, d: DriveView, t_s: float) -> list[CanFrame]:
        cfg = self.config
        if d.phase is Phase.CONFIGURE and d.sdo_queue and t_s - d.sdo_sent_s > cfg.sdo_timeout_s:
            index, sub, _ = d.sdo_queue[0]
            d.phase, d.error = Phase.FAILED, f"SDO 0x{index:04X}:{sub} timed out"
            self._log(t_s, d.node_id, d.error)
        if (cfg.heartbeat_ms > 0 and d.phase is Phase.RUN and not d.heartbeat_lost
                and d.last_heartbeat_s is not None
                and t_s - d.last_heartbeat_s > cfg.heartbeat_timeout_s):
            d.heartbeat_lost = True
            self.stats["heartbeat_lost"] += 1
            self._log(t_s, d.node_id, "heartbeat lost")
        return []

    def _configure(self, d: DriveView, t_s: float) -> list[CanFrame]:
        cfg = self.config
        d.phase = Phase.CONFIGURE
        d.sdo_queue = [
            (0x1017, 0, cfg.heartbeat_ms.to_bytes(2, "little")),
            (0x6083, 0, cfg.profile_acceleration_steps_s2.to_bytes(4, "little")),
            (0x6084, 0, cfg.profile_acceleration_steps_s2.to_bytes(4, "little")),
        ]
        if cfg.configure_pdos:
            d.sdo_queue += self._pdo_config(d.node_id)
        return self._next_sdo(d, t_s)

    def _pdo_config(self, node_id: int) -> list[tuple[int, int, bytes]]:
        """CiA 301 re-mapping by SDO: disable, transmission type 1 (SYNC), map, enable.

        Writes the shipped EDS's mapping, so a drive with other defaults (a real Nanotec ships
        event-driven PDOs) ends up with the PDOs this master reads and writes.
        """
        def u8(v: int) -> bytes:
            return v.to_bytes(1, "little")

        def u32(v: int) -> bytes:
            return v.to_bytes(4, "little")

        out: list[tuple[int, int, bytes]] = []
        maps = self._maps[node_id]
        for comm, map_index, key in ((0x1400, 0x1600, "rpdo1"), (0x1401, 0x1601, "rpdo2"),
                                     (0x1800, 0x1A00, "tpdo1"), (0x1801, 0x1A01, "tpdo2")):
            cob, mapping = maps[key]
            if cob is None:
                continue
            out += [(comm, 1, u32(0x8000_0000 | cob)), (comm, 2, u8(1)), (map_index, 0, u8(0))]
            out += [(map_index, k + 1, u32(m.entry)) for k, m in enumerate(mapping)]
            out += [(map_index, 0, u8(len(mapping))), (comm, 1, u32(cob))]
        return out

    def _next_sdo(self, d: DriveView, t_s: float) -> list[CanFrame]:
        if not d.sdo_queue:
            d.phase = Phase.RUN
            d.last_heartbeat_s = t_s
            self._log(t_s, d.node_id, "configured; NMT start")
            return [codec.nmt_frame(NmtCommand.START, d.node_id)]
        index, sub, value = d.sdo_queue[0]
        d.sdo_sent_s = t_s
        return [CanFrame(codec.SDO_RX_BASE + d.node_id,
                         codec.sdo_download_request(index, sub, value))]

    def _rpdos(self, d: DriveView, t_s: float) -> list[CanFrame]:
        cw = self._controlword(d, t_s)
        d.controlword = cw
        maps = self._maps[d.node_id]
        target = d.sent_target_steps if d.sent_target_steps is not None else d.position_steps
        values = {(0x6040, 0): cw, (0x6060, 0): PP_MODE, (0x607A, 0): target,
                  (0x6081, 0): self.config.profile_velocity_steps_s}
        out = []
        for key in ("rpdo2", "rpdo1"):  # target first, then the controlword that latches it
            cob, mapping = maps[key]
            if cob is not None:
                out.append(CanFrame(cob, codec.pack_pdo(mapping, values)))
        return out

    def _controlword(self, d: DriveView, t_s: float) -> int:
        sw = d.statusword
        state = d.state
        if not d.tpdo_seen:
            return 0
        if state == "FAULT":
            if d.fault_seen_s is None:
                d.fault_seen_s = t_s
            after = self.config.fault_reset_after_s
            due = d.fault_seen_s == -float("inf") or (after is not None
                                                      and t_s - d.fault_seen_s >= after)
            if due and not d.controlword & CW_FAULT_RESET:
                self.stats["fault_resets"] += 1
                return CW_FAULT_RESET
            return 0
        d.fault_seen_s = None
        if state != "OPERATION ENABLED":
            d.handshake = "idle"
            d.sent_target_steps = None
            cw = next_controlword(sw)
            return d.controlword if cw is None else cw
        cw = CW_ENABLE | CW_IMMEDIATE
        if d.handshake == "idle":
            if d.target_steps is not None and d.target_steps != d.sent_target_steps:
                d.sent_target_steps = d.target_steps
                d.handshake = "set"
                self.stats["setpoints"] += 1
        elif d.handshake == "set" and sw & SW_SETPOINT_ACK:
            d.handshake = "clear"
        elif d.handshake == "clear" and not sw & SW_SETPOINT_ACK:
            d.handshake = "idle"
        return cw | (CW_NEW_SETPOINT if d.handshake == "set" else 0)

    # -- input -----------------------------------------------------------------------------
    def on_frame(self, frame: CanFrame, t_s: float) -> list[CanFrame]:
        """Digest one received frame; returns frames to send at once (SDO / NMT sequence)."""
        self.stats["frames_in"] += 1
        try:
            return self._sent(self._on_frame(frame, t_s))
        except CanFrameError as exc:
            self.stats["bad_frames"] += 1
            self._log(t_s, 0, str(exc))
            return []

    def _on_frame(self, frame: CanFrame, t_s: float) -> list[CanFrame]:
        cid = frame.can_id
        if cid in self._tpdo_ids:
            node, key = self._tpdo_ids[cid]
            d = self.drives[node]
            values = codec.unpack_pdo(self._maps[node][key][1], frame.data)
            d.tpdo_seen = True
            if key == "tpdo1":
                d.statusword = values.get((0x6041, 0), d.statusword)
                d.mode_display = values.get((0x6061, 0), d.mode_display)
            else:
                d.position_steps = values.get((0x6064, 0), d.position_steps)
                d.velocity_steps_s = values.get((0x606C, 0), d.velocity_steps_s)
                self._fresh.add(node)
                self.stats["sync_to_tpdo_count"] += 1
            return []
        fc, node = codec.split_cob_id(cid)
        if node not in self.drives:
            return []
        d = self.drives[node]
        if fc == codec.HEARTBEAT_BASE:
            state = codec.decode_heartbeat(frame.data)
            d.last_heartbeat_s = t_s
            if d.heartbeat_lost:
                d.heartbeat_lost = False
                self._log(t_s, node, "heartbeat back")
            d.nmt = state
            if state is NmtState.BOOT_UP:
                self._log(t_s, node, "boot-up")
                if d.phase is Phase.RUN:
                    self.stats["unexpected_bootups"] += 1  # the drive rebooted
                d.tpdo_seen = False
                d.statusword = 0
                return self._configure(d, t_s)
            return []
        if fc == codec.EMCY_BASE and cid != codec.SYNC_ID:
            e = codec.decode_emcy(frame.data)
            self.emcy.append(EmcyEvent(t_s, node, e.code, e.register))
            self.stats["emcy"] += 1
            self._log(t_s, node, f"EMCY 0x{e.code:04X} register 0x{e.register:02X}")
            return []
        if fc == codec.SDO_TX_BASE and d.phase is Phase.CONFIGURE and d.sdo_queue:
            sdo = codec.decode_sdo(frame.data)
            index, sub, _ = d.sdo_queue[0]
            if (sdo.index, sdo.subindex) != (index, sub):
                return []
            if sdo.command == codec.SDO_ABORT:
                d.phase = Phase.FAILED
                d.error = f"SDO 0x{index:04X}:{sub} aborted 0x{codec.abort_code(sdo):08X}"
                self._log(t_s, node, d.error)
                return []
            d.sdo_queue.pop(0)
            return self._next_sdo(d, t_s)
        return []


def run_master_on_bus(bus: can.BusABC, master: Cia402Master, period_s: float,
                      until: Callable[[float], bool],
                      on_frame: Callable[[float, CanFrame], None] | None = None,
                      on_cycle: Callable[[float], None] | None = None) -> None:
    """Run ``master`` on a python-can bus in wall-clock time (s since the call).

    SYNC cycles every ``period_s``; ``until(t)`` ends the loop; the hooks see every received
    frame and every cycle (after its frames went out).
    """
    t0 = time.perf_counter()

    def send(frames: list[CanFrame]) -> None:
        for f in frames:
            bus.send(can.Message(arbitration_id=f.can_id, data=f.data,
                                 is_extended_id=f.extended))

    send(master.start(0.0))
    next_cycle = period_s
    while True:
        now = time.perf_counter() - t0
        if until(now):
            return
        msg = bus.recv(timeout=max(0.0, min(next_cycle - now, 0.05)))
        now = time.perf_counter() - t0
        if msg is not None and not msg.is_error_frame and msg.dlc <= 8:
            try:
                frame = CanFrame(msg.arbitration_id, bytes(msg.data[: msg.dlc]),
                                 msg.is_extended_id, msg.is_remote_frame)
            except CanFrameError:
                master.stats["bad_frames"] += 1
            else:
                send(master.on_frame(frame, now))
                if on_frame is not None:
                    on_frame(now, frame)
        if now >= next_cycle:
            send(master.cycle(now))
            if on_cycle is not None:
                on_cycle(now)
            next_cycle += period_s
            if next_cycle < now:  # fell behind: skip, do not burst
                next_cycle = now + period_s


# -- stock canopen path (blocking, real time) ---------------------------------------------------


def connect_network(url: str) -> canopen.Network:
    """A ``canopen.Network`` on the python-can bus of ``url`` (socketcand:// or virtual://)."""
    from hil.links.can import open_bus

    net = canopen.Network(open_bus(url))
    net.connect()  # with a bus already given, this only starts the notifier
    return net


def connect_node402(net: canopen.Network, node_id: int, *, sync_period_s: float = 0.01,
                    heartbeat_ms: int = 100, start_sync: bool = True,
                    eds_path: str = str(EDS_PATH)) -> BaseNode402:
    """Bring one drive to OPERATION ENABLED in profile position with stock ``BaseNode402``.

    Steps: NMT pre-operational, SDO 0x1017, ``setup_402_state_machine`` (PDO config by SDO),
    NMT operational, SYNC producer and cyclic RPDOs at ``sync_period_s`` (our PDOs are
    synchronous), ``state = 'OPERATION ENABLED'``, ``op_mode = 'PROFILED POSITION'``.
    """
    node = BaseNode402(node_id, eds_path)
    net.add_node(node)
    node.nmt.state = "PRE-OPERATIONAL"
    node.sdo[0x1017].raw = heartbeat_ms
    node.setup_402_state_machine()
    node.nmt.state = "OPERATIONAL"
    if start_sync and net.sync._task is None:
        net.sync.start(sync_period_s)
    for n in (1, 2):
        if node.rpdo[n].enabled:
            node.rpdo[n].start(sync_period_s)
    node.state = "OPERATION ENABLED"
    node.op_mode = "PROFILED POSITION"
    return node


def move_to(node: BaseNode402, target_steps: int, *, timeout_s: float = 10.0,
            window_steps: int = 10) -> tuple[int, int]:
    """One profile-position move with the bit 4 / bit 12 handshake; (position, statusword).

    Raises RuntimeError on timeout (no acknowledge, or target not reached).
    """
    node.rpdo[2]["Target position"].raw = int(target_steps)
    # the cyclic RPDOs are separate threads: send the target now, so that it is on the wire
    # before the new set-point bit (else a busy machine may latch the old target)
    node.rpdo[2].transmit()
    node.controlword = CW_ENABLE | CW_IMMEDIATE
    deadline = time.monotonic() + timeout_s
    node.controlword = CW_ENABLE | CW_IMMEDIATE | CW_NEW_SETPOINT
    while not node.statusword & SW_SETPOINT_ACK:
        if time.monotonic() > deadline:
            raise RuntimeError(f"node {node.id}: no set-point acknowledge")
        node.tpdo[1].wait_for_reception(0.1)
    node.controlword = CW_ENABLE | CW_IMMEDIATE
    node.tpdo[1].wait_for_reception(0.1)  # reached is judged on a statusword after the ack
    while True:
        node.tpdo[2].wait_for_reception(0.1)
        pos = int(node.tpdo[2]["Position actual value"].raw)
        sw = int(node.statusword)
        if sw & SW_TARGET_REACHED and not sw & SW_SETPOINT_ACK and \
                abs(pos - target_steps) <= window_steps:
            return pos, sw
        if time.monotonic() > deadline:
            raise RuntimeError(f"node {node.id}: target {target_steps} not reached "
                               f"(position {pos}, statusword 0x{sw:04X})")
