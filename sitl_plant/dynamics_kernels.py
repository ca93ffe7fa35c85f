"""The plant's physics step as a compiled kernel, bit for bit ``sitl_plant.dynamics.Plant.step``.

The fast path of issue 17 (``autopilot.jit``): ``plant_step`` is ``Plant.step`` written as a
function of a float64 state array and a float64 parameter array, the same operations in the same
order (the unrolled RK4 with ``_rates`` inlined, the actuator model, the disturbance at each
stage's time, touchdown, tip-over, resting and lift-off), so that it gives the reference's floats
to the last bit. The reference stays ``sitl_plant.dynamics``; this module reads a reference
``Plant`` (``plant_arrays``) and steps the same vehicle. Without numba the kernel runs as plain
Python with the same numbers (slowly).

What it covers (``supports``): the actuator models ``ideal`` and ``quad_x`` (per-rotor limits,
the exact first-order lag; ``sitl_plant.actuators``) and the disturbances ``none``, ``seed``,
``sinusoids`` and ``impulse`` (alone or with ``plus`` one of the other three;
``sitl_plant.disturbances``). A ``python`` plug-in (user code) is refused, as is a nested impulse.
The ground (any ``ground_z_m``, ``inf`` included) and every tip-over angle are covered.

Interface (the in-process fast runner and ``FastPlant`` call these)::

    params, state = plant_arrays(plant)       # from a reference Plant after its reset
    touched = plant_step(state, params, c0, c1, c2, c3)   # one physics step, in place; 1 on a
                                                          # touchdown this step, else 0
    n = plant_run(state, params, commands, steps_per_command)  # a compiled loop: (N, 4)
                                                          # commands, each held for the steps
    plant = make_plant(scenario, fast=True)   # FastPlant: the reference Plant's drop-in
    plant.advance(rotors, substeps)           # the steps of one attitude period, no PlantState
                                              # between them (sitl-plant --fast)

``plant_step`` is itself compiled, so a compiled flight loop calls it directly. The reference
records every contact (``Plant.contacts``); the state holds the count and the latest one, so a
loop that wants them all reads S_CONTACT_* after each step that returns 1 (``FastPlant`` does).

State (float64[STATE_SIZE]; frames as ``PlantState``: NED position and velocity, attitude
body FRD -> NED scalar last, body rate FRD):

=====================  ===  ============================================================
S_POS                  3    position_m, NED
S_VEL                  3    velocity_m_s, NED
S_ATT                  4    attitude (x, y, z, w)
S_RATE                 3    body_rate_rad_s, FRD
S_ON_GROUND            1    1.0 resting on the ground plane, else 0.0
S_TICK                 1    the integer tick, as a float (time_s = tick * dt)
S_THRUST               1    the last step's u1 (N): ``Plant.last_thrust_N``
S_TORQUE               3    the last step's τ (N m, FRD): ``Plant.last_torque_Nm``
S_SPECIFIC             3    specific_force_m_s2, FRD
S_ROTORS               4    the actuator model's rotor thrusts (N, PX4 order)
S_TIPPED               1    1.0 lies toppled (``Plant.tipped``)
S_CONTACTS             1    how many touchdowns so far (``len(Plant.contacts)``)
S_HAS_CONTACT          1    1.0 once the state carries a contact (``PlantState.contact``)
S_CONTACT_TIME         1    the latest contact's time_s
S_CONTACT_SPEED        1    its speed_m_s (NED z velocity at contact)
S_CONTACT_TILT         1    its tilt_deg
S_CONTACT_TIPPED       1    its tipped (0/1)
S_WRENCH_T             1    the time of the cached disturbance (NaN: none cached)
S_WRENCH               6    the cached disturbance at S_WRENCH_T: force (3) NED, torque (3) FRD
=====================  ===  ============================================================

The cache is the reference's (``Plant._wrench``): a disturbance of time alone evaluated once per
distinct time. Every supported kind is a function of time alone, so cached or recomputed the
floats are the same.

Parameters (float64[P_DIST + disturbance block]): P_DT (s), P_MASS (kg), P_GRAVITY (m/s²),
P_INERTIA (3, kg m², the diagonal), P_GROUND_Z (NED m; inf for free space), P_COS_TIP (cos of the
tip-over angle), P_ACTUATOR (ACT_IDEAL | ACT_QUAD_X), P_THRUST_MIN / P_THRUST_MAX (N), P_ALPHA
(the lag's 1 − exp(−dt/τ), 1 with no lag), P_ALLOC (16, the allocation matrix row by row:
rotor thrusts -> (u1, τx, τy, τz)), and from P_DIST the disturbance, a block that starts with
its kind:

- DIST_NONE: nothing more.
- DIST_SEED: [kind, scale].
- DIST_SINUSOIDS: [kind, scale, then per axis (force x y z NED, torque x y z FRD): offset, n,
  n × (amplitude, angular_rate_rad_s, phase_rad)].
- DIST_IMPULSE: [kind, start_s, end_s, force (3), torque (3) (both already scaled), then the
  block of ``plus``: DIST_ABSENT (no plus) or one of the three above].
"""

