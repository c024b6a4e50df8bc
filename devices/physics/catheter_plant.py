"""The EP catheter plant (registry name ``ep_catheter``): catheter.py + LA phantom + flow.

Thesis §5.4-§5.7. Actuators [knob_rad, rotation_rad, insertion_mm]. Each physics step the
handle actuators slew, the transmission updates its hysteresis memory, and the ground truth is
the true PCC shape (``catheter.py``) displaced by pulsatile flow / pushes and held back by the
left-atrium wall (``la_phantom.py``). ``fixture_deg`` clamps the bendable section into one of the
rigid grooves of §5.7.2 (``fixtures.py``) instead; ``fixture_schedule_deg`` moves it from groove
to groove, one every ``fixture_dwell_s`` (the shape-sensing test of §5.7.2 in one run). The node
also emits ``contact`` (`TissueContact`: force, impedance) for the ablation logic of §5.6.3.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from devices.physics import catheter as cath
from devices.physics import disturbances as dist
from devices.physics import fixtures, la_phantom
from devices.physics.catheter import CatheterParams, CatheterState
from devices.physics.la_phantom import PhantomParams
from devices.physics.nodes import PlantNode, _info
from devices.physics.state import (
    AdvanceCheck,
    RobotState,
    check_rows,
    frozen,
    read_only,
    reuse_or_new,
    slew_actuators,
    slew_scalar,
    value_key,
)
from hil.components import Plant, PlantInfo
from hil.messages import TissueContact
from hil.node import Context, Node

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class CatheterPlantParams(CatheterParams):
    """Scenario table of ``ep_catheter``: the catheter, its phantom and fixture."""

    phantom: PhantomParams = field(default_factory=PhantomParams)
    """The LA simulator wall around the PV ostium."""
    phantom_enabled: bool = True
    """False: the tip moves freely (shape-sensing and path-following tests)."""
    fixture_deg: float | None = None
    """Hold the bendable section in a rigid groove of this signed angle (0-105°, §5.7.2)."""
    fixture_schedule_deg: tuple[float, ...] = ()
    """Grooves (signed deg) visited in turn, ``fixture_dwell_s`` each; the last one is kept."""
    fixture_dwell_s: float = 2.0
    """Time in each groove of ``fixture_schedule_deg`` (s)."""
    push_compliance_mm_per_n: float = 25.0
    """Tip displacement per newton of an external ``push`` (mm/N) (assumed)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.fixture_deg is not None and not abs(self.fixture_deg) <= fixtures.MAX_ANGLE_DEG:
            raise ValueError(f"fixture_deg must be within ±{fixtures.MAX_ANGLE_DEG}, got "
                             f"{self.fixture_deg}")
        if self.push_compliance_mm_per_n < 0:
            raise ValueError("push_compliance_mm_per_n must be >= 0")
        if self.fixture_schedule_deg:
            if self.fixture_deg is not None:
                raise ValueError("give fixture_deg or fixture_schedule_deg, not both")
            bad = [a for a in self.fixture_schedule_deg if not abs(a) <= fixtures.MAX_ANGLE_DEG]
            if bad:
                raise ValueError(f"fixture_schedule_deg: every angle must be within "
                                 f"±{fixtures.MAX_ANGLE_DEG}°, got {bad}")
            if not (math.isfinite(self.fixture_dwell_s) and self.fixture_dwell_s > 0):
                raise ValueError(f"fixture_dwell_s must be a time > 0 s, got "
                                 f"{self.fixture_dwell_s}")

    def fixture_at(self, t_s: float) -> float | None:
        """The groove angle (deg) holding the section at time ``t_s``, None when free."""
        sched = self.fixture_schedule_deg
        if not sched:
            return self.fixture_deg
        k = min(max(int(t_s / self.fixture_dwell_s + 1e-9), 0), len(sched) - 1)
        return float(sched[k])


