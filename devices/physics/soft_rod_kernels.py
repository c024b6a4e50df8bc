"""Compiled (numba) hot kernels of the soft rod body (soft_rod.py): residual, quasi-Newton loop
with Broyden updates, warm-start predictor and backbone sampling.

The rod has ~10 segments, so numpy spends its time in per-call overhead, not arithmetic; these
loops do the same arithmetic as the numpy reference in ``soft_rod`` (which tests compare them
with, to round-off) in one call each. Plain float64 arrays in, the same code path every run:
results are bit-reproducible on a machine. ``cache=True`` keeps the machine code under
``__pycache__``, so only the first run on a machine compiles (a few seconds).
Units as in soft_rod: mm, N, N mm, 1/mm.
"""

from __future__ import annotations

import math

import numba
import numpy as np

_N_TERMS = 10  # series of A, B, C for theta <= 1: the first term left out is < 2e-20
_SERIES = np.array([[(-1.0) ** k / math.factorial(2 * k + j) for j in (1, 2, 3)]
                    for k in range(_N_TERMS)])
"""(_N_TERMS, 3): coefficients of theta^(2k) in A, B, C (a constant of the compiled code)."""
NEED_JACOBIAN = 1
"""``newton`` status: the inverse Jacobian must be (re)computed at the returned point."""
CONVERGED = 0
EXHAUSTED = 2


@numba.njit(cache=True)
def _abc(t2: float) -> tuple[float, float, float]:
    """A = sin t/t, B = (1-cos t)/t^2, C = (t - sin t)/t^3 at t^2 = ``t2``."""
    if t2 > 1.0:
        t = math.sqrt(t2)
        sn, cs = math.sin(t), math.cos(t)
        return sn / t, (1.0 - cs) / t2, (t - sn) / (t2 * t)
    a = 0.0
    b = 0.0
    c = 0.0
    for k in range(_N_TERMS - 1, -1, -1):  # Horner in t^2
        a = a * t2 + _SERIES[k, 0]
        b = b * t2 + _SERIES[k, 1]
        c = c * t2 + _SERIES[k, 2]
    return a, b, c


@numba.njit(cache=True)
def _exp_into(out: np.ndarray, qx: float, qy: float, qz: float, s: float) -> None:
    """``out`` (4,4) = SE(3) exponential of the body twist (q, e_z) over arc length ``s``.

    R = I + A [u]x + B (u u^T - |u|^2 I), p = s (e_z + B [u]x e_z + C (u u_z - |u|^2 e_z)),
    u = q s.
    """
    ux, uy, uz = qx * s, qy * s, qz * s
    t2 = ux * ux + uy * uy + uz * uz
    a, b, c = _abc(t2)
    out[0, 0] = 1.0 + b * (ux * ux - t2)
    out[0, 1] = -a * uz + b * ux * uy
    out[0, 2] = a * uy + b * ux * uz
    out[1, 0] = a * uz + b * uy * ux
    out[1, 1] = 1.0 + b * (uy * uy - t2)
    out[1, 2] = -a * ux + b * uy * uz
    out[2, 0] = -a * uy + b * uz * ux
    out[2, 1] = a * ux + b * uz * uy
    out[2, 2] = 1.0 + b * (uz * uz - t2)
    out[0, 3] = s * (b * uy + c * ux * uz)
    out[1, 3] = s * (-b * ux + c * uy * uz)
    out[2, 3] = s * (1.0 + c * (uz * uz - t2))
    out[3, 0] = 0.0
    out[3, 1] = 0.0
    out[3, 2] = 0.0
    out[3, 3] = 1.0


@numba.njit(cache=True)
def _compose_into(out: np.ndarray, a: np.ndarray, b: np.ndarray) -> None:
    """``out`` = a @ b for rigid transforms (4,4) (last rows [0 0 0 1]); out is not a or b."""
    for r in range(3):
        a0, a1, a2 = a[r, 0], a[r, 1], a[r, 2]
        for c in range(3):
            out[r, c] = a0 * b[0, c] + a1 * b[1, c] + a2 * b[2, c]
        out[r, 3] = a0 * b[0, 3] + a1 * b[1, 3] + a2 * b[2, 3] + a[r, 3]
    out[3, 0] = 0.0
    out[3, 1] = 0.0
    out[3, 2] = 0.0
    out[3, 3] = 1.0


@numba.njit(cache=True)
def frames_into(frames: np.ndarray, q: np.ndarray, h: float) -> None:
    """``frames`` (2n+1,4,4): base, end_0, ..., end_{n-1} = tip, then the n midpoint frames of
    the chain of segments of twist q (n,3) and length ``h`` (as ``soft_rod._frames``)."""
    n = q.shape[0]
    half = np.empty((4, 4))
    full = np.empty((4, 4))
    for r in range(4):
        for c in range(4):
            frames[0, r, c] = 1.0 if r == c else 0.0
    for i in range(n):
        _exp_into(half, q[i, 0], q[i, 1], q[i, 2], 0.5 * h)
        _compose_into(full, half, half)  # exp(x h) = exp(x h/2)^2 for a constant twist
        _compose_into(frames[i + 1], frames[i], full)
        _compose_into(frames[n + 1 + i], frames[i], half)