from __future__ import annotations

import math
import sys

import numpy as np

from autopilot.jit import AVAILABLE, MISSING_REASON, njit, py_hypot
from autopilot.quaternion_kernels import from_rotation_vector
from sitl_plant import disturbances as _dist
from sitl_plant.actuators import IdealActuators, QuadXActuators
from sitl_plant.dynamics import Contact, Plant, PlantState

# --- state indices ---------------------------------------------------------------------------
S_POS = 0
S_VEL = 3
S_ATT = 6
S_RATE = 10
S_ON_GROUND = 13
S_TICK = 14
S_THRUST = 15
S_TORQUE = 16
S_SPECIFIC = 19
S_ROTORS = 22
S_TIPPED = 26
S_CONTACTS = 27
S_HAS_CONTACT = 28
S_CONTACT_TIME = 29
S_CONTACT_SPEED = 30
S_CONTACT_TILT = 31
S_CONTACT_TIPPED = 32
S_WRENCH_T = 33
S_WRENCH = 34
STATE_SIZE = 40

# --- parameter indices -----------------------------------------------------------------------
P_DT = 0
P_MASS = 1
P_GRAVITY = 2
P_INERTIA = 3
P_GROUND_Z = 6
P_COS_TIP = 7
P_ACTUATOR = 8
P_THRUST_MIN = 9
P_THRUST_MAX = 10
P_ALPHA = 11
P_ALLOC = 12
P_DIST = 28

ACT_IDEAL = 0
ACT_QUAD_X = 1

DIST_ABSENT = -1  # an impulse's plus when it has none
DIST_NONE = 0
DIST_SEED = 1
DIST_SINUSOIDS = 2
DIST_IMPULSE = 3

_ACTUATORS = {IdealActuators: ACT_IDEAL, QuadXActuators: ACT_QUAD_X}


# --- which plants ------------------------------------------------------------------------------

def _disturbance_reason(dist, nested: bool = False) -> str | None:
    kind = type(dist)
    if kind is _dist.Sinusoids and sys.version_info >= (3, 12) and any(
            len(axis) > 1 for axis in dist.force_terms + dist.torque_terms):
        # CPython 3.12's sum() of floats is compensated (Neumaier); the kernel adds as 3.11
        return "the fast plant sums sinusoid terms as CPython 3.11 does, not as this Python"
    if kind in (_dist.NoDisturbance, _dist.SeedDisturbance, _dist.Sinusoids):
        return None
    if kind is _dist.Impulse:
        if nested:
            return "the fast plant does not take an impulse inside an impulse's plus"
        return None if dist.plus is None else _disturbance_reason(dist.plus, True)
    if kind is _dist.PythonDisturbance:
        return "the fast plant cannot run a python disturbance plug-in (user code)"
    return f"the fast plant does not know the disturbance {kind.__name__}"


def _plant_reason(plant: Plant) -> str | None:
    if type(plant.actuators) not in _ACTUATORS:
        return (f"the fast plant does not know the actuator model "
                f"{getattr(plant.actuators, 'name', type(plant.actuators).__name__)!r}")
    jx, jy, jz = plant.vehicle.inertia_kg_m2
    if jx == 0.0 or jy == 0.0 or jz == 0.0 or plant.vehicle.mass_kg == 0.0:
        return "the fast plant needs a non-zero mass and inertia"
    return _disturbance_reason(plant.disturbance)


