"""The flight envelope's pure stages: the reference governor, the force limit and the rotor
allocation (autopilot/control/envelope.py, autopilot/mixer.py), against PX4's limits."""

import math

import numpy as np
import pytest

from autopilot.control.envelope import (BLEND_S, EnvelopeLimits, GovernorMode, ReferenceGovernor,
                                        limit_force, within_limits)
from autopilot.control.types import PositionSetpoint, VehicleState
from autopilot.mixer import Allocator, allocation_inverse, allocation_matrix
from autopilot.trajectory import from_config

PX4 = EnvelopeLimits()          # PX4's defaults
T_S = 0.01                      # the position period
HOVER = (0.0, 0.0, -2.5)        # a 2.5 m hover, NED
ROTOR_MAX_N = 25.0
ARM_M, YAW_COEFF_M = 0.25, 0.016


def test_defaults_are_px4s():
    """PX4's current defaults (mc_pos_control *_params.yaml), pinned here, not read back."""
    assert (PX4.xy_vel_max_m_s, PX4.z_vel_max_up_m_s, PX4.z_vel_max_dn_m_s) == (12.0, 3.0, 1.5)
    assert (PX4.acc_hor_max_m_s2, PX4.acc_up_max_m_s2, PX4.acc_down_max_m_s2) == (5.0, 4.0, 3.0)
    assert (PX4.jerk_max_m_s3, PX4.tilt_max_deg) == (8.0, 45.0)
    assert (PX4.thrust_min, PX4.thrust_max) == (0.12, 1.0)
    assert (PX4.xy_err_max_m, PX4.z_err_max_m) == (2.0, 1.0)
    assert (PX4.yaw_rate_max_deg_s, PX4.yaw_acc_max_deg_s2) == (60.0, 20.0)


def fly_governor(target: PositionSetpoint, seconds: float, start=HOVER):
    """The governor with a vehicle that follows its reference exactly; (p, v, a) per step."""
    gov = ReferenceGovernor(PX4, T_S)
    state = VehicleState(position_m=start)
    gov.reset(state)
    rows = []
    for _ in range(round(seconds / T_S)):
        out = gov.update(state, target)
        rows.append((out.position_m, out.velocity_m_s, out.acceleration_m_s2))
        state = VehicleState(position_m=out.position_m, velocity_m_s=out.velocity_m_s)
    return gov, np.array(rows)


@pytest.mark.parametrize("goal, seconds", [
    ((30.0, 0.0, -2.5), 20.0),          # 30 m north
    ((0.0, 0.0, -10.5), 12.0),          # 8 m up
    ((0.0, 0.0, 5.5), 14.0),            # 8 m down (through where the ground would be)
    ((707.1, 707.1, -2.5), 100.0),      # 1 km diagonal
])
def test_a_position_step_is_flown_inside_the_limits_and_locks_on(goal, seconds):
    gov, rows = fly_governor(PositionSetpoint(position_m=goal), seconds)
    p, v, a = rows[:, 0], rows[:, 1], rows[:, 2]
    slack = 1.005   # the braking profile's discrete overshoot: measured 0.1 % at most
    assert np.hypot(v[:, 0], v[:, 1]).max() <= PX4.xy_vel_max_m_s * slack
    assert -v[:, 2].min() <= PX4.z_vel_max_up_m_s * slack
    assert v[:, 2].max() <= PX4.z_vel_max_dn_m_s * slack
    assert np.hypot(a[:, 0], a[:, 1]).max() <= PX4.acc_hor_max_m_s2 * (1 + 1e-9)
    assert a[:, 2].max() <= PX4.acc_down_max_m_s2 * (1 + 1e-9)
    assert -a[:, 2].min() <= PX4.acc_up_max_m_s2 * (1 + 1e-9)
    jerk = np.linalg.norm(np.diff(a, axis=0), axis=1) / T_S
    assert jerk.max() <= PX4.jerk_max_m_s3 * (1 + 1e-9)
    # continuous: no step in position beyond what the speed explains
    assert np.linalg.norm(np.diff(p, axis=0), axis=1).max() <= PX4.xy_vel_max_m_s * T_S * slack
    # arrives (measured overshoot 1.7 mm at most) and hands over to the target itself
    assert np.linalg.norm(p - np.asarray(goal), axis=1).min() < 1e-9
    direction = (np.asarray(goal) - np.asarray(HOVER)) / np.linalg.norm(np.subtract(goal, HOVER))
    progress = (p - np.asarray(HOVER)) @ direction
    assert progress.max() - np.linalg.norm(np.subtract(goal, HOVER)) < 0.005
    assert gov.mode is GovernorMode.LOCKED


