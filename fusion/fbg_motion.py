"""FBG-learned 2D image motion (thesis §6.2.2.1, Eq. 6.1-6.5).

The helical single-core fiber (16 FBGs) on the soft robot sees its bending. A small feed-forward
network ``M`` maps the wavelength change over one estimation step and the wavelength shift to the
image motion of that step,

    dz_w(k) = M(lambda(k) - lambda(k-1), lambda(k))                           (Eq. 6.4-6.5)

where ``lambda(k)`` is the peak wavelength vector minus its value at the robot's initial
configuration (the first scan of the run: the estimator never knows the emulator's lambda0).
``M`` is fitted by ``hil calibrate fbg-motion`` (`fusion.fbg_motion_train`) against template
matching in a feature-rich view and saved as JSON (version, input / output normalisation,
layer weights, validation residual). The covariance of ``dz_w`` is that validation residual.

Components here:

* ``fbg_camera_pairs``: the FBG wavelengths at the sample times of a camera motion estimate,
  paired with it (the training pairs of Eq. 6.1-6.3);
* ``fbg_motion``: ``dz_w`` alone, every ``step_s`` of FBG data.

The camera-FBG weighted estimate (Eq. 6.6) is `fusion.motion_fusion`.
"""

from __future__ import annotations

import json
import math
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from devices.fbg.messages import FbgPeaks
from fusion.template_motion import Motion2dEstimate, MotionScoring
from hil.components import AssemblyContext, Estimator
from hil.errors import HilError
from hil.messages import FloatArray, Message, frozen_array
from hil.node import Context, Node

MODEL_FORMAT = "continuum-hil/fbg-motion"
MODEL_VERSION = 1
PM_PER_NM = 1000.0


