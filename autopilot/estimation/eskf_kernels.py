"""The ESKF's prediction step as a compiled kernel (issue 17): ``Eskf._propagate``'s floats, bit
for bit, without Python objects.

``propagate`` is ``autopilot.estimation.eskf.Eskf._propagate`` (the reference) copied operation
by operation: the nominal state through the same quaternion formulas (``autopilot.quaternion``'s
``from_rotation_vector``, ``multiply``, ``rotate``, ``normalize``, ``rotation_matrix``, each
written out in its order), then P ← F_x P F_xᵀ + Q as ``eskf.covariance_predict`` computes it:
the nine mixing rows of F_x (δp, δv, δθ) as eight terms c_ki · M[TRANSITION_SOURCES[i, k]]
summed in the tree ((t0 + t4) + (t2 + t6)) + ((t1 + t5) + (t3 + t7)), first on P's rows, then on
the columns of F_x P; the b_gps rows and columns scaled by e^{−dt/τ}; then + Q and the
symmetrisation (P + Pᵀ)·0.5. No BLAS, no numpy reduction: scalar loops in the reference's
order (tests/test_fast_eskf.py holds every x and P of a seed_gps flight to the last bit).

Arrays are float64 and C-ordered. The state layout is ``eskf``'s:

    x (20): p (0:3, NED m), v (3:6, NED m/s), q (6:10, x y z w, body FRD -> NED),
            b_a (10:13, FRD m/s²), b_g (13:16, FRD rad/s), b_gps (16:19, NED m), b_baro (19, m)
    P (19, 19): the error state [δp, δv, δθ, δb_a, δb_g, δb_gps, δb_baro] (``eskf.P_`` ...)

Per-period constants the caller computes once per IMU period dt (as the reference caches them):
``phi`` = e^{−dt/τ_gps} (``Eskf._gps_decay(dt)``) and ``Q`` (19, 19) (``Eskf._process_noise(dt)``).
"""

from __future__ import annotations

import math

import numpy as np

from autopilot.estimation.eskf import TRANSITION_SOURCES
from autopilot.jit import njit

NX = 20
"""Length of the nominal state x."""
N = 19
"""Size of the error state (P is N × N)."""

_SRC = np.ascontiguousarray(TRANSITION_SOURCES.T)   # (8, 9): the source row of term k of row i


@njit
def _qmul(ax, ay, az, aw, bx, by, bz, bw):
    """quaternion.multiply(a, b), scalar-last."""
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


@njit
def _rotate(x, y, z, w, v0, v1, v2):
    """quaternion.rotate((x, y, z, w), v)."""
    tx = 2.0 * (y * v2 - z * v1)
    ty = 2.0 * (z * v0 - x * v2)
    tz = 2.0 * (x * v1 - y * v0)
    return (v0 + w * tx + (y * tz - z * ty),
            v1 + w * ty + (z * tx - x * tz),
            v2 + w * tz + (x * ty - y * tx))


@njit
def _rotation_matrix(x, y, z, w, R):
    """quaternion.rotation_matrix((x, y, z, w)) into R (3, 3)."""
    R[0, 0] = w * w + x * x - y * y - z * z
    R[0, 1] = 2.0 * (x * y - w * z)
    R[0, 2] = 2.0 * (x * z + w * y)
    R[1, 0] = 2.0 * (x * y + w * z)
    R[1, 1] = w * w - x * x + y * y - z * z
    R[1, 2] = 2.0 * (y * z - w * x)
    R[2, 0] = 2.0 * (x * z - w * y)
    R[2, 1] = 2.0 * (y * z + w * x)
    R[2, 2] = w * w - x * x - y * y + z * z


@njit
def transition_coefficients(R, u0, u1, u2, R_mid, R_step, dt, hdt2, C):
    """eskf.mat_skew and eskf.transition_coefficients into C (8, 9): A = R [u]×, then the
    factor of term k of mixing row i."""
    nh = -hdt2
    nd = -dt
    for i in range(3):
        a0 = R[i, 1] * u2 - R[i, 2] * u1
        a1 = R[i, 2] * u0 - R[i, 0] * u2
        a2 = R[i, 0] * u1 - R[i, 1] * u0
        # δp_i: 1, dt, −½dt² A_i·, −½dt² R_mid_i·
        C[0, i] = 1.0
        C[1, i] = dt
        C[2, i] = nh * a0
        C[3, i] = nh * a1
        C[4, i] = nh * a2
        C[5, i] = nh * R_mid[i, 0]
        C[6, i] = nh * R_mid[i, 1]
        C[7, i] = nh * R_mid[i, 2]
        # δv_i: 1, −dt A_i·, −dt R_mid_i·, 0
        C[0, 3 + i] = 1.0
        C[1, 3 + i] = nd * a0
        C[2, 3 + i] = nd * a1
        C[3, 3 + i] = nd * a2
        C[4, 3 + i] = nd * R_mid[i, 0]
        C[5, 3 + i] = nd * R_mid[i, 1]
        C[6, 3 + i] = nd * R_mid[i, 2]
        C[7, 3 + i] = 0.0
        # δθ_i: column i of R_step, −dt, 0 ...
        C[0, 6 + i] = R_step[0, i]
        C[1, 6 + i] = R_step[1, i]
        C[2, 6 + i] = R_step[2, i]
        C[3, 6 + i] = nd
        for k in range(4, 8):
            C[k, 6 + i] = 0.0


