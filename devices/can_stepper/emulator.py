"""N CiA 402 drives on one CAN bus (node ids 1..N), with fault knobs; explicit time, no threads.

The bus is broadcast: every frame is offered to every drive. Frames the drives produce at one
instant leave in CAN arbitration order (lowest id first), as they would on a real bus.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from devices.can_stepper import codec
from devices.can_stepper.codec import CanFrame, CanFrameError
from devices.can_stepper.drive import Drive
from devices.physics.stepper import StepperParams


@dataclass(frozen=True)
class EmulatorFaults:
    """Fault knobs (all off by default).

    ``load_fraction``: load torque / holding torque per drive (scalar broadcasts); >= 1 stalls
    the rotor, so the following error grows until the drive faults with an EMCY.
    ``silent_after_s``: from this time on the drives put nothing on the bus (power loss),
    so the master sees the heartbeat stop.
    ``tpdo_drop_probability``: each TPDO is lost with this probability (needs ``rng``).
    ``stuck_position_after_s``: the encoder of every drive freezes from this time on.
    """

    load_fraction: float | tuple[float, ...] = 0.0
    silent_after_s: float | None = None
    tpdo_drop_probability: float = 0.0
    stuck_position_after_s: float | None = None


class DriveBus:
    """The drives of one bus. ``handle``/``advance`` return the frames they send."""

    def __init__(self, n_drives: int, *, faults: EmulatorFaults | None = None,
                 stepper: StepperParams | None = None,
                 rng: np.random.Generator | None = None) -> None:
        if not 1 <= n_drives <= 127:
            raise ValueError(f"n_drives must be 1..127, got {n_drives}")
        self.faults = faults or EmulatorFaults()
        loads = np.broadcast_to(np.asarray(self.faults.load_fraction, dtype=float), (n_drives,))
        self.drives = [Drive(i + 1, stepper=stepper, load_fraction=float(loads[i]))
                       for i in range(n_drives)]
        self.rng = rng or np.random.default_rng(0)
        self.frames_in = 0
        self.frames_out = 0
        self.dropped = 0
        self.bad_frames = 0

    def boot(self, t_s: float) -> list[CanFrame]:
        """Power on every drive (boot-up frames)."""
        return self._out([f for d in self.drives for f in d.boot(t_s)], t_s)

    def handle_bytes(self, raw: bytes, t_s: float) -> list[CanFrame]:
        """One link unit (see `codec.encode_frame`); undecodable units are counted, dropped."""
        try:
            frame = codec.decode_frame(raw)
        except CanFrameError:
            self.bad_frames += 1
            return []
        return self.handle(frame, t_s)

    def handle(self, frame: CanFrame, t_s: float) -> list[CanFrame]:
        self.frames_in += 1
        self._time_faults(t_s)
        return self._out([f for d in self.drives for f in d.handle(frame, t_s)], t_s)

    def advance(self, t_s: float) -> list[CanFrame]:
        """One motion tick of every drive up to ``t_s``; the frames that became due."""
        if self.faults.stuck_position_after_s is not None:
            self._time_faults(t_s)
        frames: list[CanFrame] = []
        for d in self.drives:
            out = d.advance(t_s)
            if out:
                frames += out
        return self._out(frames, t_s) if frames else frames

    @property
    def quiet(self) -> bool:
        """True while no drive moves and no drive timer runs (a tick changes no output)."""
        return all(d.quiet for d in self.drives)

    @property
    def motion_gen(self) -> int:
        """Changes whenever a rotor position or velocity changed (sum of the drives' counters)."""
        return sum(d.motion_gen for d in self.drives)

    def next_due_s(self) -> float:
        """Earliest time the bus needs a tick: now while a drive moves, else the next heartbeat
        or event-TPDO timer (a frame in wakes the drives by itself: ``handle`` advances them)."""
        return min(d.next_due_s() for d in self.drives)

    def next_frame_s(self) -> float:
        """Earliest time a tick could put a frame on the bus, moving drives included
        (`Drive.next_frame_s`): a lazy emulator must have ticked the bus by then."""
        return min(d.next_frame_s() for d in self.drives)

    def _time_faults(self, t_s: float) -> None:
        after = self.faults.stuck_position_after_s
        if after is not None and t_s >= after:
            for d in self.drives:
                if d.encoder_stuck_at is None:
                    d.encoder_stuck_at = d.position_steps

    def _out(self, frames: list[CanFrame], t_s: float) -> list[CanFrame]:
        f = self.faults
        if f.silent_after_s is not None and t_s >= f.silent_after_s:
            self.dropped += len(frames)
            return []
        if f.tpdo_drop_probability > 0:
            kept = []
            for fr in frames:
                is_tpdo = (fr.can_id & 0x780) in codec.TPDO_BASE
                if is_tpdo and self.rng.random() < f.tpdo_drop_probability:
                    self.dropped += 1
                else:
                    kept.append(fr)
            frames = kept
        frames.sort(key=lambda fr: fr.can_id)  # CAN arbitration: lowest id first
        self.frames_out += len(frames)
        return frames

    def positions_steps(self) -> list[int]:
        """Position actual value of each drive (steps)."""
        return [d.position_steps for d in self.drives]

    def velocities_steps_s(self) -> list[int]:
        return [d.velocity_steps_s for d in self.drives]