# -------------------------------------------------------------------------------- the model
@dataclass(frozen=True)
class FbgMotionModel:
    """The network M of Eq. 6.4: inputs [d_lambda (pm), lambda (pm)], output dz (px).

    ``weights`` / ``biases``: the dense layers (tanh hidden, linear output), applied to the
    standardised inputs; outputs are de-standardised. ``residual_px``: validation RMS (2,).
    """

    gratings: int
    x_mean: FloatArray
    x_std: FloatArray
    y_mean: FloatArray
    y_std: FloatArray
    weights: tuple[FloatArray, ...]
    biases: tuple[FloatArray, ...]
    residual_px: FloatArray
    step_s: float
    """The estimation step the network was trained on (s)."""
    info: dict[str, Any] = field(default_factory=dict)

    def predict(self, d_lambda_pm: FloatArray, lambda_pm: FloatArray) -> FloatArray:
        """dz (n, 2) px from wavelength changes and shifts (n, L) pm."""
        x = np.hstack([np.atleast_2d(d_lambda_pm), np.atleast_2d(lambda_pm)])
        h = (x - self.x_mean) / self.x_std
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = h @ w + b
            if i < len(self.weights) - 1:
                h = np.tanh(h)
        return h * self.y_std + self.y_mean

    def to_json(self) -> str:
        doc = {"format": MODEL_FORMAT, "version": MODEL_VERSION, "gratings": self.gratings,
               "units": {"inputs": "pm (d_lambda then lambda - lambda0)", "outputs": "px"},
               "activation": "tanh", "step_s": self.step_s,
               "x_mean": self.x_mean.tolist(), "x_std": self.x_std.tolist(),
               "y_mean": self.y_mean.tolist(), "y_std": self.y_std.tolist(),
               "weights": [w.tolist() for w in self.weights],
               "biases": [b.tolist() for b in self.biases],
               "residual_px": self.residual_px.tolist(), "info": self.info}
        return json.dumps(doc, indent=1) + "\n"

    def save(self, path: str | Path) -> None:
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(self.to_json())

    @classmethod
    def load(cls, path: str | Path) -> FbgMotionModel:
        """Read a model file; a missing or malformed file is a HilError naming it and the field."""
        p = Path(path)
        try:
            doc = json.loads(p.read_text())
        except FileNotFoundError:
            raise HilError(f"fbg-motion calibration {p}: no such file (write it with "
                           "`hil calibrate fbg-motion --out PATH`)") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise HilError(f"fbg-motion calibration {p}: not a JSON model file ({exc})") from None

        def get(key: str) -> Any:
            if not isinstance(doc, dict) or key not in doc:
                raise HilError(f"fbg-motion calibration {p}: missing field {key!r}")
            return doc[key]

        if get("format") != MODEL_FORMAT or get("version") != MODEL_VERSION:
            raise HilError(f"fbg-motion calibration {p}: field 'format'/'version' is "
                           f"{doc.get('format')!r} v{doc.get('version')!r}, expected "
                           f"{MODEL_FORMAT!r} v{MODEL_VERSION}")
        try:
            n = int(get("gratings"))
            arrays = {k: np.asarray(get(k), dtype=float)
                      for k in ("x_mean", "x_std", "y_mean", "y_std", "residual_px")}
            weights = tuple(np.asarray(w, dtype=float) for w in get("weights"))
            biases = tuple(np.asarray(b, dtype=float) for b in get("biases"))
            step_s = float(get("step_s"))
        except (TypeError, ValueError) as exc:
            raise HilError(f"fbg-motion calibration {p}: bad numbers ({exc})") from None
        shapes_ok = (arrays["x_mean"].shape == arrays["x_std"].shape == (2 * n,)
                     and arrays["y_mean"].shape == arrays["y_std"].shape == (2,)
                     and all(w.ndim == 2 for w in weights) and all(b.ndim == 1 for b in biases)
                     and len(weights) == len(biases) >= 1 and weights[0].shape[0] == 2 * n
                     and weights[-1].shape[1] == 2
                     and all(w.shape[1] == b.shape[0] for w, b in zip(weights, biases,
                                                                      strict=True)))
        if not shapes_ok or not np.all(arrays["x_std"] > 0):
            raise HilError(f"fbg-motion calibration {p}: field 'weights'/'x_mean' shapes do "
                           f"not fit {n} gratings (inputs 2 x {n}, outputs 2) or x_std <= 0")
        named = [*arrays.items(), *((f"weights[{i}]", w) for i, w in enumerate(weights)),
                 *((f"biases[{i}]", b) for i, b in enumerate(biases))]
        for key, a in named:
            if not np.all(np.isfinite(a)):
                raise HilError(f"fbg-motion calibration {p}: field {key!r}: expected finite "
                               "numbers, got NaN or inf")
        if arrays["residual_px"].shape != (2,) or not np.all(arrays["residual_px"] >= 0):
            raise HilError(f"fbg-motion calibration {p}: field 'residual_px': expected 2 RMS "
                           f"values >= 0 (px), got {arrays['residual_px'].tolist()}")
        if not (math.isfinite(step_s) and step_s > 0):
            raise HilError(f"fbg-motion calibration {p}: field 'step_s': expected a time > 0 "
                           f"s, got {step_s}")
        info = doc.get("info", {})
        if not isinstance(info, dict):
            raise HilError(f"fbg-motion calibration {p}: field 'info': expected a table, "
                           f"got {info!r}")
        return cls(n, arrays["x_mean"], arrays["x_std"], arrays["y_mean"], arrays["y_std"],
                   weights, biases, arrays["residual_px"], step_s, dict(info))


def load_model(calibration: str, scenario_dir: str, who: str) -> FbgMotionModel:
    """The model named by a ``calibration`` param (relative to the scenario's folder)."""
    if not calibration:
        raise HilError(f"{who}: calibration is empty; expected the model file written by "
                       "`hil calibrate fbg-motion`")
    path = Path(calibration)
    return FbgMotionModel.load(path if path.is_absolute() else Path(scenario_dir) / path)