def supports(scenario) -> str | None:
    """None when the kernel flies this scenario's plant (actuator model, disturbance, ground),
    else a one-line reason."""
    from sitl_plant.actuators import ACTUATOR_MODELS
    if scenario.actuator not in ACTUATOR_MODELS or \
            ACTUATOR_MODELS[scenario.actuator] not in _ACTUATORS:
        return f"the fast plant does not know the actuator model {scenario.actuator!r}"
    try:
        dist = scenario.disturbance()
    except Exception as exc:  # noqa: BLE001 - a plug-in that does not load: say why
        return f"the scenario's disturbance does not load: {exc}"
    return _disturbance_reason(dist)


# --- arrays from a reference plant ---------------------------------------------------------

def _disturbance_block(dist) -> list[float]:
    kind = type(dist)
    if dist is None:
        return [float(DIST_ABSENT)]
    if kind is _dist.NoDisturbance:
        return [float(DIST_NONE)]
    if kind is _dist.SeedDisturbance:
        return [float(DIST_SEED), float(dist.scale)]
    if kind is _dist.Sinusoids:
        block = [float(DIST_SINUSOIDS), float(dist.scale)]
        axes = [(dist.force_terms[i], dist.force_offset_N[i]) for i in range(3)]
        axes += [(dist.torque_terms[i], dist.torque_offset_Nm[i]) for i in range(3)]
        for terms, offset in axes:
            block += [float(offset), float(len(terms))]
            for c in terms:
                block += [float(c.amplitude), float(c.angular_rate_rad_s), float(c.phase_rad)]
        return block
    if kind is _dist.Impulse:
        return ([float(DIST_IMPULSE), float(dist.start_s), float(dist.end_s)]
                + [float(v) for v in dist.force_N] + [float(v) for v in dist.torque_Nm]
                + _disturbance_block(dist.plus))
    raise ValueError(_disturbance_reason(dist) or f"unsupported disturbance {kind.__name__}")


def plant_arrays(plant: Plant) -> tuple[np.ndarray, np.ndarray]:
    """(params, state) of a reference ``Plant`` (built by ``sitl_plant.plant.make_plant`` and
    reset, or anywhere in its flight): the kernel continues from where the plant stands.
    ValueError with the reason when the kernel cannot fly it."""
    reason = _plant_reason(plant)
    if reason is not None:
        raise ValueError(reason)
    veh = plant.vehicle
    act = plant.actuators
    kind = _ACTUATORS[type(act)]
    if kind == ACT_QUAD_X:
        lo, hi, tc = act.thrust_min_N, act.thrust_max_N, act.time_constant_s
        dt = plant.dt_s
        alpha = 1.0 if tc == 0.0 else 1.0 - math.exp(-dt / tc)  # QuadXActuators.step's
    else:
        lo, hi, alpha = -math.inf, math.inf, 1.0
    head = [plant.dt_s, veh.mass_kg, veh.gravity_m_s2, *veh.inertia_kg_m2, plant.ground_z_m,
            plant._cos_tip, float(kind), lo, hi, alpha]
    for row in act._rows:
        head += list(row)
    assert len(head) == P_DIST
    params = np.asarray(head + _disturbance_block(plant.disturbance), dtype=np.float64)
    state = np.zeros(STATE_SIZE, dtype=np.float64)
    st = plant.state
    state[S_POS:S_POS + 3] = st.position_m
    state[S_VEL:S_VEL + 3] = st.velocity_m_s
    state[S_ATT:S_ATT + 4] = st.attitude
    state[S_RATE:S_RATE + 3] = st.body_rate_rad_s
    state[S_ON_GROUND] = 1.0 if st.on_ground else 0.0
    state[S_TICK] = float(plant.tick)
    state[S_THRUST] = plant.last_thrust_N
    state[S_TORQUE:S_TORQUE + 3] = plant.last_torque_Nm
    state[S_SPECIFIC:S_SPECIFIC + 3] = st.specific_force_m_s2
    state[S_ROTORS:S_ROTORS + 4] = act.rotor_thrust_N
    state[S_TIPPED] = 1.0 if plant.tipped else 0.0
    state[S_CONTACTS] = float(len(plant.contacts))
    if st.contact is not None:
        c = st.contact
        state[S_HAS_CONTACT] = 1.0
        state[S_CONTACT_TIME] = c.time_s
        state[S_CONTACT_SPEED] = c.speed_m_s
        state[S_CONTACT_TILT] = c.tilt_deg
        state[S_CONTACT_TIPPED] = 1.0 if c.tipped else 0.0
    state[S_WRENCH_T] = math.nan  # nothing cached: the first step computes it
    return params, state


