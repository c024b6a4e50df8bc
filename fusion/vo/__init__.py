"""Monocular visual odometry / SLAM on the tip camera (thesis §4.4.2, §6.6.1): ``mono_slam``.

ORB features (`features`), a homography-or-essential two-view start (`initializer`), a bounded
local map of keyframes and points (`map`), PnP tracking with loss of track and relocalisation
(`tracker`), a GTSAM local bundle adjustment on keyframes (`bundle`), the Sim(3) alignment of
Eq. 6.44 to the robot frame (`align`) and the graph node with its metrics (`node`); `bench`
times the per-frame cost (``hil bench estimators``).
"""
