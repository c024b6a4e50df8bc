"""A SmartScan-like FBG interrogator: scans the fiber physics, batches scans into datagrams.

Pure logic driven by explicit time (no sockets, no threads): the graph node (nodes.py) and the
stand-alone server (serve.py) call `FbgEmulator.scan` once per scan period and send whatever
datagrams it returns; `handle_maintenance` applies a maintenance message and returns the reply.

Behaviour, as we model the device:

* it scans every ``scan_interval_us`` (up to 5 kHz = 200 µs); every ``tx_every_n_scans``-th scan
  goes into the continuous stream (maintenance cmd 4), ``scans_per_datagram`` of them per
  datagram (default: the most that fit in 1464 bytes); ``usTimeInterval`` is the time between
  the scans of a datagram (scan period x N);
* only the operational state transmits; standby (and maintenance/test) sends nothing and drops
  the partly filled datagram; ``ulFrameCount`` counts transmitted datagrams, so a standby pause
  is not a gap;
* the wavelengths are the fiber physics plus temperature drift (k_T ΔT) plus Gaussian noise
  (``noise_pm``, from the caller's generator), quantised to peak codes; a grating outside the
  code range, or an empty slot, reads code 0 ("no peak").

Fault knobs (`FbgFaults`): dropped datagrams (the frame counter still advances), duplicated
datagrams (sent twice in a row), reordered datagrams (one is held back and sent after the next
one that is not dropped; never a duplicated one), a stuck channel (its codes freeze from
``stuck_after_s``). The counts kept in the state are what a driver should report.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from devices.fbg import codec
from devices.physics.fiber import (
    K_T_NM_PER_C,
    CurvatureProfile,
    Fiber,
    MultiCoreTolerances,
    make_fiber,
)

FloatArray = NDArray[np.float64]

MAX_SCAN_RATE_HZ = 5000.0


@dataclass(frozen=True)
class FbgFaults:
    """Fault knobs: probabilities per datagram, and a stuck channel (-1: none)."""

    drop_probability: float = 0.0
    duplicate_probability: float = 0.0
    reorder_probability: float = 0.0
    stuck_channel: int = -1
    stuck_after_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("drop_probability", "duplicate_probability", "reorder_probability"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {p}")


@dataclass(frozen=True)
class FbgEmulatorConfig:
    """Start-up settings of the emulated interrogator (maintenance messages may change some)."""

    fiber: str = "helical_16"
    scan_interval_us: int = 1000
    scans_per_datagram: int = 0  # 0: the most that fit in 1464 bytes
    tx_every_n_scans: int = 1
    noise_pm: float = 1.0
    temperature_offset_c: float = 0.0
    temperature_drift_c_per_s: float = 0.0
    start_state: int = codec.STATE_OPERATIONAL
    serial_number: int = 123456
    faults: FbgFaults = field(default_factory=FbgFaults)
    fiber_tolerances: MultiCoreTolerances = field(default_factory=MultiCoreTolerances)
    """As-built departures of the multi-core fiber (default: none, the datasheet fiber)."""
    fiber_seed: int = 0
    """Which as-built fiber is drawn from ``fiber_tolerances`` (not the run's noise seed)."""

    def __post_init__(self) -> None:
        fiber = make_fiber(self.fiber)
        if self.fiber_seed < 0:
            raise ValueError(f"fiber_seed must be >= 0, got {self.fiber_seed}")
        if self.scan_interval_us < round(1e6 / MAX_SCAN_RATE_HZ):
            raise ValueError(f"scan_interval_us must be >= 200 (5 kHz), got "
                             f"{self.scan_interval_us}")
        if codec.nearest_scan_time_us(self.scan_interval_us) != self.scan_interval_us:
            raise ValueError(f"scan_interval_us {self.scan_interval_us} cannot be expressed as a "
                             "scan speed code; use scan_interval_us(rate_hz)")
        if self.tx_every_n_scans < 1:
            raise ValueError(f"tx_every_n_scans must be >= 1, got {self.tx_every_n_scans}")
        if self.noise_pm < 0:
            raise ValueError(f"noise_pm must be >= 0, got {self.noise_pm}")
        top = codec.max_scans_per_datagram(fiber.channels, fiber.gratings_per_channel)
        if not 0 <= self.scans_per_datagram <= top:
            raise ValueError(f"scans_per_datagram must be 0 (max) or 1..{top} for "
                             f"{self.fiber}, got {self.scans_per_datagram}")
        if not -1 <= self.faults.stuck_channel < fiber.channels:  # else silently never stuck
            raise ValueError(f"stuck_channel must be -1 (none) or a channel 0..{fiber.channels - 1}"
                             f" of {self.fiber}, got {self.faults.stuck_channel}")


MIN_SCAN_RATE_HZ = 1e6 / (0x01FF * 50)  # 511 steps x 50 µs: the slowest scan code, 39.1 Hz


def scan_interval_us(rate_hz: float) -> int:
    """Scan rate Hz -> scan period µs: the nearest the scan speed code can express
    (e.g. 1000 Hz -> 1000 µs, 5000 Hz -> 200 µs, 1500 Hz -> 666 µs = 1501.5 Hz)."""
    if not MIN_SCAN_RATE_HZ <= rate_hz <= MAX_SCAN_RATE_HZ:
        raise ValueError(f"scan rate must be in [{MIN_SCAN_RATE_HZ:.1f}, {MAX_SCAN_RATE_HZ:g}] "
                         f"Hz, got {rate_hz}")
    return codec.nearest_scan_time_us(1e6 / rate_hz)


@dataclass
class FbgEmulatorState:
    """Mutable run-time state (kept in a node Context or by the server loop)."""

    state: int
    scan_interval_us: int
    tx_every_n_scans: int
    channels: int
    gratings: int
    scans_per_datagram: int
    frame_count: int = 0
    scan_index: int = 0
    batch: list[NDArray[np.uint16]] = field(default_factory=list)
    batch_start: tuple[int, int] = (0, 0)
    held: bytes | None = None
    stuck_codes: NDArray[np.uint16] | None = None
    t_first_scan_s: float | None = None
    datagrams_sent: int = 0
    dropped: int = 0
    duplicated: int = 0
    reordered: int = 0
    bad_maintenance: int = 0
    last_error: str = ""

    @property
    def transmitting(self) -> bool:
        return self.state == codec.STATE_OPERATIONAL


class FbgEmulator:
    """The interrogator logic: physics in, SmartScan datagrams out."""

    def __init__(self, config: FbgEmulatorConfig) -> None:
        self.config = config
        self.fiber: Fiber = make_fiber(config.fiber, config.fiber_tolerances, config.fiber_seed)

    def initial_state(self) -> FbgEmulatorState:
        ch, gr = self.fiber.channels, self.fiber.gratings_per_channel
        return FbgEmulatorState(
            state=self.config.start_state, scan_interval_us=self.config.scan_interval_us,
            tx_every_n_scans=self.config.tx_every_n_scans, channels=ch, gratings=gr,
            scans_per_datagram=self._spd(ch, gr, self.config.scans_per_datagram))

    @staticmethod
    def _spd(channels: int, gratings: int, wanted: int) -> int:
        top = codec.max_scans_per_datagram(channels, gratings)
        return top if wanted <= 0 else min(wanted, top)

    # -- physics -----------------------------------------------------------------------
    def clean_wavelengths_nm(self, profile: CurvatureProfile | None) -> FloatArray:
        """Noise-free wavelengths at ΔT = 0, (fiber channels, gratings) nm; straight if None."""
        if profile is None:
            return self.fiber.lambda0_nm()
        return self.fiber.wavelengths_nm(profile)

    def delta_t_c(self, st: FbgEmulatorState, t_s: float) -> float:
        """Fiber temperature offset (°C) at t: offset + drift * (t - time of the first scan)."""
        c = self.config
        if st.t_first_scan_s is None:
            st.t_first_scan_s = t_s
        return c.temperature_offset_c + c.temperature_drift_c_per_s * (t_s - st.t_first_scan_s)

    # -- scanning ----------------------------------------------------------------------
    def scan(self, st: FbgEmulatorState, t_s: float, clean_nm: FloatArray,
             rng: np.random.Generator) -> list[bytes]:
        """One scan at time ``t_s`` s; returns the datagrams to transmit now (often none)."""
        st.scan_index += 1
        if not st.transmitting or (st.scan_index - 1) % st.tx_every_n_scans:
            return []
        lam = clean_nm + K_T_NM_PER_C * self.delta_t_c(st, t_s)
        if self.config.noise_pm > 0:
            lam = lam + rng.standard_normal(lam.shape) * (self.config.noise_pm * 1e-3)
        fiber_codes = codec.wavelengths_to_codes(lam)  # a new array, ours to keep
        if fiber_codes.shape == (st.channels, st.gratings):  # the fiber's own format
            codes = fiber_codes
        else:  # a channel format set by maintenance: cut, or pad with "no peak"
            codes = np.zeros((st.channels, st.gratings), dtype=np.uint16)
            ch = min(st.channels, fiber_codes.shape[0])
            gr = min(st.gratings, fiber_codes.shape[1])
            codes[:ch, :gr] = fiber_codes[:ch, :gr]
        f = self.config.faults
        if 0 <= f.stuck_channel < st.channels and t_s >= f.stuck_after_s:
            if st.stuck_codes is None:
                st.stuck_codes = codes[f.stuck_channel].copy()
            codes[f.stuck_channel] = st.stuck_codes
        if not st.batch:
            st.batch_start = codec.split_timestamp(t_s)
        st.batch.append(codes)
        if len(st.batch) < st.scans_per_datagram:
            return []
        return self._transmit(st, t_s, rng)

    def _transmit(self, st: FbgEmulatorState, t_s: float, rng: np.random.Generator) -> list[bytes]:
        dgram = codec.PeakDatagram(
            frame_count=st.frame_count % 2**32, timestamp_h=st.batch_start[0],
            timestamp_l=st.batch_start[1], time_code_h=int(t_s) % 2**32,
            interval_us=st.scan_interval_us * st.tx_every_n_scans, codes=np.stack(st.batch))
        st.batch = []
        st.frame_count += 1
        data = codec.encode_peak_datagram(dgram)
        f = self.config.faults
        if f.drop_probability > 0 and rng.random() < f.drop_probability:
            st.dropped += 1
            return []
        out = [data]
        duplicate = f.duplicate_probability > 0 and rng.random() < f.duplicate_probability
        if duplicate:
            st.duplicated += 1
            out.append(data)
        if st.held is not None:  # the held-back datagram goes out after this one
            out.append(st.held)
            st.held = None
        elif (not duplicate and f.reorder_probability > 0
              and rng.random() < f.reorder_probability):
            st.reordered += 1
            st.held = out.pop()
        st.datagrams_sent += len(out)
        return out

    # -- maintenance -------------------------------------------------------------------
    def handle_maintenance(self, st: FbgEmulatorState, data: bytes) -> bytes | None:
        """Apply a maintenance message; return the reply (None for bytes we cannot parse)."""
        try:
            msg = codec.decode_maintenance(data)
        except codec.FbgPacketError as exc:
            st.bad_maintenance += 1
            st.last_error = str(exc)
            return None
        if msg.state != codec.STATE_NO_CHANGE:
            self._set_state(st, msg.state)
        for rec in msg.records:
            if rec.cmd == codec.CMD_SET_STATE:
                self._set_state(st, rec.u8())
            elif rec.cmd == codec.CMD_SET_CONT_RATE:
                every = max(1, rec.u16())
                if every != st.tx_every_n_scans:  # a change flushes the partial datagram
                    st.tx_every_n_scans, st.batch = every, []
            elif rec.cmd == codec.CMD_SET_SCAN_SPEED:
                us = codec.decode_scan_time_us(rec.u16())
                if us < round(1e6 / MAX_SCAN_RATE_HZ):
                    st.last_error = f"scan time {us} µs is faster than 5 kHz; ignored"
                elif us != st.scan_interval_us:
                    st.scan_interval_us, st.batch = us, []
            elif rec.cmd == codec.CMD_SET_CH_FORMAT:
                channels, gratings = codec.decode_channel_format(rec.u16())
                if (channels, gratings) == (st.channels, st.gratings):
                    pass
                elif 1 <= channels <= 15 and 1 <= gratings <= 16:
                    st.channels, st.gratings = channels, gratings
                    st.scans_per_datagram = self._spd(channels, gratings,
                                                      self.config.scans_per_datagram)
                    st.batch, st.stuck_codes = [], None
                else:
                    st.last_error = f"channel format {channels}x{gratings} not supported"
        return codec.encode_maintenance(self.status(st))

    def _set_state(self, st: FbgEmulatorState, state: int) -> None:
        if state not in codec.STATE_NAMES or state == codec.STATE_NO_CHANGE:
            st.last_error = f"unknown state {state}; ignored"
            return
        if state != codec.STATE_OPERATIONAL:
            st.batch = []
        st.state = state

    def status(self, st: FbgEmulatorState) -> codec.MaintenanceMessage:
        """The reply records: state, TX rate, channel format, scan code, serial number."""
        return codec.MaintenanceMessage(st.state, (
            codec.Record(codec.CMD_RET_STATE, bytes((st.state,))),
            codec.Record(codec.CMD_RET_CONT_RATE, st.tx_every_n_scans.to_bytes(2, "big")),
            codec.Record(codec.CMD_RET_CH_FORMAT,
                         codec.encode_channel_format(st.channels, st.gratings).to_bytes(2, "big")),
            codec.Record(codec.CMD_RET_SCAN_CODE,
                         codec.encode_scan_time_us(st.scan_interval_us).to_bytes(2, "big")),
            codec.Record(codec.CMD_RET_SERIAL, self.config.serial_number.to_bytes(4, "big")),
        ))
