"""The SMC cascade (``autopilot.control.cascade.Cascade`` with ``kind = "smc"``) as compiled
kernels, bit for bit.

Every stage of ``Cascade.step`` is copied here operation for operation, in the reference's order
(``autopilot.jit``'s rules: no fastmath, libm's functions, CPython's ``math.hypot``, Python's
``min``/``max`` semantics written out as comparisons): the position SMC (position_smc.py), the
thrust/attitude extraction, the desired-rate estimator with its low-pass and both
``rate_ff_source`` s, ``propagate`` (attitude_reference.py), the attitude SMC with both laws
(attitude_smc.py), the unbounded mixer and, with an envelope, PX4's envelope: the reference
governor, ``limit_force`` (envelope.py) and the ``Allocator`` (mixer.py, motor lead, airmode).
The pure-Python cascade stays the reference; the other kinds (geometric, px4, smc_dob) are not
compiled (``supports`` says why) and fly the reference.

Interface (the compiled flight loop, sitl/fast_runner.py, codes against these names):

- ``supports(config) -> str | None``: None when the kernels fly ``config``, else the reason.
- ``cascade_arrays(config) -> (params, state)``: float64 arrays, ``P_*`` and ``S_*`` indices;
  the state is as after ``Cascade(config)`` (not yet reset).
- ``cascade_reset(cstate, cparams, vs)``: ``Cascade.reset``; ``vs`` float64[13] = position (3)
  NED, velocity (3), attitude (4, x y z w), body rate (3) FRD (``VS_*``).
- ``cascade_step(cstate, cparams, tick, vs, sp, out)``: ``Cascade.step(tick, state, setpoint)``;
  ``sp`` float64[10] = position (3), velocity (3), acceleration (3), yaw_rad (``SP_*``);
  ``out`` float64[N_OUT] (``O_*``, below).
- ``FastCascade(config)``: a drop-in for ``Cascade`` (``step`` returns a ``CascadeOutput`` equal
  field by field to the reference's, ``step_lean`` the same values as a ``FastCascadeOutput``
  whose tuples are built when read: the autopilot process's step; ``reset``, ``configure``,
  ``position_divider``, ``config``, ``governor`` (None without an envelope), ``position`` and
  ``attitude`` (the reference stages, for their loop gains)).

Out array (``out``), indices:
    O_ROTORS (4) rotor commands N, PX4 order; O_THRUST u1 N; O_TORQUE (3) τ N·m FRD;
    O_ERROR (4) Q̃ = (η_e, q_e) of the attitude stage; O_DESIRED (4) Q_d propagated;
    O_POSITION_UPDATED 0/1; O_SATURATED 0/1;
    O_REF_ATTITUDE (4), O_REF_RATE (3), O_REF_ACCEL (3), O_REF_THRUST, O_REF_TIME: the
    AttitudeReference; O_POS_FORCE (3), O_POS_SLIDING (3), O_POS_ERROR (3): the position stage's
    latest output; O_ATT_SLIDING (3) s2, O_ATT_RATE_ERROR (3) Ω̃; O_SETPOINT (10, as ``sp``): the
    setpoint the position stage flew (the governor's output); O_GOVERNOR_MODE (0 govern,
    1 blend, 2 locked; -1 without an envelope).
"""

from __future__ import annotations

import math

import numpy as np

from autopilot.control.attitude_reference import MIN_THRUST_N
from autopilot.control.attitude_smc import AttitudeSMCOutput
from autopilot.control.cascade import Cascade, CascadeOutput, check_rate_ratio, make_stages
from autopilot.control.envelope import (BLEND_S, CAPTURE_ACCELERATION_M_S2, CAPTURE_POSITION_M,
                                        CAPTURE_VELOCITY_M_S, CAPTURE_YAW_RAD,
                                        GOVERNOR_BANDWIDTH_RAD_S, LIMIT_SLACK, GovernorMode,
                                        STREAM_POSITION_JUMP_M, STREAM_VELOCITY_JUMP_M_S)
from autopilot.control.position_smc import PositionSMCOutput
from autopilot.control.types import AttitudeLaw, AttitudeReference, PositionSetpoint
from autopilot.jit import njit, py_hypot
from autopilot.mixer import ROTOR_COUNT, allocation_inverse
from autopilot.quaternion_kernels import from_rotation_vector
from autopilot.quaternion_kernels import qmul as _qmul
from autopilot.quaternion_kernels import rotate as _rotate

# --- vehicle state (vs) and setpoint (sp) layouts
VS_POSITION = 0
VS_VELOCITY = 3
VS_ATTITUDE = 6
VS_RATE = 10
N_VS = 13
SP_POSITION = 0
SP_VELOCITY = 3
SP_ACCELERATION = 6
SP_YAW = 9
N_SP = 10

# --- parameters (cparams)
P_MASS = 0
P_GRAVITY = 1
P_K1 = 2
P_K2 = 3
P_RHO1 = 4
P_EPS1 = 5
P_INERTIA = 6          # (3)
P_LAMBDA = 9           # (3)
P_K_OMEGA = 12         # (3)
P_RHO2 = 15
P_EPS2 = 16
P_KQ = 17
P_LAW = 18             # 0 consistent, 1 printed
P_RATE_FF = 19         # 0/1: rate_feedforward
P_CUTOFF_HZ = 20       # rate_ff_cutoff_hz
P_FF_REFERENCE = 21    # 1: rate_ff_source = "reference", 0: "demand"
P_DIVIDER = 22         # attitude_hz // position_hz
P_ATT_PERIOD = 23      # 1 / attitude_hz
P_MIX = 24             # (16) allocation_inverse row-major
P_ENVELOPE = 40        # 0/1
P_ROTOR_MAX = 41       # rotor_thrust_max_N
P_LEAD = 42            # motor_lead_s / attitude period (Allocator.lead)
P_AIRMODE = 43         # 0/1
P_GOV_PERIOD = 44      # 1 / position_hz
P_GOV_KA = 45
P_GOV_KV = 46
P_GOV_KP = 47
# envelope limits (as EnvelopeLimits) and the values the reference derives from them with the
# same functions (math.radians, tan, the slack products): the same floats at every step
P_XY_VEL_MAX = 48
P_Z_VEL_UP = 49
P_Z_VEL_DN = 50
P_ACC_HOR = 51
P_ACC_UP = 52
P_ACC_DN = 53
P_JERK_MAX = 54
P_XY_ERR_MAX = 55
P_Z_ERR_MAX = 56
P_F_MIN = 57           # thrust_min * ROTOR_COUNT * rotor_thrust_max_N
P_F_MAX = 58           # thrust_max * ...
P_TAN_TILT = 59        # math.tan(math.radians(tilt_max_deg))
P_WL_XY_VEL = 60       # within_limits: xy_vel_max * (1 + LIMIT_SLACK)
P_WL_Z_UP = 61         # -z_vel_max_up * s
P_WL_Z_DN = 62
P_WL_ACC_HOR = 63
P_WL_ACC_UP = 64       # -acc_up_max * s
P_WL_ACC_DN = 65
P_JERK_SQ_MAX = 66     # (jerk_max * (1 + LIMIT_SLACK)) ** 2
P_YAW_RATE_LIM = 67    # math.radians(yaw_rate_max_deg_s) * (1 + LIMIT_SLACK)
P_YAW_RATE_MAX = 68    # math.radians(yaw_rate_max_deg_s)
P_YAW_ACC_MAX = 69     # math.radians(yaw_acc_max_deg_s2)
P_BRAKE_ACC = 70       # 0.5 * min(acc_hor, acc_up, acc_down)
N_PARAMS = 71