@numba.njit(cache=True)
def evaluate_into(q: np.ndarray, q0: np.ndarray, h: float, stiff: np.ndarray,
                  forces: np.ndarray, frames: np.ndarray, moments: np.ndarray,
                  resid: np.ndarray) -> float:
    """Residual K (q - q0) - R_j^T M_j (n,3) into ``resid``, its frames and world moments;
    returns max |resid / K| (1/mm). ``forces`` (6,) N: each segment's weight, the tip force."""
    n = q.shape[0]
    frames_into(frames, q, h)
    tip = frames[n]
    sx = tip[1, 3] * forces[5] - tip[2, 3] * forces[4]  # sum of x_k x F_k over distal loads
    sy = tip[2, 3] * forces[3] - tip[0, 3] * forces[5]
    sz = tip[0, 3] * forces[4] - tip[1, 3] * forces[3]
    fx, fy, fz = forces[3], forces[4], forces[5]  # sum of F_k over distal loads
    err = 0.0
    for j in range(n - 1, -1, -1):
        mid = frames[n + 1 + j]
        cx, cy, cz = mid[0, 3], mid[1, 3], mid[2, 3]
        mx = sx - (cy * fz - cz * fy)
        my = sy - (cz * fx - cx * fz)
        mz = sz - (cx * fy - cy * fx)
        moments[j, 0], moments[j, 1], moments[j, 2] = mx, my, mz
        for col in range(3):
            m_body = mx * mid[0, col] + my * mid[1, col] + mz * mid[2, col]  # R_j^T M_j
            r = stiff[col] * (q[j, col] - q0[j, col]) - m_body
            resid[j, col] = r
            e = abs(r / stiff[col])
            if e > err or e != e:  # NaN propagates, as numpy's max does
                err = e
        sx += cy * forces[2] - cz * forces[1]
        sy += cz * forces[0] - cx * forces[2]
        sz += cx * forces[1] - cy * forces[0]
        fx += forces[0]
        fy += forces[1]
        fz += forces[2]
    return err


