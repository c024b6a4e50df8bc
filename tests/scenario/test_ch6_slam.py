"""ch6-slam through the devices (tip camera over MJPEG, EM over its serial protocol): the SLAM
pose after its Sim(3) start, a dark spell that loses track, and the relocalisation after it."""

from __future__ import annotations

import json
from pathlib import Path

from hil.cli import main

ROOT = Path(__file__).resolve().parents[2]


def test_slam_tracks_loses_track_in_darkness_and_relocalises(tmp_path: Path) -> None:
    text = (ROOT / "scenarios" / "ch6-slam.toml").read_text()
    text += '\n[[disturbances]]\nkind = "darkness"\nstart_s = 14.0\nend_s = 15.0\n'
    scenario = tmp_path / "slam-dark.toml"
    scenario.write_text(text)
    out = tmp_path / "m.json"
    assert main(["run", str(scenario), "--set", "duration_s=20", "--json", str(out)]) == 0
    slam = json.loads(out.read_text())["estimators"]["slam"]
    # 10 s scored (metrics.start_s), 1 s of it dark: ~30 frames lost, then relocalised
    assert slam["frames"] > 250
    assert 0.8 < slam["frames_tracked_fraction"] < 0.99
    assert slam["frames_with_pose_fraction"] <= slam["frames_tracked_fraction"]
    assert slam["relocalisations"] >= 1
    assert slam["position_rmse_mm"] < 3.0  # vs truth at the frame sample times (~0.6 here)
    assert slam["vs_ref_position_rmse_mm"] < 3.0  # vs the EM tip estimate
    assert slam["position_max_mm"] < 8.0  # no garbage pose around the dark spell
    assert 0.025 < slam["latency_mean_s"] < 0.05  # the declared 30 ms processing time
    assert slam["reprojection_rms_px_mean"] < 2.0
