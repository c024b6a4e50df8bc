"""A run keeps BLAS on one thread, and OpenCV too in simulated time, and gives them back."""

from __future__ import annotations

import cv2
import pytest
from threadpoolctl import threadpool_info

import hil.run
from hil.run import run_scenario
from hil.scenario.loader import load


@pytest.mark.parametrize(("realtime", "cv_threads"), [(False, 1), (True, 2)])
def test_a_run_keeps_blas_and_in_simulated_time_opencv_on_one_thread(
        monkeypatch: pytest.MonkeyPatch, realtime: bool, cv_threads: int) -> None:
    seen: list[tuple[int, list[int]]] = []
    inner = hil.run._run

    def spy(*args: object, **kwargs: object) -> hil.run.RunResult:
        blas = [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]
        seen.append((cv2.getNumThreads(), blas))
        return inner(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(hil.run, "_run", spy)
    before = cv2.getNumThreads()
    cv2.setNumThreads(2)
    try:
        run_scenario(load("ch3-cc-square", ["duration_s=0.5", "variants={}"]),
                     realtime=realtime)  # (a real-time run takes its 0.5 s of wall time)
        assert cv2.getNumThreads() == 2  # given back
    finally:
        cv2.setNumThreads(before)
    (cv, blas), = seen
    assert cv == cv_threads and all(n == 1 for n in blas)
