"""Host-side SmartScan client: datagrams -> per-scan wavelengths, frame-counter statistics.

Works unchanged against a real SmartScan: it only needs the continuous-data datagrams
(host port 30002) and, to change settings, sends maintenance messages (interrogator port
30070). Replies to maintenance messages, if they arrive on the same socket, are recognised by
their AA 55 E0 0E cookie and parsed for the device state.

Frame counting uses ``ulFrameCount`` (one per datagram, u32, wraps):

* a jump forward by d counts d - 1 lost datagrams (their counters are remembered);
* a counter seen before is a duplicate (dropped);
* an older counter not seen before arrived out of order: it is taken off the lost count and,
  by default, not emitted (a graph wants its latest sample to be its newest);
* a jump back further than the window is a device restart: the count starts again (resync).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from devices.fbg import codec

FloatArray = NDArray[np.float64]
WRAP = 2**32


@dataclass
class FbgDriverStats:
    """What the driver saw (counts of datagrams unless named scans)."""

    datagrams: int = 0
    scans: int = 0
    lost_frames: int = 0
    duplicated_frames: int = 0
    out_of_order_frames: int = 0
    resyncs: int = 0
    bad_packets: int = 0
    maintenance_replies: int = 0
    newest_frame: int | None = None
    device_state: int | None = None
    last_error: str = ""

    def as_dict(self) -> dict[str, int | str | None]:
        return dict(self.__dict__)


@dataclass(frozen=True, eq=False)
class FbgScanBatch:
    """The scans of one datagram: times (F,) s on the device clock, wavelengths (F, ch, gr)."""

    frame_count: int
    t_device_s: FloatArray
    wavelength_nm: FloatArray
    scan_counter: NDArray[np.int64]


@dataclass
class FbgDriver:
    """Decode datagrams and keep frame statistics. ``window``: counters remembered."""

    window: int = 4096
    emit_late: bool = False
    stats: FbgDriverStats = field(default_factory=FbgDriverStats)
    _expected: int | None = field(default=None, repr=False)
    _seen: set[int] = field(default_factory=set, repr=False)
    _seen_order: deque[int] = field(default_factory=deque, repr=False)
    _missing: set[int] = field(default_factory=set, repr=False)
    _missing_order: deque[int] = field(default_factory=deque, repr=False)

    def feed(self, data: bytes) -> FbgScanBatch | None:
        """One received UDP payload -> its scans (None for duplicates, replies, bad bytes)."""
        if codec.looks_like_maintenance(data):
            self._maintenance_reply(data)
            return None
        try:
            dgram = codec.decode_peak_datagram(data)
        except codec.FbgPacketError as exc:
            self.stats.bad_packets += 1
            self.stats.last_error = str(exc)
            return None
        if not self._accept(dgram.frame_count):
            return None
        self.stats.newest_frame = dgram.frame_count
        self.stats.datagrams += 1
        self.stats.scans += dgram.scans
        lam = dgram.wavelengths_nm()
        lam.setflags(write=False)
        counters = dgram.frame_count * dgram.scans + np.arange(dgram.scans, dtype=np.int64)
        return FbgScanBatch(dgram.frame_count, dgram.scan_times_s(), lam, counters)

    def _remember(self, counter: int) -> None:
        self._seen.add(counter)
        self._seen_order.append(counter)
        if len(self._seen_order) > self.window:
            self._seen.discard(self._seen_order.popleft())

    def _accept(self, c: int) -> bool:
        st = self.stats
        if self._expected is None:
            self._expected = (c + 1) % WRAP
            self._remember(c)
            return True
        d = (c - self._expected) % WRAP
        if d < WRAP // 2:  # in order or a gap forward
            if d > self.window:
                st.resyncs += 1
                self._missing.clear()
                self._missing_order.clear()
            else:
                st.lost_frames += d
                for k in range(d):
                    m = (self._expected + k) % WRAP
                    self._missing.add(m)
                    self._missing_order.append(m)
                while len(self._missing_order) > self.window:
                    self._missing.discard(self._missing_order.popleft())
            self._expected = (c + 1) % WRAP
            self._remember(c)
            return True
        back = WRAP - d  # how far behind the newest counter + 1
        if c in self._seen:
            st.duplicated_frames += 1
            return False
        if c in self._missing:
            self._missing.discard(c)
            st.lost_frames -= 1
            st.out_of_order_frames += 1
            self._remember(c)
            return self.emit_late
        if back > self.window:  # far behind: the device restarted its counter
            st.resyncs += 1
            self._seen.clear()
            self._seen_order.clear()
            self._missing.clear()
            self._missing_order.clear()
            self._expected = (c + 1) % WRAP
            self._remember(c)
            return True
        st.out_of_order_frames += 1
        self._remember(c)
        return self.emit_late

    def _maintenance_reply(self, data: bytes) -> None:
        try:
            msg = codec.decode_maintenance(data)
        except codec.FbgPacketError as exc:
            self.stats.bad_packets += 1
            self.stats.last_error = str(exc)
            return
        self.stats.maintenance_replies += 1
        rec = msg.find(codec.CMD_RET_STATE)
        self.stats.device_state = rec.u8() if rec is not None else msg.state

    # -- commands (bytes to send to the interrogator's maintenance port) ----------------
    @staticmethod
    def standby() -> bytes:
        """Maintenance message: go to standby (the interrogator stops streaming)."""
        return codec.encode_maintenance(codec.MaintenanceMessage(
            records=(codec.state_record(codec.STATE_STANDBY),)))

    @staticmethod
    def operational() -> bytes:
        """Maintenance message: go to operational (streaming)."""
        return codec.encode_maintenance(codec.MaintenanceMessage(
            records=(codec.state_record(codec.STATE_OPERATIONAL),)))

    @staticmethod
    def configure(scan_rate_hz: float | None = None, tx_every_n_scans: int | None = None,
                  channels: int | None = None, gratings: int | None = None,
                  operational: bool = True) -> bytes:
        """Maintenance message setting scan rate, TX rate, channel format, then the state."""
        recs: list[codec.Record] = []
        if channels is not None and gratings is not None:
            recs.append(codec.channel_format_record(channels, gratings))
        if tx_every_n_scans is not None:
            recs.append(codec.cont_rate_record(tx_every_n_scans))
        if scan_rate_hz is not None:
            recs.append(codec.scan_speed_record(codec.nearest_scan_time_us(1e6 / scan_rate_hz)))
        recs.append(codec.state_record(codec.STATE_OPERATIONAL if operational
                                       else codec.STATE_STANDBY))
        return codec.encode_maintenance(codec.MaintenanceMessage(records=tuple(recs)))