# --- state (cstate)
S_EXTRACT_LAST = 0     # (4) ThrustAttitudeExtraction._last (demand)
S_REFX_LAST = 4        # (4) the reference's extraction
# DesiredRateEstimator (demand) and (reference): has previous, have_rate, previous attitude (4),
# rate (3), accel (3), thrust, time: 14 each
S_RATES = 8
S_REF_RATES = 22
R_HAS_PREV = 0
R_HAVE_RATE = 1
R_ATT = 2
R_RATE = 6
R_ACCEL = 9
R_THRUST = 12
R_TIME = 13
S_HAVE_REF = 36        # Cascade._reference is not None
S_REF = 37             # (12) the reference: attitude (4), rate (3), accel (3), thrust, time
S_POS_OUT = 49         # (9) force, sliding, error
S_SETPOINT = 58        # (10) the setpoint flown
S_HAVE_BLOCK = 68
S_BLOCK = 69           # tick // divider of the last position step
# ReferenceGovernor
S_GOV_MODE = 70        # 0 govern, 1 blend, 2 locked
S_GOV_BLEND = 71
S_GOV_OFFSET = 72      # (10) dp (3), dv (3), da (3), dyaw
S_GOV_YAW = 82
S_GOV_YAW_RATE = 83
S_GOV_P = 84           # (3)
S_GOV_V = 87           # (3)
S_GOV_A = 90           # (3)
S_GOV_HAS_LAST = 93
S_GOV_LAST = 94        # (10) the last target
S_GOV_STARTED = 104
# Allocator
S_ALLOC_HAS_PREV = 105
S_ALLOC_PREV = 106     # (4) u1, τ
S_ALLOC_SATURATED = 110
# scratch (no state between calls: work arrays kept here so the kernels allocate nothing)
S_SCRATCH_RP = 111     # (4) the allocator's roll/pitch part
S_SCRATCH_YAW = 115    # (4) its yaw part
S_SCRATCH_EXACT = 119  # (4) the unbounded commands
S_SCRATCH_BASE = 123   # (4) collective + roll/pitch
S_SCRATCH_TARGET = 127  # (10) the governor's previous target
N_STATE = 137

GOVERN = 0
BLEND = 1
LOCKED = 2

# --- out
O_ROTORS = 0
O_THRUST = 4
O_TORQUE = 5
O_ERROR = 8
O_DESIRED = 12
O_POSITION_UPDATED = 16
O_SATURATED = 17
O_REF_ATTITUDE = 18
O_REF_RATE = 22
O_REF_ACCEL = 25
O_REF_THRUST = 28
O_REF_TIME = 29
O_POS_FORCE = 30
O_POS_SLIDING = 33
O_POS_ERROR = 36
O_ATT_SLIDING = 39
O_ATT_RATE_ERROR = 42
O_SETPOINT = 45
O_GOVERNOR_MODE = 55
N_OUT = 56


def supports(config) -> str | None:
    """None when the kernels fly ``config`` (a ControllerConfig), else a one-line reason."""
    if config.kind != "smc":
        return (f"controller kind {config.kind!r} has no compiled kernel (only 'smc'); "
                "the reference cascade flies it")
    if config.rate_ff_source not in ("demand", "reference"):
        return f"rate_ff_source {config.rate_ff_source!r} is not 'demand' or 'reference'"
    if AttitudeLaw(config.attitude_law) not in (AttitudeLaw.CONSISTENT, AttitudeLaw.PRINTED):
        return f"attitude law {config.attitude_law!r} has no kernel"
    return None


def cascade_params(config) -> np.ndarray:
    """The float64 parameter array of ``config`` (``P_*``), the numbers the reference's stages
    hold, converted exactly as they convert them (every value here is a float or a small int)."""
    reason = supports(config)
    if reason is not None:
        raise ValueError(reason)
    p = np.zeros(N_PARAMS)
    p[P_MASS] = config.mass_kg
    p[P_GRAVITY] = config.gravity_m_s2
    p[P_K1] = config.k1
    p[P_K2] = config.k2
    p[P_RHO1] = config.rho1
    p[P_EPS1] = config.eps1
    p[P_INERTIA:P_INERTIA + 3] = [float(v) for v in config.inertia_kg_m2]
    p[P_LAMBDA:P_LAMBDA + 3] = [float(v) for v in config.lambda_1_s]
    p[P_K_OMEGA:P_K_OMEGA + 3] = [float(v) for v in config.k_omega_Nms]
    p[P_RHO2] = float(config.rho2_Nm)
    p[P_EPS2] = float(config.eps2_rad_s)
    p[P_KQ] = float(config.k_q_Nm)
    p[P_LAW] = 0.0 if AttitudeLaw(config.attitude_law) is AttitudeLaw.CONSISTENT else 1.0
    p[P_RATE_FF] = 1.0 if config.rate_feedforward else 0.0
    p[P_CUTOFF_HZ] = float(config.rate_ff_cutoff_hz)
    p[P_FF_REFERENCE] = 1.0 if config.rate_ff_source == "reference" else 0.0
    p[P_DIVIDER] = check_rate_ratio("attitude_hz", config.attitude_hz, "position_hz",
                                    config.position_hz)
    period = 1.0 / config.attitude_hz
    p[P_ATT_PERIOD] = period
    inverse = allocation_inverse(config.arm_length_m, config.yaw_moment_coeff_m)
    p[P_MIX:P_MIX + 16] = [float(x) for row in inverse for x in row]
    lim = config.envelope
    if lim is not None:
        s = 1.0 + LIMIT_SLACK
        total = ROTOR_COUNT * config.rotor_thrust_max_N
        bandwidth = GOVERNOR_BANDWIDTH_RAD_S
        p[P_ENVELOPE] = 1.0
        p[P_ROTOR_MAX] = config.rotor_thrust_max_N
        p[P_LEAD] = config.motor_lead_s / period
        p[P_AIRMODE] = 1.0 if config.airmode else 0.0
        p[P_GOV_PERIOD] = 1.0 / config.position_hz
        p[P_GOV_KA] = 3.0 * bandwidth
        p[P_GOV_KV] = bandwidth
        p[P_GOV_KP] = bandwidth / 3.0
        p[P_XY_VEL_MAX] = lim.xy_vel_max_m_s
        p[P_Z_VEL_UP] = lim.z_vel_max_up_m_s
        p[P_Z_VEL_DN] = lim.z_vel_max_dn_m_s
        p[P_ACC_HOR] = lim.acc_hor_max_m_s2
        p[P_ACC_UP] = lim.acc_up_max_m_s2
        p[P_ACC_DN] = lim.acc_down_max_m_s2
        p[P_JERK_MAX] = lim.jerk_max_m_s3
        p[P_XY_ERR_MAX] = lim.xy_err_max_m
        p[P_Z_ERR_MAX] = lim.z_err_max_m
        p[P_F_MIN] = lim.thrust_min * total
        p[P_F_MAX] = lim.thrust_max * total
        p[P_TAN_TILT] = math.tan(math.radians(lim.tilt_max_deg))
        p[P_WL_XY_VEL] = lim.xy_vel_max_m_s * s
        p[P_WL_Z_UP] = -lim.z_vel_max_up_m_s * s
        p[P_WL_Z_DN] = lim.z_vel_max_dn_m_s * s
        p[P_WL_ACC_HOR] = lim.acc_hor_max_m_s2 * s
        p[P_WL_ACC_UP] = -lim.acc_up_max_m_s2 * s
        p[P_WL_ACC_DN] = lim.acc_down_max_m_s2 * s
        p[P_JERK_SQ_MAX] = (lim.jerk_max_m_s3 * (1.0 + LIMIT_SLACK)) ** 2
        p[P_YAW_RATE_LIM] = math.radians(lim.yaw_rate_max_deg_s) * (1.0 + LIMIT_SLACK)
        p[P_YAW_RATE_MAX] = math.radians(lim.yaw_rate_max_deg_s)
        p[P_YAW_ACC_MAX] = math.radians(lim.yaw_acc_max_deg_s2)
        p[P_BRAKE_ACC] = 0.5 * min(lim.acc_hor_max_m_s2, lim.acc_up_max_m_s2,
                                   lim.acc_down_max_m_s2)
    return p