@njit
def _transition_rows(M, C, phi, out):
    """out ← F_x M (both (19, 19)): eskf._transition_rows's tree, element by element."""
    for r in range(N):
        for j in range(N):
            out[r, j] = M[r, j]
    for i in range(9):
        for j in range(N):
            t0 = M[_SRC[0, i], j] * C[0, i]
            t1 = M[_SRC[1, i], j] * C[1, i]
            t2 = M[_SRC[2, i], j] * C[2, i]
            t3 = M[_SRC[3, i], j] * C[3, i]
            t4 = M[_SRC[4, i], j] * C[4, i]
            t5 = M[_SRC[5, i], j] * C[5, i]
            t6 = M[_SRC[6, i], j] * C[6, i]
            t7 = M[_SRC[7, i], j] * C[7, i]
            out[i, j] = ((t0 + t4) + (t2 + t6)) + ((t1 + t5) + (t3 + t7))
    for r in range(15, 18):
        for j in range(N):
            out[r, j] = out[r, j] * phi


@njit
def covariance_predict(P, C, phi, out):
    """out ← F_x P F_xᵀ as eskf.covariance_predict: F_x (F_x P)ᵀ, transposed."""
    FP = np.empty((N, N))
    _transition_rows(P, C, phi, FP)
    FPt = np.empty((N, N))
    for r in range(N):
        for j in range(N):
            FPt[r, j] = FP[j, r]
    X = np.empty((N, N))
    _transition_rows(FPt, C, phi, X)
    for r in range(N):
        for j in range(N):
            out[r, j] = X[j, r]


@njit
def propagate(x, P, wm0, wm1, wm2, fm0, fm1, fm2, dt, gravity, phi, Q, y, P_out):
    """One IMU step (Eskf._propagate): x (20,), P (19, 19) in; y (20,), P_out (19, 19) out.

    wm: the sample's body rate (FRD rad/s), fm: its specific force (FRD m/s²), dt its period
    (s); gravity (m/s², +NED z); phi = e^{−dt/τ_gps}; Q the process noise of dt."""
    w0 = wm0 - x[13]                                             # ω_m − b_g
    w1 = wm1 - x[14]
    w2 = wm2 - x[15]
    a0 = fm0 - x[10]                                             # a_m − b_a
    a1 = fm1 - x[11]
    a2 = fm2 - x[12]
    qx = x[6]
    qy = x[7]
    qz = x[8]
    qw = x[9]
    h = 0.5 * dt
    # q_half = from_rotation_vector((h w0, h w1, h w2))
    p0 = h * w0
    p1 = h * w1
    p2 = h * w2
    angle = math.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
    if angle < 1e-8:
        k = 0.5 - angle * angle / 48.0
        hx, hy, hz, hw = k * p0, k * p1, k * p2, 1.0 - angle * angle / 8.0
    else:
        k = math.sin(0.5 * angle) / angle
        hx, hy, hz, hw = k * p0, k * p1, k * p2, math.cos(0.5 * angle)
    mx, my, mz, mw = _qmul(qx, qy, qz, qw, hx, hy, hz, hw)       # q_mid
    ra0, ra1, ra2 = _rotate(mx, my, mz, mw, a0, a1, a2)          # R(q_mid)(a_m − b_a)
    acc0 = ra0
    acc1 = ra1
    acc2 = ra2 + gravity
    hdt2 = 0.5 * dt * dt
    for i in range(NX):
        y[i] = x[i]
    y[0] = x[0] + x[3] * dt + hdt2 * acc0
    y[1] = x[1] + x[4] * dt + hdt2 * acc1
    y[2] = x[2] + x[5] * dt + hdt2 * acc2
    y[3] = x[3] + acc0 * dt
    y[4] = x[4] + acc1 * dt
    y[5] = x[5] + acc2 * dt
    sx, sy, sz, sw = _qmul(hx, hy, hz, hw, hx, hy, hz, hw)       # q_step = Exp(ω dt)
    nx, ny, nz, nw = _qmul(qx, qy, qz, qw, sx, sy, sz, sw)
    n = math.sqrt(nx * nx + ny * ny + nz * nz + nw * nw)         # quaternion.normalize
    if not n > 0.0 or not math.isfinite(n):
        raise ValueError("cannot normalise quaternion")
    y[6] = nx / n
    y[7] = ny / n
    y[8] = nz / n
    y[9] = nw / n
    y[16] = phi * x[16]
    y[17] = phi * x[17]
    y[18] = phi * x[18]

    u0, u1, u2 = _rotate(hx, hy, hz, hw, a0, a1, a2)             # u = R_half a
    R = np.empty((3, 3))
    R_mid = np.empty((3, 3))
    R_step = np.empty((3, 3))
    _rotation_matrix(qx, qy, qz, qw, R)
    _rotation_matrix(mx, my, mz, mw, R_mid)
    _rotation_matrix(sx, sy, sz, sw, R_step)
    C = np.empty((8, 9))
    transition_coefficients(R, u0, u1, u2, R_mid, R_step, dt, hdt2, C)
    F = np.empty((N, N))
    covariance_predict(P, C, phi, F)
    for i in range(N):
        for j in range(N):
            F[i, j] = F[i, j] + Q[i, j]                          # P += Q
    for i in range(N):
        for j in range(N):
            P_out[i, j] = (F[i, j] + F[j, i]) * 0.5             # P += P.T; P *= 0.5