# ------------------------------------------------------------------- FBG scans over time
class FbgHistory:
    """The last ``keep_s`` of FBG scans, to read the wavelengths at any recent time.

    Values are peak wavelengths (pm) minus the first complete scan (lambda0 of Eq. 6.2: the
    initial configuration). A scan with a missing peak (NaN) is skipped.
    """

    def __init__(self, keep_s: float = 2.0) -> None:
        self.keep_s = keep_s
        self.scans: deque[tuple[float, FloatArray]] = deque()
        self.reference: FloatArray | None = None

    def add(self, msg: FbgPeaks) -> None:
        lam = np.asarray(msg.wavelength_nm, dtype=float).reshape(-1) * PM_PER_NM
        if not np.all(np.isfinite(lam)):
            return
        if self.reference is None:
            self.reference = lam
        if self.scans and msg.t_sample_s <= self.scans[-1][0]:
            return  # a late or repeated datagram: keep the scans in time order
        self.scans.append((msg.t_sample_s, lam - self.reference))
        while self.scans and self.scans[0][0] < msg.t_sample_s - self.keep_s:
            self.scans.popleft()

    @property
    def latest_s(self) -> float:
        return self.scans[-1][0] if self.scans else -math.inf

    def at(self, t_s: float) -> FloatArray | None:
        """Wavelength shifts (L,) pm at ``t_s``, linear between the scans around it; None if
        ``t_s`` is outside the kept scans."""
        if not self.scans or not self.scans[0][0] <= t_s <= self.scans[-1][0]:
            return None
        times = np.fromiter((t for t, _ in self.scans), float, len(self.scans))
        i = int(np.searchsorted(times, t_s, side="right")) - 1
        if i >= len(times) - 1:
            return self.scans[-1][1]
        (t0, a), (t1, b) = self.scans[i], self.scans[i + 1]
        return a + (t_s - t0) / (t1 - t0) * (b - a)


# ----------------------------------------------------------------- pairs for the training
@dataclass(frozen=True, kw_only=True, eq=False)
class FbgMotionPair(Message):
    """FBG wavelength shifts (pm, minus lambda0) at both ends of one camera motion step."""

    t_previous_s: float
    lambda_pm: FloatArray
    previous_lambda_pm: FloatArray
    dz_px: FloatArray
    beta: float
    trace_exclude: ClassVar[tuple[str, ...]] = ("lambda_pm", "previous_lambda_pm")


class CameraAlignedFbg(Node):
    """Base node: camera motion + FBG scans in; ``on_step`` per camera step once FBG covers it.

    A camera estimate waits until an FBG scan at or after its sample time has arrived (FBG
    datagrams bundle many scans), so the wavelengths at both ends are interpolated, not guessed.
    """

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.declare_input("camera", Motion2dEstimate, on_message=self._on_camera)
        self.declare_input("peaks", FbgPeaks, on_message=self._on_peaks)

    def initial_state(self, rng: np.random.Generator) -> Any:
        return {"fbg": FbgHistory(), "pending": deque()}

    def _on_camera(self, ctx: Context, msg: Message) -> None:
        ctx.state["pending"].append(msg)
        self._drain(ctx)

    def _on_peaks(self, ctx: Context, msg: Message) -> None:
        assert isinstance(msg, FbgPeaks)
        ctx.state["fbg"].add(msg)
        self._drain(ctx)

    def _drain(self, ctx: Context) -> None:
        fbg: FbgHistory = ctx.state["fbg"]
        pending: deque[Motion2dEstimate] = ctx.state["pending"]
        while pending and pending[0].t_sample_s <= fbg.latest_s:
            cam = pending.popleft()
            lam, prev = fbg.at(cam.t_sample_s), fbg.at(cam.t_previous_s)
            if lam is not None and prev is not None:
                self.on_step(ctx, cam, lam, prev)

    def on_step(self, ctx: Context, cam: Motion2dEstimate, lambda_pm: FloatArray,
                previous_pm: FloatArray) -> None:
        raise NotImplementedError