def cascade_arrays(config) -> tuple[np.ndarray, np.ndarray]:
    """(params, state) of ``config``, the state as after ``Cascade(config)``."""
    params = cascade_params(config)
    state = np.zeros(N_STATE)
    state[S_EXTRACT_LAST + 3] = 1.0   # quat.IDENTITY
    state[S_REFX_LAST + 3] = 1.0
    state[S_GOV_MODE] = GOVERN
    return params, state


# --- small pieces, each a copy of its reference (same operations, same order)

@njit
def _min(a, b):
    """Python's min(a, b): the first unless the second is smaller."""
    return b if b < a else a


@njit
def _max(a, b):
    """Python's max(a, b): the first unless the second is larger."""
    return b if b > a else a


@njit
def _wrap(angle_rad):
    """envelope._wrap: (angle + π) % 2π − π with Python's float %."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


@njit
def _extract(cstate, base, f0, f1, f2, yaw):
    """ThrustAttitudeExtraction.update with its _last at cstate[base:base+4]:
    returns (thrust, qx, qy, qz, qw)."""
    thrust = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
    if thrust < MIN_THRUST_N:
        return (thrust, cstate[base], cstate[base + 1], cstate[base + 2], cstate[base + 3])
    inv = 1.0 / thrust
    z0 = inv * f0
    z1 = inv * f1
    z2 = inv * f2
    c0 = math.cos(yaw)
    c1 = math.sin(yaw)
    c2 = 0.0
    y0 = z1 * c2 - z2 * c1
    y1 = z2 * c0 - z0 * c2
    y2 = z0 * c1 - z1 * c0
    n = math.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
    if n < 1e-9:
        p0, p1, p2 = _rotate(cstate[base], cstate[base + 1], cstate[base + 2], cstate[base + 3],
                             0.0, 1.0, 0.0)
        d = p0 * z0 + p1 * z1 + p2 * z2
        y0 = p0 - d * z0
        y1 = p1 - d * z1
        y2 = p2 - d * z2
        n = math.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
    inv_n = 1.0 / n
    y0 = inv_n * y0
    y1 = inv_n * y1
    y2 = inv_n * y2
    x0 = y1 * z2 - y2 * z1
    x1 = y2 * z0 - y0 * z2
    x2 = y0 * z1 - y1 * z0
    # r_d rows: (x0, y0, z0), (x1, y1, z1), (x2, y2, z2); quat.from_matrix
    m00, m01, m02 = x0, y0, z0
    m10, m11, m12 = x1, y1, z1
    m20, m21, m22 = x2, y2, z2
    trace = m00 + m11 + m22
    if trace > 0.0:
        s = 2.0 * math.sqrt(1.0 + trace)
        qx = (m21 - m12) / s
        qy = (m02 - m20) / s
        qz = (m10 - m01) / s
        qw = 0.25 * s
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        qx = 0.25 * s
        qy = (m01 + m10) / s
        qz = (m02 + m20) / s
        qw = (m21 - m12) / s
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        qx = (m01 + m10) / s
        qy = 0.25 * s
        qz = (m12 + m21) / s
        qw = (m02 - m20) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        qx = (m02 + m20) / s
        qy = (m12 + m21) / s
        qz = 0.25 * s
        qw = (m10 - m01) / s
    nq = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    if not nq > 0.0 or not math.isfinite(nq):
        raise ValueError("cannot normalise quaternion")
    qx = qx / nq
    qy = qy / nq
    qz = qz / nq
    qw = qw / nq
    if not qw >= 0.0:
        qx, qy, qz, qw = -qx, -qy, -qz, -qw
    if (qx * cstate[base] + qy * cstate[base + 1] + qz * cstate[base + 2]
            + qw * cstate[base + 3]) < 0.0:
        qx, qy, qz, qw = -qx, -qy, -qz, -qw
    cstate[base] = qx
    cstate[base + 1] = qy
    cstate[base + 2] = qz
    cstate[base + 3] = qw
    return (thrust, qx, qy, qz, qw)


@njit
def _rates_update(cstate, cparams, base, time_s, qx, qy, qz, qw, thrust):
    """DesiredRateEstimator.update with its state at cstate[base:base+14]; the new reference is
    that state's previous (attitude, rate, accel, thrust, time) afterwards."""
    r0 = 0.0
    r1 = 0.0
    r2 = 0.0
    a0 = 0.0
    a1 = 0.0
    a2 = 0.0
    if (cparams[P_RATE_FF] != 0.0 and cstate[base + R_HAS_PREV] != 0.0
            and time_s > cstate[base + R_TIME]):
        have_rate = cstate[base + R_HAVE_RATE] != 0.0
        dt = time_s - cstate[base + R_TIME]
        inv_dt = 1.0 / dt
        b = base + R_ATT
        sx, sy, sz, sw = _qmul(-cstate[b], -cstate[b + 1], -cstate[b + 2], cstate[b + 3],
                               qx, qy, qz, qw)
        # quat.to_rotation_vector
        if not sw >= 0.0:
            sx, sy, sz, sw = -sx, -sy, -sz, -sw
        sn = math.sqrt(sx * sx + sy * sy + sz * sz)
        if sn < 1e-12:
            v0 = 2.0 * sx
            v1 = 2.0 * sy
            v2 = 2.0 * sz
        else:
            k = 2.0 * math.atan2(sn, sw) / sn
            v0 = k * sx
            v1 = k * sy
            v2 = k * sz
        r0 = inv_dt * v0
        r1 = inv_dt * v1
        r2 = inv_dt * v2
        pr = base + R_RATE
        pa = base + R_ACCEL
        cutoff = cparams[P_CUTOFF_HZ]
        if cutoff > 0.0:
            alpha = 1.0 - math.exp(-2.0 * math.pi * cutoff * dt)
            if have_rate:
                l0 = cstate[pr]
                l1 = cstate[pr + 1]
                l2 = cstate[pr + 2]
            else:
                l0 = r0
                l1 = r1
                l2 = r2
            r0 = l0 + alpha * (r0 - l0)
            r1 = l1 + alpha * (r1 - l1)
            r2 = l2 + alpha * (r2 - l2)
            if have_rate:
                w0 = inv_dt * (r0 - cstate[pr])
                w1 = inv_dt * (r1 - cstate[pr + 1])
                w2 = inv_dt * (r2 - cstate[pr + 2])
                a0 = cstate[pa] + alpha * (w0 - cstate[pa])
                a1 = cstate[pa + 1] + alpha * (w1 - cstate[pa + 1])
                a2 = cstate[pa + 2] + alpha * (w2 - cstate[pa + 2])
        elif have_rate:
            a0 = inv_dt * (r0 - cstate[pr])
            a1 = inv_dt * (r1 - cstate[pr + 1])
            a2 = inv_dt * (r2 - cstate[pr + 2])
        cstate[base + R_HAVE_RATE] = 1.0
    cstate[base + R_HAS_PREV] = 1.0
    cstate[base + R_ATT] = qx
    cstate[base + R_ATT + 1] = qy
    cstate[base + R_ATT + 2] = qz
    cstate[base + R_ATT + 3] = qw
    cstate[base + R_RATE] = r0
    cstate[base + R_RATE + 1] = r1
    cstate[base + R_RATE + 2] = r2
    cstate[base + R_ACCEL] = a0
    cstate[base + R_ACCEL + 1] = a1
    cstate[base + R_ACCEL + 2] = a2
    cstate[base + R_THRUST] = thrust
    cstate[base + R_TIME] = time_s


# --- the envelope

@njit
def _within_limits(cparams, sp):
    h = py_hypot(sp[SP_VELOCITY], sp[SP_VELOCITY + 1])
    if not h <= cparams[P_WL_XY_VEL]:
        return False
    vz = sp[SP_VELOCITY + 2]
    if not (cparams[P_WL_Z_UP] <= vz and vz <= cparams[P_WL_Z_DN]):
        return False
    ha = py_hypot(sp[SP_ACCELERATION], sp[SP_ACCELERATION + 1])
    if not ha <= cparams[P_WL_ACC_HOR]:
        return False
    az = sp[SP_ACCELERATION + 2]
    return cparams[P_WL_ACC_UP] <= az and az <= cparams[P_WL_ACC_DN]


