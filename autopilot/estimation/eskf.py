"""An error-state Kalman filter (ESKF) on the unit quaternion, IMU-driven, after

    J. Solà, "Quaternion kinematics for the error-state Kalman filter", arXiv:1711.02508 (2017),

with the *local* (body-side) angular error of its §5.3–§5.4 and §6: q = q̂ ⊗ Exp(δθ). References
are to that text's sections; the equation numbers are those of the arXiv v1 numbering as far as
they could be checked (F_x (269), the perturbation impulses (263), the reset (284)–(286)).

Frames: NED world, FRD body, gravity +g along NED z. Quaternions scalar-last (x, y, z, w), body
FRD -> NED (``autopilot.quaternion``).

Nominal state x (20 numbers, one numpy vector; see the slices ``X_*``):
    p (NED, m), v (NED, m/s), q (body->NED), b_a (FRD, m/s²), b_g (FRD, rad/s),
    b_gps (NED, m: the GPS position error, a first-order Gauss–Markov process with the
    receiver's correlation time and σ), b_baro (m: the barometer's altitude offset, a random walk).
Error state δx (19, the slices ``P_``, ``V_``, ``TH``, ...):
    [δp, δv, δθ, δb_a, δb_g, δb_gps, δb_baro].

Prediction (§5.4.1 nominal, §5.4.2–5.4.3 error state): once per IMU sample over its period dt.
The sample's accelerometer is the mean specific force rotated by the mid-period attitude (the
plant's definition), so the velocity uses q_mid = q ⊗ Exp(½ω dt):

    q ← q ⊗ Exp((ω_m − b_g) dt)
    a  = R(q_mid)(a_m − b_a) + g e3
    v ← v + a dt,  p ← p + v dt + ½ a dt²
    P ← F_x P F_xᵀ + Q,  Q = F_i Q_i F_iᵀ

F_x is Solà's (269) — δv ← δv + (−R[a_m − a_b]× δθ − R δa_b) dt, δθ ← R{(ω_m − ω_b)dt}ᵀ δθ − δω_b dt
— with R(q_mid) for the accelerometer terms, plus the ½dt² position terms of the same
integration, the Gauss–Markov decay e^{−dt/τ} of b_gps and identity for the other biases.
Q from the noise densities (the impulses of (263)): the sample's white noise of σ² = density²/dt
held over the period gives Var δv = density² dt (V_i = σ_ã² dt²), Var δθ = density_g² dt (Θ_i),
with the matching ½dt² / ¼dt³ position terms; the bias random walks give rw² dt (A_i, Ω_i);
b_gps gets σ²(1 − e^{−2dt/τ}) (its stationary σ preserved); b_baro rw² dt.

Update (§6.1 observation, §6.2 injection, §6.3 reset): ``Eskf._update`` takes the residual
r = z − h(x̂), the Jacobian with respect to the error state H = H_x X_δx (§6.1.1) and the noise
covariance R:

    S = H P Hᵀ + R,  K = P Hᵀ S⁻¹
    innovation test ratio (PX4's EKF2 per-axis form): rᵢ² / (gate² Sᵢᵢ); the whole measurement
        is rejected when any axis exceeds 1 (``gate`` in σ; gate 0 disables the test)
    δx = K r
    P ← (I − K H) P (I − K H)ᵀ + K R Kᵀ   (the Joseph form, §6.1)
    inject: p += δp, v += δv, q ← q ⊗ Exp(δθ), b += δb              (§6.2)
    reset:  P ← G P Gᵀ,  G = blockdiag(I, I, I − [½δθ]×, I, ...)    (§6.3, (284)–(286))

Delayed measurements: a ring buffer holds, for the last ``buffer_s``, every IMU step as
(time_usec, x, P, imu sample, the corrections applied at that step). A measurement of time t_m
is fused at the latest buffered step with time ≤ t_m; then every later step is recomputed:
predicted again from its IMU sample and its own corrections (the measurements fused there
before) re-applied, without their gates (they passed when first fused). A measurement older
than the buffer is dropped and counted (``counters["dropped_old"]``). The state the caller sees
is always the newest buffered step.
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from dataclasses import dataclass
from typing import Callable

import numpy as np

from autopilot import quaternion as qt
from autopilot.estimation.samples import ImuSample

# nominal state x (20)
X_P, X_V, X_Q, X_BA, X_BG, X_BGPS, X_BBARO = (slice(0, 3), slice(3, 6), slice(6, 10),
                                             slice(10, 13), slice(13, 16), slice(16, 19), 19)
NX = 20
# error state δx (19)
P_, V_, TH, BA, BG, BGPS, BBARO = (slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12),
                                   slice(12, 15), slice(15, 18), 18)
N = 19

I3 = np.eye(3)
E3 = np.array([0.0, 0.0, 1.0])

# the measurement models the compiled path computes itself (``Measurement.code``; -1: none)
CODE_GPS_POS, CODE_GPS_VEL, CODE_BARO, CODE_MAG, CODE_MOCAP_POS = range(5)


def skew(v) -> np.ndarray:
    """[v]×, the cross-product matrix: skew(a) @ b = a × b."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def rot(q) -> np.ndarray:
    """R(q) body -> NED as a numpy array."""
    return np.array(qt.rotation_matrix(q))


# ---- the covariance prediction without BLAS -------------------------------------------------
# F_x = I + a few sparse blocks, so P ← F P Fᵀ is two passes of the same row operation (F M, on
# P's rows, then on the columns of the result). Each of the nine mixing rows (δp, δv, δθ) is a
# sum of eight terms c_k · M[TRANSITION_SOURCES[i, k]], summed in one fixed tree order
#     ((t0 + t4) + (t2 + t6)) + ((t1 + t5) + (t3 + t7))
# with numpy's elementwise multiply and add only (exact IEEE operations, never fused; BLAS's
# order and FMA would make the bits depend on the library build). A row with fewer than eight
# terms is padded with coefficient 0.0 on row 0. The b_gps rows are scaled by e^{−dt/τ}; the
# others are identity. ``eskf_kernels`` loops in exactly this order.
TRANSITION_SOURCES = np.array(
    [[0, 3, 6, 7, 8, 9, 10, 11], [1, 4, 6, 7, 8, 9, 10, 11], [2, 5, 6, 7, 8, 9, 10, 11],  # δp
     [3, 6, 7, 8, 9, 10, 11, 0], [4, 6, 7, 8, 9, 10, 11, 0], [5, 6, 7, 8, 9, 10, 11, 0],  # δv
     [6, 7, 8, 12, 0, 0, 0, 0], [6, 7, 8, 13, 0, 0, 0, 0], [6, 7, 8, 14, 0, 0, 0, 0]],    # δθ
    dtype=np.intp)
