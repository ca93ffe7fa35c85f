"""The two controller baselines (``geometric``, ``px4``): they fly quad_x's Lissajous on the
rotors, hold a hover under a constant disturbance as their laws predict, and their stages keep
what their references promise (the geometric attitude law's Lyapunov function, PX4's integrators
and reset, its gain names)."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from autopilot import quaternion as quat
from autopilot import vec
from autopilot.control.cascade import Cascade, make_stages
from autopilot.control.geometric import GeometricAttitude, GeometricPosition
from autopilot.control.px4_cascade import (PX4_GAINS, PX4AttitudeRateControl,
                                           PX4PositionControl)
from autopilot.control.types import PositionSetpoint, VehicleState
from sitl.runner import run_inprocess
from sitl_plant.scenario import load_scenario

RNG = np.random.default_rng(13)
STAGES = {"geometric": (GeometricPosition, GeometricAttitude),
          "px4": (PX4PositionControl, PX4AttitudeRateControl)}

# Measured on quad_x's Lissajous (seed's disturbances, rotors, envelope): max |p − p_d| after 5 s
# 29.5 mm (geometric: no integral action, the seed's δ_τ up to 0.3 N·m tilts it by δ_τ/k_R) and
# 128 mm (px4: PX4's default gains, its D term on the measured acceleration lags the
# trajectory's 1 m/s²). The bounds leave about 50 % margin; the SMC flies it within 0.62 mm.
LISSAJOUS_MAX_ERR_AFTER_5S_M = {"geometric": 0.045, "px4": 0.20}
HOVER_POINT_M = (1.0, -2.0, -3.0)
CONSTANT_FORCE_N = (0.6, -0.9, 1.5)


@pytest.mark.parametrize("kind", sorted(STAGES))
def test_each_baseline_flies_the_lissajous_on_the_rotors(kind):
    scenario = load_scenario(f"quad_x_{kind}")
    assert scenario.controller.kind == kind
    cascade = Cascade(scenario.controller)
    assert (type(cascade.position), type(cascade.attitude)) == STAGES[kind]
    s = run_inprocess(scenario).samples
    err = np.linalg.norm(s["position_m"] - s["target_m"], axis=1)
    assert err[s["time_s"] >= 5.0].max() < LISSAJOUS_MAX_ERR_AFTER_5S_M[kind]
    assert s["rotor_N"].min() >= 0.0 and s["rotor_N"].max() <= 25.0
    assert np.all(np.isfinite(s["torque_Nm"]))


def hover(kind, disturbance, gains=None, duration_s=30.0):
    overrides = {"duration_s": duration_s, "disturbance": disturbance,
                 "trajectory": {"kind": "hover", "origin_m": list(HOVER_POINT_M)},
                 "initial": {"position_m": [1.3, -2.2, -2.9], "attitude_rpy_deg": [5.0, -5.0, 10.0]}}
    if gains is not None:
        overrides["controller"] = {"gains": gains}
    s = run_inprocess(load_scenario(f"quad_x_{kind}", overrides)).samples
    assert s["rotor_N"].min() >= 0.0 and s["rotor_N"].max() <= 25.0
    return s["position_m"][-1] - np.array(HOVER_POINT_M)


def constant(force, torque=(0.0, 0.0, 0.0)):
    return {"kind": "sinusoids", "force_offset_N": list(force), "torque_offset_Nm": list(torque)}


def test_px4_integrators_remove_the_steady_error_of_a_constant_disturbance():
    """PX4's velocity and rate integrators: the hover point is reached under a constant force
    and torque (0.19 mm, still shrinking, at 30 s); without them the error stays at 0.14 m."""
    disturbance = constant(CONSTANT_FORCE_N, (0.05, -0.05, 0.02))
    assert np.linalg.norm(hover("px4", disturbance)) < 1e-3
    no_i = {n: 0.0 for n in ("MPC_XY_VEL_I_ACC", "MPC_Z_VEL_I_ACC", "MC_ROLLRATE_I",
                             "MC_PITCHRATE_I", "MC_YAWRATE_I")}
    assert np.linalg.norm(hover("px4", disturbance, no_i, duration_s=10.0)) > 0.05


def test_geometric_hover_settles_where_its_law_says():
    """No integral action: at rest F = m g e3 + δ_F, so m k_x e_x = δ_F."""
    error = hover("geometric", constant(CONSTANT_FORCE_N), duration_s=10.0)
    predicted = np.array(CONSTANT_FORCE_N) / (3.0 * 16.0)
    assert error == pytest.approx(predicted, abs=2e-5)


# --- the geometric attitude stage -------------------------------------------------------------

def geometric_attitude():
    return make_stages(load_scenario("quad_x_geometric").controller)[1]


def rhs(att, state, torque):
    """d/dt of (Q, Ω, Q_d, Ω_d) with Ω̇_d a constant carried in ``state``."""
    q, omega, q_d, omega_d, omega_d_dot = state
    j = att.inertia
    dq = quat.multiply(q, (*omega, 0.0))
    dq_d = quat.multiply(q_d, (*omega_d, 0.0))
    gyro = vec.cross(omega, vec.mul(j, omega))
    domega = tuple((torque[i] - gyro[i]) / j[i] for i in range(3))
    return (tuple(0.5 * x for x in dq), domega, tuple(0.5 * x for x in dq_d), omega_d_dot)


def rk4(att, state, torque, h):
    def shift(s, k, c):
        return tuple(tuple(a + c * b for a, b in zip(si, ki)) for si, ki in zip(s[:4], k)) + (s[4],)
    k1 = rhs(att, state, torque)
    k2 = rhs(att, shift(state, k1, h / 2), torque)
    k3 = rhs(att, shift(state, k2, h / 2), torque)
    k4 = rhs(att, shift(state, k3, h), torque)
    return tuple(tuple(a + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(si, *ks))
                 for si, *ks in zip(state[:4], k1, k2, k3, k4)) + (state[4],)


def advance(att, state, torque, h, steps=20):
    for _ in range(steps):
        state = rk4(att, state, torque, h / steps)
    return state


def random_state():
    return (tuple(Rotation.random(random_state=RNG).as_quat()), tuple(RNG.normal(0.0, 2.0, 3)),
            tuple(Rotation.random(random_state=RNG).as_quat()), tuple(RNG.normal(0.0, 1.0, 3)),
            tuple(RNG.normal(0.0, 3.0, 3)))


def test_geometric_attitude_gives_no_torque_at_zero_error():
    att = geometric_attitude()
    for _ in range(10):
        q = tuple(Rotation.random(random_state=RNG).as_quat())
        for q_d in (q, quat.negate(q)):
            out = att.update(q, vec.ZERO, q_d, vec.ZERO, vec.ZERO)
            assert np.allclose(out.torque_Nm, 0.0, atol=1e-12)
            assert out.error[3] == pytest.approx(1.0)


PAPER_ATTITUDE = GeometricAttitude((0.0820, 0.0845, 0.1377), (8.81,) * 3, (2.54,) * 3)
"""The paper's vehicle and gains: a J that is not isotropic (with the seed's J = 0.039 I the
terms Ω×JΩ and J Ω̂ RᵀR_d Ω_d are orthogonal to e_Ω and would not show in V̇)."""


@pytest.mark.parametrize("which", ["scenario", "paper"])
def test_geometric_lyapunov_rate_is_minus_e_omega_k_omega_e_omega(which):
    """The paper's V (c2 = 0) along the closed loop: V̇ = −e_Ωᵀ k_Ω e_Ω, by finite differences."""
    att = geometric_attitude() if which == "scenario" else PAPER_ATTITUDE
    h = 1e-5
    for _ in range(30):
        state = random_state()
        q, omega, q_d, omega_d, omega_d_dot = state
        out = att.update(q, omega, q_d, omega_d, omega_d_dot)
        forward = advance(att, state, out.torque_Nm, h)
        backward = advance(att, state, out.torque_Nm, -h)
        numeric = (att.lyapunov(*forward[:4]) - att.lyapunov(*backward[:4])) / (2 * h)
        e_omega = out.rate_error_rad_s
        predicted = -vec.dot(e_omega, vec.mul(att.k_Omega, e_omega))
        assert numeric < 0.0
        assert numeric == pytest.approx(predicted, rel=1e-5, abs=1e-7)