@njit
def _continues(cstate, cparams, sp):
    """ReferenceGovernor._continues(previous = the last target, target = sp)."""
    t = cparams[P_GOV_PERIOD]
    prev = S_GOV_LAST
    jerk_sq = 0.0
    for i in range(3):
        a0 = cstate[prev + SP_ACCELERATION + i]
        j = (sp[SP_ACCELERATION + i] - a0) / t
        jerk_sq += j * j
        v0 = cstate[prev + SP_VELOCITY + i]
        p_pred = cstate[prev + SP_POSITION + i] + t * (v0 + t * (0.5 * a0 + t * j / 6.0))
        v_pred = v0 + t * (a0 + 0.5 * t * j)
        if (abs(sp[SP_POSITION + i] - p_pred) > STREAM_POSITION_JUMP_M
                or abs(sp[SP_VELOCITY + i] - v_pred) > STREAM_VELOCITY_JUMP_M_S):
            return False
    yaw_rate = abs(_wrap(sp[SP_YAW] - cstate[prev + SP_YAW])) / t
    return jerk_sq <= cparams[P_JERK_SQ_MAX] and yaw_rate <= cparams[P_YAW_RATE_LIM]


@njit
def _captured(cstate, sp):
    for i in range(3):
        if not abs(cstate[S_GOV_P + i] - sp[SP_POSITION + i]) <= CAPTURE_POSITION_M:
            return False
    for i in range(3):
        if not abs(cstate[S_GOV_V + i] - sp[SP_VELOCITY + i]) <= CAPTURE_VELOCITY_M_S:
            return False
    for i in range(3):
        if not abs(cstate[S_GOV_A + i] - sp[SP_ACCELERATION + i]) <= CAPTURE_ACCELERATION_M_S2:
            return False
    return abs(_wrap(cstate[S_GOV_YAW] - sp[SP_YAW])) <= CAPTURE_YAW_RAD


@njit
def _advance_yaw(cstate, cparams, yaw_target):
    t = cparams[P_GOV_PERIOD]
    rate_max = cparams[P_YAW_RATE_MAX]
    acc_max = cparams[P_YAW_ACC_MAX]
    e = _wrap(yaw_target - cstate[S_GOV_YAW])
    speed = _min(_min(rate_max, cparams[P_GOV_KV] * abs(e)), math.sqrt(acc_max * abs(e)))
    demand = math.copysign(speed, e)
    step = _min(acc_max * t, _max(-acc_max * t, demand - cstate[S_GOV_YAW_RATE]))
    cstate[S_GOV_YAW_RATE] += step
    cstate[S_GOV_YAW] = _wrap(cstate[S_GOV_YAW] + cstate[S_GOV_YAW_RATE] * t)


@njit
def _wait_factor(cstate, cparams, vs):
    factor = 1.0
    xy_err = cparams[P_XY_ERR_MAX]
    if xy_err > 0.0:
        gap = py_hypot(cstate[S_GOV_P] - vs[VS_POSITION], cstate[S_GOV_P + 1] - vs[VS_POSITION + 1])
        factor = _min(factor, 2.0 * (1.0 - gap / xy_err))
    z_err = cparams[P_Z_ERR_MAX]
    if z_err > 0.0:
        factor = _min(factor, 2.0 * (1.0 - abs(cstate[S_GOV_P + 2] - vs[VS_POSITION + 2]) / z_err))
    return _min(1.0, _max(0.0, factor))


@njit
def _advance(cstate, cparams, vs, target, jf0, jf1, jf2):
    """ReferenceGovernor._advance toward ``target`` (SP_* layout: the previous target)."""
    t = cparams[P_GOV_PERIOD]
    g = 0
    p0, p1, p2 = cstate[S_GOV_P], cstate[S_GOV_P + 1], cstate[S_GOV_P + 2]
    v0, v1, v2 = cstate[S_GOV_V], cstate[S_GOV_V + 1], cstate[S_GOV_V + 2]
    a0, a1, a2 = cstate[S_GOV_A], cstate[S_GOV_A + 1], cstate[S_GOV_A + 2]
    e0 = target[g + SP_POSITION] - p0
    e1 = target[g + SP_POSITION + 1] - p1
    e2 = target[g + SP_POSITION + 2] - p2
    d = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    brake_acc = cparams[P_BRAKE_ACC]
    speed = _min(cparams[P_GOV_KP] * d, math.sqrt(2.0 * brake_acc * d)) if d > 0.0 else 0.0
    wait = _wait_factor(cstate, cparams, vs)
    k = wait * speed / d if d > 0.0 else 0.0
    # _clip_velocity
    c0 = wait * target[g + SP_VELOCITY] + k * e0
    c1 = wait * target[g + SP_VELOCITY + 1] + k * e1
    c2 = wait * target[g + SP_VELOCITY + 2] + k * e2
    kc = 1.0
    h = py_hypot(c0, c1)
    if h > cparams[P_XY_VEL_MAX]:
        kc = cparams[P_XY_VEL_MAX] / h
    vz_max = cparams[P_Z_VEL_DN] if c2 > 0.0 else cparams[P_Z_VEL_UP]
    if abs(c2) * kc > vz_max:
        kc = vz_max / abs(c2)
    if kc != 1.0:
        c0 = kc * c0
        c1 = kc * c1
        c2 = kc * c2
    ev0 = c0 - v0
    ev1 = c1 - v1
    ev2 = c2 - v2
    dv = math.sqrt(ev0 * ev0 + ev1 * ev1 + ev2 * ev2)
    if dv > 0.0:
        gain = _min(cparams[P_GOV_KV] * dv, math.sqrt(cparams[P_JERK_MAX] * dv)) / dv
    else:
        gain = 0.0
    # _clip_acceleration
    d0 = wait * target[g + SP_ACCELERATION] + gain * ev0
    d1 = wait * target[g + SP_ACCELERATION + 1] + gain * ev1
    d2 = wait * target[g + SP_ACCELERATION + 2] + gain * ev2
    ha = py_hypot(d0, d1)
    if ha > cparams[P_ACC_HOR]:
        ka = cparams[P_ACC_HOR] / ha
        d0 = ka * d0
        d1 = ka * d1
    d2 = _min(cparams[P_ACC_DN], _max(-cparams[P_ACC_UP], d2))
    ka3 = cparams[P_GOV_KA]
    j0 = wait * jf0 + ka3 * (d0 - a0)
    j1 = wait * jf1 + ka3 * (d1 - a1)
    j2 = wait * jf2 + ka3 * (d2 - a2)
    jn = math.sqrt(j0 * j0 + j1 * j1 + j2 * j2)
    jmax = cparams[P_JERK_MAX]
    if jn > jmax:
        s = jmax / jn
        j0 = s * j0
        j1 = s * j1
        j2 = s * j2
    h2 = 0.5 * t * t
    h3 = t * t * t / 6.0
    cstate[S_GOV_P] = p0 + t * v0 + h2 * a0 + h3 * j0
    cstate[S_GOV_P + 1] = p1 + t * v1 + h2 * a1 + h3 * j1
    cstate[S_GOV_P + 2] = p2 + t * v2 + h2 * a2 + h3 * j2
    cstate[S_GOV_V] = v0 + t * a0 + h2 * j0
    cstate[S_GOV_V + 1] = v1 + t * a1 + h2 * j1
    cstate[S_GOV_V + 2] = v2 + t * a2 + h2 * j2
    cstate[S_GOV_A] = a0 + t * j0
    cstate[S_GOV_A + 1] = a1 + t * j1
    cstate[S_GOV_A + 2] = a2 + t * j2