TRANSITION_SOURCES.setflags(write=False)


def mat_skew(r, u) -> tuple:
    """R [u]× for a 3×3 R (three rows of three floats) and a 3-vector u, as explicit sums:
    row i = (r_i1 u_2 − r_i2 u_1, r_i2 u_0 − r_i0 u_2, r_i0 u_1 − r_i1 u_0)."""
    return tuple((ri[1] * u[2] - ri[2] * u[1], ri[2] * u[0] - ri[0] * u[2],
                  ri[0] * u[1] - ri[1] * u[0]) for ri in r)


def transition_coefficients(A, R_mid, R_step, dt: float, hdt2: float) -> np.ndarray:
    """The coefficients of F_x's nine mixing rows, term-major: (8, 9), [k, i] the factor of
    term k of row i (its source row ``TRANSITION_SOURCES[i, k]``):
    δp_i: 1, dt, −½dt² A_i·, −½dt² R(q_mid)_i·;  δv_i: 1, −dt A_i·, −dt R(q_mid)_i·, 0;
    δθ_i: R(q_step)ᵀ_i· (= column i of R(q_step)), −dt, 0, 0, 0, 0.
    A = R(q)[u]× (``mat_skew``); matrices as three rows of three floats."""
    nh = -hdt2
    nd = -dt
    a0, a1, a2 = A
    m0, m1, m2 = R_mid
    s0, s1, s2 = R_step
    return np.array((
        (1.0, 1.0, 1.0, 1.0, 1.0, 1.0, s0[0], s0[1], s0[2]),
        (dt, dt, dt, nd * a0[0], nd * a1[0], nd * a2[0], s1[0], s1[1], s1[2]),
        (nh * a0[0], nh * a1[0], nh * a2[0], nd * a0[1], nd * a1[1], nd * a2[1],
         s2[0], s2[1], s2[2]),
        (nh * a0[1], nh * a1[1], nh * a2[1], nd * a0[2], nd * a1[2], nd * a2[2], nd, nd, nd),
        (nh * a0[2], nh * a1[2], nh * a2[2], nd * m0[0], nd * m1[0], nd * m2[0], 0.0, 0.0, 0.0),
        (nh * m0[0], nh * m1[0], nh * m2[0], nd * m0[1], nd * m1[1], nd * m2[1], 0.0, 0.0, 0.0),
        (nh * m0[1], nh * m1[1], nh * m2[1], nd * m0[2], nd * m1[2], nd * m2[2], 0.0, 0.0, 0.0),
        (nh * m0[2], nh * m1[2], nh * m2[2], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)))


_SOURCES_BY_TERM = np.ascontiguousarray(TRANSITION_SOURCES.T)      # (8, 9): term k of row i


def _transition_rows(M: np.ndarray, C3: np.ndarray, phi: float) -> np.ndarray:
    """M ← F_x M in place for a C-ordered (19, n) M: the mixing rows by the fixed tree of eight
    terms, the b_gps rows scaled."""
    t = M.take(_SOURCES_BY_TERM, axis=0)        # (8, 9, n): M[source_ik]
    t *= C3                                     # t[k, i] = c_ki M[source_ik]
    b = t[0:4] + t[4:8]                         # t0 + t4, t1 + t5, t2 + t6, t3 + t7
    c = b[0:2] + b[2:4]                         # (t0 + t4) + (t2 + t6), (t1 + t5) + (t3 + t7)
    np.add(c[0], c[1], out=M[0:9])
    M[15:18] *= phi                             # b_gps: e^{−dt/τ}
    return M


def covariance_predict(P: np.ndarray, C: np.ndarray, phi: float) -> np.ndarray:
    """F_x P F_xᵀ (19×19, a new C-ordered array) without BLAS: F_x (F_x P)ᵀ, transposed, each
    by the same row operation. C: ``transition_coefficients``; phi: b_gps's e^{−dt/τ}."""
    C3 = C[:, :, None]
    FP = _transition_rows(np.array(P, order="C"), C3, phi)
    return np.ascontiguousarray(_transition_rows(np.array(FP.T, order="C"), C3, phi).T)


# ---- the update without BLAS/LAPACK -----------------------------------------------------------
# H has few non-zero entries per row (the position, velocity, baro, mag and mocap models touch
# one to six states), so the products with H are sums over those entries: ``h_structure`` lists
# them per row, padded to the same count with coefficient 0.0 on state 0 (x + 0.0·y == x); the
# models give them when they make H. The innovation covariance S (1×1, 2×2 or 3×3, its upper
# triangle mirrored) is inverted in closed form (``small_inverse``: the adjugate over the
# determinant). The Joseph form, symmetrised, is written through its thin factors (exact
# algebra, any K; A = P Hᵀ):
#     (I − KH) P (I − KH)ᵀ + K R Kᵀ = P − K Aᵀ − (A − K S) Kᵀ,
#     symmetrised: P − ½(K Zᵀ + Z Kᵀ),  Z = A + (A − K S),
# and the reset G P Gᵀ on the δθ rows, mirrored to the columns (P stays exactly symmetric). Every
# sum in a fixed order, with numpy's elementwise multiply and add (exact IEEE operations, never
# fused) or Python floats; ``eskf_kernels.update`` loops in exactly this order.


_STRUCTURES: dict[int, tuple] = {}        # id(H) -> (H, idx, coef, w): the H seen lately
STRUCTURES_MAX = 512                      # ... at most (then forgotten all at once)


def _remember(H: np.ndarray, idx: np.ndarray, coef: np.ndarray, unit: bool | None = None
              ) -> None:
    if len(_STRUCTURES) >= STRUCTURES_MAX:
        _STRUCTURES.clear()
    # the weights of H P's rows, (m, k, 1), or None when all are 1.0 (y·1.0 is y: skipped)
    if unit is None:
        unit = bool((coef == 1.0).all())
    w = None if unit else coef[:, :, None]
    _STRUCTURES[id(H)] = (H, idx, coef, w, coef.tolist())


