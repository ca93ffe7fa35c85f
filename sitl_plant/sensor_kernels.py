"""The IMU's sample as a compiled kernel (issue 17): ``sitl_plant.sensors.Imu.sample``'s floats,
bit for bit, without the Python tuples of its quaternion calls.

``imu_sample`` is ``Imu.sample`` copied operation by operation: the delta angle
Δθ = Log(q0⁻¹ ⊗ q1) through ``autopilot.quaternion``'s ``conjugate``, ``multiply``,
``positive_scalar`` and ``to_rotation_vector``; q_mid = q0 ⊗ Exp(Δθ/2) through
``from_rotation_vector`` and ``multiply``; the accelerometer's R(q_mid)ᵀ((v1 − v0)/dt − g e3)
through ``rotate_inverse`` (the multiply, exp and rotation: ``autopilot.quaternion_kernels``);
then the two bias walks and the white noises from the sample's 12 normals, in the reference's
draw order. Each formula is written out in the reference's order, and
``njit`` compiles without fastmath (no fused multiply-add, the process's libm for sqrt, atan2,
sin, cos: ``autopilot.jit``). ``tests/test_sensors.py`` holds it to the reference over random
and edge-case states, ``tests/test_fast_path.py`` over whole flights on sensors.
"""

from __future__ import annotations

import math

from autopilot.jit import njit
from autopilot.quaternion_kernels import from_rotation_vector, qmul, rotate

IMU_OUT = 12
"""Length of ``imu_sample``'s ``out``: gyro (0:3, FRD rad/s), specific force (3:6, FRD m/s²),
then the walked biases, gyro (6:9) and accelerometer (9:12)."""


IMU_MODEL = 8
"""Length of ``imu_sample``'s ``model``: dt (s), gravity (m/s²), the gyro walk's decay and σ
(pg, sg), the accelerometer walk's (pa, sa), the white σ of gyro and accelerometer (wg, wa):
the IMU's constants, one array (the call passes 24 arguments, not 31)."""


@njit
def imu_sample(q0x, q0y, q0z, q0w, q1x, q1y, q1z, q1w, v0n, v0e, v0d, v1n, v1e, v1d,
               bg0, bg1, bg2, ba0, ba1, ba2, model, normals, i, out):
    """One IMU sample over (t0, t1]: attitudes q0, q1 (x y z w, body FRD -> NED), NED
    velocities v0, v1 (m/s) at both ends, the biases before the sample (gyro bg rad/s,
    accelerometer ba m/s²), the IMU's ``model`` (``IMU_MODEL``) and the sample's normals
    ``normals[i:i + 12]``; writes ``out`` (``IMU_OUT``)."""
    dt = model[0]
    gravity = model[1]
    pg = model[2]
    sg = model[3]
    pa = model[4]
    sa = model[5]
    wg = model[6]
    wa = model[7]
    # quat.multiply(quat.conjugate(q0), q1)
    rx, ry, rz, rw = qmul(-q0x, -q0y, -q0z, q0w, q1x, q1y, q1z, q1w)
    # quat.to_rotation_vector: positive_scalar, then the log
    if not rw >= 0.0:
        rx, ry, rz, rw = -rx, -ry, -rz, -rw
    s = math.sqrt(rx * rx + ry * ry + rz * rz)
    if s < 1e-12:
        d0, d1, d2 = 2.0 * rx, 2.0 * ry, 2.0 * rz
    else:
        k = 2.0 * math.atan2(s, rw) / s
        d0, d1, d2 = k * rx, k * ry, k * rz
    # q_mid = quat.multiply(q0, quat.from_rotation_vector(0.5 Δθ))
    hx, hy, hz, hw = from_rotation_vector(0.5 * d0, 0.5 * d1, 0.5 * d2)
    mx, my, mz, mw = qmul(q0x, q0y, q0z, q0w, hx, hy, hz, hw)
    e0 = (v1n - v0n) / dt
    e1 = (v1e - v0e) / dt
    e2 = (v1d - v0d) / dt - gravity
    # quat.rotate_inverse(q_mid, e)
    c0, c1, c2 = rotate(-mx, -my, -mz, mw, e0, e1, e2)
    # the bias walks, then the white noises (draws 0:3, 3:6, 6:9, 9:12)
    g0 = pg * bg0 + sg * normals[i]
    g1 = pg * bg1 + sg * normals[i + 1]
    g2 = pg * bg2 + sg * normals[i + 2]
    b0 = pa * ba0 + sa * normals[i + 3]
    b1 = pa * ba1 + sa * normals[i + 4]
    b2 = pa * ba2 + sa * normals[i + 5]
    out[0] = d0 / dt + g0 + wg * normals[i + 6]
    out[1] = d1 / dt + g1 + wg * normals[i + 7]
    out[2] = d2 / dt + g2 + wg * normals[i + 8]
    out[3] = c0 + b0 + wa * normals[i + 9]
    out[4] = c1 + b1 + wa * normals[i + 10]
    out[5] = c2 + b2 + wa * normals[i + 11]
    out[6] = g0
    out[7] = g1
    out[8] = g2
    out[9] = b0
    out[10] = b1
    out[11] = b2
    return 0