@pytest.mark.parametrize("which", ["scenario", "paper"])
def test_geometric_lyapunov_decreases_along_a_closed_loop_attitude_flight(which):
    """The torque recomputed every 2 ms (the attitude rate) on the rigid body from a large
    error and a spin, the setpoint turning: V falls at every step and the error vanishes."""
    att = geometric_attitude() if which == "scenario" else PAPER_ATTITUDE
    state = (quat.from_euler_zyx(1.2, -0.8, 1.5), (1.0, -2.0, 0.5), quat.IDENTITY,
             (0.2, -0.1, 0.3), (0.0, 0.0, 0.0))
    values = [att.lyapunov(*state[:4])]
    for _ in range(1500):
        out = att.update(*state)
        state = advance(att, state, out.torque_Nm, 0.002, steps=4)
        values.append(att.lyapunov(*state[:4]))
    steps = np.diff(values)
    # sample-and-hold over 2 ms: V may stall, never grow beyond rounding
    assert steps.max() < 1e-9 * values[0]
    assert values[-1] < 1e-6 * values[0]
    assert att.error_quaternion(state[0], state[2])[3] > 1.0 - 1e-9


# --- the PX4 stages ---------------------------------------------------------------------------

def px4_stages(gains=None):
    config = load_scenario("quad_x_px4", {"controller": {"gains": gains or {}}}).controller
    return make_stages(config)


