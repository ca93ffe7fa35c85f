"""The ESKF's prediction and update steps as compiled kernels (issue 17): ``Eskf._propagate``'s
and ``Eskf._update``'s floats, bit for bit, without Python objects. ``update`` is ``_update``
copied sum by sum (H by its entries from ``eskf.h_structure``, S⁻¹ in closed form, the
symmetrised Joseph form through its thin factors, the inject, the reset on the δθ rows).
``fuse_coded`` is ``update`` of a measurement whose model it computes itself (the residual and
H's entries from ``Measurement.code`` and ``.data``), and ``replay`` is ``Eskf._replay``: a
delayed fusion's later steps predicted again, each with its corrections, in one call.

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

from autopilot.estimation import eskf as _eskf
from autopilot.estimation.eskf import TRANSITION_SOURCES
from autopilot.jit import njit
from autopilot.quaternion_kernels import from_rotation_vector
from autopilot.quaternion_kernels import qmul as _qmul
from autopilot.quaternion_kernels import rotate as _rotate

NX = 20
"""Length of the nominal state x."""
N = 19
"""Size of the error state (P is N × N)."""

_SRC = np.ascontiguousarray(TRANSITION_SOURCES.T)   # (8, 9): the source row of term k of row i

# the measurement models' codes (``Measurement.code``) and their H entries (``eskf.h_structure``)
GPS_POS, GPS_VEL, BARO, MAG, MOCAP_POS = (_eskf.CODE_GPS_POS, _eskf.CODE_GPS_VEL,
                                          _eskf.CODE_BARO, _eskf.CODE_MAG, _eskf.CODE_MOCAP_POS)
_GPS_POS_IDX, _GPS_POS_COEF = _eskf._GPS_POS
_GPS_VEL_IDX, _GPS_VEL_COEF = _eskf._GPS_VEL
_BARO_IDX, _BARO_COEF = _eskf._BARO
_MAG_IDX = _eskf._MAG_IDX
_MOCAP_POS_IDX, _MOCAP_POS_COEF = _eskf._MOCAP_POS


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
    for r in range(9, N):                    # the identity rows (the b_gps rows scaled below)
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
    """out ← F_x P F_xᵀ as eskf.covariance_predict: F_x (F_x P)ᵀ, transposed, i.e. (F_x P)'s
    rows mixed by F_x's rows in place of its columns (the same products in the same tree, no
    transposed copies)."""
    FP = np.empty((N, N))
    _transition_rows(P, C, phi, FP)
    for r in range(N):
        for j in range(9, N):
            out[r, j] = FP[r, j]
        for j in range(9):
            t0 = FP[r, _SRC[0, j]] * C[0, j]
            t1 = FP[r, _SRC[1, j]] * C[1, j]
            t2 = FP[r, _SRC[2, j]] * C[2, j]
            t3 = FP[r, _SRC[3, j]] * C[3, j]
            t4 = FP[r, _SRC[4, j]] * C[4, j]
            t5 = FP[r, _SRC[5, j]] * C[5, j]
            t6 = FP[r, _SRC[6, j]] * C[6, j]
            t7 = FP[r, _SRC[7, j]] * C[7, j]
            out[r, j] = ((t0 + t4) + (t2 + t6)) + ((t1 + t5) + (t3 + t7))
        for j in range(15, 18):
            out[r, j] = out[r, j] * phi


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
    hx, hy, hz, hw = from_rotation_vector(p0, p1, p2)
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
    covariance_predict(P, C, phi, P_out)
    for i in range(N):                                           # P += Q; P += P.T; P *= 0.5
        for j in range(i, N):                                    # (a + b = b + a: one value)
            v = ((P_out[i, j] + Q[i, j]) + (P_out[j, i] + Q[j, i])) * 0.5
            P_out[i, j] = v
            P_out[j, i] = v


# ---- the update (Eskf._update) -----------------------------------------------------------------

@njit
def _small_inverse(S, m, Si):
    """eskf.small_inverse into Si (m, m): 1×1, 2×2 or 3×3 by the adjugate over the determinant."""
    if m == 1:
        Si[0, 0] = 1.0 / S[0, 0]
    elif m == 2:
        a = S[0, 0]
        b = S[0, 1]
        c = S[1, 0]
        d = S[1, 1]
        det = a * d - b * c
        Si[0, 0] = d / det
        Si[0, 1] = -b / det
        Si[1, 0] = -c / det
        Si[1, 1] = a / det
    else:
        a = S[0, 0]
        b = S[0, 1]
        c = S[0, 2]
        d = S[1, 0]
        e = S[1, 1]
        f = S[1, 2]
        g = S[2, 0]
        h = S[2, 1]
        i = S[2, 2]
        c00 = e * i - f * h
        c01 = f * g - d * i
        c02 = d * h - e * g
        det = a * c00 + b * c01 + c * c02
        Si[0, 0] = c00 / det
        Si[0, 1] = (c * h - b * i) / det
        Si[0, 2] = (b * f - c * e) / det
        Si[1, 0] = c01 / det
        Si[1, 1] = (a * i - c * g) / det
        Si[1, 2] = (c * d - a * f) / det
        Si[2, 0] = c02 / det
        Si[2, 1] = (b * g - a * h) / det
        Si[2, 2] = (a * e - b * d) / det


@njit
def update(x, P, r, idx, coef, R, gate_sigma, x_out, P_out, ratio, s_diag):
    """One Kalman update (Eskf._update) of x (20,), P (19, 19, symmetric) with the residual r
    (m,), H given by its non-zero entries (``eskf.h_structure``: idx (m, k) columns, coef
    (m, k)), R (m, m), the gate (σ; 0 disables it). Writes ratio (m,) and s_diag (m,); returns
    1 and writes x_out, P_out when accepted, else 0 (x_out, P_out not written). m is 1 to 3."""
    m = idx.shape[0]
    k = idx.shape[1]
    A = np.empty((m, N))                     # rows of H P
    for a in range(m):
        for j in range(N):
            s = P[idx[a, 0], j] * coef[a, 0]
            for t in range(1, k):
                s = s + P[idx[a, t], j] * coef[a, t]
            A[a, j] = s
    S = np.empty((m, m))
    for a in range(m):
        for b in range(a, m):
            s = coef[a, 0] * A[b, idx[a, 0]]
            for t in range(1, k):
                s = s + coef[a, t] * A[b, idx[a, t]]
            s = s + R[a, b]
            S[a, b] = s
            S[b, a] = s
    for a in range(m):
        s_diag[a] = S[a, a]
    if gate_sigma > 0.0:
        g2 = gate_sigma * gate_sigma
        for a in range(m):
            ratio[a] = r[a] * r[a] / (g2 * S[a, a])
        mx = ratio[0]                        # Python's max: the first of the largest
        for a in range(1, m):
            if ratio[a] > mx:
                mx = ratio[a]
        if mx > 1.0:
            return 0
    else:
        for a in range(m):
            ratio[a] = 0.0
    Si = np.empty((m, m))
    _small_inverse(S, m, Si)
    c = np.empty(m)
    for a in range(m):
        s = Si[a, 0] * r[0]
        for b in range(1, m):
            s = s + Si[a, b] * r[b]
        c[a] = s
    K = np.empty((m, N))
    dx = np.empty(N)
    for j in range(N):
        for b in range(m):
            s = Si[0, b] * A[0, j]
            for a in range(1, m):
                s = s + Si[a, b] * A[a, j]
            K[b, j] = s
        s = c[0] * A[0, j]
        for a in range(1, m):
            s = s + c[a] * A[a, j]
        dx[j] = s
    Z = np.empty((m, N))
    for a in range(m):
        for j in range(N):
            s = S[a, 0] * K[0, j]
            for b in range(1, m):
                s = s + S[a, b] * K[b, j]
            Z[a, j] = A[a, j] + (A[a, j] - s)
    L = np.empty((N, N))
    for i in range(N):
        for j in range(N):
            s = K[0, i] * Z[0, j]
            for a in range(1, m):
                s = s + K[a, i] * Z[a, j]
            L[i, j] = s
    for i in range(N):
        for j in range(N):
            P_out[i, j] = P[i, j] - (L[i, j] + L[j, i]) * 0.5
    # inject (eskf.inject)
    p0 = dx[6]
    p1 = dx[7]
    p2 = dx[8]
    hx, hy, hz, hw = from_rotation_vector(p0, p1, p2)
    nx, ny, nz, nw = _qmul(x[6], x[7], x[8], x[9], hx, hy, hz, hw)
    n = math.sqrt(nx * nx + ny * ny + nz * nz + nw * nw)
    if not n > 0.0 or not math.isfinite(n):
        raise ValueError("cannot normalise quaternion")
    for i in range(6):
        x_out[i] = x[i] + dx[i]
    x_out[6] = nx / n
    x_out[7] = ny / n
    x_out[8] = nz / n
    x_out[9] = nw / n
    for i in range(10, NX):
        x_out[i] = x[i] + dx[i - 1]
    # the reset G P Gᵀ, G = I − [½δθ]×: the δθ rows, mirrored to the columns, then the block
    e0 = 0.5 * p0
    e1 = 0.5 * p1
    e2 = 0.5 * p2
    G = np.empty((3, 3))
    G[0, 0] = 1.0
    G[0, 1] = e2
    G[0, 2] = -e1
    G[1, 0] = -e2
    G[1, 1] = 1.0
    G[1, 2] = e0
    G[2, 0] = e1
    G[2, 1] = -e0
    G[2, 2] = 1.0
    Rw = np.empty((3, N))
    for i in range(3):
        for j in range(N):
            Rw[i, j] = (G[i, 0] * P_out[6, j] + G[i, 1] * P_out[7, j]) + G[i, 2] * P_out[8, j]
    for i in range(3):
        for j in range(N):
            P_out[6 + i, j] = Rw[i, j]
            P_out[j, 6 + i] = Rw[i, j]
    for i in range(3):
        for j in range(i, 3):
            s = (Rw[i, 6] * G[j, 0] + Rw[i, 7] * G[j, 1]) + Rw[i, 8] * G[j, 2]
            P_out[6 + i, 6 + j] = s
            P_out[6 + j, 6 + i] = s
    return 1


# ---- a measurement by its code, and the replay of the buffer (Eskf._apply, Eskf._replay) -------

@njit
def fuse_coded(x, P, code, data, R, gate_sigma, r, x_out, P_out, ratio, s_diag):
    """``update`` of a measurement given by its code and data (``Measurement.code``,
    ``.data``): its model's residual r = z − h(x) (written to r, (m,)) and H's entries, as the
    model computes them (``eskf.gps_position``, ``gps_velocity``, ``baro``, ``mag``,
    ``mocap_position``). data (6,): z (3) then the model's constants (baro: z = data[0], the
    home altitude data[1]; mag: the NED field h in data[3:6]). Returns ``update``'s 1 or 0.

    ``update`` is called with writable copies of R and of the model's frozen entries (numba
    freezes a global array read-only), as ``Eskf._update_entries`` calls it: every call has the
    same types, so one compiled ``update`` serves every model and caller."""
    if code == GPS_POS:                      # z − p − b_gps
        for i in range(3):
            r[i] = (data[i] - x[i]) - x[16 + i]
        idx, coef = _GPS_POS_IDX.copy(), _GPS_POS_COEF.copy()
    elif code == GPS_VEL:                    # z − v
        for i in range(3):
            r[i] = data[i] - x[3 + i]
        idx, coef = _GPS_VEL_IDX.copy(), _GPS_VEL_COEF.copy()
    elif code == BARO:                       # z − (home − p_z + b_baro)
        r[0] = data[0] - (data[1] - x[2] + x[19])
        idx, coef = _BARO_IDX.copy(), _BARO_COEF.copy()
    elif code == MAG:                        # z − R(q)ᵀ h, H's δθ block [R(q)ᵀ h]×
        Rq = np.empty((3, 3))
        _rotation_matrix(x[6], x[7], x[8], x[9], Rq)
        h0 = data[3]
        h1 = data[4]
        h2 = data[5]
        p0 = Rq[0, 0] * h0 + Rq[1, 0] * h1 + Rq[2, 0] * h2
        p1 = Rq[0, 1] * h0 + Rq[1, 1] * h1 + Rq[2, 1] * h2
        p2 = Rq[0, 2] * h0 + Rq[1, 2] * h1 + Rq[2, 2] * h2
        r[0] = data[0] - p0
        r[1] = data[1] - p1
        r[2] = data[2] - p2
        idx = _MAG_IDX.copy()
        coef = np.empty((3, 2))
        coef[0, 0] = -p2
        coef[0, 1] = p1
        coef[1, 0] = p2
        coef[1, 1] = -p0
        coef[2, 0] = -p1
        coef[2, 1] = p0
    elif code == MOCAP_POS:                  # z − p
        for i in range(3):
            r[i] = data[i] - x[i]
        idx, coef = _MOCAP_POS_IDX.copy(), _MOCAP_POS_COEF.copy()
    else:
        raise ValueError("fuse_coded: unknown measurement code")
    return update(x, P, r, idx, coef, R.copy(), gate_sigma, x_out, P_out, ratio, s_diag)


@njit
def replay(X, P, imu, phi, Q, q_index, gravity, c_step, c_code, c_data, c_R, c_rows):
    """Steps 1..n of X (n+1, 20) and P (n+1, 19, 19) recomputed from step 0 (Eskf._replay):
    step k ``propagate``d from step k − 1 by its IMU sample imu[k − 1] (ω_m FRD rad/s (3),
    f_m FRD m/s² (3), dt s), with i = q_index[k − 1] the index of its dt among the replay's
    periods, phi[i] = e^{−dt/τ_gps} and Q[i] the process noise of dt; gravity (m/s²);
    then the corrections made at step k, in order, fused again without their gates
    (``fuse_coded`` with gate 0). Correction c (sorted by step): at step c_step[c], code
    c_code[c], data c_data[c] (6,), R c_R[c, :m, :m] with m = c_rows[c]."""
    n = X.shape[0] - 1
    nc = c_step.shape[0]
    x_t = np.empty(NX)
    P_t = np.empty((N, N))
    c = 0
    for k in range(1, n + 1):
        propagate(X[k - 1], P[k - 1], imu[k - 1, 0], imu[k - 1, 1], imu[k - 1, 2],
                  imu[k - 1, 3], imu[k - 1, 4], imu[k - 1, 5], imu[k - 1, 6], gravity,
                  phi[q_index[k - 1]], Q[q_index[k - 1]], X[k], P[k])
        while c < nc and c_step[c] == k:
            m = c_rows[c]
            R = np.empty((m, m))
            for a in range(m):
                for b in range(m):
                    R[a, b] = c_R[c, a, b]
            r = np.empty(m)
            ratio = np.empty(m)
            s_diag = np.empty(m)
            if fuse_coded(X[k], P[k], c_code[c], c_data[c], R, 0.0, r, x_t, P_t, ratio,
                          s_diag):
                for i in range(NX):
                    X[k, i] = x_t[i]
                for i in range(N):
                    for j in range(N):
                        P[k, i, j] = P_t[i, j]
            c += 1
