"""One CiA 402 stepper drive: object dictionary from the shipped EDS, driven by explicit time.

Pure logic, no threads, no I/O: ``boot(t)``, ``handle(frame, t)`` and ``advance(t)`` return the
CAN frames the drive puts on the bus. What it does (``research/protocols.md`` §3):

* NMT (boot-up, pre-operational / operational / stopped, reset node / communication) and a
  heartbeat producer (0x1017, ms);
* an expedited SDO server with CiA 301 abort codes (unknown object / subindex, read-only,
  write-only, length mismatch, value range, PDO mapping checks) plus the segmented upload of
  strings (0x1008, 0x100A) (`sdo_server.SdoServer`);
* RPDOs and TPDOs from the mapping objects 0x1400-0x1A03: transmission types 0..240 act on
  SYNC (RPDO data applied at the next SYNC, TPDO sent every n-th SYNC), 254/255 are
  event-driven (RPDO applied on reception, TPDO on change after the inhibit time);
* the controlword state machine (0x6040 / 0x6041, Beckhoff SSC command masks; its states
  and transitions are `cia402`), illegal commands ignored and counted;
* profile-position mode (0x6060 = 1): new-set-point (cw bit 4) / set-point-acknowledge (sw bit
  12), change-set-immediately (bit 5), relative (bit 6), halt (bit 8), target reached (sw bit
  10: |target - actual| <= 0x6067 for 0x6068 ms), profile velocity / acceleration limits;
* following error (|demand - actual| > 0x6065 for 0x6066 ms) and software position limits
  (0x607D, disabled while min == max) -> FAULT REACTION ACTIVE -> FAULT with an EMCY; fault
  reset on the rising edge of cw bit 7 (EMCY 0x0000).

Units: positions in steps, velocities in steps/s, accelerations in steps/s^2 (the SI-unit
objects 0x60A8/0x60A9 of the Nanotec EDS are not emulated).

Speed (one 1 ms motion tick is the emulator's hot path): the objects the motion and the bus
logic read every tick are mirrored in plain attributes that every OD write (SDO, RPDO, NMT
reset) refreshes; the live objects (0x6041, 0x6062, 0x6064, 0x606C, 0x60F4) are written into
the OD lazily, when something reads it. A drive whose last sub-step was a fixed point (nothing
moves, no timer runs that could change an output) is *quiet*: its sub-steps only keep the
clock (and the target-reached window time), until a write, a fault or a load change wakes it.
`next_frame_s` says how long a moving drive may advance unseen (lazy emulation,
`devices.can_stepper.nodes`).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import Any

from canopen.objectdictionary import ODArray, ODRecord, ODVariable
from canopen.objectdictionary.datatypes import SIGNED_TYPES, VISIBLE_STRING

from devices.can_stepper import codec
from devices.can_stepper.cia402 import (
    CW_FAULT_RESET,
    CW_HALT,
    CW_IMMEDIATE,
    CW_NEW_SETPOINT,
    CW_RELATIVE,
    NO_OPS,
    POWERED,
    SW_FOLLOWING_ERROR,
    SW_LIMIT,
    SW_REMOTE,
    SW_SETPOINT_ACK,
    SW_TARGET_REACHED,
    SW_VOLTAGE,
    TRANSITIONS,
    State,
    decode_command,
)
from devices.can_stepper.codec import (
    CanFrame,
    CanFrameError,
    Emcy,
    EmcyCode,
    MappedObject,
    NmtCommand,
    NmtState,
    SdoAbort,
)
from devices.can_stepper.od import EDS_PATH, load_od
from devices.can_stepper.sdo_server import SdoServer
from devices.physics.stepper import (
    ProfileState,
    StepperParams,
    brake_advance,
    profile_advance,
    quantize_steps,
)

#: Longest motion integration step (s); ``advance`` sub-steps longer gaps.
MAX_SUBSTEP_S = 1e-3
PP_MODE = 1
PDO_COMM = (0x1400, 0x1401, 0x1402, 0x1403, 0x1800, 0x1801, 0x1802, 0x1803)
_OE, _QS, _FRA = State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE


#: Objects mirrored in attributes (`Drive._refresh_hot`): motion parameters, bus settings.
MOTION_INDICES = frozenset((0x6040, 0x6061, 0x6065, 0x6066, 0x6067, 0x6068, 0x607D, 0x607F,
                            0x6081, 0x6083, 0x6084, 0x6085))
COMM_INDICES = frozenset((0x1005, 0x1014, 0x1017, 0x1400, 0x1401, 0x1402, 0x1403, 0x1800,
                          0x1801, 0x1802, 0x1803))
#: Error register (0x1001) bits set with each fault: generic + device-profile specific.
FAULT_REGISTER = 0x21
Key = tuple[int, int]


#: The live objects, recomputed from the motion state when the OD is read.
LIVE_KEYS: tuple[Key, ...] = ((0x6062, 0), (0x6064, 0), (0x606C, 0), (0x60F4, 0), (0x6041, 0))


@dataclass
class _TpdoRuntime:
    sync_count: int = 0
    last_payload: bytes | None = None
    last_sent_s: float = -math.inf
    #: OD generation at the last event check, its payload, and whether it still waits to go.
    checked_gen: int = -1
    payload: bytes = b""
    pending: bool = False


class Drive(SdoServer):
    """A CiA 402 profile-position stepper drive with node id ``node_id`` (1..127).

    ``load_fraction`` (load torque / holding torque) may be changed at any time: the following
    error grows with it and the rotor stalls at >= 1 (``devices.physics.stepper``).
    """

    #: Skip the sub-steps of a quiet drive (False: compute every one; same frames and state).
    skip_quiet = True

    def __init__(self, node_id: int, *, stepper: StepperParams | None = None,
                 load_fraction: float = 0.0, eds_path: str = str(EDS_PATH)) -> None:
        if not 1 <= node_id <= 127:
            raise ValueError(f"CANopen node id must be 1..127, got {node_id}")
        self.node_id = node_id
        self.od = load_od(node_id, eds_path)
        self.stepper = stepper or StepperParams()
        self._values: dict[Key, Any] = {}
        self._gen = 0  # bumped on every change of an OD value (event TPDO change detection)
        self._live: tuple[int, ...] = ()
        self._live_dirty = True
        self._quiet = False
        self._quiet_window = False
        self._load = 0.0
        self._tau_s = 0.0
        self._alpha_tau, self._alpha = math.nan, 1.0  # rotor alpha of a full sub-step, per tau
        self.load_fraction = load_fraction
        self._encoder_stuck_at: int | None = None
        self.errors: Counter[str] = Counter()
        self.last_error = ""
        self.illegal_commands = 0
        self.nmt = NmtState.BOOT_UP
        self.state = State.NOT_READY
        self.t_s = 0.0
        self._booted = False
        self._pending_emcy: list[CanFrame] = []
        self._segment: tuple[int, int, bytes, int, int] | None = None
        self._next_heartbeat_s = math.inf
        self.actual_steps = 0.0
        #: Counts the sub-steps that changed the rotor position or velocity (readers compare).
        self.motion_gen = 0
        self._refresh_hot()
        self._reset_motion()

    @property
    def load_fraction(self) -> float:
        """Load torque / holding torque (>= 1 stalls the rotor)."""
        return self._load

    @load_fraction.setter
    def load_fraction(self, value: float) -> None:
        self._load = float(value)
        tau = self.stepper.lag_time_constant_s / max(1.0 - max(self._load, 0.0), 1e-6)
        self._tau_s = tau  # as in `rotor_alpha`; the drive computes alpha per sub-step
        self._quiet = False

    @property
    def encoder_stuck_at(self) -> int | None:
        """Fault knob: the encoder reads this value (steps) instead of the rotor when set."""
        return self._encoder_stuck_at

    @encoder_stuck_at.setter
    def encoder_stuck_at(self, value: int | None) -> None:
        self._encoder_stuck_at = value
        self._live_dirty = True

    @property
    def store(self) -> dict[Key, Any]:
        """The OD values by (index, subindex), live objects brought up to date (read-only use:
        writes go through `_write` / `_set` so that the mirrored attributes follow)."""
        self._sync_live()
        return self._values

    @property
    def profile(self) -> ProfileState:
        """Profile generator state: demand position (steps) and velocity (steps/s)."""
        return ProfileState(self._px, self._pv)

    # -- object dictionary -----------------------------------------------------------------
    def _variables(self) -> list[ODVariable]:
        out: list[ODVariable] = []
        for obj in self.od.values():
            if isinstance(obj, ODRecord | ODArray):
                out.extend(obj[s] for s in obj)
            else:
                out.append(obj)
        return out

    def _reset_store(self, lo: int = 0x0000, hi: int = 0xFFFF) -> None:
        for var in self._variables():
            if lo <= var.index <= hi:
                default = var.value if var.value is not None else var.default
                if default is None:
                    default = "" if var.data_type == VISIBLE_STRING else 0
                self._values[(var.index, var.subindex)] = default
        self._tpdo = [_TpdoRuntime() for _ in range(4)]
        self._map_cache: dict[int, tuple[MappedObject, ...]] = {}
        self._rpdo_pending: list[bytes | None] = [None] * 4
        self._gen += 1
        self._live = ()
        self._live_dirty = True
        self._refresh_hot()

    def _refresh_hot(self, index: int | None = None) -> None:
        """Mirror the objects read every tick / every frame in attributes: all of them, or
        those that depend on ``index`` (called after every write)."""
        self._quiet = False
        if index is None:
            self._refresh_motion()
            self._refresh_comm()
        elif index == 0x6040:
            self._cw = int(self._values[(0x6040, 0)])
        elif index in MOTION_INDICES:
            self._refresh_motion()
        elif index in COMM_INDICES:
            self._refresh_comm()

    def _refresh_motion(self) -> None:
        v = self._values.get
        self._mode = int(v((0x6061, 0), 0))
        self._cw = int(v((0x6040, 0), 0))
        self._v_max = max(float(min(int(v((0x6081, 0), 0)), int(v((0x607F, 0), 0)))), 0.0)
        self._accel = max(float(int(v((0x6083, 0), 0))), 1e-9)
        self._decel = max(float(int(v((0x6084, 0), 0))), 1e-9)
        self._qs_decel = max(float(int(v((0x6085, 0), 0))), 1e-9)
        self._fe_window = int(v((0x6065, 0), 0))
        self._fe_timeout_ms = int(v((0x6066, 0), 0))
        self._pos_window = int(v((0x6067, 0), 0))
        self._pos_window_ms = int(v((0x6068, 0), 0))
        self._lim_lo, self._lim_hi = int(v((0x607D, 1), 0)), int(v((0x607D, 2), 0))

    def _refresh_comm(self) -> None:
        v = self._values.get
        self._hb_ms = int(v((0x1017, 0), 0))
        self._sync_id = int(v((0x1005, 0), 0x80)) & 0x7FF
        self._emcy_id = int(v((0x1014, 0), 0x80 + self.node_id)) & 0x7FF
        self._rpdo_ids = {int(v((0x1400 + n, 1), 0)) & 0x7FF: n for n in range(3, -1, -1)
                          if not int(v((0x1400 + n, 1), 0x8000_0000)) & 0x8000_0000}
        self._rpdo_tt = [int(v((0x1400 + n, 2), 0)) for n in range(4)]
        self._tpdo_tt = [int(v((0x1800 + n, 2), 0)) for n in range(4)]
        self._event_tpdos_on = [
            (n, int(v((0x1800 + n, 3), 0)) * 100e-6, int(v((0x1800 + n, 5), 0)))
            for n in range(4) if self._tpdo_tt[n] >= 254
            and not int(v((0x1800 + n, 1), 0x8000_0000)) & 0x8000_0000]

    def _var(self, index: int, subindex: int) -> ODVariable | SdoAbort:
        if index not in self.od:
            return SdoAbort.NO_OBJECT
        obj = self.od[index]
        if isinstance(obj, ODRecord | ODArray):
            if subindex not in obj.subindices:
                return SdoAbort.NO_SUBINDEX
            return obj[subindex]
        if subindex != 0:
            return SdoAbort.NO_SUBINDEX
        return obj

    def get(self, index: int, subindex: int = 0) -> Any:
        """Current value of an object (raw integer or string)."""
        if self._live_dirty:
            self._sync_live()
        return self._values[(index, subindex)]

    def _set(self, index: int, value: Any, subindex: int = 0) -> None:
        self._values[(index, subindex)] = value
        self._gen += 1
        self._live_dirty = True
        self._refresh_hot(index)

    # -- power-on / NMT --------------------------------------------------------------------
    def boot(self, t_s: float) -> list[CanFrame]:
        """Power on: defaults from the EDS, boot-up frame, PRE-OPERATIONAL, SWITCH ON DISABLED."""
        self.t_s = t_s
        self._reset_store()
        self._booted = True
        return self._restart(t_s)

    def _restart(self, t_s: float) -> list[CanFrame]:
        self.state = State.NOT_READY
        self._reset_motion(keep_position=True)
        self.nmt = NmtState.PRE_OPERATIONAL
        self._next_heartbeat_s = self._heartbeat_period_s(t_s)
        self.state = State.SWITCH_ON_DISABLED  # transition 1 (automatic)
        self._live_dirty = True
        return [codec.heartbeat_frame(self.node_id, NmtState.BOOT_UP)]

    def _reset_motion(self, keep_position: bool = False) -> None:
        pos = self.actual_steps if keep_position else 0.0
        self.actual_steps = pos
        self._px, self._pv = pos, 0.0
        self.active_target = quantize_steps(pos)
        self.buffered_target: int | None = None
        self.setpoint_ack = False
        self.target_reached = True
        self.limit_active = False
        self._in_window_s = math.inf
        self._fe_s = 0.0
        self._prev_cw = 0
        self._velocity = 0.0
        self._quiet = False
        self._live_dirty = True
        self.motion_gen += 1

    def _heartbeat_period_s(self, t_s: float) -> float:
        period_ms = self._hb_ms
        return t_s + period_ms / 1000.0 if period_ms > 0 else math.inf

    def _on_nmt(self, data: bytes, t_s: float) -> list[CanFrame]:
        command, node = codec.decode_nmt(data)
        if node not in (0, self.node_id):
            return []
        if command is NmtCommand.START:
            self.nmt = NmtState.OPERATIONAL
        elif command is NmtCommand.STOP:
            self.nmt = NmtState.STOPPED
        elif command is NmtCommand.ENTER_PRE_OPERATIONAL:
            self.nmt = NmtState.PRE_OPERATIONAL
        elif command is NmtCommand.RESET_NODE:
            self._reset_store()
            return self._restart(t_s)
        elif command is NmtCommand.RESET_COMMUNICATION:
            self._reset_store(0x1000, 0x1FFF)
            frames = [codec.heartbeat_frame(self.node_id, NmtState.BOOT_UP)]
            self.nmt = NmtState.PRE_OPERATIONAL
            self._next_heartbeat_s = self._heartbeat_period_s(t_s)
            return frames
        return []

    # -- frames in -------------------------------------------------------------------------
    def handle(self, frame: CanFrame, t_s: float) -> list[CanFrame]:
        """React to one frame seen on the bus at ``t_s``; bad frames are counted, never raised."""
        if not self._booted:
            return []
        out = self.advance(t_s)
        try:
            out += self._dispatch(frame, t_s)
        except CanFrameError as exc:
            self._count("bad_frame", str(exc))
        out += self._take_emcy() + self._event_tpdos(t_s)
        return out

    def _take_emcy(self) -> list[CanFrame]:
        out, self._pending_emcy = self._pending_emcy, []
        return out

    def _dispatch(self, frame: CanFrame, t_s: float) -> list[CanFrame]:
        if frame.extended or frame.rtr:
            return []
        cid = frame.can_id
        if cid == codec.NMT_ID:
            return self._on_nmt(frame.data, t_s)
        if self.nmt is NmtState.STOPPED:
            return []
        if cid == self._sync_id:
            return self._on_sync(t_s)
        if cid == codec.SDO_RX_BASE + self.node_id:
            return self._on_sdo(frame.data)
        n = self._rpdo_ids.get(cid)
        return [] if n is None else self._on_rpdo(n, frame.data)

    def _count(self, what: str, detail: str) -> None:
        self.errors[what] += 1
        self.last_error = detail

    def _write(self, index: int, sub: int, value: int) -> SdoAbort | None:
        """Write an object with its side effects; an abort code when it is refused."""
        if 0x1600 <= index <= 0x1603 or 0x1A00 <= index <= 0x1A03:
            code = self._check_mapping(index, sub, value)
            if code is not None:
                return code
        else:
            bad_tt = index in PDO_COMM and sub == 2 and 240 < value < 254
            if bad_tt or (index == 0x6060 and value not in (0, PP_MODE)):
                return SdoAbort.VALUE_RANGE
        self._values[(index, sub)] = value
        self._gen += 1
        self._refresh_hot(index)
        if 0x1600 <= index <= 0x1A03:
            self._map_cache.clear()
        if index == 0x1017:
            self._next_heartbeat_s = self._heartbeat_period_s(self.t_s)
        elif index == 0x6040:
            self._on_controlword(value)
        elif index == 0x6060:
            self._set(0x6061, value)
        self._live_dirty = True
        return None

    # -- PDOs ------------------------------------------------------------------------------
    def _mapping(self, map_index: int) -> tuple[MappedObject, ...]:
        cached = self._map_cache.get(map_index)
        if cached is not None:
            return cached
        out = []
        for k in range(1, int(self.get(map_index, 0)) + 1):
            m = MappedObject.from_entry(int(self.get(map_index, k)))
            var = self._var(m.index, m.subindex)
            signed = isinstance(var, ODVariable) and var.data_type in SIGNED_TYPES
            out.append(MappedObject(m.index, m.subindex, m.bits, signed))
        self._map_cache[map_index] = tuple(out)
        return self._map_cache[map_index]

    def _on_rpdo(self, n: int, data: bytes) -> list[CanFrame]:
        if self.nmt is not NmtState.OPERATIONAL:
            self._count("pdo_not_operational", f"RPDO{n + 1} outside OPERATIONAL: ignored")
            return []
        mapping = self._mapping(0x1600 + n)
        if len(data) < codec.pdo_length_bytes(mapping):
            self._count("pdo_length", f"RPDO{n + 1} dlc {len(data)}, mapping needs "
                        f"{codec.pdo_length_bytes(mapping)} bytes")
            return self._emcy(Emcy(EmcyCode.PDO_LENGTH, int(self.get(0x1001)) | 0x10))
        if self._rpdo_tt[n] <= 240:
            self._rpdo_pending[n] = bytes(data)  # applied at the next SYNC
            return []
        self._apply_rpdos([(n, data)])
        return []

    def _apply_rpdos(self, pdos: list[tuple[int, bytes]]) -> None:
        """Write the mapped values; the controlword last, so that a new set-point latches the
        target position that came with the same SYNC."""
        writes = [(n, key, value) for n, data in pdos
                  for key, value in codec.unpack_pdo(self._mapping(0x1600 + n), data).items()]
        writes.sort(key=lambda w: w[1] == (0x6040, 0))
        for n, key, value in writes:
            var = self._var(*key)
            if isinstance(var, ODVariable) and var.writable:
                code = self._write(key[0], key[1], value)
                if code is not None:
                    self._count("pdo_value", f"RPDO{n + 1} 0x{key[0]:04X}: {code.name}")

    def _tpdo_frame(self, n: int) -> CanFrame | None:
        cob = int(self.get(0x1800 + n, 1))
        if cob & 0x8000_0000:
            return None
        return CanFrame(cob & 0x7FF, codec.pack_pdo(self._mapping(0x1A00 + n), self._values))

    def _on_sync(self, t_s: float) -> list[CanFrame]:
        if self.nmt is not NmtState.OPERATIONAL:
            return []
        pending = [(n, data) for n, data in enumerate(self._rpdo_pending) if data is not None]
        self._rpdo_pending = [None] * 4
        self._apply_rpdos(pending)
        out: list[CanFrame] = []
        for n in range(4):
            tt = self._tpdo_tt[n]
            frame = self._tpdo_frame(n) if tt <= 240 else None
            if frame is None:
                continue
            rt = self._tpdo[n]
            if tt == 0:
                send = frame.data != rt.last_payload
            else:
                rt.sync_count += 1
                send = rt.sync_count >= tt
            if send:
                rt.sync_count = 0
                rt.last_payload, rt.last_sent_s = frame.data, t_s
                out.append(frame)
        return out

    def _event_tpdos(self, t_s: float) -> list[CanFrame]:
        """Event-driven TPDOs (transmission type 254/255): on change after the inhibit time,
        or when the event timer is due. The payload is re-packed only when an OD value changed
        since the last check (``_gen``)."""
        if not self._event_tpdos_on or self.nmt is not NmtState.OPERATIONAL:
            return []
        if self._live_dirty:
            self._sync_live()
        out = []
        for n, inhibit_s, timer_ms in self._event_tpdos_on:
            rt = self._tpdo[n]
            if rt.checked_gen != self._gen:
                frame = self._tpdo_frame(n)
                if frame is None:
                    continue
                rt.checked_gen, rt.payload = self._gen, frame.data
                rt.pending = frame.data != rt.last_payload
            due = timer_ms > 0 and t_s - rt.last_sent_s >= timer_ms / 1000.0
            if (rt.pending and t_s - rt.last_sent_s >= inhibit_s) or due:
                rt.last_payload, rt.last_sent_s, rt.pending = rt.payload, t_s, False
                out.append(CanFrame(int(self.get(0x1800 + n, 1)) & 0x7FF, rt.payload))
        return out

    # -- EMCY and faults -------------------------------------------------------------------
    def _emcy(self, emcy: Emcy) -> list[CanFrame]:
        """Queue an EMCY (sent with the next frames out; only in PRE-OPERATIONAL/OPERATIONAL)."""
        if self.nmt in (NmtState.PRE_OPERATIONAL, NmtState.OPERATIONAL):
            payload = codec.EMCY_STRUCT.pack(emcy.code, emcy.register, emcy.vendor)
            self._pending_emcy.append(CanFrame(self._emcy_id, payload))
        return []

    def fault(self, code: EmcyCode) -> None:
        """Enter FAULT REACTION ACTIVE with ``code`` in 0x603F and an EMCY."""
        if self.state in (State.FAULT, State.FAULT_REACTION_ACTIVE, State.NOT_READY):
            return
        self.state = State.FAULT_REACTION_ACTIVE
        self._set(0x603F, int(code))
        self._set(0x1001, FAULT_REGISTER)
        self.buffered_target = None
        self.setpoint_ack = False
        self._quiet = False
        self._emcy(Emcy(int(code), FAULT_REGISTER))
        self._live_dirty = True

    # -- controlword / state machine -------------------------------------------------------
    def _on_controlword(self, cw: int) -> None:
        prev, self._prev_cw = self._prev_cw, cw
        if self.state is State.FAULT:
            if cw & CW_FAULT_RESET and not prev & CW_FAULT_RESET:  # transition 15
                self.state = State.SWITCH_ON_DISABLED
                self._set(0x603F, 0)
                self._set(0x1001, 0)
                self.limit_active = False
                self._emcy(Emcy(EmcyCode.NO_ERROR, 0))
            return
        if self.state in (State.FAULT_REACTION_ACTIVE, State.NOT_READY):
            return
        command = decode_command(cw)
        if command is not None:
            key = (self.state, command)
            if key in TRANSITIONS:
                self._enter(TRANSITIONS[key])
            elif key not in NO_OPS:
                self.illegal_commands += 1
                self._count("illegal_command", f"{command.value} in {self.state.name}: ignored")
        if self.state is State.OPERATION_ENABLED and self._mode == PP_MODE:
            self._profile_position_bits(cw, prev)

    def _enter(self, new: State) -> None:
        self._quiet = False
        if new is State.OPERATION_ENABLED and self.state is not State.QUICK_STOP_ACTIVE:
            self._px, self._pv = self.actual_steps, 0.0
            self.active_target = quantize_steps(self.actual_steps)
            self.buffered_target = None
            self.setpoint_ack = False
            self._fe_s = 0.0
        self.state = new

    def _profile_position_bits(self, cw: int, prev: int) -> None:
        rising = cw & CW_NEW_SETPOINT and not prev & CW_NEW_SETPOINT
        falling = prev & CW_NEW_SETPOINT and not cw & CW_NEW_SETPOINT
        if rising:
            target = int(self._values[(0x607A, 0)])
            if cw & CW_RELATIVE:
                target += self.active_target
            if cw & CW_IMMEDIATE or self._motion_done():
                self._activate(target)
            else:
                self.buffered_target = target
            self.setpoint_ack = True
        elif falling:
            self.setpoint_ack = False

    def _activate(self, target: int) -> None:
        self._quiet = False
        lo, hi = self._lim_lo, self._lim_hi
        if lo != hi and not lo <= target <= hi:
            self.limit_active = True
            self._count("software_limit", f"target {target} outside [{lo}, {hi}]")
            self.fault(EmcyCode.REFERENCE_LIMIT)
            return
        self.active_target = target
        self.target_reached = False
        self._in_window_s = 0.0

    def _motion_done(self) -> bool:
        return self._px == self.active_target and self._pv == 0.0

    # -- time ------------------------------------------------------------------------------
    @property
    def quiet(self) -> bool:
        """True while a motion tick changes nothing but the clock (see the module docstring)."""
        return self._quiet

    def advance(self, t_s: float) -> list[CanFrame]:
        """Move the stepper up to ``t_s`` and return what became due (EMCY, heartbeat, TPDOs)."""
        if not self._booted:
            return []
        now = self.t_s  # (locals: this loop runs at every 1 ms tick of every drive)
        while t_s - now > 1e-9:
            gap = t_s - now
            dt = MAX_SUBSTEP_S if gap >= MAX_SUBSTEP_S else gap  # min(MAX_SUBSTEP_S, gap)
            if not self._quiet:
                self._substep(dt)
            elif self._quiet_window:
                self._in_window_s += dt
            now += dt
        self.t_s = now if now >= t_s else t_s  # max(now, t_s)
        out = self._take_emcy() if self._pending_emcy else []
        if t_s >= self._next_heartbeat_s and self.nmt is not NmtState.BOOT_UP:
            out.append(codec.heartbeat_frame(self.node_id, self.nmt))
            period = self._hb_ms / 1000.0
            self._next_heartbeat_s += period
            if self._next_heartbeat_s <= t_s:  # fell behind (wall-clock hiccup): re-phase
                self._next_heartbeat_s = t_s + period
        if self._event_tpdos_on:
            out += self._event_tpdos(t_s)
        return out

    def next_due_s(self) -> float:
        """Earliest time a quiet drive has something to send by itself (heartbeat, event timer);
        ``t_s`` when it is not quiet (it must be ticked)."""
        if not self._quiet or self._pending_emcy:
            return self.t_s
        due = self._next_heartbeat_s if self.nmt is not NmtState.BOOT_UP else math.inf
        if self.nmt is NmtState.OPERATIONAL:
            for n, inhibit_s, timer_ms in self._event_tpdos_on:
                rt = self._tpdo[n]
                if rt.pending or rt.checked_gen != self._gen:
                    due = min(due, rt.last_sent_s + inhibit_s)
                if timer_ms > 0:
                    due = min(due, rt.last_sent_s + timer_ms / 1000.0)
        return max(due, self.t_s)

    def next_frame_s(self) -> float:
        """Earliest time an `advance` could return a frame (EMCY, heartbeat, event TPDO), if no
        frame arrives before: ``t_s`` means at the next motion tick. For a moving drive, a
        following-error fault needs the error beyond 0x6065 for 0x6066 ms, so none can come
        sooner than that timeout while no error runs, nor before a running error has lasted it
        (one sub-step early: the error time is a float sum); a software limit is checked at
        every tick. A lazy emulator advances the drive unseen until then."""
        if not self._booted:
            return math.inf
        if self._quiet or self._pending_emcy:
            return self.next_due_s()
        due = self._next_heartbeat_s if self.nmt is not NmtState.BOOT_UP else math.inf
        if self.nmt is NmtState.OPERATIONAL:
            for n, inhibit_s, timer_ms in self._event_tpdos_on:  # moving: the payload changes
                last = self._tpdo[n].last_sent_s
                due = min(due, last + inhibit_s, last + timer_ms / 1000.0 if timer_ms > 0
                          else math.inf)
        if self.state is State.OPERATION_ENABLED:
            if self._lim_lo != self._lim_hi:
                return self.t_s
            due = min(due, self.t_s + self._fe_timeout_ms / 1000.0 - self._fe_s - MAX_SUBSTEP_S)
        return max(due, self.t_s)

    def _substep(self, dt: float) -> None:
        """One motion step of ``dt`` s (<= MAX_SUBSTEP_S): profile, rotor, supervision."""
        state = self.state
        x0, v0 = x, v = self._px, self._pv
        oe = state is _OE
        activated = False
        if oe and self._mode == PP_MODE:
            if self._cw & CW_HALT:
                x, v = brake_advance(x, v, self._decel, dt)
            else:
                if self.buffered_target is not None and x == self.active_target and v == 0.0:
                    target, self.buffered_target = self.buffered_target, None
                    self._activate(target)
                    activated = True
                target = self.active_target
                if x != target or v != 0.0:  # else: standing on the target (no profile step)
                    x, v = profile_advance(x, v, target, self._v_max, self._accel,
                                           self._decel, dt)
                else:
                    x, v = target, 0.0
        elif state is _QS or state is _FRA:
            x, v = brake_advance(x, v, self._qs_decel, dt)
            if v == 0.0:
                self.state = (State.SWITCH_ON_DISABLED if state is _QS
                              else State.FAULT)
        elif not oe:
            x, v = self.actual_steps, 0.0  # power stage off: demand follows rotor
        self._px, self._pv = x, v
        before = self.actual_steps
        actual = before
        if self.state in POWERED and self._load < 1.0:  # at >= 1 the rotor stalls
            tau = self._tau_s
            if dt == MAX_SUBSTEP_S and tau == self._alpha_tau:
                alpha = self._alpha  # the full sub-step's, computed once per lag time
            else:
                alpha = 1.0 - math.exp(-dt / tau) if tau > 0 else 1.0
                if dt == MAX_SUBSTEP_S:
                    self._alpha_tau, self._alpha = tau, alpha
            actual = before + alpha * (x - before)
            self.actual_steps = actual
        velocity = (actual - before) / dt
        if actual != before or velocity != self._velocity:
            self.motion_gen += 1
        self._velocity = velocity
        self._live_dirty = True
        self._check_motion(dt)
        if (x == x0 and v == v0 and actual == before and self.state is state and not activated
                and self._fe_s == 0.0):
            self._settle()

    def _settle(self) -> None:
        """After a sub-step that changed nothing: quiet if the next ones cannot change anything
        either (rotor at its fixed point for the longest sub-step, no timer that matters)."""
        if not self.skip_quiet:
            return
        if self.state in POWERED and self._load < 1.0:
            x, a = self._px, self.actual_steps
            alpha = 1.0 - math.exp(-MAX_SUBSTEP_S / self._tau_s) if self._tau_s > 0 else 1.0
            if a + alpha * (x - a) != a:  # alpha and the rounding are monotone in dt
                return
        window = False
        if self.state is _OE and not self._cw & CW_HALT:
            window = self._motion_done() and \
                abs(self.active_target - self.actual_steps) <= self._pos_window
            if window and not self.target_reached:
                return  # the target-reached window time is still running
        self._quiet, self._quiet_window = True, window

    def _check_motion(self, dt: float) -> None:
        if self.state is not _OE:
            self._fe_s = 0.0
            self.target_reached = True
            return
        actual = self.actual_steps
        fe = abs(self._px - actual)
        if fe > self._fe_window:
            self._fe_s += dt
            if self._fe_s * 1000.0 > self._fe_timeout_ms:
                self._count("following_error", f"following error {fe:.0f} steps")
                self.fault(EmcyCode.FOLLOWING_ERROR)
                return
        else:
            self._fe_s = 0.0
        lo, hi = self._lim_lo, self._lim_hi
        if lo != hi and not lo <= actual <= hi:
            self.limit_active = True
            self._count("software_limit", f"position {actual:.0f} outside [{lo}, {hi}]")
            self.fault(EmcyCode.REFERENCE_LIMIT)
            return
        if self._cw & CW_HALT:
            self.target_reached = self._pv == 0.0
            return
        in_window = (self._px == self.active_target and self._pv == 0.0 and
                     abs(self.active_target - actual) <= self._pos_window)
        self._in_window_s = self._in_window_s + dt if in_window else 0.0
        self.target_reached = self._in_window_s * 1000.0 >= self._pos_window_ms

    def _sync_live(self) -> None:
        """Write the live objects into the OD (lazily: only when something reads them)."""
        self._live_dirty = False
        px, actual = self._px, self.actual_steps
        stuck = self._encoder_stuck_at
        live = (quantize_steps(px), quantize_steps(actual) if stuck is None else stuck,
                quantize_steps(self._velocity), quantize_steps(px - actual), self.statusword)
        if live != self._live:
            self._live = live
            values = self._values
            for key, value in zip(LIVE_KEYS, live, strict=True):
                values[key] = value
            self._gen += 1

    @property
    def statusword(self) -> int:
        """0x6041 from the power state and the mode-specific bits."""
        sw = self.state.value | SW_VOLTAGE | SW_REMOTE
        if self.target_reached:
            sw |= SW_TARGET_REACHED
        if self.limit_active:
            sw |= SW_LIMIT
        if self.state is State.OPERATION_ENABLED and self._mode == PP_MODE:
            if self.setpoint_ack:
                sw |= SW_SETPOINT_ACK
            if self._fe_s > 0.0:
                sw |= SW_FOLLOWING_ERROR
        return sw

    @property
    def position_steps(self) -> int:
        """Position actual value (0x6064), steps."""
        return quantize_steps(self.actual_steps)

    @property
    def velocity_steps_s(self) -> int:
        """Velocity actual value (0x606C), steps/s."""
        return quantize_steps(self._velocity)