def test_px4_reset_clears_the_integrators_and_the_derivative_memory():
    position, attitude = px4_stages()
    state = VehicleState(position_m=(0.3, -0.2, 0.1), velocity_m_s=(0.1, 0.0, 0.05),
                         attitude=quat.from_euler_zyx(0.1, 0.05, 0.2), body_rate_rad_s=(0.3, 0, 0))
    setpoint = PositionSetpoint()
    q_d = quat.IDENTITY
    first_p = position.update(state, setpoint)
    first_a = attitude.update(state.attitude, state.body_rate_rad_s, q_d, vec.ZERO, vec.ZERO)
    for _ in range(50):
        position.update(state, setpoint)
        attitude.update(state.attitude, (0.2, -0.1, 0.05), q_d, vec.ZERO, vec.ZERO)
    assert min(abs(x) for x in position.integral_m_s2) > 0.0
    assert min(abs(x) for x in attitude.integral) > 0.0
    position.reset()
    attitude.reset()
    assert position.integral_m_s2 == (0.0, 0.0, 0.0) and attitude.integral == (0.0, 0.0, 0.0)
    assert position.update(state, setpoint) == first_p
    assert attitude.update(state.attitude, state.body_rate_rad_s, q_d, vec.ZERO,
                           vec.ZERO) == first_a
    # the cascade's reset reaches them
    cascade = Cascade(load_scenario("quad_x_px4").controller)
    for tick in range(20):
        cascade.step(tick, state, setpoint)
    assert cascade.position.integral_m_s2 != (0.0, 0.0, 0.0)
    cascade.reset(state)
    assert cascade.position.integral_m_s2 == (0.0, 0.0, 0.0)
    assert cascade.attitude.integral == (0.0, 0.0, 0.0)


