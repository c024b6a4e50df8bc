"""Tasks: what the controller pursues, and the metrics that judge it (from the trace only).

A task is a component (``continuum_hil.tasks``) like a plant or a controller: ``add`` puts its
node into the graph and returns ``{"target": node.port}``; ``metrics`` scores a run's trace
against ground truth. The scenario's ``[task]`` table names one; without it the ``path`` task
follows ``[reference]`` (the tracking tasks of §3.3, §6.6.3).

* ``path``: a target moving along a polyline (or waypoints), `hil.nodes.ReferenceNode`.
* ``lesions``: discrete 3D targets (ablation lesions, §5.6.3, §5.7.5, §5.7.8), one at a time.
  The task moves on when the *measured* tip (the controller's feedback, never ground truth)
  has stayed within ``tolerance_mm`` for ``dwell_s``, or after ``timeout_s`` (missed).
  With ``impedance_max_ohm`` it is the RF generator of §5.6.3: the ablation fires only while
  the measured tip is within the tolerance AND the tissue contact (the plant's ``contact``)
  has an impedance below it; the published ``LesionTarget.phase`` tells the controller to
  hold still while it burns, for ``dwell_s``. With ``reset_timeout_s`` the robot is sent back
  to its start between targets (§5.7.8). ``Event``s ``ablation`` / ``ablation_interrupted`` /
  ``ablated`` / ``missed`` go out on ``events``.
* ``teleop``: a scripted operator (§5.4.4): it sees the measured tip ``reaction_s`` late, moves
  a hand-held set-point towards the current lesion at a bounded hand speed, with tremor, and
  holds it there for the dwell, as a subject does with the 3D input device.
* ``hil.tasks.load``: a scenario's ``tip_mass`` schedule (load and rate, traced with an image
  target) and the ``load.*`` metrics of an image path under a varying tip load (§4.3.3.4).
* ``image_targets``: targets in pixels for eye-in-hand visual servoing (§4.3.3): the target is a
  pixel where a scene point must appear; scored by projecting the scene point through the true
  tip camera pose.
"""

from hil.tasks.base import FloatArray, Task, TaskSeries, pixel_series
from hil.tasks.image import ImageTarget, ImageTargetParams, ImageTargetsNode, ImageTargetTask
from hil.tasks.lesions import (
    ABLATING,
    APPROACH,
    RESET,
    AblationTargetsNode,
    LesionParams,
    LesionTarget,
    LesionTargetsNode,
    LesionTask,
    LesionTaskParams,
    contact_ok,
    lesion_metrics,
    step_ablation,
    tip_speed_metrics,
)
from hil.tasks.load import LoadedImageTarget, TipLoadSchedule, load_metrics
from hil.tasks.path import PathTask, reference_polyline
from hil.tasks.teleop import TeleoperatorNode, TeleopParams, TeleopTask

__all__ = [
    "ABLATING", "APPROACH", "RESET", "AblationTargetsNode", "FloatArray", "ImageTarget",
    "ImageTargetParams", "ImageTargetTask", "ImageTargetsNode", "LesionParams", "LesionTarget",
    "LesionTargetsNode", "LesionTask", "LesionTaskParams", "LoadedImageTarget", "PathTask",
    "Task", "TaskSeries", "TeleopParams", "TeleopTask", "TeleoperatorNode", "TipLoadSchedule",
    "contact_ok", "lesion_metrics", "load_metrics", "pixel_series", "reference_polyline",
    "step_ablation", "tip_speed_metrics",
]