def _entries(H: np.ndarray) -> tuple:
    """(idx, coef, w, coef as lists) of H: ``h_structure``, the weights (None when all 1.0)."""
    hit = _STRUCTURES.get(id(H))
    if hit is None or hit[0] is not H:
        h_structure(H)
        hit = _STRUCTURES[id(H)]
    return hit[1:]


def h_structure(H: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """H (m, 19)'s non-zero entries by row: (idx (m, k) int, coef (m, k) float), the columns
    in increasing order, rows with fewer than k entries padded with (0, 0.0) (a zero
    coefficient adds nothing: the same sums). Remembered for the last few H objects (a
    measurement's H is reused at every replayed step; an H is never written after its model
    made it; ``mag``'s model remembers the entries of each H it makes)."""
    hit = _STRUCTURES.get(id(H))
    if hit is not None and hit[0] is H:
        return hit[1], hit[2]
    m = H.shape[0]
    f = np.flatnonzero(H)
    fl = f.tolist()
    n = len(fl)
    k = n // m
    if n == m * k and k > 0 and all(fl[i * k] // N == i and fl[i * k + k - 1] // N == i
                                    for i in range(m)):
        idx = (f % N).reshape(m, k)
        coef = H.take(f).reshape(m, k)
    else:
        rows = [v // N for v in fl]
        k = max([rows.count(i) for i in range(m)] + [1])
        idx = np.zeros((m, k), dtype=np.intp)
        coef = np.zeros((m, k))
        fill = [0] * m
        for v, i in zip(fl, rows):
            idx[i, fill[i]] = v % N
            coef[i, fill[i]] = H[i, v % N]
            fill[i] += 1
    _remember(H, idx, coef)
    return idx, coef


def _writable(a: np.ndarray, dtype=None) -> np.ndarray:
    """``a`` as the compiled update takes every array: C-contiguous, of ``dtype`` (None: its
    own) and writable (a read-only one, a model's constant entries, copied), so that one
    compiled ``update`` serves every caller (numba compiles one per combination of read-only
    and writable arguments)."""
    a = np.ascontiguousarray(a, dtype=dtype)
    return a if a.flags.writeable else a.copy()


def _constant(a) -> np.ndarray:
    a = np.array(a)
    a.setflags(write=False)
    return a


# the models' H entries (``h_structure``), given when they make H
_MAG_IDX = _constant(np.array([[7, 8], [6, 8], [6, 7]], dtype=np.intp))  # [Rᵀh]× in δθ
_GPS_POS = (_constant(np.array([[0, 15], [1, 16], [2, 17]], dtype=np.intp)),
            _constant(np.ones((3, 2))))
_GPS_VEL = (_constant(np.array([[3], [4], [5]], dtype=np.intp)), _constant(np.ones((3, 1))))
_BARO = (_constant(np.array([[2, 18]], dtype=np.intp)), _constant([[-1.0, 1.0]]))
_MOCAP_POS = (_constant(np.array([[0], [1], [2]], dtype=np.intp)), _constant(np.ones((3, 1))))
_MOCAP_ATT = (_constant(np.array([[6], [7], [8]], dtype=np.intp)), _constant(np.ones((3, 1))))


_ISOTROPIC: dict[float, np.ndarray] = {}


def _isotropic(sigma: float) -> np.ndarray:
    """σ² I₃, read-only, remembered for the last few σ (a sensor's R, every sample)."""
    R = _ISOTROPIC.get(sigma)
    if R is None:
        R = _constant(sigma * sigma * np.eye(3))
        if len(_ISOTROPIC) < 16:
            _ISOTROPIC[sigma] = R
    return R


def small_inverse(S: list) -> list:
    """S⁻¹ for a 1×1, 2×2 or 3×3 S (rows of floats) in closed form: the adjugate's entries
    over the determinant (cofactor expansion along the first row)."""
    m = len(S)
    if m == 1:
        return [[1.0 / S[0][0]]]
    if m == 2:
        (a, b), (c, d) = S
        det = a * d - b * c
        return [[d / det, -b / det], [-c / det, a / det]]
    if m == 3:
        (a, b, c), (d, e, f), (g, h, i) = S
        c00 = e * i - f * h
        c01 = f * g - d * i
        c02 = d * h - e * g
        det = a * c00 + b * c01 + c * c02
        return [[c00 / det, (c * h - b * i) / det, (b * f - c * e) / det],
                [c01 / det, (a * i - c * g) / det, (c * d - a * f) / det],
                [c02 / det, (b * g - a * h) / det, (a * e - b * d) / det]]
    raise ValueError(f"measurements of 1 to 3 rows only, not {m}")


@dataclass(frozen=True)
class EskfNoise:
    """The filter's process model: noise densities (the IMU datasheet figures), the GPS error
    process and the barometer offset's random walk. Units in the names."""

    gyro_noise_density_rad_s_rthz: float = 1.8665e-4
    gyro_bias_random_walk_rad_s2_rthz: float = 3.8785e-5
    accel_noise_density_m_s2_rthz: float = 1.86e-3
    accel_bias_random_walk_m_s3_rthz: float = 6.0e-3
    gps_bias_sigma_m: tuple[float, float, float] = (0.02, 0.02, 0.035)   # N, E, D
    gps_bias_correlation_time_s: float = 60.0
    baro_bias_random_walk_m_rthz: float = 0.005                            # m/√s
    gravity_m_s2: float = 9.81
    buffer_s: float = 0.3


class _Step:
    """One buffered IMU step: the state after it (and after the corrections made at it).

    row: the IMU sample as the compiled propagate takes it (ω_m (3), f_m (3), dt), or None
    (the initial step; the reference path)."""

    __slots__ = ("time_usec", "x", "P", "imu", "row", "corrections")

    def __init__(self, time_usec: int, x: np.ndarray, P: np.ndarray, imu: ImuSample | None,
                 row: tuple | None = None):
        self.time_usec = time_usec
        self.x = x
        self.P = P
        self.imu = imu
        self.row = row
        self.corrections: list = []   # callables (x, P) -> (x, P): _Refuse, or a reset


@dataclass(frozen=True)
class Measurement:
    """A measurement to fuse: ``model(x) -> (r, H)`` gives the residual z − h(x) and the
    Jacobian with respect to δx at a nominal x; R its noise covariance; gate_sigma its gate.

    code, data: the same model for the compiled path (``eskf_kernels.fuse_coded``), which
    computes r and H's entries itself: one of the ``CODE_*`` and data (6,), z then the model's
    constants; code -1 (the default): the compiled update takes model's r and H."""

    kind: str
    model: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
    R: np.ndarray
    gate_sigma: float
    code: int = -1
    data: np.ndarray | None = None


class _Refuse:
    """A correction to re-apply when its step is replayed: ``m`` fused again without its gate.
    A callable (x, P) -> (x, P), as every correction is; the compiled replay reads ``m``."""

    __slots__ = ("m", "apply")

    def __init__(self, m: Measurement, apply: Callable):
        self.m = m
        self.apply = apply

    def __call__(self, x: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.apply(self.m, x, P, 0.0)[1:]


@dataclass(frozen=True)
class UpdateResult:
    accepted: bool
    test_ratio: np.ndarray      # per axis, rᵢ² / (gate² Sᵢᵢ)
    innovation: np.ndarray      # r = z − h(x̂)
    innovation_var: np.ndarray  # diag S


def inject(x: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """x ⊕ δx (§6.2): additive except q ← q ⊗ Exp(δθ)."""
    a = x.tolist()
    d = dx.tolist()
    q = qt.normalize(qt.multiply((a[6], a[7], a[8], a[9]),
                                 qt.from_rotation_vector((d[6], d[7], d[8]))))
    return np.array((a[0] + d[0], a[1] + d[1], a[2] + d[2], a[3] + d[3], a[4] + d[4], a[5] + d[5],
                     q[0], q[1], q[2], q[3], a[10] + d[9], a[11] + d[10], a[12] + d[11],
                     a[13] + d[12], a[14] + d[13], a[15] + d[14], a[16] + d[15], a[17] + d[16],
                     a[18] + d[17], a[19] + d[18]))


class Eskf:
    """The filter: ``initialise`` once, then ``predict`` per IMU sample and ``fuse(t, [...])``
    with the measurements (built by the module's ``gps_position``, ``baro``, ... functions) of
    time t."""

    def __init__(self, noise: EskfNoise = EskfNoise(), fast: bool = False):
        """fast: predict, update and replay with the compiled kernels (``eskf_kernels``'s
        ``propagate``, ``update``, ``fuse_coded`` and ``replay``, needs numba to be fast; the
        same floats either way)."""
        self.noise = noise
        self.fast = bool(fast)
        self.buffer: deque[_Step] = deque()
        self.counters: dict[str, int] = {"predicts": 0, "dropped_old": 0, "replayed_steps": 0,
                                         "resets": 0}
        self._q_cache: dict[float, np.ndarray] = {}
        self._phi_cache: dict[float, float] = {}
        self._buffer_us = (None, 0)   # (noise.buffer_s, its µs)
        if self.fast:
            from autopilot.estimation import eskf_kernels
            self._kernel = eskf_kernels.propagate
            self._update_kernel = eskf_kernels.update
            self._fuse_kernel = eskf_kernels.fuse_coded
            self._replay_kernel = eskf_kernels.replay
            # the first call compiles the kernel or loads its cached machine code (0.3 s and
            # more): here, so that a flight's first predict does not stall on it
            x0 = np.zeros(NX)
            x0[9] = 1.0  # the identity attitude (x, y, z, w)
            self._kernel(x0, np.eye(N), 0.0, 0.0, 0.0, 0.0, 0.0, -9.81, 0.002, 9.81, 1.0,
                         np.zeros((N, N)), np.empty(NX), np.empty((N, N)))
            Hw = np.zeros((3, N))
            Hw[:, P_] = I3
            self._update_fast(x0, np.eye(N), np.zeros(3), Hw, np.eye(3), 0.0)
            # and through every measurement model: ``fuse_coded`` has one specialisation for a
            # read-only R (the magnetometer's, the barometer's) and one for a writable one
            # (the GPS's), each compiled (or loaded) here, not at a flight's first fusion of
            # that kind (seconds of a stalled step); ``update`` has one (``_writable``)
            for m in _every_model():
                self._apply(m, x0, np.eye(N), 0.0)
            # and the replay, through a correction of every code
            row = (0.0, 0.0, 0.0, 0.0, 0.0, -9.81, 0.002)
            steps = [_Step(0, x0, np.eye(N), None)] + [
                _Step(2000 * (i + 1), x0, np.eye(N), None, row) for i in range(2)]
            steps[1].corrections = [_Refuse(m, self._apply) for m in _every_model()
                                    if m.code >= 0]
            self._replay_compiled(steps)

    # ---- state access ------------------------------------------------------------------------
    @property
    def initialised(self) -> bool:
        return bool(self.buffer)

    @property
    def time_usec(self) -> int:
        return self.buffer[-1].time_usec

    @property
    def x(self) -> np.ndarray:
        return self.buffer[-1].x

    @property
    def P(self) -> np.ndarray:
        return self.buffer[-1].P

    @property
    def position(self) -> np.ndarray:
        return self.x[X_P]

    @property
    def velocity(self) -> np.ndarray:
        return self.x[X_V]

    @property
    def attitude(self) -> qt.Quat:
        return tuple(float(c) for c in self.x[X_Q])  # type: ignore[return-value]

    @property
    def accel_bias(self) -> np.ndarray:
        return self.x[X_BA]

    @property
    def gyro_bias(self) -> np.ndarray:
        return self.x[X_BG]

    @property
    def gps_bias(self) -> np.ndarray:
        return self.x[X_BGPS]

    @property
    def baro_bias(self) -> float:
        return float(self.x[X_BBARO])

    def position_covariance(self) -> np.ndarray:
        return self.P[P_, P_].copy()

    def velocity_covariance(self) -> np.ndarray:
        return self.P[V_, V_].copy()

    def attitude_covariance(self) -> np.ndarray:
        """The δθ block: body-side rotation-vector error (rad²)."""
        return self.P[TH, TH].copy()

    def _count(self, key: str) -> None:
        self.counters[key] = self.counters.get(key, 0) + 1

    # ---- start -------------------------------------------------------------------------------
    def initialise(self, time_usec: int, x: np.ndarray, P: np.ndarray) -> None:
        x = np.array(x, dtype=float)
        x[X_Q] = qt.normalize(tuple(x[X_Q]))
        P = np.array(P, dtype=float)
        if x.shape != (NX,) or P.shape != (N, N):
            raise ValueError("x must be (20,) and P (19, 19)")
        self.buffer.clear()
        self.buffer.append(_Step(int(time_usec), x, 0.5 * (P + P.T), None))

    # ---- prediction (§5.4) -------------------------------------------------------------------
    def _process_noise(self, dt: float) -> np.ndarray:
        Q = self._q_cache.get(dt)
        if Q is not None:
            return Q
        n = self.noise
        Q = np.zeros((N, N))
        sa2 = n.accel_noise_density_m_s2_rthz ** 2
        Q[P_, P_] = 0.25 * sa2 * dt ** 3 * I3
        Q[P_, V_] = Q[V_, P_] = 0.5 * sa2 * dt ** 2 * I3
        Q[V_, V_] = sa2 * dt * I3
        Q[TH, TH] = n.gyro_noise_density_rad_s_rthz ** 2 * dt * I3
        Q[BA, BA] = n.accel_bias_random_walk_m_s3_rthz ** 2 * dt * I3
        Q[BG, BG] = n.gyro_bias_random_walk_rad_s2_rthz ** 2 * dt * I3
        phi2 = math.exp(-2.0 * dt / n.gps_bias_correlation_time_s)
        Q[BGPS, BGPS] = np.diag(np.square(n.gps_bias_sigma_m)) * (1.0 - phi2)
        Q[BBARO, BBARO] = n.baro_bias_random_walk_m_rthz ** 2 * dt
        if len(self._q_cache) < 16:
            self._q_cache[dt] = Q
        return Q

    def _gps_decay(self, dt: float) -> float:
        """e^{−dt/τ}: the b_gps Gauss–Markov process's decay over one IMU period."""
        phi = self._phi_cache.get(dt)
        if phi is None:
            phi = math.exp(-dt / self.noise.gps_bias_correlation_time_s)
            if len(self._phi_cache) < 16:
                self._phi_cache[dt] = phi
        return phi

    def _propagate(self, x: np.ndarray, P: np.ndarray, imu: ImuSample):
        """One IMU step of the nominal state (§5.4.1) and of P (§5.4.3). 3-vectors as floats;
        P ← F P Fᵀ by ``covariance_predict`` (fixed-order elementwise sums, no BLAS)."""
        if self.fast:
            return self._propagate_fast(x, P, imu)
        dt = imu.dt_s
        xs = x.tolist()
        wm, fm = imu.body_rate_rad_s, imu.specific_force_m_s2
        w = (wm[0] - xs[13], wm[1] - xs[14], wm[2] - xs[15])         # ω_m − b_g
        a = (fm[0] - xs[10], fm[1] - xs[11], fm[2] - xs[12])         # a_m − b_a
        q = (xs[6], xs[7], xs[8], xs[9])
        h = 0.5 * dt
        q_half = qt.from_rotation_vector((h * w[0], h * w[1], h * w[2]))
        q_mid = qt.multiply(q, q_half)
        ra = qt.rotate(q_mid, a)                                     # R(q_mid)(a_m − b_a)
        acc = (ra[0], ra[1], ra[2] + self.noise.gravity_m_s2)
        hdt2 = 0.5 * dt * dt
        y = x.copy()
        y[0:6] = (xs[0] + xs[3] * dt + hdt2 * acc[0], xs[1] + xs[4] * dt + hdt2 * acc[1],
                  xs[2] + xs[5] * dt + hdt2 * acc[2],
                  xs[3] + acc[0] * dt, xs[4] + acc[1] * dt, xs[5] + acc[2] * dt)
        q_step = qt.multiply(q_half, q_half)                         # Exp(ω dt)
        y[X_Q] = qt.normalize(qt.multiply(q, q_step))               # q ⊗ Exp(ω dt)
        phi = self._gps_decay(dt)
        y[X_BGPS] = phi * x[X_BGPS]

        # F_x (269), the accelerometer rotated by q_mid: δv ← δv − R(q_mid)([a]× δθ_mid + δb_a) dt
        # with R(q_mid)[a]× δθ_mid = R(q)[R_half a]× δθ (δθ_mid = R_halfᵀ δθ)
        u = qt.rotate(q_half, a)
        A = mat_skew(qt.rotation_matrix(q), u)                       # R(q) [u]×
        C = transition_coefficients(A, qt.rotation_matrix(q_mid), qt.rotation_matrix(q_step),
                                    dt, hdt2)
        P = covariance_predict(P, C, phi)
        P += self._process_noise(dt)
        P += P.T
        P *= 0.5
        return y, P

    def _propagate_fast(self, x: np.ndarray, P: np.ndarray, imu: ImuSample):
        """``_propagate`` by the compiled kernel (``eskf_kernels.propagate``): the same floats."""
        wm, fm = imu.body_rate_rad_s, imu.specific_force_m_s2
        return self._propagate_row(x, P, (float(wm[0]), float(wm[1]), float(wm[2]),
                                          float(fm[0]), float(fm[1]), float(fm[2]),
                                          float(imu.dt_s)))

    def _propagate_row(self, x: np.ndarray, P: np.ndarray, row: tuple):
        """``_propagate_fast`` of an IMU sample given as its ``_Step.row``."""
        w0, w1, w2, f0, f1, f2, dt = row
        y = np.empty(NX)
        P_out = np.empty((N, N))
        self._kernel(x, P, w0, w1, w2, f0, f1, f2, dt, float(self.noise.gravity_m_s2),
                     self._gps_decay(dt), self._process_noise(dt), y, P_out)
        return y, P_out

    def predict(self, imu: ImuSample) -> None:
        buf = self.buffer
        last = buf[-1]
        row = None
        if self.fast:
            wm, fm = imu.body_rate_rad_s, imu.specific_force_m_s2
            row = (float(wm[0]), float(wm[1]), float(wm[2]), float(fm[0]), float(fm[1]),
                   float(fm[2]), float(imu.dt_s))
            x, P = self._propagate_row(last.x, last.P, row)
        else:
            x, P = self._propagate(last.x, last.P, imu)
        buf.append(_Step(int(imu.time_usec), x, P, imu, row))
        self.counters["predicts"] += 1
        buffer_s, buffer_us = self._buffer_us
        if buffer_s != self.noise.buffer_s:
            buffer_s = self.noise.buffer_s
            buffer_us = int(round(buffer_s * 1e6))
            self._buffer_us = (buffer_s, buffer_us)
        horizon = imu.time_usec - buffer_us
        while len(buf) > 1 and buf[1].time_usec <= horizon:
            buf.popleft()

    # ---- update (§6) -------------------------------------------------------------------------
    @staticmethod
    def _update(x: np.ndarray, P: np.ndarray, r: np.ndarray, H: np.ndarray, R: np.ndarray,
                gate_sigma: float):
        """One Kalman update; returns (UpdateResult, x, P) with x, P unchanged if rejected.
        P must be symmetric (it always is: every step leaves it so). Without BLAS/LAPACK and
        with every sum in a fixed order (``eskf_kernels.update`` follows it): H through its
        non-zero entries (``h_structure``), the m×m algebra in floats (S's upper triangle
        mirrored, S⁻¹ by ``small_inverse``), the 19-vectors and P with numpy's elementwise
        operations, the symmetrised Joseph form through its thin factors and the reset on the
        δθ rows, mirrored (see the note above ``h_structure``)."""
        idx, coef, w, cl = _entries(H)
        m, k = idx.shape
        T = P[idx] if w is None else P[idx] * w    # (m, k, 19): coef_aj P[idx_aj]
        A = T[:, 0]                             # A[a] = row a of H P = column a of P Hᵀ
        if k > 1:
            A = A + T[:, 1]
            for j in range(2, k):
                A += T[:, j]
        Ag = A[:, idx].tolist()                 # [b][a][j] = A[b, idx_aj]
        Rl = R.tolist()
        S = [[0.0] * m for _ in range(m)]       # S = H P Hᵀ + R: the upper triangle, mirrored
        for a in range(m):
            ca = cl[a]
            for b in range(a, m):
                g = Ag[b][a]                    # (H P Hᵀ)[a, b] = Σ_j coef_aj A[b, idx_aj]
                s = ca[0] * g[0]
                for j in range(1, k):
                    s = s + ca[j] * g[j]
                S[a][b] = S[b][a] = s + Rl[a][b]
        s_diag = np.array([S[a][a] for a in range(m)])
        if gate_sigma > 0.0:
            g2 = gate_sigma * gate_sigma
            rl = r.tolist()
            ratios = [rl[a] * rl[a] / (g2 * S[a][a]) for a in range(m)]
            ratio = np.array(ratios)
            if max(ratios) > 1.0:
                return UpdateResult(False, ratio, r, s_diag), x, P
        else:
            ratio = np.zeros_like(r)
        Si = small_inverse(S)
        rl = r.tolist()
        C = [Si[a][b] for b in range(m) for a in range(m)]  # K's rows b: Σ_a S⁻¹[a, b] A[a]
        for a in range(m):                                  # δx: Σ_a (S⁻¹ r)_a A[a]
            s = Si[a][0] * rl[0]
            for b in range(1, m):
                s = s + Si[a][b] * rl[b]
            C.append(s)
        n1 = (m + 1) * m
        CS = np.array(C + [s for row in S for s in row])   # ... and S, flat
        Y = CS[:n1].reshape(m + 1, m, 1) * A
        KD = Y[:, 0]
        if m > 1:
            KD = KD + Y[:, 1]
            for a in range(2, m):
                KD += Y[:, a]
        K = KD[:m]                              # K = P Hᵀ S⁻¹, its m columns as rows
        dx = KD[m]                              # δx = P Hᵀ (S⁻¹ r)
        Y = CS[n1:].reshape(m, m, 1) * K       # [a, b] = S[a, b] K[b]
        KS = Y[:, 0]                            # [a] = column a of K S
        if m > 1:
            KS = KS + Y[:, 1]
            for b in range(2, m):
                KS += Y[:, b]
        Z = A + (A - KS)
        T = K[:, :, None] * Z[:, None, :]
        L = T[0]                                # L = K Zᵀ
        if m > 1:
            L = L + T[1]
            for a in range(2, m):
                L += T[a]
        L = L + L.T
        L *= 0.5
        P = P - L                               # the Joseph form, symmetrised
        x = inject(x, dx)
        d = dx.tolist()
        e0, e1, e2 = 0.5 * d[6], 0.5 * d[7], 0.5 * d[8]
        Gm = np.array((1.0, e2, -e1, -e2, 1.0, e0, e1, -e0, 1.0)).reshape(3, 3, 1)
        Y = Gm * P[6:9]                         # G = I − [½δθ]× (§6.3); the reset P ← G P Gᵀ:
        # the rows G P[θ, :]
        Rw = Y[:, 0] + Y[:, 1]
        Rw += Y[:, 2]
        P[6:9] = Rw
        P[:, 6:9] = Rw.T                        # the columns, mirrored
        Y = Rw[:, None, 6:9] * Gm[:, :, 0]     # the δθ block G P[θ, θ] Gᵀ: [i, j, k] =
        D = Y[:, :, 0] + Y[:, :, 1]             # (G P)[θi, θk] G[j, k]
        D += Y[:, :, 2]
        P[6:9, 6:9] = D
        P[7, 6] = P[6, 7]                       # its upper triangle, mirrored
        P[8, 6] = P[6, 8]
        P[8, 7] = P[7, 8]
        return UpdateResult(True, ratio, r, s_diag), x, P

    def _update_fast(self, x: np.ndarray, P: np.ndarray, r: np.ndarray, H: np.ndarray,
                     R: np.ndarray, gate_sigma: float):
        """``_update`` by the compiled kernel (``eskf_kernels.update``): the same floats."""
        idx, coef = h_structure(H)
        return self._update_entries(x, P, r, idx, coef, R, gate_sigma)

    def _apply(self, m: Measurement, x: np.ndarray, P: np.ndarray, gate_sigma: float):
        """``m`` fused into (x, P) with the gate ``gate_sigma``: (UpdateResult, x, P)."""
        if not self.fast:
            r, H = m.model(x)
            return self._update(x, P, r, H, m.R, gate_sigma)
        if m.code >= 0:  # the model computed in the kernel
            rows = m.R.shape[0]
            r = np.empty(rows)
            ratio = np.empty(rows)
            s_diag = np.empty(rows)
            y = np.empty(NX)
            P_out = np.empty((N, N))
            if self._fuse_kernel(x, P, m.code, m.data, m.R, float(gate_sigma), r, y, P_out,
                                 ratio, s_diag):
                return UpdateResult(True, ratio, r, s_diag), y, P_out
            return UpdateResult(False, ratio, r, s_diag), x, P
        r, H = m.model(x)
        idx, coef = h_structure(H)
        return self._update_entries(x, P, r, idx, coef, m.R, gate_sigma)

    def _update_entries(self, x: np.ndarray, P: np.ndarray, r: np.ndarray, idx: np.ndarray,
                        coef: np.ndarray, R: np.ndarray, gate_sigma: float):
        """``_update_fast`` with H given by its non-zero entries (``h_structure``)."""
        m = idx.shape[0]
        ratio = np.empty(m)
        s_diag = np.empty(m)
        y = np.empty(NX)
        P_out = np.empty((N, N))
        ok = self._update_kernel(x, P, np.ascontiguousarray(r, dtype=float), _writable(idx),
                                 _writable(coef, float), _writable(R, float), float(gate_sigma),
                                 y, P_out, ratio, s_diag)
        if not ok:
            return UpdateResult(False, ratio, r, s_diag), x, P
        return UpdateResult(True, ratio, r, s_diag), y, P_out

    def _find(self, t_usec: int) -> int | None:
        """Index of the latest buffered step with time ≤ t (the newest if t is in the future);
        None if t is older than the buffer."""
        buf = self.buffer
        for i in range(len(buf) - 1, -1, -1):
            if buf[i].time_usec <= t_usec:
                return i
        return None

    def _replay(self, j: int) -> None:
        """Recompute steps j+1.. from step j: predict from each IMU sample, re-apply each step's
        own corrections. The compiled path replays them in one kernel call when every
        correction there is a coded measurement's (``_replay_compiled``)."""
        buf = self.buffer
        if j + 1 >= len(buf):
            return
        if self.fast and self._replay_compiled(list(itertools.islice(buf, j, None))):
            self.counters["replayed_steps"] += len(buf) - 1 - j
            return
        for k in range(j + 1, len(buf)):
            x, P = self._propagate(buf[k - 1].x, buf[k - 1].P, buf[k].imu)
            for correct in buf[k].corrections:
                x, P = correct(x, P)
            buf[k].x, buf[k].P = x, P
            self.counters["replayed_steps"] += 1

    def _replay_compiled(self, steps: list[_Step]) -> bool:
        """``_replay`` of steps[1:] from steps[0] by ``eskf_kernels.replay``: the same floats.
        False (nothing done) when a correction there is not a coded measurement's (a reset's,
        a mocap attitude's): the Python loop replays those."""
        c_step, c_code, c_data, c_rows, noises = [], [], [], [], []
        for k in range(1, len(steps)):
            for correct in steps[k].corrections:
                m = getattr(correct, "m", None)
                if m is None or m.code < 0:
                    return False
                c_step.append(k)
                c_code.append(m.code)
                c_data.append(m.data)
                c_rows.append(m.R.shape[0])
                noises.append(m.R)
        nc = len(c_step)
        c_R = np.zeros((nc, 3, 3))
        for c, R in enumerate(noises):  # each R (1×1 or 3×3) in a 3×3 slot
            if R.shape[0] == 3:
                c_R[c] = R
            else:
                c_R[c, 0, 0] = R[0, 0]
        n = len(steps) - 1
        X = np.empty((n + 1, NX))
        P = np.empty((n + 1, N, N))
        X[0] = steps[0].x
        P[0] = steps[0].P
        imu = np.array([s.row for s in steps[1:]], dtype=float).reshape(n, 7)
        dts: dict[float, int] = {}
        q_index = np.array([dts.setdefault(s.row[6], len(dts)) for s in steps[1:]],
                           dtype=np.intp)
        phi = np.array([self._gps_decay(dt) for dt in dts], dtype=float)
        Q = np.array([self._process_noise(dt) for dt in dts], dtype=float).reshape(-1, N, N)
        self._replay_kernel(X, P, imu, phi, Q, q_index, float(self.noise.gravity_m_s2),
                            np.array(c_step, dtype=np.intp), np.array(c_code, dtype=np.intp),
                            np.array(c_data, dtype=float).reshape(nc, 6), c_R,
                            np.array(c_rows, dtype=np.intp))
        for k in range(1, n + 1):
            steps[k].x = X[k]
            steps[k].P = P[k]
        return True

    def fuse(self, t_usec: int, measurements: list[Measurement]) -> list[UpdateResult | None]:
        """Fuse measurements of time t_usec, one after the other at the buffered step of that
        time (each with its own gate), then re-propagate once. Returns one result per
        measurement: None for all if t_usec is older than the buffer."""
        j = self._find(int(t_usec))
        if j is None:
            self.counters["dropped_old"] += len(measurements)
            for m in measurements:
                self._count(f"dropped_{m.kind}")
            return [None] * len(measurements)
        step = self.buffer[j]
        apply = self._apply
        results: list[UpdateResult | None] = []
        fused = False
        for m in measurements:
            res, x, P = apply(m, step.x, step.P, m.gate_sigma)
            results.append(res)
            if not res.accepted:
                self._count(f"rejected_{m.kind}")
                continue
            self._count(f"fused_{m.kind}")
            step.x, step.P = x, P
            step.corrections.append(_Refuse(m, apply))
            fused = True
        if fused:
            self._replay(j)
        return results

    def fuse_one(self, t_usec: int, m: Measurement) -> UpdateResult | None:
        return self.fuse(t_usec, [m])[0]

    def reset_states(self, t_usec: int, values: dict[str, np.ndarray], sigmas: dict[str, np.ndarray]
                     ) -> bool:
        """Reset some states to given values with given 1σ (their covariance rows and columns
        cleared), at the buffered step of t_usec, then re-propagate. ``values``/``sigmas`` keys:
        "p", "v", "bgps", "bbaro"."""
        j = self._find(int(t_usec))
        if j is None:
            self._count("dropped_old")
            return False
        slots = {"p": (X_P, P_), "v": (X_V, V_), "bgps": (X_BGPS, BGPS),
                 "bbaro": (slice(19, 20), slice(18, 19))}

        def correct(x, P):
            x = x.copy()
            P = P.copy()
            for key, value in values.items():
                xs, es = slots[key]
                x[xs] = value
                P[es, :] = 0.0
                P[:, es] = 0.0
                idx = np.arange(N)[es]
                P[idx, idx] = np.square(np.broadcast_to(sigmas[key], idx.shape))
            return x, P

        step = self.buffer[j]
        step.x, step.P = correct(step.x, step.P)
        step.corrections.append(correct)
        self._replay(j)
        self._count("resets")
        return True


def _every_model() -> list[Measurement]:
    """One measurement of each model (the compiled update's warm-up)."""
    zero3 = np.zeros(3)
    return [gps_position(zero3, 1.0, 0.0), gps_velocity(zero3, 1.0, 0.0),
            baro(0.0, 0.0, 1.0, 0.0), mag((0.2, 0.0, 0.4), (0.2, 0.0, 0.4), 0.01, 0.0),
            mocap_position(zero3, 0.01, 0.0), mocap_attitude((0.0, 0.0, 0.0, 1.0), 0.01, 0.0)]


# ---- measurement models: z = h(x) + white noise of covariance R --------------------------------
# each returns a Measurement: model(x) -> (r = z − h(x), H = ∂h/∂δx at x), H = H_x X_δx (§6.1.1)


def _data(z: np.ndarray) -> np.ndarray:
    """``Measurement.data`` of a model with z (3,) and no constants."""
    data = np.zeros(6)
    data[0:3] = z
    return data


def gps_position(pos_ned, sigma_m, gate_sigma: float) -> Measurement:
    """z = p + b_gps + white (σ per axis ``sigma_m``)."""
    z = np.asarray(pos_ned, dtype=float)
    H = np.zeros((3, N))
    H[:, P_] = I3
    H[:, BGPS] = I3
    _remember(H, *_GPS_POS, unit=True)
    R = np.diag(np.square(np.broadcast_to(sigma_m, (3,)).astype(float)))
    return Measurement("gps_pos", lambda x: (z - x[X_P] - x[X_BGPS], H), R, gate_sigma,
                       CODE_GPS_POS, _data(z))


def gps_velocity(vel_ned, sigma_m_s, gate_sigma: float) -> Measurement:
    """z = v + white."""
    z = np.asarray(vel_ned, dtype=float)
    H = np.zeros((3, N))
    H[:, V_] = I3
    _remember(H, *_GPS_VEL, unit=True)
    R = np.diag(np.square(np.broadcast_to(sigma_m_s, (3,)).astype(float)))
    return Measurement("gps_vel", lambda x: (z - x[X_V], H), R, gate_sigma, CODE_GPS_VEL,
                       _data(z))


_BARO_H = _constant(np.where(np.arange(N) == 2, -1.0, np.where(np.arange(N) == BBARO, 1.0, 0.0)
                             ).reshape(1, N))   # ∂h/∂δx of every baro measurement: −δp_z + δb
_remember(_BARO_H, *_BARO, unit=False)
_BARO_R: dict[float, np.ndarray] = {}


def baro(altitude_m: float, home_alt_m: float, sigma_m: float, gate_sigma: float) -> Measurement:
    """Pressure altitude above MSL: z = home_alt − p_z + b_baro (NED z is down)."""
    R = _BARO_R.get(sigma_m)
    if R is None:  # σ², read-only, remembered for the last few σ (a sensor's, every sample)
        R = _constant([[sigma_m * sigma_m]])
        if len(_BARO_R) < 16:
            _BARO_R[sigma_m] = R

    def model(x):
        return np.array([altitude_m - (home_alt_m - x[2] + x[X_BBARO])]), _BARO_H

    return Measurement("baro", model, R, gate_sigma, CODE_BARO,
                       np.array((altitude_m, home_alt_m, 0.0, 0.0, 0.0, 0.0), dtype=float))


def mag(field_body, field_ned, sigma_gauss: float, gate_sigma: float) -> Measurement:
    """z = R(q)ᵀ h_NED + white; ∂/∂δθ = [R̂ᵀ h]× (local error: Rᵀ ≈ (I − [δθ]×) R̂ᵀ)."""
    z0, z1, z2 = float(field_body[0]), float(field_body[1]), float(field_body[2])
    h0, h1, h2 = float(field_ned[0]), float(field_ned[1]), float(field_ned[2])
    R = _isotropic(sigma_gauss)

    def model(x):
        r0, r1, r2 = qt.rotation_matrix(tuple(x[X_Q].tolist()))
        p0 = r0[0] * h0 + r1[0] * h1 + r2[0] * h2                  # R(q)ᵀ h, explicit sums
        p1 = r0[1] * h0 + r1[1] * h1 + r2[1] * h2
        p2 = r0[2] * h0 + r1[2] * h1 + r2[2] * h2
        S = ((0.0, -p2, p1), (p2, 0.0, -p0), (-p1, p0, 0.0))       # [R̂ᵀ h]×
        H = np.zeros((3, N))
        H[:, TH] = S
        _remember(H, _MAG_IDX, np.array(((-p2, p1), (p2, -p0), (-p1, p0))), unit=False)
        return np.array((z0, z1, z2)) - np.array((p0, p1, p2)), H

    return Measurement("mag", model, R, gate_sigma, CODE_MAG,
                       np.array((z0, z1, z2, h0, h1, h2), dtype=float))


def mocap_position(pos_ned, sigma_m: float, gate_sigma: float) -> Measurement:
    """z = p + white."""
    z = np.asarray(pos_ned, dtype=float)
    H = np.zeros((3, N))
    H[:, P_] = I3
    _remember(H, *_MOCAP_POS, unit=True)
    R = sigma_m * sigma_m * np.eye(3)
    return Measurement("mocap_pos", lambda x: (z - x[X_P], H), R, gate_sigma, CODE_MOCAP_POS,
                       _data(z))


def mocap_attitude(q_meas, sigma_rad: float, gate_sigma: float) -> Measurement:
    """q_meas = q ⊗ Exp(n): residual Log(q̂⁻¹ ⊗ q_meas) is the measured δθ, H = [0 0 I 0 ...]."""
    qm = tuple(float(c) for c in q_meas)
    H = np.zeros((3, N))
    H[:, TH] = I3
    _remember(H, *_MOCAP_ATT, unit=True)
    R = sigma_rad * sigma_rad * np.eye(3)

    def model(x):
        dq = qt.multiply(qt.conjugate(tuple(x[X_Q])), qm)
        return np.array(qt.to_rotation_vector(dq)), H

    return Measurement("mocap_att", model, R, gate_sigma)