def test_a_feasible_stream_passes_through_unchanged():
    """The seed's Lissajous, with the vehicle on it at the start: the governor's output is the
    target itself from the first step (equal values while the empty offset fades, then the
    very object)."""
    trajectory = from_config({"kind": "lissajous", "amplitude_m": [0.5, 2.5],
                              "angular_rate_rad_s": [math.pi / 5, math.pi / 5],
                              "phase_rad": [0.0, 0.0], "z_rate_m_s": -0.5,
                              "origin_m": [0.0, 0.0, -2.5], "yaw_deg": 0.0})
    first = trajectory.setpoint(0.0)
    gov = ReferenceGovernor(PX4, T_S)
    state = VehicleState(position_m=first.position_m, velocity_m_s=first.velocity_m_s)
    gov.reset(state)
    for k in range(2000):
        target = trajectory.setpoint(k * T_S)
        out = gov.update(state, target)
        assert (out.position_m, out.velocity_m_s, out.acceleration_m_s2, out.yaw_rad) == (
            target.position_m, target.velocity_m_s, target.acceleration_m_s2, target.yaw_rad)
        if k * T_S > BLEND_S + T_S:
            assert out is target and gov.locked
        state = VehicleState(position_m=out.position_m, velocity_m_s=out.velocity_m_s)


def test_a_jump_in_a_locked_stream_is_governed_from_where_the_reference_was():
    hover = PositionSetpoint(position_m=HOVER)
    gov, _ = fly_governor(hover, 2.0)
    assert gov.locked
    state = VehicleState(position_m=HOVER)
    out = gov.update(state, PositionSetpoint(position_m=(30.0, 0.0, -2.5)))
    assert not gov.locked
    assert math.dist(out.position_m, HOVER) < 1e-6 and max(map(abs, out.velocity_m_s)) < 1e-3


def test_the_reference_waits_for_a_vehicle_that_cannot_follow():
    """A target 50 m under the ground with the vehicle stuck on it: the reference stops at
    MPC_Z_ERR_MAX below the vehicle (PX4's trajectory time-stretch), plus the braking distance
    of its descent (measured 1.66 m in all), instead of running off."""
    gov = ReferenceGovernor(PX4, T_S)
    stuck = VehicleState(position_m=(0.0, 0.0, 0.0))
    gov.reset(stuck)
    for _ in range(1000):
        out = gov.update(stuck, PositionSetpoint(position_m=(0.0, 0.0, 50.0)))
    assert 0.5 * PX4.z_err_max_m <= out.position_m[2] <= 2.0 * PX4.z_err_max_m
    assert abs(out.velocity_m_s[2]) < 1e-3


def test_an_infeasible_stream_is_not_passed_through():
    fast = PositionSetpoint(position_m=HOVER, velocity_m_s=(20.0, 0.0, 0.0))
    assert not within_limits(fast, PX4)
    gov, rows = fly_governor(fast, 1.0)
    assert not gov.locked and np.hypot(rows[:, 1, 0], rows[:, 1, 1]).max() <= 12.0 * 1.005


def test_a_yaw_step_is_rate_and_acceleration_limited():
    gov = ReferenceGovernor(PX4, T_S)
    state = VehicleState(position_m=HOVER)
    gov.reset(state)
    yaws = [gov.update(state, PositionSetpoint(position_m=HOVER, yaw_rad=math.pi / 2)).yaw_rad
            for _ in range(800)]
    rates = np.diff(yaws) / T_S
    assert np.abs(rates).max() <= math.radians(PX4.yaw_rate_max_deg_s) * (1 + 1e-9)
    assert np.abs(np.diff(rates)).max() / T_S <= math.radians(PX4.yaw_acc_max_deg_s2) * 1.001
    assert yaws[-1] == pytest.approx(math.pi / 2, abs=1e-12)