@dataclass(frozen=True, eq=False)
class CatheterPose:
    """Everything the plant reports for one state."""

    tip_mm: FloatArray
    tip_rotation: FloatArray
    backbone_mm: FloatArray
    curvatures_per_mm: FloatArray
    segment_lengths_mm: FloatArray
    contact: la_phantom.Contact


class _Planar(NamedTuple):
    """The shape in its bending plane: curvatures, lengths (read-only), backbone point
    features (x' mm, z mm, 1, (s/L)^2) (m,4), the tip's x', z and cos/sin of the tip bend."""

    kappa: FloatArray
    lengths: FloatArray
    features: FloatArray
    x_tip: float
    z_tip: float
    cos_theta: float
    sin_theta: float


def _frozen_own(arr: FloatArray) -> FloatArray:
    """Make a freshly built array read-only (no copy)."""
    arr.setflags(write=False)
    return arr


class CatheterRobot:
    """Pure plant model of the catheter (PlantModel protocol of devices.physics.nodes)."""

    actuator_names: tuple[str, ...] = ("knob_rad", "rotation_rad", "insertion_mm")

    def __init__(self, params: CatheterPlantParams, events: tuple[dist.Event, ...] = (),
                 backbone_points: int = 20) -> None:
        self.params = params
        self.events = events
        self.backbone_points = backbone_points
        self._memo: tuple[Any, CatheterPose] | None = None
        self._pose_memo: tuple[Any, CatheterPose] | None = None
        """(what the pose depends on: distal values, and the time with events; the pose)."""
        self._check = AdvanceCheck(3)
        self._plans: dict[tuple[float, ...], Any] = {}  # lengths -> backbone sampling plan
        self._planar_memo: tuple[tuple[float, float | None], _Planar] | None = None
        self._free_contact = la_phantom.contact(params.phantom, params.phantom.center_mm)
        """The contact of a disabled phantom (free: the tip at the centre)."""

    def actuator_limits(self) -> tuple[FloatArray, FloatArray]:
        """(lower (3,), upper (3,)) limits of [knob rad, rotation rad, insertion mm]."""
        return frozen(self.params.lower_limits), frozen(self.params.upper_limits)

    def initial_state(self) -> RobotState:
        """Straight catheter, handle at zero (clamped into the limits), plays centred."""
        lower, upper = self.actuator_limits()
        q = np.clip(np.zeros(3), lower, upper)
        return CatheterState(q, 0.0, distal=np.array([
            float(cath.tendon_displacement_mm(q[0], self.params.cam_radius_mm)), q[1], q[2]]))

    def step(self, state: RobotState, actuator_command: ArrayLike, dt_s: float) -> RobotState:
        """Slew the handle, then pass it through the transmission's plays."""
        q = slew_actuators(state.actuator_position, actuator_command, dt_s,
                           np.asarray(self.params.max_actuator_speed), self.actuator_limits())
        prev = getattr(state, "distal", None)
        if prev is None:
            prev = np.array([float(cath.tendon_displacement_mm(state.actuator_position[0],
                                                               self.params.cam_radius_mm)),
                             state.actuator_position[1], state.actuator_position[2]])
        return CatheterState(q, state.time_s + dt_s, distal=cath.transmit(self.params, prev, q))

    def advance(self, state: RobotState, actuator_command: ArrayLike, n_steps: int,
                dt_s: float) -> RobotState:
        """``n_steps`` x ``step(state, actuator_command, dt_s)`` with the command held.

        The first step is taken as ``step`` (it clamps a start outside the limits and leaves
        each play's output within its band). From there the handle moves monotonically towards
        the clamped command, and a play fed a monotone input ends at play(y, x_end) — also for
        the tendon, whose band grows with |dL| but whose edges dL -/+ half stay monotone in dL
        (friction < 2) while the knob stays where sin is monotone. Otherwise a scalar loop.
        """
        cmd = self._check(actuator_command, n_steps, dt_s)
        if n_steps == 0:
            return state
        pos, prev, y = self._floats_of(state)
        q, y = self._advance_floats(pos, y, cmd, n_steps, dt_s)
        return self._state_of(state, pos, prev, q, y, state.time_s + n_steps * dt_s)

    def advance_rows(self, state: RobotState, commands: FloatArray, counts: list[int],
                     dt_s: float) -> RobotState:
        """``advance`` with ``commands[i]`` held for ``counts[i]`` steps, for each row in turn:
        the same floats as those calls one after the other, without a state per row (the
        plant node follows a drives' track this way, one row per 1 ms tick)."""
        rows = check_rows(commands, counts, 3, dt_s)
        if not any(counts):
            return state
        pos, prev, y = self._floats_of(state)
        q, t = pos, state.time_s
        for cmd, n in zip(rows.tolist(), counts, strict=True):
            if n:
                q, y = self._advance_floats(q, y, cmd, n, dt_s)
                t = t + n * dt_s
        return self._state_of(state, pos, prev, q, y, t)

    def _floats_of(self, state: RobotState
                   ) -> tuple[list[float], FloatArray | None, list[float]]:
        """(handle positions, the distal array or None, distal values) of ``state``."""
        pos = state.actuator_position.tolist()
        prev = getattr(state, "distal", None)
        r = self.params.cam_radius_mm
        y = prev.tolist() if prev is not None else [2.0 * r * math.sin(pos[0]), pos[1], pos[2]]
        return pos, prev, y

    def _state_of(self, state: RobotState, pos: list[float], prev: FloatArray | None,
                  q: list[float], y: list[float], time_s: float) -> RobotState:
        """The state after a run of steps: ``state``'s arrays where the values are the same."""
        q_arr = reuse_or_new(state.actuator_position, pos, q)
        d_arr = (reuse_or_new(prev, prev.tolist(), y)
                 if prev is not None and type(state) is CatheterState else read_only(y))
        return CatheterState.trusted(actuator_position=q_arr, time_s=time_s, distal=d_arr)

    def _advance_floats(self, pos: list[float], y: list[float], cmd: Sequence[float],
                        n_steps: int, dt_s: float) -> tuple[list[float], list[float]]:
        """`advance` (``n_steps`` >= 1) on floats: (handle, distal [dL, rotation, insertion])."""
        p = self.params
        speed, lower, upper = p.max_actuator_speed, p.lower_limits, p.upper_limits
        r, play_mm, friction = p.cam_radius_mm, p.tendon_play_mm, p.tendon_friction
        y_dl, y_rot, y_ins = y
        # the first step as ``step`` does it, in floats
        q1 = [min(max(pos[i] + min(max(cmd[i] - pos[i], -speed[i] * dt_s), speed[i] * dt_s),
                      lower[i]), upper[i]) for i in range(3)]  # slew_scalar for one step
        dl = 2.0 * r * math.sin(q1[0])
        y_dl = cath.play(y_dl, dl, 0.5 * (play_mm + friction * abs(dl)))
        y_rot = cath.play(y_rot, q1[1], 0.5 * p.rotation_play_rad)
        y_ins = cath.play(y_ins, q1[2], 0.5 * p.insertion_play_mm)
        if n_steps == 1:  # the 1 kHz sampling case (a play is idempotent: applying it again
            # with the same input, as below, gives the same float)
            return q1, [y_dl, y_rot, y_ins]
        rest = n_steps - 1
        q = [slew_scalar(q1[i], cmd[i], rest, speed[i] * dt_s, lower[i], upper[i])
             for i in range(3)]
        if friction < 2.0 and max(abs(q1[0]), abs(q[0])) <= 0.5 * math.pi:
            dl = 2.0 * r * math.sin(q[0])
            y_dl = cath.play(y_dl, dl, 0.5 * (play_mm + friction * abs(dl)))
        else:  # non-monotone band edges: step the tendon play one step at a time
            knob, d = q1[0], speed[0] * dt_s
            for _ in range(rest):
                knob = min(max(knob + min(max(cmd[0] - knob, -d), d), lower[0]), upper[0])
                dl = 2.0 * r * math.sin(knob)
                y_dl = cath.play(y_dl, dl, 0.5 * (play_mm + friction * abs(dl)))
        return q, [y_dl, cath.play(y_rot, q[1], 0.5 * p.rotation_play_rad),
                   cath.play(y_ins, q[2], 0.5 * p.insertion_play_mm)]

    def tip_bend_rad(self, state: RobotState) -> float:
        """True tip bend theta_n (rad) in the bending plane (0 when straight)."""
        pose = self.pose(state)
        return float(np.sum(pose.curvatures_per_mm * pose.segment_lengths_mm))

    def pose(self, state: RobotState) -> CatheterPose:
        """Shape, tip pose and contact of ``state`` (memoised for the last state)."""
        if self._memo is not None and self._memo[0] is state:
            return self._memo[1]
        p = self.params
        distal = getattr(state, "distal", None)
        if distal is None:
            distal = cath.transmit(p, np.zeros(3), state.actuator_position)
        values = distal.tolist()
        key = (value_key(values), state.time_s if self.events else None,
               p.fixture_at(state.time_s))
        held = self._pose_memo  # the pose depends on the distal values (and time, with events)
        if held is not None and held[0] == key:
            self._memo = (state, held[1])
            return held[1]
        pose = self._pose(state, values)
        self._memo, self._pose_memo = (state, pose), (key, pose)
        return pose

    def _pose(self, state: RobotState, distal: list[float]) -> CatheterPose:
        p = self.params
        dl, rot, insertion = distal
        rot_tip = p.torsion_k * rot
        planar = self._planar(dl, p.fixture_at(state.time_s))
        c, s = math.cos(rot_tip), math.sin(rot_tip)
        x_tip = planar.x_tip  # Eq. 5.10: the backbone ends at the rigid tip
        tip = [x_tip * c, x_tip * s, planar.z_tip + insertion]
        # flow / push displace the distal part (weight (s/L)^2: the sheath holds the base)
        shift = [0.0, 0.0, 0.0]
        if self.events:
            t = state.time_s
            moved = dist.pulse_displacement_mm(self.events, t)
            for ev in self.events:
                if ev.kind == "push" and ev.active(t):
                    moved = moved + p.push_compliance_mm_per_n * np.asarray(
                        ev.params["force_n"]) * ev.ramp(t)
            shift = [float(v) for v in moved]
        if p.phantom_enabled:
            contact = la_phantom.contact(p.phantom, [tip[0] + shift[0], tip[1] + shift[1],
                                                     tip[2] + shift[2]])
        else:
            contact = self._free_contact
        corr = contact.correction_mm.tolist()
        # points = x' (c, s, 0) + z (0, 0, 1) + (0, 0, insertion) + (s/L)^2 (shift + correction)
        pts = planar.features @ np.array([c, s, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, insertion,
                                          shift[0] + corr[0], shift[1] + corr[1],
                                          shift[2] + corr[2]]).reshape(4, 3)
        pts.setflags(write=False)
        cy, sy = planar.cos_theta, planar.sin_theta
        rotation = np.array([c * cy, -s, c * sy, s * cy, c, s * sy, -sy, 0.0, cy]).reshape(3, 3)
        return CatheterPose(pts[-1], _frozen_own(rotation), pts, planar.kappa, planar.lengths,
                            contact)

    def _planar(self, distal_dl_mm: float, fixture_deg: float | None = None) -> _Planar:
        """The shape in its bending plane for a distal tendon displacement, or held in the
        groove ``fixture_deg`` (memoised for the last one: it holds while the knob is in its
        play)."""
        memo = self._planar_memo
        if memo is not None and memo[0] == (distal_dl_mm, fixture_deg):
            return memo[1]
        p = self.params
        if fixture_deg is not None:
            kappa, lengths = fixtures.groove_segments(fixture_deg, p.bendable_length_mm)
        else:
            theta = cath.tip_bend_rad(p, distal_dl_mm)
            kappa, lengths = cath.segment_curvatures(p, theta), cath.segment_lengths(p)
        key = tuple(lengths.tolist())
        plan = self._plans.get(key)
        if plan is None:
            plan = self._plans[key] = cath.backbone_plan(p, lengths, self.backbone_points)
        x_p, z_p = cath.planar_points(np.append(kappa, 0.0), np.append(lengths, p.tip_length_mm),
                                      None, plan)
        th = float(np.sum(kappa * lengths))
        weight = np.linspace(0.0, 1.0, x_p.shape[0]) ** 2  # (s/L)^2 of the points
        out = _Planar(frozen(kappa), frozen(lengths),
                      np.stack([x_p, z_p, np.ones_like(x_p), weight], 1),
                      float(x_p[-1]), float(z_p[-1]), math.cos(th), math.sin(th))
        self._planar_memo = ((distal_dl_mm, fixture_deg), out)
        return out

    def tip_position_mm(self, state: RobotState) -> FloatArray:
        """Tip position (3,) mm (Eq. 5.10 + flow + wall)."""
        return self.pose(state).tip_mm

    def tip_rotation(self, state: RobotState) -> FloatArray:
        """Tip frame (3,3): Rz(K alpha) Ry(theta_n)."""
        return self.pose(state).tip_rotation

    def backbone_mm(self, state: RobotState, n_points: int = 20) -> FloatArray:
        """Backbone (n_points, 3) mm: bendable section + rigid tip."""
        if n_points == self.backbone_points:
            return self.pose(state).backbone_mm
        pose = self.pose(state)
        p = self.params
        distal = getattr(state, "distal", np.zeros(3))
        return cath.backbone_mm(p, pose.curvatures_per_mm, pose.segment_lengths_mm,
                                p.torsion_k * float(distal[1]), float(distal[2]), n_points)


