"""Graph nodes: the emulated Aurora (plant -> bytes) and the host driver (bytes -> poses).

Simulated time: the emulator samples the plant every 1/rate_hz (one Aurora frame) and answers
commands arriving on ``wire``; the driver sends its requests on a periodic event at rate_hz
(setup commands go out as soon as the previous reply arrives) and parses the replies from the
link bytes, so BX is a request/reply pair on the same event queue.

Disturbances read from ``ctx.disturbances`` (given to the emulator node by the device):
``em_out_of_volume`` and ``em_unplug``, each with ``start_s``, ``end_s`` (simulated s) and
``port`` (sensor index 0..n-1, default 0).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from devices.em_tracker.codec import NdiProtocolError, NdiReplyCrcError, ReplyFramer
from devices.em_tracker.driver import AuroraSession, Request, to_messages
from devices.em_tracker.emulator import AuroraConfig, AuroraEmulator, EmFaults
from devices.em_tracker.messages import EmSensorPose
from hil.messages import PlantState
from hil.node import Context, Node


@dataclass(frozen=True)
class EmWindow:
    """A disturbance window on one sensor port."""

    kind: str
    start_s: float
    end_s: float
    port: int = 0


DISTURBANCE_KINDS = ("em_out_of_volume", "em_unplug")


def _field(d: Any, key: str, default: Any) -> Any:
    if isinstance(d, dict):
        return d.get(key, d.get("params", {}).get(key, default))
    if hasattr(d, key):
        return getattr(d, key)
    return (getattr(d, "params", None) or {}).get(key, default)


def windows_from(disturbances: dict[str, list[Any]]) -> tuple[EmWindow, ...]:
    """Pick ``em_out_of_volume`` / ``em_unplug`` entries from a scenario time line.

    Entries are `hil.scenario.model.Disturbance` objects (``port`` in their ``params``) or
    plain dicts; ``end_s`` defaults to forever.
    """
    out = []
    for kind in DISTURBANCE_KINDS:
        for d in disturbances.get(kind, []):
            extra = sorted(set(getattr(d, "params", None) or {}) - {"port"})
            if extra:
                raise ValueError(f"disturbance {kind!r} (start_s = {_field(d, 'start_s', 0.0)}):"
                                 f" unknown parameter {extra[0]!r}; known: port")
            out.append(EmWindow(kind, float(_field(d, "start_s", 0.0)),
                                float(_field(d, "end_s", float("inf"))),
                                int(_field(d, "port", 0))))
    return tuple(out)


class AuroraEmulatorNode(Node):
    """Emulated NDI Aurora: samples the plant's tip pose at rate_hz, speaks NDI on ``wire``."""

    def __init__(self, name: str, config: AuroraConfig, faults: EmFaults,
                 windows: Sequence[EmWindow] = ()) -> None:
        super().__init__(name)
        self.config = config
        self.faults = faults
        self.windows = tuple(windows)
        self.declare_input("plant", PlantState)
        self.declare_link("wire", self._on_bytes)
        self.declare_periodic(1.0 / config.rate_hz, self._sample, name="frame")

    def initial_state(self, rng: np.random.Generator) -> AuroraEmulator:
        return AuroraEmulator(self.config, self.faults, rng)

    def _apply_windows(self, emu: AuroraEmulator, t: float) -> None:
        for k in range(len(emu.ports)):
            unplug = any(w.kind == "em_unplug" and w.port == k and w.start_s <= t < w.end_s
                         for w in self.windows)
            if unplug:
                emu.unplug(k)
            elif not emu.ports[k].plugged:
                emu.replug(k)
            emu.set_out_of_volume(k, any(w.kind == "em_out_of_volume" and w.port == k
                                         and w.start_s <= t < w.end_s for w in self.windows))

    def _sample(self, ctx: Context) -> None:
        emu: AuroraEmulator = ctx.state
        self._apply_windows(emu, ctx.time_s)
        plant = ctx.latest("plant")
        if isinstance(plant, PlantState):
            emu.sample_tip(ctx.time_s, plant.tip_position_mm, plant.tip_rotation)

    def _on_bytes(self, ctx: Context, data: bytes) -> None:
        emu: AuroraEmulator = ctx.state
        for out in emu.receive(data, ctx.time_s):
            if out.delay_s > 0:
                ctx.schedule(out.delay_s, lambda c, d=out.data: c.send("wire", d))
            else:
                ctx.send("wire", out.data)