@njit
def _governor_reset(cstate, vs):
    for i in range(3):
        cstate[S_GOV_P + i] = vs[VS_POSITION + i]
        cstate[S_GOV_V + i] = vs[VS_VELOCITY + i]
        cstate[S_GOV_A + i] = 0.0
    x = vs[VS_ATTITUDE]
    y = vs[VS_ATTITUDE + 1]
    z = vs[VS_ATTITUDE + 2]
    w = vs[VS_ATTITUDE + 3]
    cstate[S_GOV_YAW] = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    cstate[S_GOV_YAW_RATE] = 0.0
    cstate[S_GOV_MODE] = GOVERN
    cstate[S_GOV_HAS_LAST] = 0.0
    cstate[S_GOV_STARTED] = 1.0


@njit
def _hold(cstate, cparams, q0, q1, q2, r0, r1, r2, b0, b1, b2, yaw, flown):
    """ReferenceGovernor._hold: remember (p, v, a, yaw) and write the output to ``flown``."""
    cstate[S_GOV_P] = q0
    cstate[S_GOV_P + 1] = q1
    cstate[S_GOV_P + 2] = q2
    cstate[S_GOV_V] = r0
    cstate[S_GOV_V + 1] = r1
    cstate[S_GOV_V + 2] = r2
    cstate[S_GOV_A] = b0
    cstate[S_GOV_A + 1] = b1
    cstate[S_GOV_A + 2] = b2
    previous_yaw = cstate[S_GOV_YAW]
    cstate[S_GOV_YAW] = yaw
    cstate[S_GOV_YAW_RATE] = _wrap(yaw - previous_yaw) / cparams[P_GOV_PERIOD]
    flown[SP_POSITION] = q0
    flown[SP_POSITION + 1] = q1
    flown[SP_POSITION + 2] = q2
    flown[SP_VELOCITY] = r0
    flown[SP_VELOCITY + 1] = r1
    flown[SP_VELOCITY + 2] = r2
    flown[SP_ACCELERATION] = b0
    flown[SP_ACCELERATION + 1] = b1
    flown[SP_ACCELERATION + 2] = b2
    flown[SP_YAW] = yaw


@njit
def _governor_update(cstate, cparams, vs, sp, flown):
    """ReferenceGovernor.update(state, target = sp): the output setpoint into ``flown``."""
    if cstate[S_GOV_STARTED] == 0.0:
        _governor_reset(cstate, vs)
    has_previous = cstate[S_GOV_HAS_LAST] != 0.0
    smooth = has_previous and _continues(cstate, cparams, sp)
    # previous target kept in locals, the last target becomes sp
    prev = cstate[S_SCRATCH_TARGET:S_SCRATCH_TARGET + N_SP]
    for i in range(N_SP):
        prev[i] = cstate[S_GOV_LAST + i]
        cstate[S_GOV_LAST + i] = sp[i]
    cstate[S_GOV_HAS_LAST] = 1.0
    mode = cstate[S_GOV_MODE]
    if smooth and mode != GOVERN and _within_limits(cparams, sp):
        if mode == LOCKED:
            _hold(cstate, cparams, sp[0], sp[1], sp[2], sp[3], sp[4], sp[5], sp[6], sp[7],
                  sp[8], sp[9], flown)
            return
        cstate[S_GOV_BLEND] += cparams[P_GOV_PERIOD]
        if cstate[S_GOV_BLEND] >= BLEND_S:
            cstate[S_GOV_MODE] = LOCKED
            _hold(cstate, cparams, sp[0], sp[1], sp[2], sp[3], sp[4], sp[5], sp[6], sp[7],
                  sp[8], sp[9], flown)
            return
        u = 1.0 - cstate[S_GOV_BLEND] / BLEND_S
        k = u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)
        o = S_GOV_OFFSET
        _hold(cstate, cparams,
              sp[0] + k * cstate[o], sp[1] + k * cstate[o + 1], sp[2] + k * cstate[o + 2],
              sp[3] + k * cstate[o + 3], sp[4] + k * cstate[o + 4], sp[5] + k * cstate[o + 5],
              sp[6] + k * cstate[o + 6], sp[7] + k * cstate[o + 7], sp[8] + k * cstate[o + 8],
              sp[9] + k * cstate[o + 9], flown)
        return
    cstate[S_GOV_MODE] = GOVERN
    jf0 = 0.0
    jf1 = 0.0
    jf2 = 0.0
    if smooth:
        t = cparams[P_GOV_PERIOD]
        jf0 = (sp[SP_ACCELERATION] - prev[SP_ACCELERATION]) / t
        jf1 = (sp[SP_ACCELERATION + 1] - prev[SP_ACCELERATION + 1]) / t
        jf2 = (sp[SP_ACCELERATION + 2] - prev[SP_ACCELERATION + 2]) / t
    if has_previous:
        _advance(cstate, cparams, vs, prev, jf0, jf1, jf2)
        _advance_yaw(cstate, cparams, prev[SP_YAW])
    if _within_limits(cparams, sp) and _captured(cstate, sp):
        cstate[S_GOV_MODE] = BLEND
        cstate[S_GOV_BLEND] = 0.0
        o = S_GOV_OFFSET
        for i in range(3):
            cstate[o + i] = cstate[S_GOV_P + i] - sp[SP_POSITION + i]
            cstate[o + 3 + i] = cstate[S_GOV_V + i] - sp[SP_VELOCITY + i]
            cstate[o + 6 + i] = cstate[S_GOV_A + i] - sp[SP_ACCELERATION + i]
        cstate[o + 9] = _wrap(cstate[S_GOV_YAW] - sp[SP_YAW])
    for i in range(3):
        flown[SP_POSITION + i] = cstate[S_GOV_P + i]
        flown[SP_VELOCITY + i] = cstate[S_GOV_V + i]
        flown[SP_ACCELERATION + i] = cstate[S_GOV_A + i]
    flown[SP_YAW] = cstate[S_GOV_YAW]


@njit
def _limit_force(cparams, f0, f1, f2):
    f_min = cparams[P_F_MIN]
    f_max = cparams[P_F_MAX]
    fz = _min(f_max, _max(f_min, f2))
    horizontal_max = _min(fz * cparams[P_TAN_TILT],
                          math.sqrt(_max(0.0, f_max * f_max - fz * fz)))
    h = py_hypot(f0, f1)
    if h > horizontal_max:
        k = horizontal_max / h
        return (k * f0, k * f1, fz)
    return (f0, f1, fz)


