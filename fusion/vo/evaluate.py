"""Trajectory scores of the SLAM output with `evo` (the field's APE / RPE definitions).

The estimate is already in the robot frame (the Sim(3) of Eq. 6.44 fitted online), so the
plain APE (no further alignment) is the figure a controller would see; the aligned APE (evo's
Umeyama, SE(3) or Sim(3)) is the one SLAM papers report. The reference (truth or the EM
estimate) is interpolated at the estimate's sample times.
"""

from __future__ import annotations

import numpy as np
from evo.core import metrics
from evo.core.trajectory import PoseTrajectory3D
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation, Slerp

F64 = NDArray[np.float64]


def _trajectory(t_s: F64, position_mm: F64, rotation: F64) -> PoseTrajectory3D:
    q = Rotation.from_matrix(rotation).as_quat()  # x, y, z, w
    return PoseTrajectory3D(positions_xyz=np.asarray(position_mm, float),
                            orientations_quat_wxyz=q[:, [3, 0, 1, 2]],
                            timestamps=np.asarray(t_s, float))


def interpolate_poses(t_s: ArrayLike, ref_t_s: ArrayLike, ref_position_mm: ArrayLike,
                      ref_rotation: ArrayLike) -> tuple[F64, F64, NDArray[np.bool_]]:
    """Reference poses at ``t_s`` (linear in position, slerp in rotation), and which of the
    times lie inside the reference's time span (the others are left out)."""
    t = np.asarray(t_s, float)
    rt = np.asarray(ref_t_s, float)
    rp = np.asarray(ref_position_mm, float)
    inside = (t >= rt[0]) & (t <= rt[-1])
    ti = t[inside]
    pos = np.column_stack([np.interp(ti, rt, rp[:, k]) for k in range(3)])
    rot = Slerp(rt, Rotation.from_matrix(np.asarray(ref_rotation, float)))(ti).as_matrix()
    return pos, rot, inside


def ape_rmse_mm(t_s: F64, position_mm: F64, rotation: F64, ref_position_mm: F64,
                ref_rotation: F64, align: str = "none") -> float:
    """APE (translation) RMSE in mm; ``align`` = "none", "se3" or "sim3" (evo Umeyama)."""
    est = _trajectory(t_s, position_mm, rotation)
    ref = _trajectory(t_s, ref_position_mm, ref_rotation)
    if align != "none":
        est.align(ref, correct_scale=align == "sim3")
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    return float(ape.get_statistic(metrics.StatisticsType.rmse))


def rpe_rmse_mm(t_s: F64, position_mm: F64, rotation: F64, ref_position_mm: F64,
                ref_rotation: F64, delta_frames: int = 30) -> float:
    """RPE (translation) RMSE in mm over ``delta_frames`` estimates (1 s at 30 Hz)."""
    est = _trajectory(t_s, position_mm, rotation)
    ref = _trajectory(t_s, ref_position_mm, ref_rotation)
    rpe = metrics.RPE(metrics.PoseRelation.translation_part, delta=delta_frames,
                      delta_unit=metrics.Unit.frames, all_pairs=False)
    rpe.process_data((ref, est))
    return float(rpe.get_statistic(metrics.StatisticsType.rmse))