class FbgCameraPairsNode(CameraAlignedFbg):
    """Emits one FbgMotionPair per camera motion step (the training data of Eq. 6.1-6.3)."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.declare_output("pairs", FbgMotionPair)

    def on_step(self, ctx: Context, cam: Motion2dEstimate, lambda_pm: FloatArray,
                previous_pm: FloatArray) -> None:
        ctx.emit("pairs", FbgMotionPair(
            t_sample_s=cam.t_sample_s, t_previous_s=cam.t_previous_s,
            lambda_pm=frozen_array(lambda_pm), previous_lambda_pm=frozen_array(previous_pm),
            dz_px=cam.dz_px, beta=cam.beta))


@dataclass(frozen=True)
class FbgCameraPairsParams:
    """Which camera motion and which FBG interrogator to pair."""

    camera: str = "template.motion"
    """A Motion2dEstimate output by scenario name (``<estimator>.motion``)."""
    peaks: str = "fbg.peaks"
    """The FBG interrogator output (``<device>.peaks``)."""


class FbgCameraPairs(Estimator):
    """FBG wavelengths at the camera steps, paired with the camera motion (training data)."""

    Params: ClassVar[type] = FbgCameraPairsParams

    @classmethod
    def add(cls, name: str, params: Any, ctx: AssemblyContext) -> dict[str, str]:
        ctx.builder.add(FbgCameraPairsNode(name))
        ctx.builder.connect(ctx.output(params.camera, f"estimators.{name}.camera"),
                            f"{name}.camera")
        ctx.builder.connect(ctx.output(params.peaks, f"estimators.{name}.peaks"),
                            f"{name}.peaks")
        return {"pairs": f"{name}.pairs"}

    @classmethod
    def metrics(cls, name: str, params: Any, run: Any) -> dict[str, float | int | str]:
        return {"pairs": len(run.messages(f"{name}.pairs"))}


# ------------------------------------------------------------------ FBG-only motion
@dataclass(frozen=True)
class FbgMotionParams(MotionScoring):
    """The FBG interrogator, the model file and the estimation step."""

    peaks: str = "fbg.peaks"
    """The FBG interrogator output (``<device>.peaks``)."""
    calibration: str = ""
    """Model file from ``hil calibrate fbg-motion`` (relative to the scenario's folder)."""
    step_s: float = 0.0
    """Time between estimates (s); 0 = the step the model was trained on."""
    latency_s: float = 0.001
    """Processing latency of one network evaluation (s)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("step_s", "latency_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")


class FbgMotionNode(Node):
    """FbgPeaks in; every ``step_s`` of FBG data, dz_w of Eq. 6.5 out (Motion2dEstimate)."""

    def __init__(self, name: str, model: FbgMotionModel, step_s: float, latency_s: float) -> None:
        super().__init__(name)
        self.model, self.step_s, self.latency_s = model, step_s, latency_s
        self.cov = frozen_array(np.diag(np.asarray(model.residual_px, dtype=float) ** 2))
        self.declare_input("peaks", FbgPeaks, on_message=self._on_peaks)
        self.declare_output("motion", Motion2dEstimate)

    def initial_state(self, rng: np.random.Generator) -> Any:
        return {"fbg": FbgHistory(), "last": None, "z": np.zeros(2)}

    def _on_peaks(self, ctx: Context, msg: Message) -> None:
        assert isinstance(msg, FbgPeaks)
        s = ctx.state
        fbg: FbgHistory = s["fbg"]
        fbg.add(msg)
        if not fbg.scans:
            return
        t, lam = fbg.scans[-1]
        if s["last"] is None:
            s["last"] = (t, lam)
            return
        t0, lam0 = s["last"]
        if t - t0 < self.step_s - 1e-9:
            return
        dz = self.model.predict(lam - lam0, lam)[0]
        s["z"] = s["z"] + dz
        s["last"] = (t, lam)
        est = Motion2dEstimate(t_sample_s=t, t_previous_s=t0, dz_px=frozen_array(dz),
                               beta=math.nan, z_px=frozen_array(s["z"]), cov_px2=self.cov)
        ctx.schedule(self.latency_s, lambda c: c.emit("motion", est))


class FbgMotion(Estimator):
    """Image motion from the helical FBG fiber by the learned network (``fbg_motion``)."""

    Params: ClassVar[type] = FbgMotionParams

    @classmethod
    def add(cls, name: str, params: Any, ctx: AssemblyContext) -> dict[str, str]:
        model = load_model(params.calibration, ctx.scenario_dir, f"estimators.{name}")
        step = params.step_s or model.step_s
        ctx.builder.add(FbgMotionNode(name, model, step, params.latency_s))
        ctx.builder.connect(ctx.output(params.peaks, f"estimators.{name}.peaks"),
                            f"{name}.peaks")
        return {"motion": f"{name}.motion"}

    @classmethod
    def metrics(cls, name: str, params: Any, run: Any) -> dict[str, float | int | str]:
        from fusion.motion_fusion import score_run

        return score_run(run, f"{name}.motion", params)