class CatheterNode(PlantNode):
    """Plant node that also offers ``contact`` (TissueContact), sampled like ``state``."""

    def __init__(self, name: str, model: CatheterRobot, physics_rate_hz: float) -> None:
        super().__init__(name, model, physics_rate_hz, model.backbone_points)
        self.declare_output("contact", TissueContact, calc=self._contact)

    def _contact(self, ctx: Context) -> TissueContact:
        model = self.model
        assert isinstance(model, CatheterRobot)
        state = self._sample(ctx)  # advances to now; the same physics instant as ``state``
        c = model.pose(ctx.state.model_state).contact
        return TissueContact(t_sample_s=state.t_sample_s, t_arrival_s=state.t_sample_s,
                             in_contact=c.in_contact, force_n=c.force_n,
                             indentation_mm=c.indentation_mm, impedance_ohm=c.impedance_ohm)


class CatheterPlant(Plant):
    """Tendon-driven EP catheter (§5.4-§5.7): knob, rotation, insertion; LA phantom; flow."""

    Params: ClassVar[type] = CatheterPlantParams
    disturbance_kinds: ClassVar[tuple[str, ...]] = dist.CATHETER_KINDS

    @classmethod
    def create(cls, name: str, params: Any, physics_rate_hz: float,
               disturbances: dict[str, list[Any]],
               scenario_dir: str = ".") -> tuple[Node, PlantInfo]:
        events = tuple(dist.parse(disturbances, dist.CATHETER_KINDS))
        model = CatheterRobot(params, events)
        info = _info(model, physics_rate_hz)
        init = tuple(map(float, model.initial_state().actuator_position))
        info = PlantInfo(info.actuator_names, info.lower_limits, info.upper_limits, init,
                         physics_rate_hz)
        return CatheterNode(name, model, physics_rate_hz), info
