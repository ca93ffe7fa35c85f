"""The scenario trajectories (``autopilot.trajectory``) as compiled kernels, bit for bit.

A trajectory becomes a float64 parameter vector (``trajectory_params``) and ``setpoint(params,
time_s, sp)`` writes its setpoint into ``sp`` (float64, (10,)): position (3) NED m, velocity (3)
m/s, acceleration (3) m/s², yaw rad, the same floats as ``Trajectory.setpoint(time_s)`` (the
same operations in the same order; tests/test_fast_path.py compares them). Kinds: ``Hover`` and
``Lissajous`` (what a scenario's ``[trajectory]`` table builds); ``supports`` names the reason
for any other.
"""

from __future__ import annotations

import math

import numpy as np

from autopilot.jit import njit
from autopilot.trajectory import Hover, Lissajous

K_HOVER = 0.0
K_LISSAJOUS = 1.0

T_KIND = 0
T_AMPLITUDE = 1   # (2,) a_x, a_y (m)
T_RATE = 3        # (2,) ω_x, ω_y (rad/s)
T_PHASE = 5       # (2,) φ_x, φ_y (rad)
T_Z_RATE = 7      # v_z (m/s, NED)
T_ORIGIN = 8      # (3,) NED m (the hover point for Hover)
T_YAW = 11        # ψ_d (rad)
N_PARAMS = 12

SP_POSITION = 0
SP_VELOCITY = 3
SP_ACCELERATION = 6
SP_YAW = 9
N_SETPOINT = 10


def supports(trajectory) -> str | None:
    """None when ``trajectory`` has a kernel, else why not."""
    if type(trajectory) in (Hover, Lissajous):
        return None
    return (f"the compiled path flies Hover and Lissajous trajectories, not "
            f"{type(trajectory).__name__}")


def trajectory_params(trajectory) -> np.ndarray:
    """The parameter vector of a Hover or Lissajous (ValueError for another kind)."""
    reason = supports(trajectory)
    if reason is not None:
        raise ValueError(reason)
    p = np.zeros(N_PARAMS)
    if isinstance(trajectory, Hover):
        p[T_KIND] = K_HOVER
        p[T_ORIGIN:T_ORIGIN + 3] = trajectory.position_m
    else:
        p[T_KIND] = K_LISSAJOUS
        p[T_AMPLITUDE:T_AMPLITUDE + 2] = trajectory.amplitude_m
        p[T_RATE:T_RATE + 2] = trajectory.angular_rate_rad_s
        p[T_PHASE:T_PHASE + 2] = trajectory.phase_rad
        p[T_Z_RATE] = trajectory.z_rate_m_s
        p[T_ORIGIN:T_ORIGIN + 3] = trajectory.origin_m
    p[T_YAW] = trajectory.yaw_rad
    return p


@njit
def setpoint(params, time_s, sp):
    """Write the setpoint at ``time_s`` (s) into ``sp`` ((10,), layout above)."""
    if params[T_KIND] == K_HOVER:
        sp[0] = params[T_ORIGIN]
        sp[1] = params[T_ORIGIN + 1]
        sp[2] = params[T_ORIGIN + 2]
        for i in range(3, 9):
            sp[i] = 0.0
        sp[SP_YAW] = params[T_YAW]
        return
    ax = params[T_AMPLITUDE]
    ay = params[T_AMPLITUDE + 1]
    wx = params[T_RATE]
    wy = params[T_RATE + 1]
    px = params[T_PHASE]
    py = params[T_PHASE + 1]
    sx = math.sin(wx * time_s + px)
    cx = math.cos(wx * time_s + px)
    sy = math.sin(wy * time_s + py)
    cy = math.cos(wy * time_s + py)
    vz = params[T_Z_RATE]
    sp[0] = params[T_ORIGIN] + ax * sx
    sp[1] = params[T_ORIGIN + 1] + ay * sy
    sp[2] = params[T_ORIGIN + 2] + vz * time_s
    sp[3] = ax * wx * cx
    sp[4] = ay * wy * cy
    sp[5] = vz
    sp[6] = -ax * wx * wx * sx
    sp[7] = -ay * wy * wy * sy
    sp[8] = 0.0
    sp[SP_YAW] = params[T_YAW]
