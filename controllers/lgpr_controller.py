"""``lgpr``: LGPR online-learning eye-in-hand visual servoing (thesis §4.2.3, Fig. 4.3).

What goes in and out (Eq. 4.5, §4.2.3.1):

* feedback: the tracked feature's pixel position ``z(k) = feature_start_px + z_px``, where
  ``z_px`` is the cumulative image motion of the `template_motion` estimator (Eq. 4.6-4.7; any
  message with a ``z_px`` field of 2 px values). The feature is the scene point at
  ``feature_start_px`` when the run starts (the image centre: the template block's start);
* target: the task's `hil.tasks.ImageTarget`, the pixel z* where the feature must appear;
* the learned inverse mapping ``du(k) = Phi(u(k), dz*(k))``: input x = [u(k) (steps, one per
  chamber), dz*(k) = z* - z(k) (px, clipped to ``max_dz_px``)], output y = du(k) (steps),
  predicted by the similarity-weighted local GPs of Eq. 4.8;
* command: ``u(k+1) = u(k) + du(k)``, each increment clipped to ``max_step``, then the Eq. 4.12
  constraint (one chamber at zero: u minus its smallest element), then the plant's limits.

A control step is taken when an image sampled at least ``settle_s`` after the last command
has arrived (quasi-static: §4.3.2 captures "after the equilibrium is reached"); between steps
the command is held and re-sent at each target tick. After each step the executed sample
``x = [u(k-1), dz(k-1)]`` (dz measured by the camera: from the estimate's ``z_chain_px`` when
it has one, so that an anchored estimator's drift corrections are not learned as motion),
``y = du(k-1)`` (as applied) updates the local models (Algorithm 2) when it passes the Eq. 4.12
filter and ``online`` is on (a step that executed nothing, inside ``deadband_px``, teaches
nothing and is skipped).

Pre-training (§4.3.2): ``mode = "explore"`` makes the same node a random explorer that keeps
its samples. §4.3.2 explores with "a uniformly distributed actuation input set", so the default
walk (``explore_walk = "waypoints"``) heads for goal configurations drawn uniformly over the
non-redundant space (one chamber at zero, the others uniform in ``[0, explore_upper]``), each
step half drift towards the goal and half uniform jitter (at most ``explore_step`` per
actuator): its samples cover the whole range, with every direction of du at each u. The older
``"steps"`` walk (uniform increments of up to ``explore_step``, then Eq. 4.12) stays near
u = 0: its first 300 samples reach only ~150 steps. ``hil calibrate lgpr-explore`` (`explore_main`)
runs a scenario in that mode and writes the samples to a ``.npz`` file that ``pretrain`` loads;
the LGPR is fitted from it (Algorithm 1) when the controller is created. Exploration is a
separate calibration run and not a phase of the task run because the image-target task's
clock starts at t = 0 and the thesis pre-trains "within a calibration environment" before
operation; one file then serves every scenario with the same robot and camera.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import sys
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np

from controllers.lgpr import Lgpr, LgprConfig, nonredundant_mask
from hil.argtypes import non_negative_int, positive_int
from hil.components import AssemblyContext, Controller
from hil.errors import HilError
from hil.messages import ActuatorCommand, Message, frozen_array
from hil.node import Context, Node
from hil.tasks import ImageTarget


@dataclass(frozen=True)
class LgprParams:
    """Scenario table of ``lgpr`` (steps are the plant's actuator units, px the camera's)."""

    mode: Literal["servo", "explore"] = "servo"
    """``servo``: visual servoing with the LGPR; ``explore``: random pre-training exploration."""
    pretrain: str = ""
    """Pre-training samples (.npz from ``hil calibrate lgpr-explore``), relative to the
    scenario file; required in ``servo`` mode."""
    pretrain_samples: int = 0
    """Use only N samples of the file (0 = all); ch4-infinity uses 300 (the thesis's "scarce
    dataset of 300 samples")."""
    pretrain_pick: Literal["random", "first"] = "random"
    """How those N are taken: ``random``, a random selection drawn with the run's seed (as
    §4.3.2 selects its 1000 of 3000 at random: a sparse cover of the explored space), or
    ``first``, the first N of the exploration (only the walk's beginning)."""
    feature_start_px: tuple[float, float] = (200.0, 200.0)
    """Where the tracked feature is in the first frame (px): the template block's centre."""
    clusters: int = 6
    """k-means clusters M of Algorithm 1 (§4.3.2: 6)."""
    similarity_width_steps: float = 0.0
    """Width of the Gaussian-kernel similarity on u (steps); 0 = from the pre-training data,
    the RMS distance of the samples to their k-means centre (`controllers.lgpr.Lgpr.fit`)."""
    similarity_threshold: float = 0.1
    """Algorithm 2: a sample less similar than this to every centre starts a new model."""
    max_points: int = 300
    """N_max per local model (§4.3.2: 300)."""
    online: bool = True
    """Algorithm 2 on (online learning) or off (the pre-trained model frozen)."""
    settle_s: float = 0.15
    """A step waits for an image sampled this long after the last command (s)."""
    max_dz_px: float = 20.0
    """Largest desired image displacement per step (px), the range of pre-training motions."""
    deadband_px: float = 1.5
    """No step while the measured error is within this (px): the whole-pixel template
    matching cannot see the sub-pixel motions a step there would make, so such steps only
    creep (and the creep is lost from the cumulative motion)."""
    max_step: tuple[float, ...] = ()
    """Largest change of each actuator per control step (steps); empty = unbounded."""
    zero_tol_steps: float = 0.5
    """Eq. 4.12 filter: an actuator within this of zero counts as zero (steps)."""
    explore_step: float = 40.0
    """Explore mode: each step draws du uniformly in [-explore_step, explore_step] (steps)."""
    explore_upper: float = 600.0
    """Explore mode: the walk stays in [0, explore_upper] per actuator (steps)."""
    explore_walk: Literal["waypoints", "steps"] = "waypoints"
    """Explore mode: ``waypoints`` (uniform goals over the non-redundant space) or ``steps``
    (a plain walk of uniform increments); see the module docstring."""
    explore_samples: int = 300
    """Explore mode: steps to take, then hold."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.deadband_px) and self.deadband_px >= 0):
            raise ValueError(f"deadband_px must be >= 0, got {self.deadband_px}")
        if not (math.isfinite(self.similarity_width_steps) and self.similarity_width_steps >= 0):
            raise ValueError(f"similarity_width_steps must be >= 0 (0 = from the data), got "
                             f"{self.similarity_width_steps}")
        for name in ("settle_s", "max_dz_px", "explore_step",
                     "explore_upper"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0 <= self.similarity_threshold < 1:
            raise ValueError(f"similarity_threshold must be in [0, 1), got "
                             f"{self.similarity_threshold}")
        if self.clusters < 1 or self.max_points < 2 or self.explore_samples < 1 \
                or self.pretrain_samples < 0:
            raise ValueError("clusters >= 1, max_points >= 2, explore_samples >= 1 and "
                             "pretrain_samples >= 0 are required")
        if any(not s > 0 for s in self.max_step):
            raise ValueError(f"max_step values must be > 0, got {list(self.max_step)}")

    def config(self, n_u: int) -> LgprConfig:
        return LgprConfig(n_u=n_u, clusters=self.clusters,
                          similarity_width=self.similarity_width_steps,
                          similarity_threshold=self.similarity_threshold,
                          max_points=self.max_points)


@dataclass
class LgprState:
    """Run-time state: command, last step, the models and the samples taken."""

    u: np.ndarray
    lgpr: Lgpr | None
    t_command_s: float = -math.inf
    z: np.ndarray | None = None
    """Feature position (px) at the last step."""
    moved: np.ndarray | None = None
    """The estimator's cumulative motion (px) at the last step (`LgprNode._step`)."""
    u_before: np.ndarray | None = None
    du: np.ndarray | None = None
    """u before the last step's command and the increment applied there."""
    samples_x: list[np.ndarray] = field(default_factory=list)
    samples_y: list[np.ndarray] = field(default_factory=list)
    updates: int = 0
    filtered: int = 0
    rng: np.random.Generator | None = None
    goal: np.ndarray | None = None
    """Explore mode, waypoint walk: the configuration it heads for (steps)."""


class LgprNode(Node):
    """LGPR visual-servoing node (Eq. 4.5, 4.8, Algorithms 1-2, Eq. 4.12)."""

    def __init__(self, name: str, params: LgprParams, lgpr: Lgpr | None, u0: np.ndarray,
                 lower: np.ndarray, upper: np.ndarray) -> None:
        super().__init__(name)
        self.params, self.lgpr = params, lgpr
        self.u0, self.lower, self.upper = u0, lower, upper
        self.max_step = np.asarray(params.max_step) if params.max_step else np.full(len(u0),
                                                                                    np.inf)
        self.declare_input("feedback", Message)
        self.declare_input("target", ImageTarget, on_message=self._on_target)
        self.declare_output("command", ActuatorCommand)

    def initial_state(self, rng: np.random.Generator) -> Any:
        return LgprState(u=self.u0.copy(), lgpr=copy.deepcopy(self.lgpr), rng=rng)

    def limit(self, u: np.ndarray, du: np.ndarray) -> np.ndarray:
        """The next command: rate limit, Eq. 4.12 shift, then the actuator limits.

        The Eq. 4.12 shift (all actuators down by the smallest) is taken only as far as the rate
        limit allows: an increment that crosses from one zero chamber to another reaches the
        constraint over a few steps, never faster than ``max_step``.
        """
        step = np.clip(du, -self.max_step, self.max_step)
        cand = np.clip(u + step, self.lower, self.upper)
        moved = cand - u
        lo, hi = np.max(moved - self.max_step), np.min(moved + self.max_step)  # 0 in [lo, hi]
        shift = float(np.clip(np.min(cand), lo, hi))
        return np.clip(cand - shift, self.lower, self.upper)

    def _on_target(self, ctx: Context, msg: Any) -> None:
        s: LgprState = ctx.state
        fb = ctx.latest("feedback")
        z_px = getattr(fb, "z_px", None)
        if fb is not None and z_px is not None and fb.t_sample_s >= s.t_command_s + \
                self.params.settle_s - 1e-9:
            chain = getattr(fb, "z_chain_px", None)
            self._step(ctx, s, np.asarray(self.params.feature_start_px) + np.asarray(z_px),
                       np.asarray(msg.pixel_uv, dtype=float),
                       np.asarray(z_px if chain is None else chain, dtype=float))
        ctx.emit("command", ActuatorCommand(t_sample_s=ctx.time_s, position=frozen_array(s.u)))

    def _step(self, ctx: Context, s: LgprState, z: np.ndarray, target: np.ndarray,
              moved: np.ndarray) -> None:
        """One step at feature position ``z`` (px); ``moved`` (px): the estimator's cumulative
        motion that the samples learn from (its ``z_chain_px``, else ``z_px``)."""
        p = self.params
        if s.z is not None and s.du is not None and s.u_before is not None and np.any(s.du):
            x, y = np.concatenate([s.u_before, moved - s.moved]), s.du.copy()
            if not nonredundant_mask(s.u_before, p.zero_tol_steps)[0]:
                s.filtered += 1  # Eq. 4.12: a redundant configuration teaches nothing
            elif p.mode == "explore":
                s.samples_x.append(x)
                s.samples_y.append(y)
            elif p.online and s.lgpr is not None:
                s.lgpr.update(x, y)
                s.updates += 1
        if p.mode == "explore":
            if len(s.samples_x) >= p.explore_samples:
                s.z, s.du = None, None  # done: hold
                return
            du = self._explore_step(s)
            wish = np.clip(s.u + du, 0.0, p.explore_upper)
            u_next = self.limit(s.u, wish - s.u)
        else:
            assert s.lgpr is not None
            dz = target - z
            norm = float(np.linalg.norm(dz))
            if norm <= p.deadband_px:
                s.u_before, s.du, s.z, s.moved = s.u.copy(), np.zeros_like(s.u), z.copy(), moved
                return  # on target: hold (nothing executed, nothing to learn)
            if norm > p.max_dz_px:
                dz = dz * (p.max_dz_px / norm)
            du = s.lgpr.predict(np.concatenate([s.u, dz]))
            u_next = self.limit(s.u, du)
        s.u_before, s.du, s.z, s.moved = s.u.copy(), u_next - s.u, z.copy(), moved
        s.u, s.t_command_s = u_next, ctx.time_s


    def _explore_step(self, s: LgprState) -> np.ndarray:
        """The next exploration increment du (steps), before the limits."""
        p, rng = self.params, s.rng
        assert rng is not None
        half = 0.5 * p.explore_step
        if p.explore_walk == "steps":
            return rng.uniform(-p.explore_step, p.explore_step, len(s.u))
        if s.goal is None or float(np.max(np.abs(s.goal - s.u))) <= half:
            goal = rng.uniform(0.0, p.explore_upper, len(s.u))
            goal[rng.integers(len(s.u))] = 0.0  # Eq. 4.12: one chamber at zero
            s.goal = goal
        return np.clip(s.goal - s.u, -half, half) + rng.uniform(-half, half, len(s.u))


def load_samples(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """x (N, m + 2), y (N, m) of a pre-training file; HilError naming the file otherwise."""
    try:
        data = np.load(path)
        if not isinstance(data, np.lib.npyio.NpzFile):  # a bare .npy array
            raise ValueError("a single array, not an .npz archive")
        with data:
            x, y = np.asarray(data["x"], float), np.asarray(data["y"], float)
    except FileNotFoundError:
        raise HilError(f"controller.pretrain: {path} does not exist (make it with "
                       "`hil calibrate lgpr-explore`)") from None
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        raise HilError(f"controller.pretrain: {path} is not an LGPR sample file with arrays "
                       f"x and y ({exc})") from None
    if x.ndim != 2 or y.ndim != 2 or len(x) != len(y) or x.shape[1] != y.shape[1] + 2 \
            or not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise HilError(f"controller.pretrain: {path}: expected finite x (N, m+2) and y (N, m), "
                       f"got {x.shape} and {y.shape}")
    return x, y


class LgprController(Controller):
    """LGPR online-learning eye-in-hand visual servoing (§4.2.3)."""

    Params: ClassVar[type] = LgprParams

    @classmethod
    def create(cls, name: str, params: Any, ctx: AssemblyContext) -> Node:
        plant = cls.require_plant(ctx, f"controller {name!r} (lgpr)")
        cls.check_per_actuator(params.max_step, plant, "controller.max_step")
        n = len(plant.actuator_names)
        lgpr = None
        if params.mode == "servo":
            if not params.pretrain:
                raise HilError("controller.pretrain: servo mode needs the pre-training samples "
                               "(`hil calibrate lgpr-explore --out FILE`, then pretrain = FILE)")
            x, y = load_samples(Path(ctx.scenario_dir) / params.pretrain)
            if y.shape[1] != n:
                raise HilError(f"controller.pretrain: the samples are for {y.shape[1]} "
                               f"actuators, the plant has {n}")
            rng = np.random.default_rng(ctx.seed)
            if params.pretrain_samples and params.pretrain_samples < len(x):
                pick = (np.sort(rng.choice(len(x), params.pretrain_samples, replace=False))
                        if params.pretrain_pick == "random"
                        else np.arange(params.pretrain_samples))
                x, y = x[pick], y[pick]
            keep = nonredundant_mask(x[:, :n], params.zero_tol_steps)  # Eq. 4.12
            lgpr = Lgpr.fit(x[keep], y[keep], params.config(n), rng)
        return LgprNode(name, params, lgpr, np.array(plant.initial_position, float),
                        np.array(plant.lower_limits, float),
                        np.array(plant.upper_limits, float))


def explore_main(argv: list[str]) -> int:
    """``hil calibrate lgpr-explore``: run a scenario with the lgpr controller exploring."""
    ap = argparse.ArgumentParser(prog="hil calibrate lgpr-explore", description=(
        "Pre-training exploration for the lgpr controller (thesis §4.3.2): run SCENARIO (its "
        "plant, camera and template_motion) with controller.mode = explore and write the "
        "samples x = [u, dz], y = du to OUT (.npz)."))
    ap.add_argument("scenario", help="scenario file or name whose controller is lgpr")
    ap.add_argument("--out", required=True, help="output .npz file")
    ap.add_argument("--samples", type=positive_int, default=1000,
                    help="exploration steps (default 1000)")
    ap.add_argument("--seed", type=non_negative_int, default=None,
                    help="seed (default: the scenario's)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="extra scenario overrides")
    args = ap.parse_args(argv)
    from hil.clock import MAX_DURATION_S
    from hil.progress import sim_progress
    from hil.run import check_writable
    from hil.runtime import Runtime, make_clock
    from hil.scenario.assemble import assemble
    from hil.scenario.loader import load

    try:
        check_writable(args.out, "--out")  # before the run, so that no sample is lost
        probe = load(args.scenario, list(args.set))
        if probe.controller.type != "lgpr":
            raise HilError(f"{args.scenario}: controller.type is {probe.controller.type!r}, "
                           "expected 'lgpr'")
        per_step_s = probe.controller.params.settle_s + 0.2  # settle + frame + tick, generous
        if (duration_s := args.samples * per_step_s + 5.0) > MAX_DURATION_S:
            raise HilError(f"--samples {args.samples}: {per_step_s:g} s each (controller.settle_s"
                           f" + 0.2 s) is {duration_s:g} s simulated, more than a run's "
                           f"{MAX_DURATION_S:g} s")
        overrides = [*args.set, 'controller.mode="explore"',
                     f"controller.explore_samples={args.samples}",
                     f"duration_s={duration_s}"]
        if args.seed is not None:
            overrides.append(f"seed={args.seed}")
        sc = load(args.scenario, overrides)
        runtime = Runtime(assemble(sc).graph, make_clock(False), sc.seed)
        with sim_progress(f"lgpr-explore {args.samples} steps", sc.duration_s) as progress:
            runtime.run(sc.duration_s, progress)
    except HilError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    state: LgprState = runtime.contexts["controller"].state
    x, y = np.array(state.samples_x), np.array(state.samples_y)
    if len(x) < args.samples:
        print(f"warning: {len(x)} of {args.samples} samples in {sc.duration_s:.0f} s",
              file=sys.stderr)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    info = {"scenario": sc.name, "seed": sc.seed, "samples": len(x),
            "explore_step": sc.controller.params.explore_step,
            "explore_upper": sc.controller.params.explore_upper,
            "explore_walk": sc.controller.params.explore_walk,
            "filtered_eq_4_12": state.filtered, "overrides": overrides}
    np.savez(out, x=x, y=y, info=json.dumps(info))
    dz = np.linalg.norm(x[:, -2:], axis=1) if len(x) else np.zeros(1)
    print(f"{out}: {len(x)} samples, |dz| median {np.median(dz):.1f} px, max {dz.max():.1f} px")
    return 0