# --- the kernels ---------------------------------------------------------------------------

@njit
def _basic_wrench(params, o, t):
    """The wrench of the disturbance block at params[o] (none, seed or sinusoids) at time t:
    (fx, fy, fz, tx, ty, tz), force NED N, torque FRD N m. An absent block is zero."""
    kind = int(params[o])
    if kind == DIST_SEED:
        # SeedDisturbance.wrench
        s1 = math.sin(0.1 * math.pi * t)
        c1 = math.cos(0.1 * math.pi * t)
        s2 = math.sin(0.2 * math.pi * t)
        k = params[o + 1]
        return (k * 0.1 * s1, k * 0.2 * s1, k * 0.3 * s2,
                k * 0.1 * s1, k * 0.2 * c1, k * 0.3 * s2)
    if kind == DIST_SINUSOIDS:
        # Sinusoids.wrench: per axis k * (offset + sum(a sin(w t + phi))); CPython 3.11's sum
        # of floats adds left to right from 0 (an int: 0 + x is x, and 0 + -0.0 is 0.0)
        k = params[o + 1]
        i = o + 2
        v0 = v1 = v2 = v3 = v4 = v5 = 0.0
        for axis in range(6):
            offset = params[i]
            n = int(params[i + 1])
            i += 2
            acc = 0.0
            for _ in range(n):
                acc += params[i] * math.sin(params[i + 1] * t + params[i + 2])
                i += 3
            v = k * (offset + acc)
            if axis == 0:
                v0 = v
            elif axis == 1:
                v1 = v
            elif axis == 2:
                v2 = v
            elif axis == 3:
                v3 = v
            elif axis == 4:
                v4 = v
            else:
                v5 = v
        return (v0, v1, v2, v3, v4, v5)
    return (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # DIST_NONE (autopilot.vec.ZERO), DIST_ABSENT


@njit
def _wrench(params, t):
    """The scenario's disturbance at time t (s): (fx, fy, fz, tx, ty, tz)."""
    o = P_DIST
    if int(params[o]) != DIST_IMPULSE:
        return _basic_wrench(params, o, t)
    # Impulse.wrench
    on = params[o + 1] <= t < params[o + 2]
    if int(params[o + 9]) == DIST_ABSENT:
        if on:
            return (params[o + 3], params[o + 4], params[o + 5],
                    params[o + 6], params[o + 7], params[o + 8])
        return (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    f0, f1, f2, t0, t1, t2 = _basic_wrench(params, o + 9, t)
    if not on:
        return (f0, f1, f2, t0, t1, t2)
    return (f0 + params[o + 3], f1 + params[o + 4], f2 + params[o + 5],
            t0 + params[o + 6], t1 + params[o + 7], t2 + params[o + 8])


@njit
def _cached_wrench(state, params, t):
    """``Plant._wrench``: the cached disturbance when it holds t, else computed."""
    if t == state[S_WRENCH_T]:
        return (state[S_WRENCH], state[S_WRENCH + 1], state[S_WRENCH + 2],
                state[S_WRENCH + 3], state[S_WRENCH + 4], state[S_WRENCH + 5])
    return _wrench(params, t)


@njit
def _rates(vx, vy, vz, x, y, z, w, p, q, r, u1, tau0, tau1, tau2, f0, f1, f2, t0, t1, t2,
           m, g, jx, jy, jz):
    """``sitl_plant.dynamics._rates``: d/dt of (p, v, Q, Ω), the flat 13-tuple."""
    a = u1 / m
    bz0 = 2.0 * (x * z + w * y)
    bz1 = 2.0 * (y * z - w * x)
    bz2 = w * w - x * x - y * y + z * z
    ax = -a * bz0 + f0 / m
    ay = -a * bz1 + f1 / m
    az = g - a * bz2 + f2 / m
    dx = 0.5 * (w * p + y * r - z * q)
    dy = 0.5 * (w * q + z * p - x * r)
    dz = 0.5 * (w * r + x * q - y * p)
    dw = -0.5 * (x * p + y * q + z * r)
    hx, hy, hz = jx * p, jy * q, jz * r
    dp = (tau0 - (q * hz - r * hy) + t0) / jx
    dq = (tau1 - (r * hx - p * hz) + t1) / jy
    dr = (tau2 - (p * hy - q * hx) + t2) / jz
    return (vx, vy, vz, ax, ay, az, dx, dy, dz, dw, dp, dq, dr)


@njit
def _clamp(lo, hi, c):
    """min(hi, max(lo, c)) as CPython's min and max compute it (the first of equals wins)."""
    v = c if c > lo else lo
    return v if v < hi else hi


@njit
def _normalize(x, y, z, w):
    """``autopilot.quaternion.normalize``."""
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not n > 0.0 or not math.isfinite(n):
        raise ValueError("cannot normalise quaternion")
    return (x / n, y / n, z / n, w / n)


@njit
def _cos_tilt(x, y, z, w):
    """``sitl_plant.dynamics._cos_tilt``."""
    return w * w - x * x - y * y + z * z


@njit
def _unit_clip(c):
    """max(-1.0, min(1.0, c)) as CPython computes it."""
    v = c if c < 1.0 else 1.0
    return v if v > -1.0 else -1.0


@njit
def _resting_attitude(x, y, z, w):
    """``sitl_plant.dynamics._resting_attitude``."""
    bz0 = 2.0 * (x * z + w * y)
    bz1 = 2.0 * (y * z - w * x)
    bz2 = w * w - x * x - y * y + z * z
    tilt = math.acos(_unit_clip(bz2))
    rest = math.pi / 2 if tilt < 0.75 * math.pi else math.pi
    a0 = -bz1
    a1 = bz0
    norm = py_hypot(a0, a1)
    if norm < 1e-12:
        return (x, y, z, w)
    turn = rest - tilt
    k = turn / norm
    # quat.from_rotation_vector((a0 * k, a1 * k, 0.0))
    phi0 = a0 * k
    phi1 = a1 * k
    phi2 = 0.0
    ax, ay, az, aw = from_rotation_vector(phi0, phi1, phi2)
    # quat.multiply(a, (x, y, z, w))
    bx, by, bz, bw = x, y, z, w
    return _normalize(aw * bx + ax * bw + ay * bz - az * by,
                      aw * by - ax * bz + ay * bw + az * bx,
                      aw * bz + ax * by - ay * bx + az * bw,
                      aw * bw - ax * bx - ay * by - az * bz)


@njit
def plant_step(state, params, c0, c1, c2, c3):
    """One physics step of ``Plant.step`` in place on ``state`` with the rotor commands
    c0..c3 (N, PX4's order) held over it. Returns 1 when the vehicle touched down in this
    step (a new contact: S_CONTACTS counts it, S_CONTACT_* describe it), else 0."""
    dt = params[P_DT]
    # --- the actuator model (IdealActuators / QuadXActuators.step, then _Allocation.wrench)
    if int(params[P_ACTUATOR]) == ACT_QUAD_X:
        lo, hi, al = params[P_THRUST_MIN], params[P_THRUST_MAX], params[P_ALPHA]
        f0, f1, f2, f3 = state[S_ROTORS], state[S_ROTORS + 1], state[S_ROTORS + 2], \
            state[S_ROTORS + 3]
        f0 = f0 + al * (_clamp(lo, hi, c0) - f0)
        f1 = f1 + al * (_clamp(lo, hi, c1) - f1)
        f2 = f2 + al * (_clamp(lo, hi, c2) - f2)
        f3 = f3 + al * (_clamp(lo, hi, c3) - f3)
    else:
        f0, f1, f2, f3 = c0, c1, c2, c3
    state[S_ROTORS] = f0
    state[S_ROTORS + 1] = f1
    state[S_ROTORS + 2] = f2
    state[S_ROTORS + 3] = f3
    o = P_ALLOC
    u1 = params[o] * f0 + params[o + 1] * f1 + params[o + 2] * f2 + params[o + 3] * f3
    tau0 = params[o + 4] * f0 + params[o + 5] * f1 + params[o + 6] * f2 + params[o + 7] * f3
    tau1 = params[o + 8] * f0 + params[o + 9] * f1 + params[o + 10] * f2 + params[o + 11] * f3
    tau2 = params[o + 12] * f0 + params[o + 13] * f1 + params[o + 14] * f2 + params[o + 15] * f3
    state[S_THRUST] = u1
    state[S_TORQUE] = tau0
    state[S_TORQUE + 1] = tau1
    state[S_TORQUE + 2] = tau2
    tick = state[S_TICK]
    t0 = tick * dt
    tick = tick + 1.0
    state[S_TICK] = tick
    t1 = tick * dt
    m = params[P_MASS]
    g = params[P_GRAVITY]
    sz = -u1 / m
    x, y, z, w = state[S_ATT], state[S_ATT + 1], state[S_ATT + 2], state[S_ATT + 3]
    on_ground_before = state[S_ON_GROUND] != 0.0
    if on_ground_before:
        resting = state[S_TIPPED] != 0.0
        if not resting:
            # Plant._free_acceleration_down
            wf2 = _cached_wrench(state, params, t0)[2]
            resting = g - u1 / m * (w * w - x * x - y * y + z * z) + wf2 / m >= 0.0
        if resting:
            for i in range(3):
                state[S_VEL + i] = 0.0
                state[S_RATE + i] = 0.0
                state[S_SPECIFIC + i] = 0.0
            return 0
    jx, jy, jz = params[P_INERTIA], params[P_INERTIA + 1], params[P_INERTIA + 2]
    px, py, pz = state[S_POS], state[S_POS + 1], state[S_POS + 2]
    vx, vy, vz = state[S_VEL], state[S_VEL + 1], state[S_VEL + 2]
    p, q, r = state[S_RATE], state[S_RATE + 1], state[S_RATE + 2]
    h = 0.5 * dt
    tm = t0 + h
    w0f0, w0f1, w0f2, w0t0, w0t1, w0t2 = _cached_wrench(state, params, t0)
    w2f0, w2f1, w2f2, w2t0, w2t1, w2t2 = _wrench(params, tm)
    w1f0, w1f1, w1f2, w1t0, w1t1, w1t2 = _wrench(params, t1)
    state[S_WRENCH_T] = t1
    state[S_WRENCH] = w1f0
    state[S_WRENCH + 1] = w1f1
    state[S_WRENCH + 2] = w1f2
    state[S_WRENCH + 3] = w1t0
    state[S_WRENCH + 4] = w1t1
    state[S_WRENCH + 5] = w1t2
    v1x, v1y, v1z, a1x, a1y, a1z, d1x, d1y, d1z, d1w, d1p, d1q, d1r = _rates(
        vx, vy, vz, x, y, z, w, p, q, r, u1, tau0, tau1, tau2,
        w0f0, w0f1, w0f2, w0t0, w0t1, w0t2, m, g, jx, jy, jz)
    v2x, v2y, v2z, a2x, a2y, a2z, d2x, d2y, d2z, d2w, d2p, d2q, d2r = _rates(
        vx + h * a1x, vy + h * a1y, vz + h * a1z,
        x + h * d1x, y + h * d1y, z + h * d1z, w + h * d1w,
        p + h * d1p, q + h * d1q, r + h * d1r, u1, tau0, tau1, tau2,
        w2f0, w2f1, w2f2, w2t0, w2t1, w2t2, m, g, jx, jy, jz)
    v3x, v3y, v3z, a3x, a3y, a3z, d3x, d3y, d3z, d3w, d3p, d3q, d3r = _rates(
        vx + h * a2x, vy + h * a2y, vz + h * a2z,
        x + h * d2x, y + h * d2y, z + h * d2z, w + h * d2w,
        p + h * d2p, q + h * d2q, r + h * d2r, u1, tau0, tau1, tau2,
        w2f0, w2f1, w2f2, w2t0, w2t1, w2t2, m, g, jx, jy, jz)
    v4x, v4y, v4z, a4x, a4y, a4z, d4x, d4y, d4z, d4w, d4p, d4q, d4r = _rates(
        vx + dt * a3x, vy + dt * a3y, vz + dt * a3z,
        x + dt * d3x, y + dt * d3y, z + dt * d3z, w + dt * d3w,
        p + dt * d3p, q + dt * d3q, r + dt * d3r, u1, tau0, tau1, tau2,
        w1f0, w1f1, w1f2, w1t0, w1t1, w1t2, m, g, jx, jy, jz)
    c = dt / 6.0
    npx = px + c * (v1x + 2.0 * v2x + 2.0 * v3x + v4x)
    npy = py + c * (v1y + 2.0 * v2y + 2.0 * v3y + v4y)
    npz = pz + c * (v1z + 2.0 * v2z + 2.0 * v3z + v4z)
    nvx = vx + c * (a1x + 2.0 * a2x + 2.0 * a3x + a4x)
    nvy = vy + c * (a1y + 2.0 * a2y + 2.0 * a3y + a4y)
    nvz = vz + c * (a1z + 2.0 * a2z + 2.0 * a3z + a4z)
    x = x + c * (d1x + 2.0 * d2x + 2.0 * d3x + d4x)
    y = y + c * (d1y + 2.0 * d2y + 2.0 * d3y + d4y)
    z = z + c * (d1z + 2.0 * d2z + 2.0 * d3z + d4z)
    w = w + c * (d1w + 2.0 * d2w + 2.0 * d3w + d4w)
    nrp = p + c * (d1p + 2.0 * d2p + 2.0 * d3p + d4p)
    nrq = q + c * (d1q + 2.0 * d2q + 2.0 * d3q + d4q)
    nrr = r + c * (d1r + 2.0 * d2r + 2.0 * d3r + d4r)
    x, y, z, w = _normalize(x, y, z, w)
    on_ground = 0.0
    touched = 0
    ground = params[P_GROUND_Z]
    if npz >= ground:
        if not on_ground_before:
            # Plant._touchdown
            cos_tilt = _cos_tilt(x, y, z, w)
            tipped = cos_tilt < params[P_COS_TIP]
            state[S_CONTACTS] += 1.0
            state[S_HAS_CONTACT] = 1.0
            state[S_CONTACT_TIME] = t1
            state[S_CONTACT_SPEED] = nvz
            state[S_CONTACT_TILT] = math.degrees(math.acos(_unit_clip(cos_tilt)))
            state[S_CONTACT_TIPPED] = 1.0 if tipped else 0.0
            if tipped:
                state[S_TIPPED] = 1.0
                x, y, z, w = _resting_attitude(x, y, z, w)
            touched = 1
        npz = ground
        nvx = nvy = nvz = 0.0
        nrp = nrq = nrr = 0.0
        on_ground = 1.0
    state[S_POS] = npx
    state[S_POS + 1] = npy
    state[S_POS + 2] = npz
    state[S_VEL] = nvx
    state[S_VEL + 1] = nvy
    state[S_VEL + 2] = nvz
    state[S_ATT] = x
    state[S_ATT + 1] = y
    state[S_ATT + 2] = z
    state[S_ATT + 3] = w
    state[S_RATE] = nrp
    state[S_RATE + 1] = nrq
    state[S_RATE + 2] = nrr
    state[S_ON_GROUND] = on_ground
    state[S_SPECIFIC] = 0.0
    state[S_SPECIFIC + 1] = 0.0
    state[S_SPECIFIC + 2] = sz
    return touched


@njit
def plant_run(state, params, commands, steps_per_command):
    """``steps_per_command`` physics steps per row of ``commands`` ((N, 4), N), in place; the
    number of touchdowns. A compiled loop for the measurements and the fast runner's shape."""
    touchdowns = 0
    for i in range(commands.shape[0]):
        for _ in range(steps_per_command):
            touchdowns += plant_step(state, params, commands[i, 0], commands[i, 1],
                                     commands[i, 2], commands[i, 3])
    return touchdowns


# --- the drop-in ---------------------------------------------------------------------------

class _ActuatorView:
    """What a Plant's ``actuators`` gives its users: ``name``, ``rotor_thrust_N`` (N, (4,),
    the rotors' thrusts after the last step) and ``reset``."""

    def __init__(self, owner: "FastPlant", name: str) -> None:
        self._owner = owner
        self.name = name

    @property
    def rotor_thrust_N(self):
        s = self._owner.arrays_state
        return (float(s[S_ROTORS]), float(s[S_ROTORS + 1]), float(s[S_ROTORS + 2]),
                float(s[S_ROTORS + 3]))

    def reset(self, rotor_thrust_N) -> None:
        ref = self._owner._reference.actuators
        ref.reset(rotor_thrust_N)
        self._owner.arrays_state[S_ROTORS:S_ROTORS + 4] = ref.rotor_thrust_N


class FastPlant:
    """A drop-in for ``sitl_plant.dynamics.Plant`` stepping with ``plant_step``: ``step``
    returns the PlantState the reference would (every float the same bits), and ``state``,
    ``tick``, ``reset``, ``contacts``, ``tipped``, ``last_thrust_N``, ``last_torque_Nm``,
    ``actuators.rotor_thrust_N``, ``physics_hz``, ``dt_s``, ``vehicle``, ``disturbance``,
    ``ground_z_m``, ``tip_over_deg`` are the reference's.

    plant : the reference Plant it starts from (``make_plant(scenario)``); kept for ``reset``
    (the reference's own, then its state is read back). ``arrays_params``, ``arrays_state``:
    the kernel's arrays (module doc), stepped in place.
    """

    def __init__(self, plant: Plant) -> None:
        self._reference = plant
        self.arrays_params, self.arrays_state = plant_arrays(plant)
        self.physics_hz = plant.physics_hz
        self.dt_s = plant.dt_s
        self.vehicle = plant.vehicle
        self.disturbance = plant.disturbance
        self.ground_z_m = plant.ground_z_m
        self.tip_over_deg = plant.tip_over_deg
        self.actuators = _ActuatorView(self, plant.actuators.name)
        self.contacts: list[Contact] = list(plant.contacts)
        self._state: PlantState | None = plant.state
        self._contact = plant.state.contact
        # the first call compiles the kernel or loads its cached machine code (0.3 s and
        # more): here, on a copy, so that a flight's first step does not stall on it
        plant_step(self.arrays_state.copy(), self.arrays_params, 0.0, 0.0, 0.0, 0.0)

    @property
    def state(self) -> PlantState:
        """The state after the last step (built from the arrays when first read)."""
        if self._state is None:
            v = self.arrays_state.tolist()
            self._state = PlantState(v[S_TICK] * self.dt_s, (v[0], v[1], v[2]),
                                     (v[3], v[4], v[5]), (v[6], v[7], v[8], v[9]),
                                     (v[10], v[11], v[12]), v[S_ON_GROUND] != 0.0,
                                     (v[19], v[20], v[21]), self._contact)
        return self._state

    @property
    def tick(self) -> int:
        return int(self.arrays_state[S_TICK])

    @tick.setter
    def tick(self, value: int) -> None:
        self.arrays_state[S_TICK] = float(value)
        self._state = None

    @property
    def tipped(self) -> bool:
        return bool(self.arrays_state[S_TIPPED])

    @property
    def last_thrust_N(self) -> float:
        return float(self.arrays_state[S_THRUST])

    @property
    def last_torque_Nm(self):
        s = self.arrays_state
        return (float(s[S_TORQUE]), float(s[S_TORQUE + 1]), float(s[S_TORQUE + 2]))

    def reset(self, position_m, velocity_m_s, attitude, body_rate_rad_s, tick: int = 0) -> None:
        """``Plant.reset``: the reference's reset, read back into the arrays."""
        ref = self._reference
        ref.reset(position_m, velocity_m_s, attitude, body_rate_rad_s, tick)
        ref.last_thrust_N = self.last_thrust_N  # reset keeps them, as the reference's does
        ref.last_torque_Nm = self.last_torque_Nm
        self.arrays_params, self.arrays_state = plant_arrays(ref)
        self.contacts = []
        self._state = ref.state
        self._contact = None

    def advance(self, rotor_command_N, steps: int) -> None:
        """``steps`` calls of ``step`` with the same commands, without building the PlantStates
        between them (``state`` is built when read)."""
        c0, c1, c2, c3 = rotor_command_N
        c0, c1, c2, c3 = float(c0), float(c1), float(c2), float(c3)
        s, p = self.arrays_state, self.arrays_params
        for _ in range(steps):
            if plant_step(s, p, c0, c1, c2, c3):
                self._contact = Contact(float(s[S_CONTACT_TIME]), float(s[S_CONTACT_SPEED]),
                                        float(s[S_CONTACT_TILT]), bool(s[S_CONTACT_TIPPED]))
                self.contacts.append(self._contact)
        self._state = None

    def step(self, rotor_command_N) -> PlantState:
        """``Plant.step``: one physics step with the rotor commands (N, (4,)) held."""
        self.advance(rotor_command_N, 1)
        return self.state


def make_fast_plant(scenario) -> FastPlant:
    """The scenario's plant on the kernel: ValueError with the reason when the kernel cannot
    fly it, RuntimeError (``autopilot.jit.MISSING_REASON``) without numba."""
    from sitl_plant.plant import make_plant
    reason = supports(scenario)
    if reason is not None:
        raise ValueError(f"scenario {scenario.name}: {reason}")
    if not AVAILABLE:
        raise RuntimeError(MISSING_REASON)
    return FastPlant(make_plant(scenario))