@dataclass
class DriverState:
    """Run-time state of the driver node."""

    session: AuroraSession
    framer: ReplyFramer = field(default_factory=ReplyFramer)
    sent_at_s: float = 0.0
    attempt: int = 0


class AuroraDriverNode(Node):
    """Host driver: NDI setup sequence then BX/TX polls at rate_hz; emits ``sensor<k>`` poses."""

    def __init__(self, name: str, n_sensors: int, rate_hz: float = 40.0, *,
                 use_tx: bool = False, reply_option: int = 0x0801, baud: int | None = 115200,
                 timeout_s: float = 0.2,
                 base_in_field_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        super().__init__(name)
        self.n_sensors = n_sensors
        self.use_tx = use_tx
        self.reply_option = reply_option
        self.baud = baud
        self.timeout_s = timeout_s
        self.base_in_field_mm = base_in_field_mm
        for k in range(n_sensors):
            self.declare_output(f"sensor{k}", EmSensorPose)
        self.declare_link("wire", self._on_bytes)
        self.declare_periodic(1.0 / rate_hz, self._tick, name="poll")

    def initial_state(self, rng: np.random.Generator) -> DriverState:
        return DriverState(AuroraSession(use_tx=self.use_tx, reply_option=self.reply_option,
                                         baud=self.baud))

    def stats(self, ctx: Context) -> dict[str, int]:
        return ctx.state.session.stats.as_dict()

    def _send(self, ctx: Context, req: Request) -> None:
        st: DriverState = ctx.state
        st.sent_at_s = ctx.time_s
        st.framer.clear()
        ctx.send("wire", req.encode())
        attempt = st.attempt = st.attempt + 1
        ctx.schedule(self.timeout_s, lambda c: self._check_timeout(c, attempt))

    def _check_timeout(self, ctx: Context, attempt: int) -> None:
        st: DriverState = ctx.state
        if st.attempt == attempt and st.session.busy:
            req = st.session.on_timeout()
            if req is not None:
                self._send(ctx, req)

    def _tick(self, ctx: Context) -> None:
        st: DriverState = ctx.state
        req = st.session.next_request()
        if req is not None:
            self._send(ctx, req)

    def _on_bytes(self, ctx: Context, data: bytes) -> None:
        st: DriverState = ctx.state
        st.framer.feed(data)
        pending = st.session.pending
        if pending is None:
            st.framer.clear()  # a late reply to a request that timed out
            return
        frame = st.framer.pop(pending.binary)
        if frame is None:
            return
        try:
            result = st.session.on_reply(frame)
        except NdiReplyCrcError:
            req = st.session.retry_request()
            if req is not None:
                self._send(ctx, req)
            return
        except NdiProtocolError:
            return  # counted in the session stats; the next tick goes on
        if result.tracking is not None:
            poses = to_messages(result.tracking, st.session.handles, st.sent_at_s,
                                self.base_in_field_mm)
            for k, msg in enumerate(poses[: self.n_sensors]):
                if msg is not None:
                    ctx.emit(f"sensor{k}", msg)
        if result.new_host_baud is not None:
            ctx.link_control("wire", baudrate=result.new_host_baud)
        if st.session.setup_pending:
            req = st.session.next_request(poll=False)  # setup goes on without waiting a tick
            if req is not None:
                self._send(ctx, req)