def test_px4_integrators_are_bounded():
    position, attitude = px4_stages()
    far = VehicleState(position_m=(50.0, -50.0, 50.0))
    for _ in range(5000):
        position.update(far, PositionSetpoint())
        attitude.update(quat.from_euler_zyx(1.0, -1.0, 2.0), vec.ZERO, quat.IDENTITY, vec.ZERO,
                        vec.ZERO)
    assert max(abs(x) for x in position.integral_m_s2) <= 9.81 + 1e-12
    assert max(abs(x) for x in attitude.integral) == pytest.approx(0.3)


def test_px4_attitude_law_as_px4_writes_it():
    """At zero attitude error the rate setpoint is the feed-forward (in the body frame); a pure
    yaw error gives MC_YAW_P × angle (the yaw weight compensated), a pure roll MC_ROLL_P × angle."""
    _, attitude = px4_stages()
    q = quat.from_euler_zyx(0.2, -0.1, 0.7)
    assert np.allclose(attitude.rate_setpoint(q, q), 0.0, atol=1e-12)
    small = 1e-4
    yaw = attitude.rate_setpoint(quat.IDENTITY, quat.from_euler_zyx(0.0, 0.0, small))
    assert yaw == pytest.approx((0.0, 0.0, 2.8 * small), rel=1e-6, abs=1e-12)
    roll = attitude.rate_setpoint(quat.IDENTITY, quat.from_euler_zyx(small, 0.0, 0.0))
    assert roll == pytest.approx((6.5 * small, 0.0, 0.0), rel=1e-6, abs=1e-12)
    # the normalised torque scaled by the X frame's authority: 2 l T_max, 4 k T_max
    assert attitude.torque_scale_Nm == pytest.approx((12.5, 12.5, 1.6))


def test_px4_attitude_with_yaw_weight_one_is_the_full_quaternion_p_law():
    """MC_YAW_WEIGHT = 1: the reduced attitude and the yaw part recombine into Q_d itself, so
    Ω_sp = K 2 im(Q⁻¹ ⊗ Q_d) (scalar ≥ 0); with the default 0.4 the yaw part is scaled down
    and roll/pitch are flown first."""
    gains = {"MC_YAW_WEIGHT": 1.0, "MC_YAW_P": 6.5}
    _, attitude = px4_stages(gains)
    _, weighted = px4_stages()
    for _ in range(30):
        q = tuple(Rotation.random(random_state=RNG).as_quat())
        q_d = tuple(Rotation.random(random_state=RNG).as_quat())
        q_e = quat.positive_scalar(quat.multiply(quat.conjugate(q), q_d))
        assert attitude.rate_setpoint(q, q_d) == pytest.approx(
            tuple(2.0 * 6.5 * x for x in q_e[:3]), abs=1e-9)
        # a pure tilt (the shortest arc between the z axes, no yaw part): the weight plays no
        # part, and the error has no body-z component
        z_d = tuple(Rotation.random(random_state=RNG).apply((0.0, 0.0, 1.0)))
        z = quat.rotate(q, vec.E3)
        arc = quat.normalize((*vec.cross(z, z_d), 1.0 + vec.dot(z, z_d)))
        tilt_only = quat.multiply(arc, q)
        rate = weighted.rate_setpoint(q, tilt_only)
        assert rate == pytest.approx(attitude.rate_setpoint(q, tilt_only), abs=1e-9)
        assert rate[2] == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("kind,bad", [("geometric", "k_q"), ("px4", "MC_ROLL_PP")])
def test_an_unknown_gain_name_is_refused_by_name(kind, bad):
    config = load_scenario(f"quad_x_{kind}", {"controller": {"gains": {bad: 1.0}}}).controller
    with pytest.raises(ValueError, match=bad):
        Cascade(config)


def test_every_px4_gain_has_a_scenario_line_and_the_defaults_are_px4s():
    written = load_scenario("quad_x_px4").controller.gains
    assert set(written) == set(PX4_GAINS)
    assert all(written[n] == g.default for n, g in PX4_GAINS.items())


