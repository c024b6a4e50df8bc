"""A run keeps BLAS and OpenCV on one thread while it lasts, and gives them back after."""

from __future__ import annotations

import cv2
import pytest
from threadpoolctl import threadpool_info

import hil.run
from hil.run import run_scenario
from hil.scenario.loader import load


def test_a_run_keeps_opencv_and_blas_on_one_thread_and_restores_them(
        monkeypatch: pytest.MonkeyPatch) -> None:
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
        run_scenario(load("ch3-cc-square", ["duration_s=1.0", "variants={}"]))
        assert cv2.getNumThreads() == 2  # given back
    finally:
        cv2.setNumThreads(before)
    (cv_threads, blas_threads), = seen
    assert cv_threads == 1 and all(n == 1 for n in blas_threads)