@numba.njit(cache=True)
def evaluate(q: np.ndarray, q0: np.ndarray, h: float, stiff: np.ndarray, forces: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(frames (2n+1,4,4), moments (n,3), resid (n,3), err) at q (see ``evaluate_into``)."""
    n = q.shape[0]
    frames = np.empty((2 * n + 1, 4, 4))
    moments = np.empty((n, 3))
    resid = np.empty((n, 3))
    err = evaluate_into(q, q0, h, stiff, forces, frames, moments, resid)
    return frames, moments, resid, err


@numba.njit(cache=True)
def _matvec(out: np.ndarray, mat: np.ndarray, vec: np.ndarray) -> None:
    """out = mat @ vec (m,) for a square (m,m) matrix."""
    m = vec.shape[0]
    for r in range(m):
        acc = 0.0
        for c in range(m):
            acc += mat[r, c] * vec[c]
        out[r] = acc


@numba.njit(cache=True)
def newton(q_in: np.ndarray, frames_in: np.ndarray, moments_in: np.ndarray,
           resid_in: np.ndarray, err: float, q0_prev: np.ndarray, q0: np.ndarray, h: float,
           stiff: np.ndarray, forces: np.ndarray, inv_jac: np.ndarray, tol: float, first: int,
           max_iterations: int
           ) -> tuple[int, int, float, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                      np.ndarray]:
    """Damped quasi-Newton from q, iteration ``first`` on, with the inverse Jacobian
    ``inv_jac`` (3n,3n; (0,0): none yet) kept current by Broyden rank-1 updates
    (Sherman-Morrison form): ``soft_rod._newton_numpy`` step for step.

    ``err`` < 0: q is not evaluated yet (frames, moments, resid are ignored); then, if
    ``q0_prev`` is (n,3), q is first moved by the predictor q + J^-1 K (q0 - q0_prev) (one step
    with the previous Jacobian, since r(q_prev; q0) = -K (q0 - q0_prev) when r(q_prev; q0_prev)
    ~ 0). Else (frames, moments, resid, err) are q's evaluation (``evaluate_into``).

    Returns (status, iterations, err, q, frames, moments, resid, inv_jac), inv_jac (0,0) if
    there is none (dropped for slow progress): CONVERGED, EXHAUSTED, or NEED_JACOBIAN (the
    caller computes one at q and calls again from the iteration returned). The arrays passed
    in are not changed (a guess's Jacobian stays as it was).
    """
    # plain loops and np.empty only: each numpy helper used here adds to the first compile
    n = q_in.shape[0]
    m = 3 * n
    has_jac = inv_jac.shape[0] == m
    jac = np.empty((m, m))
    if has_jac:
        for r in range(m):
            for c in range(m):
                jac[r, c] = inv_jac[r, c]
    q, q_t = np.empty((n, 3)), np.empty((n, 3))
    frames, frames_t = np.empty((2 * n + 1, 4, 4)), np.empty((2 * n + 1, 4, 4))
    moments, moments_t = np.empty((n, 3)), np.empty((n, 3))
    resid, resid_t = np.empty((n, 3)), np.empty((n, 3))
    step, dq, dr, dq_inv, u = np.empty(m), np.empty(m), np.empty(m), np.empty(m), np.empty(m)
    for j in range(n):
        for c in range(3):
            q[j, c] = q_in[j, c]
    if err < 0.0:
        if has_jac and q0_prev.shape[0] == n:
            for j in range(n):
                for c in range(3):
                    dq[3 * j + c] = stiff[c] * (q0[j, c] - q0_prev[j, c])
            _matvec(step, jac, dq)
            for j in range(n):
                for c in range(3):
                    q[j, c] = q[j, c] + step[3 * j + c]
        err = evaluate_into(q, q0, h, stiff, forces, frames, moments, resid)
    else:
        for k in range(2 * n + 1):
            for r in range(4):
                for c in range(4):
                    frames[k, r, c] = frames_in[k, r, c]
        for j in range(n):
            for c in range(3):
                moments[j, c] = moments_in[j, c]
                resid[j, c] = resid_in[j, c]
    for it in range(first, max_iterations + 1):
        if err <= tol:
            return CONVERGED, it - 1, err, q, frames, moments, resid, jac if has_jac else \
                np.empty((0, 0))
        if not has_jac:
            return NEED_JACOBIAN, it, err, q, frames, moments, resid, jac
        for j in range(n):
            for c in range(3):
                dr[3 * j + c] = resid[j, c]
        _matvec(step, jac, dr)
        lam = 1.0
        while True:  # backtracking on the scaled residual
            for j in range(n):
                for c in range(3):
                    q_t[j, c] = q[j, c] - lam * step[3 * j + c]
            err_t = evaluate_into(q_t, q0, h, stiff, forces, frames_t, moments_t, resid_t)
            if err_t < err or lam < 1e-3:
                break
            lam *= 0.5
        if lam < 1.0 or err_t > 0.2 * err:
            has_jac = False  # slow progress: recompute the Jacobian at the new point
        else:  # "good" Broyden update of J, applied to J^-1 by Sherman-Morrison
            for j in range(n):
                for c in range(3):
                    dq[3 * j + c] = q_t[j, c] - q[j, c]
                    dr[3 * j + c] = resid_t[j, c] - resid[j, c]
            for c in range(m):
                dq_inv[c] = 0.0
            for r in range(m):
                for c in range(m):
                    dq_inv[c] += dq[r] * jac[r, c]
            denom = 0.0
            for c in range(m):
                denom += dq_inv[c] * dr[c]
            if abs(denom) > 1e-300:
                _matvec(u, jac, dr)
                for r in range(m):
                    u[r] = (dq[r] - u[r]) / denom
                for r in range(m):
                    for c in range(m):
                        jac[r, c] = u[r] * dq_inv[c] + jac[r, c]
        # the trial point becomes the current one (swap the buffers)
        q, q_t = q_t, q
        frames, frames_t = frames_t, frames
        moments, moments_t = moments_t, moments
        resid, resid_t = resid_t, resid
        err = err_t
    return EXHAUSTED, max_iterations, err, q, frames, moments, resid, jac if has_jac else \
        np.empty((0, 0))


@numba.njit(cache=True)
def max_abs_diff(a: np.ndarray, b: np.ndarray) -> float:
    """max |a - b| over two (n,3) arrays (NaN if any difference is NaN)."""
    out = 0.0
    for j in range(a.shape[0]):
        for c in range(3):
            d = abs(a[j, c] - b[j, c])
            if d > out or d != d:
                out = d
    return out


@numba.njit(cache=True)
def sample_backbone(q: np.ndarray, h: float, idx: np.ndarray, frac: np.ndarray,
                    chain: np.ndarray) -> np.ndarray:
    """Points (m,3) mm at fraction ``frac`` into segment ``idx`` of twist q (n,3), length h,
    from the segment start frames ``chain`` (>=n,4,4)."""
    m = idx.shape[0]
    out = np.empty((m, 3))
    t = np.empty((4, 4))
    for k in range(m):
        i = idx[k]
        _exp_into(t, q[i, 0], q[i, 1], q[i, 2], frac[k] * h)
        start = chain[i]
        for r in range(3):
            out[k, r] = (start[r, 0] * t[0, 3] + start[r, 1] * t[1, 3] + start[r, 2] * t[2, 3]
                         + start[r, 3])
    return out