def test_loop_gain_times_period_of_each_baseline():
    for kind, (pos_bound, att_bound) in {"geometric": (0.06, 0.07), "px4": (0.05, 0.1)}.items():
        position, attitude = make_stages(load_scenario(f"quad_x_{kind}").controller)
        assert 0.0 < position.loop_gain_times_period(0.01) < pos_bound
        assert 0.0 < attitude.loop_gain_times_period(0.002) < att_bound
    assert make_stages(load_scenario("quad_x_geometric").controller)[1] \
        .loop_gain_times_period(0.002) == pytest.approx(2 * 1.190 / 0.039 / 1000, rel=1e-3)
    assert math.isclose(make_stages(load_scenario("quad_x_px4").controller)[1]
                        .loop_gain_times_period(0.002), 0.15 * 12.5 * 0.002 / 0.039)


# --- both attitude stages: convergence from hard pairs, blind to the signs of Q and Q_d -------

HARD_ATTITUDES = [
    quat.IDENTITY,
    quat.from_euler_zyx(math.pi / 2, 0.0, 0.0),
    quat.from_euler_zyx(0.0, math.pi / 2 - 0.01, 0.0),
    quat.from_euler_zyx(math.pi - 0.01, 0.0, 0.0),   # upside down
    quat.from_euler_zyx(-2.9, 0.3, 1.2),
]


def fly_attitude(kind, start, target, flip_rng, duration_s):
    """The attitude stage alone at 500 Hz on the seed's rigid body (ideal actuators, physics
    1 kHz, no gravity acting: zero thrust), the measured Q and the setpoint Q_d each negated at
    random steps (PX4's AttitudeControlTest does the same). Returns the final angle to Q_d."""
    from autopilot.mixer import Mixer
    from sitl_plant.actuators import IdealActuators
    from sitl_plant.dynamics import Plant
    from autopilot.airframe import load_vehicle
    vehicle = load_vehicle("seed_quad")
    attitude = make_stages(load_scenario(f"quad_x_{kind}").controller)[1]
    plant = Plant(vehicle, IdealActuators(vehicle), 1000)
    plant.reset((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), start, (0.0, 0.0, 0.0))
    mixer = Mixer(vehicle.arm_length_m, vehicle.yaw_moment_coeff_m)
    for _ in range(int(duration_s * 500)):
        measured, desired = plant.state.attitude, target
        if flip_rng.random() < 0.3:
            measured = quat.negate(measured)
        if flip_rng.random() < 0.3:
            desired = quat.negate(desired)
        out = attitude.update(measured, plant.state.body_rate_rad_s, desired, vec.ZERO, vec.ZERO)
        rotors = mixer.mix(0.0, out.torque_Nm)
        plant.step(rotors)
        plant.step(rotors)
    return quat.angle_between(plant.state.attitude, target)


# (duration s, bound on the final angle rad). Measured worst pairs: geometric 3.6e-4 rad at 4 s;
# px4 2.5e-3 rad at 6 s: PX4's rate PI has its zero at MC_YAWRATE_I / MC_YAWRATE_P = 0.5 rad/s
# (1.3 rad/s on roll and pitch), and a closed-loop pole beside it leaves a slow, small tail.
CONVERGENCE = {"geometric": (4.0, 1e-3), "px4": (6.0, 5e-3)}


@pytest.mark.parametrize("kind", sorted(STAGES))
def test_attitude_stage_converges_from_every_pair_of_hard_attitudes(kind):
    duration_s, bound_rad = CONVERGENCE[kind]
    flip_rng = np.random.default_rng(3)
    for start in HARD_ATTITUDES:
        for target in HARD_ATTITUDES:
            if start is not target:
                final = fly_attitude(kind, start, target, flip_rng, duration_s)
                assert final < bound_rad, (start, target)