def test_limit_force_keeps_the_vertical_first_and_never_points_below_the_horizon():
    rng = np.random.default_rng(11)
    total = 4 * ROTOR_MAX_N
    tilt_max = math.radians(PX4.tilt_max_deg)
    for _ in range(2000):
        f = tuple(rng.normal(0.0, 80.0, 3))
        out = limit_force(f, PX4, total)
        assert out[2] >= PX4.thrust_min * total - 1e-12           # upward thrust, at least min
        assert np.linalg.norm(out) <= PX4.thrust_max * total * (1 + 1e-12)
        assert math.atan2(math.hypot(out[0], out[1]), out[2]) <= tilt_max + 1e-12
        if PX4.thrust_min * total <= f[2] <= total:
            assert out[2] == f[2]                                 # vertical kept as asked
        h, h_out = math.hypot(f[0], f[1]), math.hypot(out[0], out[1])
        if h_out > 0:                                             # the direction is kept
            assert np.allclose(np.array(out[:2]) / h_out, np.array(f[:2]) / h)
    inside = (3.0, -2.0, 29.43)
    assert limit_force(inside, PX4, total) is inside


def test_the_closed_form_inverse_is_the_lapack_one_to_the_bit():
    m = allocation_matrix(ARM_M, YAW_COEFF_M)
    assert np.array_equal(allocation_inverse(ARM_M, YAW_COEFF_M), np.linalg.inv(m))
    rng = np.random.default_rng(3)
    for arm, k in rng.uniform(0.05, 1.0, (20, 2)):
        assert np.allclose(allocation_matrix(arm, k) @ allocation_inverse(arm, k), np.eye(4))


def make_allocator(airmode=False):
    return Allocator(ARM_M, YAW_COEFF_M, ROTOR_MAX_N, 0.002, 0.0, airmode)


def test_allocation_is_exact_inside_the_rotor_range_and_always_in_range():
    m = allocation_matrix(ARM_M, YAW_COEFF_M)
    alloc = make_allocator()
    rng = np.random.default_rng(5)
    exact = 0
    for _ in range(3000):
        u1 = rng.uniform(0.0, 110.0)
        tau = tuple(rng.normal(0.0, [3.0, 3.0, 0.4]))
        f = np.array(alloc.allocate(u1, tau))
        assert f.min() >= 0.0 and f.max() <= ROTOR_MAX_N
        wanted = allocation_inverse(ARM_M, YAW_COEFF_M) @ np.array([u1, *tau])
        if wanted.min() >= 0.0 and wanted.max() <= ROTOR_MAX_N:
            exact += 1
            assert np.allclose(m @ f, [u1, *tau], atol=1e-9) and not alloc.saturated
        else:
            assert alloc.saturated
    assert exact > 300


def test_yaw_is_given_up_first_and_roll_pitch_kept():
    m = allocation_matrix(ARM_M, YAW_COEFF_M)
    alloc = make_allocator()
    f = np.array(alloc.allocate(29.43, (1.0, -0.5, -5.0)))   # yaw far beyond ~0.47 N·m
    wrench = m @ f
    assert np.allclose(wrench[:3], [29.43, 1.0, -0.5], atol=1e-9)
    assert -5.0 < wrench[3] < 0.0 and alloc.saturated


def test_without_airmode_thrust_is_only_lowered_with_airmode_it_may_rise():
    m = allocation_matrix(ARM_M, YAW_COEFF_M)
    big_roll = (8.0, 0.0, 0.0)
    low = m @ np.array(make_allocator(False).allocate(12.0, big_roll))
    assert low[0] <= 12.0 + 1e-9 and 0.0 < low[1] < 8.0      # roll given up, not thrust raised
    high = m @ np.array(make_allocator(True).allocate(12.0, big_roll))
    assert high[0] > 12.0 and high[1] > low[1]


def test_the_motor_lead_inverts_a_first_order_lag_for_a_ramp():
    """A wrench ramp led by τ_m: the lagged rotor thrust catches up with the ramp itself."""
    tau_m, dt = 0.005, 0.002
    alloc = Allocator(ARM_M, YAW_COEFF_M, ROTOR_MAX_N, dt, tau_m)
    rotor = 20.0
    alpha = 1.0 - math.exp(-dt / tau_m)
    for k in range(200):
        wanted = 20.0 + 5.0 * k * dt
        command = alloc.allocate(wanted, (0.0, 0.0, 0.0))[0] * 4.0
        rotor += alpha * (command - rotor)
    # without the lead the lag is τ_m × slope = 25 mN behind; with it, a few percent of that
    assert abs(rotor - (20.0 + 5.0 * 200 * dt)) < 0.25 * 5.0 * tau_m