@njit
def _allocate(cstate, cparams, u1, tx, ty, tz, out):
    """Allocator.allocate into out[O_ROTORS:]; the saturated flag into cstate."""
    has_previous = cstate[S_ALLOC_HAS_PREV] != 0.0
    pu = cstate[S_ALLOC_PREV]
    px = cstate[S_ALLOC_PREV + 1]
    py = cstate[S_ALLOC_PREV + 2]
    pz = cstate[S_ALLOC_PREV + 3]
    cstate[S_ALLOC_HAS_PREV] = 1.0
    cstate[S_ALLOC_PREV] = u1
    cstate[S_ALLOC_PREV + 1] = tx
    cstate[S_ALLOC_PREV + 2] = ty
    cstate[S_ALLOC_PREV + 3] = tz
    lead = cparams[P_LEAD]
    if lead != 0.0 and has_previous:
        k = lead
        u1, tx, ty, tz = (u1 + k * (u1 - pu), tx + k * (tx - px), ty + k * (ty - py),
                          tz + k * (tz - pz))
    f_max = cparams[P_ROTOR_MAX]
    rp = cstate[S_SCRATCH_RP:S_SCRATCH_RP + 4]
    yaw = cstate[S_SCRATCH_YAW:S_SCRATCH_YAW + 4]
    exact = cstate[S_SCRATCH_EXACT:S_SCRATCH_EXACT + 4]
    for i in range(4):
        r = P_MIX + 4 * i
        rp[i] = cparams[r + 1] * tx + cparams[r + 2] * ty
        yaw[i] = cparams[r + 3] * tz
        exact[i] = cparams[r] * u1 + rp[i] + yaw[i]
    lo_e = exact[0]
    hi_e = exact[0]
    for i in range(1, 4):
        lo_e = _min(lo_e, exact[i])
        hi_e = _max(hi_e, exact[i])
    if lo_e >= 0.0 and hi_e <= f_max:
        cstate[S_ALLOC_SATURATED] = 0.0
        for i in range(4):
            out[O_ROTORS + i] = exact[i]
        return
    saturated = False
    rp_max = rp[0]
    rp_min = rp[0]
    for i in range(1, 4):
        rp_max = _max(rp_max, rp[i])
        rp_min = _min(rp_min, rp[i])
    spread = rp_max - rp_min
    if spread > f_max:
        k = f_max / spread
        for i in range(4):
            rp[i] = k * rp[i]
        saturated = True
    collective = 0.25 * u1
    if cparams[P_AIRMODE] != 0.0:
        rp_max = rp[0]
        rp_min = rp[0]
        for i in range(1, 4):
            rp_max = _max(rp_max, rp[i])
            rp_min = _min(rp_min, rp[i])
        lo = -rp_min
        hi = f_max - rp_max
        if not (lo <= collective and collective <= hi):
            collective = _min(hi, _max(lo, collective))
            saturated = True
    else:
        collective = _min(f_max, _max(0.0, collective))
        rp_max = rp[0]
        for i in range(1, 4):
            rp_max = _max(rp_max, rp[i])
        top = f_max - rp_max
        if collective > top:
            collective = _max(0.0, top)
            saturated = True
        rp_min = rp[0]
        for i in range(1, 4):
            rp_min = _min(rp_min, rp[i])
        bottom = -rp_min
        if bottom > collective:
            k = collective / bottom
            for i in range(4):
                rp[i] = k * rp[i]
            saturated = True
            rp_max = rp[0]
            for i in range(1, 4):
                rp_max = _max(rp_max, rp[i])
            collective = _min(_min(0.25 * u1, f_max - rp_max), f_max)
    share = 1.0
    base = cstate[S_SCRATCH_BASE:S_SCRATCH_BASE + 4]
    for i in range(4):
        base[i] = collective + rp[i]
    for i in range(4):
        b = base[i]
        y = yaw[i]
        if y > 0.0 and b + y > f_max:
            share = _min(share, (f_max - b) / y)
        elif y < 0.0 and b + y < 0.0:
            share = _min(share, -b / y)
    if share < 1.0:
        saturated = True
    cstate[S_ALLOC_SATURATED] = 1.0 if saturated else 0.0
    for i in range(4):
        out[O_ROTORS + i] = _min(f_max, _max(0.0, base[i] + share * yaw[i]))


# --- the cascade

@njit
def cascade_reset(cstate, cparams, vs):
    """Cascade.reset(state) with ``vs`` the VehicleState (VS_* layout)."""
    for i in range(4):
        cstate[S_EXTRACT_LAST + i] = vs[VS_ATTITUDE + i]
        cstate[S_REFX_LAST + i] = vs[VS_ATTITUDE + i]
    cstate[S_RATES + R_HAS_PREV] = 0.0
    cstate[S_RATES + R_HAVE_RATE] = 0.0
    cstate[S_REF_RATES + R_HAS_PREV] = 0.0
    cstate[S_REF_RATES + R_HAVE_RATE] = 0.0
    if cparams[P_ENVELOPE] != 0.0:
        _governor_reset(cstate, vs)
        cstate[S_ALLOC_HAS_PREV] = 0.0
    cstate[S_HAVE_REF] = 0.0
    cstate[S_HAVE_BLOCK] = 0.0


