"""The compiled rod kernels (devices/physics/soft_rod_kernels.py) against the numpy reference
in soft_rod.py: the same arithmetic in another order, so they agree to round-off."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from devices.physics import soft_rod as sr
from devices.physics import soft_rod_kernels as kernels

D = 4.0  # chamber offset (mm)
RTOL = 1e-12


def _close(got: np.ndarray, ref: np.ndarray, rtol: float = RTOL) -> None:
    """Agreement relative to the size of the reference (round-off, not a tolerance)."""
    scale = float(np.max(np.abs(ref)))
    err = float(np.max(np.abs(np.asarray(got) - ref)))
    assert err <= rtol * scale, f"max difference {err:.3g} vs scale {scale:.3g}"


@pytest.mark.parametrize("scale", [1e-4, 0.02, 0.3])  # series and closed-form exponentials
def test_frames_match_numpy(scale: float) -> None:
    q = scale * np.random.default_rng(1).standard_normal((10, 3))
    _close(sr._frames(q, 9.0), sr._frames_numpy(q, 9.0))


def test_residual_and_moments_match_numpy() -> None:
    rng = np.random.default_rng(2)
    params = sr.RodParams()
    stiff, rho = sr._stiffness(params, D)
    load = sr.RodLoad((3.0, -4.0, 8.0), 5.0, (0.01, -0.02, 0.005))
    forces = sr._uniform_forces(8.5, rho, params.tip_mass_g, load)
    lmat = (forces @ sr._MOMENT_BASIS[10][3]).reshape(30, 33)
    q0 = np.tile([0.01, -0.004, 0.001], (10, 1))
    q = q0 + 0.003 * rng.standard_normal((10, 3))
    got, ref = sr._evaluate(q, q0, 8.5, stiff, forces), sr._evaluate_numpy(q, q0, 8.5, stiff, lmat)
    _close(got.resid, ref.resid)
    _close(got.moments, ref.moments)
    _close(got.chain, ref.chain)
    _close(got.mid_frames, ref.mid_frames)
    assert got.err == pytest.approx(ref.err, rel=RTOL)


def test_backbone_matches_numpy() -> None:
    q = 0.02 * np.random.default_rng(3).standard_normal((10, 3))
    chain = sr._chain(q, 7.0)[0]
    for n_points in (2, 20, 33):
        _close(sr._sampled(q, 7.0, n_points, chain), sr._sampled_numpy(q, 7.0, n_points, chain))


def _free_q(e1: float, e2: float, e3: float) -> tuple[np.ndarray, float]:
    """Free curvature (3,) of chamber elongations (mm), as the soft robot plant makes it."""
    a = (e2 - e3) / (np.sqrt(3.0) * D)
    b = (e2 + e3 - 2.0 * e1) / (3.0 * D)
    length = 67.0 + (e1 + e2 + e3) / 3.0
    return np.array([-b, a, 1e-3 * (e1 + e2 + e3)]) / length, length


def _solution_close(got: sr.RodSolution, ref: sr.RodSolution) -> None:
    assert got.iterations == ref.iterations
    _close(got.q, ref.q)
    _close(got.tip_mm, ref.tip_mm)
    _close(got.tip_rotation, ref.tip_rotation)
    _close(sr.solution_backbone(got, 20), sr.solution_backbone(ref, 20))
    if ref.inverse_jacobian is not None:  # the Broyden updates amplify round-off a little
        _close(got.inverse_jacobian, ref.inverse_jacobian, rtol=1e-9)


@pytest.mark.parametrize("load", [sr.RodLoad((0.0, 0.0, 9.81)),
                                  sr.RodLoad((9.81, 0.0, 0.0), 4.0, (0.0, 0.03, 0.0))])
def test_warm_started_solves_match_numpy_step_for_step(load: sr.RodLoad) -> None:
    """A run of body ticks (small steps, then jumps that stall Broyden and recompute the
    Jacobian), each warm-started from the last: compiled and reference stay together."""
    params = sr.RodParams()
    elongations = [(0.2 * k, 0.1 * k, 0.05 * k) for k in range(12)]
    elongations += [(12.0, 0.0, 3.0), (0.0, 14.0, 1.0), (5.0, 5.0, 5.0)]
    got = ref = None
    iterations = []
    for e in elongations:
        q0, length = _free_q(*e)
        got = sr.solve(params, q0, length, D, load, got)
        ref = sr.solve(params, q0, length, D, load, ref, reference=True)
        _solution_close(got, ref)
        iterations.append(got.iterations)
    assert max(iterations) >= 3  # the jumps took the Jacobian path, not only Broyden steps


def test_cold_solve_and_zero_load_match_numpy() -> None:
    params = sr.RodParams()
    q0, length = _free_q(15.0, 0.0, 0.0)
    load = sr.RodLoad((0.0, 0.0, 9.81))
    _solution_close(sr.solve(params, q0, length, D, load),
                    sr.solve(params, q0, length, D, load, reference=True))
    free, free_ref = (sr.solve(params, q0, length, D, sr.RodLoad(), reference=r)
                      for r in (False, True))
    _close(free.tip_mm, free_ref.tip_mm)


def test_warm_solve_leaves_the_guess_as_it_was() -> None:
    params = sr.RodParams()
    load = sr.RodLoad((0.0, 0.0, 9.81))
    first = sr.solve(params, *_free_q(3.0, 1.0, 0.0), D, load)
    jac, q = first.inverse_jacobian.copy(), first.q.copy()
    sr.solve(params, *_free_q(3.5, 1.0, 0.2), D, load, first)
    np.testing.assert_array_equal(first.inverse_jacobian, jac)
    np.testing.assert_array_equal(first.q, q)


def test_kernels_are_compiled_with_an_on_disk_cache() -> None:
    """Every kernel keeps its machine code on disk (a second run does not recompile)."""
    found = [obj for obj in vars(kernels).values()
             if isinstance(obj, numba.core.registry.CPUDispatcher)]
    assert len(found) >= 8
    for dispatcher in found:
        assert type(dispatcher._cache).__name__ == "FunctionCache", dispatcher.__name__