@njit
def cascade_step(cstate, cparams, tick, vs, sp, out):
    """Cascade.step(tick, state, setpoint): ``vs`` (VS_*), ``sp`` (SP_*), results in ``out``."""
    time_s = float(tick) * cparams[P_ATT_PERIOD]
    updated = False
    block = float(int(tick) // int(cparams[P_DIVIDER]))
    if cstate[S_HAVE_REF] == 0.0 or cstate[S_HAVE_BLOCK] == 0.0 or block != cstate[S_BLOCK]:
        cstate[S_HAVE_BLOCK] = 1.0
        cstate[S_BLOCK] = block
        flown = out[O_SETPOINT:O_SETPOINT + N_SP]
        envelope = cparams[P_ENVELOPE] != 0.0
        if envelope:
            _governor_update(cstate, cparams, vs, sp, flown)
        else:
            for i in range(N_SP):
                flown[i] = sp[i]
        # PositionSMC.update(state, flown)
        e0 = vs[VS_POSITION] - flown[SP_POSITION]
        e1 = vs[VS_POSITION + 1] - flown[SP_POSITION + 1]
        e2 = vs[VS_POSITION + 2] - flown[SP_POSITION + 2]
        ve0 = vs[VS_VELOCITY] - flown[SP_VELOCITY]
        ve1 = vs[VS_VELOCITY + 1] - flown[SP_VELOCITY + 1]
        ve2 = vs[VS_VELOCITY + 2] - flown[SP_VELOCITY + 2]
        k1 = cparams[P_K1]
        s0 = ve0 + k1 * e0
        s1 = ve1 + k1 * e1
        s2 = ve2 + k1 * e2
        switching = cparams[P_RHO1] / (math.sqrt(s0 * s0 + s1 * s1 + s2 * s2) + cparams[P_EPS1])
        m = cparams[P_MASS]
        ad0 = flown[SP_ACCELERATION]
        ad1 = flown[SP_ACCELERATION + 1]
        ad2 = flown[SP_ACCELERATION + 2]
        k2 = cparams[P_K2]
        f0 = m * (-ad0 + k1 * ve0 + (k2 + switching) * s0)
        f1 = m * (-ad1 + k1 * ve1 + (k2 + switching) * s1)
        f2 = m * (cparams[P_GRAVITY] - ad2 + k1 * ve2 + (k2 + switching) * s2)
        po = S_POS_OUT
        cstate[po] = f0
        cstate[po + 1] = f1
        cstate[po + 2] = f2
        cstate[po + 3] = s0
        cstate[po + 4] = s1
        cstate[po + 5] = s2
        cstate[po + 6] = e0
        cstate[po + 7] = e1
        cstate[po + 8] = e2
        if envelope:
            f0, f1, f2 = _limit_force(cparams, f0, f1, f2)
        for i in range(N_SP):
            cstate[S_SETPOINT + i] = flown[i]
        yaw = flown[SP_YAW]
        thrust, qx, qy, qz, qw = _extract(cstate, S_EXTRACT_LAST, f0, f1, f2, yaw)
        if cparams[P_FF_REFERENCE] != 0.0:
            m = cparams[P_MASS]
            g0 = -m * ad0
            g1 = -m * ad1
            g2 = m * (cparams[P_GRAVITY] - ad2)
            _, rx, ry, rz, rw = _extract(cstate, S_REFX_LAST, g0, g1, g2, yaw)
            _rates_update(cstate, cparams, S_REF_RATES, time_s, rx, ry, rz, rw, thrust)
            src = S_REF_RATES
        else:
            _rates_update(cstate, cparams, S_RATES, time_s, qx, qy, qz, qw, thrust)
            src = S_RATES
        cstate[S_REF] = qx
        cstate[S_REF + 1] = qy
        cstate[S_REF + 2] = qz
        cstate[S_REF + 3] = qw
        for i in range(3):
            cstate[S_REF + 4 + i] = cstate[src + R_RATE + i]
            cstate[S_REF + 7 + i] = cstate[src + R_ACCEL + i]
        cstate[S_REF + 10] = thrust
        cstate[S_REF + 11] = time_s
        cstate[S_HAVE_REF] = 1.0
        updated = True
    else:
        for i in range(N_SP):
            out[O_SETPOINT + i] = cstate[S_SETPOINT + i]
    # propagate(reference, time_s)
    ref = S_REF
    ax = cstate[ref]
    ay = cstate[ref + 1]
    az = cstate[ref + 2]
    aw = cstate[ref + 3]
    w0 = cstate[ref + 4]
    w1 = cstate[ref + 5]
    w2 = cstate[ref + 6]
    dt = time_s - cstate[ref + 11]
    if dt == 0.0 or (w0 == 0.0 and w1 == 0.0 and w2 == 0.0):
        dx, dy, dz, dw = ax, ay, az, aw
    else:
        phi0 = dt * w0
        phi1 = dt * w1
        phi2 = dt * w2
        ex, ey, ez, ew = from_rotation_vector(phi0, phi1, phi2)
        dx, dy, dz, dw = _qmul(ax, ay, az, aw, ex, ey, ez, ew)
    # AttitudeSMC.update(attitude, rate, q_d, Ω_d, Ω̇_d)
    qx, qy, qz, qw = _qmul(-dx, -dy, -dz, dw, vs[VS_ATTITUDE], vs[VS_ATTITUDE + 1],
                           vs[VS_ATTITUDE + 2], vs[VS_ATTITUDE + 3])
    if not qw >= 0.0:
        qx, qy, qz, qw = -qx, -qy, -qz, -qw
    eta0, eta1, eta2, q_e = qx, qy, qz, qw
    om0 = vs[VS_RATE]
    om1 = vs[VS_RATE + 1]
    om2 = vs[VS_RATE + 2]
    j0 = cparams[P_INERTIA]
    j1 = cparams[P_INERTIA + 1]
    j2 = cparams[P_INERTIA + 2]
    l0 = cparams[P_LAMBDA]
    l1 = cparams[P_LAMBDA + 1]
    l2 = cparams[P_LAMBDA + 2]
    rd0, rd1, rd2 = _rotate(-qx, -qy, -qz, qw, w0, w1, w2)
    re0 = om0 - rd0
    re1 = om1 - rd1
    re2 = om2 - rd2
    ec0 = eta1 * re2 - eta2 * re1
    ec1 = eta2 * re0 - eta0 * re2
    ec2 = eta0 * re1 - eta1 * re0
    ed0 = 0.5 * (q_e * re0 + ec0)
    ed1 = 0.5 * (q_e * re1 + ec1)
    ed2 = 0.5 * (q_e * re2 + ec2)
    z0 = re0 + l0 * eta0
    z1 = re1 + l1 * eta1
    z2 = re2 + l2 * eta2
    kq = cparams[P_KQ]
    acc0 = cstate[ref + 7]
    acc1 = cstate[ref + 8]
    acc2 = cstate[ref + 9]
    if cparams[P_LAW] == 0.0:
        ff0, ff1, ff2 = _rotate(-qx, -qy, -qz, qw, acc0, acc1, acc2)
        kt0 = -kq * eta0
        kt1 = -kq * eta1
        kt2 = -kq * eta2
    else:
        ff0, ff1, ff2 = acc0, acc1, acc2
        kt0 = kq * j0 * eta0
        kt1 = kq * j1 * eta1
        kt2 = kq * j2 * eta2
    jo0 = j0 * om0
    jo1 = j1 * om1
    jo2 = j2 * om2
    gy0 = om1 * jo2 - om2 * jo1
    gy1 = om2 * jo0 - om0 * jo2
    gy2 = om0 * jo1 - om1 * jo0
    tr0 = re1 * rd2 - re2 * rd1
    tr1 = re2 * rd0 - re0 * rd2
    tr2 = re0 * rd1 - re1 * rd0
    sw = cparams[P_RHO2] / (math.sqrt(z0 * z0 + z1 * z1 + z2 * z2) + cparams[P_EPS2])
    ko0 = cparams[P_K_OMEGA]
    ko1 = cparams[P_K_OMEGA + 1]
    ko2 = cparams[P_K_OMEGA + 2]
    t0 = gy0 + j0 * (ff0 - tr0) - j0 * l0 * ed0 - (ko0 + sw) * z0 + kt0
    t1 = gy1 + j1 * (ff1 - tr1) - j1 * l1 * ed1 - (ko1 + sw) * z1 + kt1
    t2 = gy2 + j2 * (ff2 - tr2) - j2 * l2 * ed2 - (ko2 + sw) * z2 + kt2
    thrust = cstate[ref + 10]
    if cparams[P_ENVELOPE] == 0.0:
        for i in range(4):
            r = P_MIX + 4 * i
            out[O_ROTORS + i] = (cparams[r] * thrust + cparams[r + 1] * t0 + cparams[r + 2] * t1
                                 + cparams[r + 3] * t2)
        out[O_SATURATED] = 0.0
        out[O_GOVERNOR_MODE] = -1.0
    else:
        _allocate(cstate, cparams, thrust, t0, t1, t2, out)
        out[O_SATURATED] = cstate[S_ALLOC_SATURATED]
        out[O_GOVERNOR_MODE] = cstate[S_GOV_MODE]
    out[O_THRUST] = thrust
    out[O_TORQUE] = t0
    out[O_TORQUE + 1] = t1
    out[O_TORQUE + 2] = t2
    out[O_ERROR] = qx
    out[O_ERROR + 1] = qy
    out[O_ERROR + 2] = qz
    out[O_ERROR + 3] = qw
    out[O_DESIRED] = dx
    out[O_DESIRED + 1] = dy
    out[O_DESIRED + 2] = dz
    out[O_DESIRED + 3] = dw
    out[O_POSITION_UPDATED] = 1.0 if updated else 0.0
    for i in range(12):
        out[O_REF_ATTITUDE + i] = cstate[ref + i]
    for i in range(9):
        out[O_POS_FORCE + i] = cstate[S_POS_OUT + i]
    out[O_ATT_SLIDING] = z0
    out[O_ATT_SLIDING + 1] = z1
    out[O_ATT_SLIDING + 2] = z2
    out[O_ATT_RATE_ERROR] = re0
    out[O_ATT_RATE_ERROR + 1] = re1
    out[O_ATT_RATE_ERROR + 2] = re2


# --- the drop-in

def vehicle_state_array(state, vs: np.ndarray | None = None) -> np.ndarray:
    """A VehicleState as the float64[13] ``vs`` (VS_* layout)."""
    if vs is None:
        vs = np.empty(N_VS)
    vs[0:3] = state.position_m
    vs[3:6] = state.velocity_m_s
    vs[6:10] = state.attitude
    vs[10:13] = state.body_rate_rad_s
    return vs


def setpoint_array(setpoint, sp: np.ndarray | None = None) -> np.ndarray:
    """A PositionSetpoint as the float64[10] ``sp`` (SP_* layout)."""
    if sp is None:
        sp = np.empty(N_SP)
    sp[0:3] = setpoint.position_m
    sp[3:6] = setpoint.velocity_m_s
    sp[6:9] = setpoint.acceleration_m_s2
    sp[9] = setpoint.yaw_rad
    return sp


class _GovernorView:
    """What the reference's ``Cascade.governor`` tells (its mode), read from the kernel state."""

    def __init__(self, owner: "FastCascade") -> None:
        self._owner = owner

    @property
    def mode(self):
        return (GovernorMode.GOVERN, GovernorMode.BLEND,
                GovernorMode.LOCKED)[int(self._owner.cstate[S_GOV_MODE])]

    @property
    def locked(self) -> bool:
        return int(self._owner.cstate[S_GOV_MODE]) == LOCKED

    @property
    def limits(self):
        return self._owner.config.envelope

    @property
    def reference(self):
        s = self._owner.cstate
        return (tuple(s[S_GOV_P:S_GOV_P + 3].tolist()), tuple(s[S_GOV_V:S_GOV_V + 3].tolist()),
                tuple(s[S_GOV_A:S_GOV_A + 3].tolist()))


class FastCascade:
    """``Cascade`` on the compiled kernels: same constructor, ``step``, ``reset``, ``configure``
    and the same outputs, bit for bit. ValueError for a configuration ``supports`` refuses."""

    def __init__(self, config) -> None:
        reason = supports(config)
        if reason is not None:
            raise ValueError(reason)
        # the reference, built once: its checks (rates, gains, the envelope's allocator) refuse
        # what it refuses; its stages serve for their loop gains (sitl/campaign.py), never stepped
        reference = Cascade(config)
        self.cparams, self.cstate = cascade_arrays(config)
        self.config = config
        self.position_divider = reference.position_divider
        self.attitude_period_s = reference.attitude_period_s
        self.position, self.attitude = reference.position, reference.attitude
        self.governor = None if config.envelope is None else _GovernorView(self)
        self._vs = np.empty(N_VS)
        self._sp = np.empty(N_SP)
        self._out = np.zeros(N_OUT)
        # the first call compiles the kernels or loads their cached machine code (0.3 s and
        # more): here, on copies, so that a flight's first step does not stall on it
        vs = np.zeros(N_VS)
        vs[9] = 1.0  # the identity attitude (x, y, z, w), at rest at the origin
        scratch = self.cstate.copy()
        cascade_reset(scratch, self.cparams, vs)
        cascade_step(scratch, self.cparams, 0, vs, np.zeros(N_SP), np.zeros(N_OUT))
        self._reference = None
        self._position_out = None
        self._setpoint = None
        self._last_setpoint = None

    def configure(self, config) -> None:
        """As ``Cascade.configure``: new gains and limits from the next step, the state kept."""
        fixed = ("position_hz", "attitude_hz", "mass_kg", "gravity_m_s2", "inertia_kg_m2",
                 "arm_length_m", "yaw_moment_coeff_m", "rotor_thrust_max_N", "motor_lead_s")
        changed = [name for name in fixed if getattr(config, name) != getattr(self.config, name)]
        if (config.envelope is None) != (self.config.envelope is None):
            changed.append("envelope")
        if changed:
            raise ValueError(f"cannot change {', '.join(changed)} in flight")
        params = cascade_params(config)   # ValueError for a kind without a kernel
        self.position, self.attitude = make_stages(config)
        self.cparams = params
        self.config = config

    def reset(self, state) -> None:
        cascade_reset(self.cstate, self.cparams, vehicle_state_array(state, self._vs))
        self._reference = None
        self._position_out = None

    def step(self, tick: int, state, setpoint) -> CascadeOutput:
        """``Cascade.step``: the reference's ``CascadeOutput``, equal field by field."""
        return self.step_lean(tick, state, setpoint).full()

    def step_lean(self, tick: int, state, setpoint) -> "FastCascadeOutput":
        """``step``'s output with its per-step tuples and objects built only when read (a
        ``FastCascadeOutput``: the same attributes, the same values): the autopilot's path at
        every tick, where most steps read only the rotor commands and u1."""
        out = self._out
        vs = self._vs
        try:   # tuples (VehicleState's): one concatenation, one copy
            vs[:] = (state.position_m + state.velocity_m_s + state.attitude
                     + state.body_rate_rad_s)
        except ValueError:   # arrays (added, not concatenated: the wrong size) or a mix
            vehicle_state_array(state, vs)
        if setpoint is not self._last_setpoint:   # a position setpoint is held for its period
            try:   # tuples (PositionSetpoint's): one concatenation, one copy
                self._sp[:] = (setpoint.position_m + setpoint.velocity_m_s
                               + setpoint.acceleration_m_s2 + (setpoint.yaw_rad,))
            except (TypeError, ValueError):   # arrays or lists among them
                setpoint_array(setpoint, self._sp)
            self._last_setpoint = setpoint
        cascade_step(self.cstate, self.cparams, tick, vs, self._sp, out)
        o = out.tolist()
        updated = o[O_POSITION_UPDATED] != 0.0
        if updated or self._reference is None:
            self._reference = AttitudeReference(
                attitude=tuple(o[O_REF_ATTITUDE:O_REF_ATTITUDE + 4]),
                body_rate_rad_s=tuple(o[O_REF_RATE:O_REF_RATE + 3]),
                body_accel_rad_s2=tuple(o[O_REF_ACCEL:O_REF_ACCEL + 3]),
                thrust_N=o[O_REF_THRUST], time_s=o[O_REF_TIME])
            self._position_out = PositionSMCOutput(
                force_N=tuple(o[O_POS_FORCE:O_POS_FORCE + 3]),
                sliding_m_s=tuple(o[O_POS_SLIDING:O_POS_SLIDING + 3]),
                error_m=tuple(o[O_POS_ERROR:O_POS_ERROR + 3]))
            if updated:
                if self.governor is None or o[O_GOVERNOR_MODE] == LOCKED:
                    self._setpoint = setpoint   # the reference flies the target object itself
                else:
                    self._setpoint = PositionSetpoint(
                        position_m=tuple(o[O_SETPOINT:O_SETPOINT + 3]),
                        velocity_m_s=tuple(o[O_SETPOINT + 3:O_SETPOINT + 6]),
                        acceleration_m_s2=tuple(o[O_SETPOINT + 6:O_SETPOINT + 9]),
                        yaw_rad=o[O_SETPOINT + 9])
        return FastCascadeOutput(o, self._reference, self._position_out, updated,
                                 self._setpoint)


class FastCascadeOutput:
    """``CascadeOutput``'s attributes over one step's out row (``o``, the kernel's ``out`` as a
    list): ``thrust_N``, ``reference``, ``position``, ``position_updated`` and ``setpoint`` as
    stored; ``rotor_thrust_N``, ``torque_Nm``, ``desired_attitude``, ``attitude`` (an
    ``AttitudeSMCOutput``, built once) and ``saturated`` from ``o`` when read. ``full()`` is
    the ``CascadeOutput`` (``FastCascade.step``'s)."""

    __slots__ = ("_o", "thrust_N", "reference", "position", "position_updated", "setpoint",
                 "_attitude")

    def __init__(self, o: list, reference, position, updated: bool, setpoint) -> None:
        self._o = o
        self.thrust_N = o[O_THRUST]
        self.reference = reference
        self.position = position
        self.position_updated = updated
        self.setpoint = setpoint
        self._attitude = None

    @property
    def rotor_thrust_N(self) -> tuple:
        return tuple(self._o[O_ROTORS:O_ROTORS + 4])

    @property
    def torque_Nm(self) -> tuple:
        o = self._o
        return (o[O_TORQUE], o[O_TORQUE + 1], o[O_TORQUE + 2])

    @property
    def desired_attitude(self) -> tuple:
        return tuple(self._o[O_DESIRED:O_DESIRED + 4])

    @property
    def attitude_error(self) -> tuple:
        """``attitude.error`` without building ``attitude``."""
        return tuple(self._o[O_ERROR:O_ERROR + 4])

    @property
    def saturated(self) -> bool:
        return self._o[O_SATURATED] != 0.0

    @property
    def attitude(self) -> AttitudeSMCOutput:
        if self._attitude is None:
            o = self._o
            self._attitude = AttitudeSMCOutput(
                torque_Nm=self.torque_Nm,
                sliding_rad_s=tuple(o[O_ATT_SLIDING:O_ATT_SLIDING + 3]),
                error=tuple(o[O_ERROR:O_ERROR + 4]),
                rate_error_rad_s=tuple(o[O_ATT_RATE_ERROR:O_ATT_RATE_ERROR + 3]))
        return self._attitude

    def full(self) -> CascadeOutput:
        att = self.attitude
        return CascadeOutput(rotor_thrust_N=self.rotor_thrust_N, thrust_N=self.thrust_N,
                             torque_Nm=att.torque_Nm, reference=self.reference,
                             desired_attitude=self.desired_attitude, position=self.position,
                             attitude=att, position_updated=self.position_updated,
                             setpoint=self.setpoint, saturated=self.saturated)
