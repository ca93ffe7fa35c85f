"""The plant's sensor models (sitl_plant.sensors): timing, kinematics, noise statistics, seeds,
outages and configuration errors. Statistics are taken over fixed seeds, so every figure is
deterministic; the tolerances are several standard errors of the estimate wide."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot import quaternion as quat
from autopilot.codec import PX4_SITL_HOME
from sitl_plant.actuators import make_actuators
from sitl_plant.disturbances import Sinusoids
from sitl_plant.dynamics import Plant, PlantState
from sitl_plant.sensors import (ISA_GAS_CONSTANT_J_KG_K, ISA_LAPSE_RATE_K_M,
                                ISA_SEA_LEVEL_TEMPERATURE_K, SensorKind, SensorSuite,
                                pressure_altitude_m, pressure_hPa)
from autopilot.airframe import load_vehicle

HZ = 500  # the seed scenario's attitude rate
G = 9.81

QUIET_IMU = {"gyro_noise_density_rad_s_rthz": 0.0, "gyro_bias_random_walk_rad_s2_rthz": 0.0,
             "gyro_turn_on_bias_sigma_rad_s": 0.0, "accel_noise_density_m_s2_rthz": 0.0,
             "accel_bias_random_walk_m_s3_rthz": 0.0, "accel_turn_on_bias_sigma_m_s2": 0.0}
ALL = {"imu": {}, "mag": {}, "baro": {}, "gps": {}, "mocap": {}}


def state_at(tick, hz=HZ, position=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0),
             attitude=quat.IDENTITY, rate=(0.0, 0.0, 0.0)):
    return PlantState(tick / hz, tuple(position), tuple(velocity), tuple(attitude), tuple(rate))


def moving(tick, hz=HZ):
    """A state that moves and turns: constant velocity, constant body rate (closed form)."""
    t = tick / hz
    v = (1.0, -2.0, 0.5)
    w = (0.4, -0.3, 0.9)
    q = quat.multiply(quat.from_euler_zyx(0.1, -0.2, 0.3),
                      quat.from_rotation_vector((w[0] * t, w[1] * t, w[2] * t)))
    return state_at(tick, hz, (3.0 + v[0] * t, v[1] * t, -10.0 + v[2] * t), v, q, w)


def suite(table, hz=HZ, **kw):
    s = SensorSuite.from_config(table, hz, **kw)
    assert s is not None
    return s


def fly(s, states, tick0=0):
    s.reset(states[0], tick0)
    return [s.sample(tick0 + i, st) for i, st in enumerate(states)]


def rest(n, attitude=quat.IDENTITY, hz=HZ):
    st = state_at(0, hz, attitude=attitude)
    return [PlantState(k / hz, st.position_m, st.velocity_m_s, st.attitude, st.body_rate_rad_s)
            for k in range(n)]


# -- configuration ------------------------------------------------------------------------------

@pytest.mark.parametrize("table", [None, {}, {"seed": 3}, {"imu": {"enabled": False}}])
def test_no_sensor_fitted_is_the_truth_world(table):
    assert SensorSuite.from_config(table, HZ) is None


def test_defaults_are_the_stated_figures():
    c = suite(ALL).config
    assert c.seed == 0 and c.attitude_hz == HZ and c.home == PX4_SITL_HOME
    assert c.imu.gyro_noise_density_rad_s_rthz == 1.8665e-4
    assert c.imu.gyro_bias_random_walk_rad_s2_rthz == 3.8785e-5
    assert c.imu.gyro_bias_correlation_time_s == 1000.0
    assert c.imu.gyro_turn_on_bias_sigma_rad_s == 0.0087
    assert c.imu.accel_noise_density_m_s2_rthz == 1.86e-3
    assert c.imu.accel_bias_random_walk_m_s3_rthz == 6.0e-3
    assert c.imu.accel_bias_correlation_time_s == 300.0
    assert c.imu.accel_turn_on_bias_sigma_m_s2 == 0.196
    assert (c.mag.rate_hz, c.mag.noise_density_gauss_rthz, c.mag.declination_deg,
            c.mag.inclination_deg, c.mag.strength_gauss) == (100, 4.0e-4, 3.0, 63.5, 0.482)
    assert (c.baro.rate_hz, c.baro.noise_pa, c.baro.drift_sigma_m,
            c.baro.drift_correlation_time_s, c.baro.temperature_degC) == (50, 1.0, 0.0, 300.0, 15.0)
    assert (c.gps.rate_hz, c.gps.delay_s, c.gps.horizontal_sigma_m, c.gps.vertical_sigma_m,
            c.gps.correlation_time_s, c.gps.velocity_sigma_m_s,
            c.gps.velocity_vertical_sigma_m_s) == (5, 0.12, 0.02, 0.035, 60.0, 0.05, 0.08)
    assert (c.mocap.rate_hz, c.mocap.latency_s, c.mocap.position_sigma_m,
            c.mocap.attitude_sigma_rad) == (100, 0.004, 5.0e-4, 1.0e-3)
    assert suite({"gps": {}, "mag": {"enabled": False}}).config.fitted == ("gps",)


@pytest.mark.parametrize("table, words", [
    ({"imu": {"gyro_noise": 1.0}}, ["[sensors.imu]", "gyro_noise"]),
    ({"lidar": {}}, ["[sensors]", "lidar"]),
    ({"mag": {"rate_hz": 300}}, ["[sensors.mag]", "rate_hz", "attitude_hz"]),
    ({"baro": {"rate_hz": 50.0}}, ["[sensors.baro]", "rate_hz"]),
    ({"gps": {"rate_hz": 0}}, ["[sensors.gps]", "rate_hz"]),
    ({"imu": {"accel_noise_density_m_s2_rthz": -1e-3}}, ["accel_noise_density_m_s2_rthz"]),
    ({"gps": {"horizontal_sigma_m": -0.1}}, ["horizontal_sigma_m"]),
    ({"mocap": {"position_sigma_m": math.nan}}, ["position_sigma_m"]),
    ({"imu": {"gyro_bias_correlation_time_s": 0.0}}, ["gyro_bias_correlation_time_s"]),
    ({"gps": {"delay_s": 0.1234}}, ["[sensors.gps]", "delay_s", "tick"]),
    ({"mocap": {"latency_s": 0.003}}, ["[sensors.mocap]", "latency_s", "tick"]),
    ({"gps": {"delay_s": -0.002}}, ["delay_s"]),
    ({"mag": {"outages_s": [[2.0, 1.0]]}}, ["outages_s"]),
    ({"mag": {"outages_s": [1.0, 2.0]}}, ["outages_s"]),
    ({"mag": {"enabled": "yes"}}, ["enabled"]),
    ({"seed": -1, "imu": {}}, ["seed"]),
    ({"seed": 1.5, "imu": {}}, ["seed"]),
    ({"imu": 3}, ["[sensors.imu]"]),
    ({"baro": {"noise_pa": "1"}}, ["noise_pa"]),
])
def test_bad_config_is_a_value_error_naming_the_key(table, words):
    with pytest.raises(ValueError) as info:
        SensorSuite.from_config(table, HZ)
    for word in words:
        assert word in str(info.value)


def test_a_disabled_sensor_is_still_validated():
    with pytest.raises(ValueError, match="typo"):
        SensorSuite.from_config({"imu": {}, "mag": {"enabled": False, "typo": 1}}, HZ)


def test_ticks_must_follow_the_reset_one_by_one():
    s = suite({"imu": {}})
    with pytest.raises(RuntimeError):
        s.sample(0, state_at(0))
    s.reset(state_at(10), 10)
    with pytest.raises(ValueError):
        s.sample(12, state_at(12))
    s.sample(11, state_at(11))  # the tick after the reset tick starts too
    with pytest.raises(ValueError):
        s.sample(13, state_at(13))


# -- determinism --------------------------------------------------------------------------------

def test_same_seed_is_bit_identical_and_another_seed_is_not():
    states = [moving(k) for k in range(300)]
    a = fly(suite({"seed": 7, **ALL}), states)
    b = fly(suite({"seed": 7, **ALL}), states)
    assert repr(a) == repr(b)  # repr round-trips floats: equal text is equal bits
    c = fly(suite({"seed": 8, **ALL}), states)
    for fa, fc in zip(a[1:], c[1:]):
        assert fa.imu.body_rate_rad_s != fc.imu.body_rate_rad_s
        assert fa.imu.specific_force_m_s2 != fc.imu.specific_force_m_s2
    for name in ("mag", "baro", "gps", "mocap"):
        got = [(getattr(fa, name), getattr(fc, name)) for fa, fc in zip(a, c)
               if getattr(fa, name) is not None]
        assert got and all(x != y for x, y in got), name
    # a reset starts the same run again
    s = suite({"seed": 7, **ALL})
    fly(s, states[:50])
    assert repr(fly(s, states)) == repr(a)


def test_removing_a_sensor_leaves_the_others_noise_bit_identical():
    states = [moving(k) for k in range(300)]
    full = fly(suite({"seed": 3, **ALL}), states)
    no_mag = fly(suite({"seed": 3, "imu": {}, "baro": {}, "gps": {}, "mocap": {}}), states)
    disabled = fly(suite({"seed": 3, **ALL, "mag": {"enabled": False}}), states)
    imu_only = fly(suite({"seed": 3, "imu": {}}), states)
    for a, b, c, d in zip(full, no_mag, disabled, imu_only):
        assert b.mag is None and c.mag is None
        assert repr((a.imu, a.baro, a.gps, a.mocap)) == repr((b.imu, b.baro, b.gps, b.mocap))
        assert repr(b) == repr(c)
        assert repr(a.imu) == repr(d.imu)
    # and changing a figure changes only its own scale, not which draw goes where
    louder = fly(suite({"seed": 3, "imu": {}, "mag": {"noise_density_gauss_rthz": 8.0e-4}}),
                 states)
    for a, b in zip(full, louder):
        assert repr(a.imu) == repr(b.imu)


def test_each_sensor_draws_from_its_own_documented_generator():
    """Generator(PCG64(SeedSequence([seed, SensorKind]))), in each sensor's documented draw
    order: the first mocap capture and the first mag sample, recomputed from that recipe."""
    seed = 42
    st = moving(0)
    table = {"seed": seed, "mocap": {"attitude_sigma_rad": 0.1}, "mag": {}}
    frames = fly(suite(table), [moving(k) for k in range(3)])

    def normals(kind, count):
        rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, int(kind)])))
        return rng.standard_normal(count)

    n = normals(SensorKind.MOCAP, 6)
    m = frames[2].mocap
    assert np.allclose(m.position_m, np.add(st.position_m, 5.0e-4 * n[:3]), atol=1e-15, rtol=0)
    noise = quat.from_rotation_vector(tuple(0.1 * n[3:]))
    assert quat.angle_between(m.attitude, quat.multiply(st.attitude, noise)) < 1e-7  # body side
    assert quat.angle_between(m.attitude, quat.multiply(noise, st.attitude)) > 1e-3  # not world
    n = normals(SensorKind.MAG, 3)
    field = quat.rotate_inverse(st.attitude, suite({"mag": {}}).config.mag.field_ned_gauss())
    assert np.allclose(frames[0].mag.field_gauss, np.add(field, 4.0e-4 * 10.0 * n),
                       atol=1e-15, rtol=0)
    assert [int(k) for k in SensorKind] == [0, 1, 2, 3, 4]  # fixed: a new kind goes last


# -- IMU ----------------------------------------------------------------------------------------

def test_imu_at_rest_level_reads_minus_g_and_nothing_at_the_reset_tick():
    frames = fly(suite({"imu": QUIET_IMU}), rest(5))
    assert frames[0].imu is None
    for k, f in enumerate(frames[1:], start=1):
        assert f.imu.specific_force_m_s2 == (0.0, 0.0, -G)
        assert f.imu.body_rate_rad_s == (0.0, 0.0, 0.0)
        assert f.imu.dt_s == 1.0 / HZ and f.imu.time_usec == k * 2000
    # with its white noise: (0, 0, -g) within the noise's standard error
    n = 4000
    frames = fly(suite({"imu": {**QUIET_IMU, "accel_noise_density_m_s2_rthz": 6.37e-3}}), rest(n))
    acc = np.array([f.imu.specific_force_m_s2 for f in frames[1:]])
    sigma = 6.37e-3 * math.sqrt(HZ)
    assert np.all(np.abs(acc.mean(axis=0) - (0.0, 0.0, -G)) < 4.0 * sigma / math.sqrt(n))
    assert np.all(acc.std(axis=0) > 0.5 * sigma)


def test_imu_tilted_at_rest_reads_the_rotated_gravity():
    q = quat.from_euler_zyx(0.3, -0.2, 1.0)
    frames = fly(suite({"imu": QUIET_IMU}), rest(4, attitude=q))
    expected = quat.rotate_inverse(q, (0.0, 0.0, -G))
    for f in frames[1:]:
        assert np.allclose(f.imu.specific_force_m_s2, expected, atol=1e-12, rtol=0)
        assert np.allclose(f.imu.body_rate_rad_s, 0.0, atol=1e-12)
    # roll 0.3 rad: gravity shows on body y with -g sin(roll) cos(pitch) ... = the textbook form
    roll, pitch = 0.3, -0.2
    assert np.allclose(expected, (G * math.sin(pitch), -G * math.sin(roll) * math.cos(pitch),
                                  -G * math.cos(roll) * math.cos(pitch)), atol=1e-12)


def test_imu_in_free_flight_reads_thrust_and_disturbance_over_m():
    vehicle = load_vehicle("seed_quad")
    force_N = (0.6, -0.9, 0.4)  # a steady wind (NED)
    wind = Sinusoids([[], [], []], [[], [], []], force_offset_N=force_N)
    physics_hz = 1000
    plant = Plant(vehicle, make_actuators("ideal", vehicle), physics_hz, disturbance=wind)
    q = quat.from_euler_zyx(0.2, 0.1, -0.5)
    plant.reset((0.0, 0.0, -20.0), (1.0, 0.0, 0.0), q, (0.0, 0.0, 0.0))
    s = suite({"imu": QUIET_IMU}, gravity_m_s2=vehicle.gravity_m_s2)
    s.reset(plant.state, 0)
    assert s.sample(0, plant.state).imu is None
    per_rotor_N = 1.3 * vehicle.mass_kg * vehicle.gravity_m_s2 / 4  # climbing, accelerating
    thrust_N = 4 * per_rotor_N
    m = vehicle.mass_kg
    wind_body = quat.rotate_inverse(q, force_N)
    expected = (wind_body[0] / m, wind_body[1] / m, wind_body[2] / m - thrust_N / m)
    for tick in range(1, 40):
        for _ in range(physics_hz // HZ):
            plant.step((per_rotor_N,) * 4)
        imu = s.sample(tick, plant.state).imu
        assert np.allclose(imu.specific_force_m_s2, expected, atol=1e-9, rtol=0)
        assert np.allclose(imu.body_rate_rad_s, 0.0, atol=1e-9)
    assert plant.state.velocity_m_s[2] < -0.1  # it climbed: not a trivially resting case


@pytest.mark.parametrize("rate", [(0.4, -0.3, 0.9), (12.0, -7.0, 3.0)])
def test_noise_free_gyro_is_the_body_rate_of_a_constant_rate_rotation(rate):
    q0 = quat.from_euler_zyx(-0.4, 0.3, 2.0)
    states = []
    for k in range(200):
        t = k / HZ
        q = quat.multiply(q0, quat.from_rotation_vector(tuple(w * t for w in rate)))
        if k % 2:
            q = quat.negate(q)  # the same attitude: a sign flip must not read as a turn
        states.append(state_at(k, attitude=q, rate=rate))
    frames = fly(suite({"imu": QUIET_IMU}), states)
    for k, f in enumerate(frames[1:], start=1):
        assert np.allclose(f.imu.body_rate_rad_s, rate, atol=1e-9, rtol=0)
        # at rest in position: gravity seen at the period's mid attitude
        q_mid = quat.multiply(q0, quat.from_rotation_vector(
            tuple(w * (k - 0.5) / HZ for w in rate)))
        assert np.allclose(f.imu.specific_force_m_s2, quat.rotate_inverse(q_mid, (0, 0, -G)),
                           atol=1e-9, rtol=0)


def test_imu_white_noise_sigma_is_density_times_root_rate():
    n = 20000
    frames = fly(suite({"seed": 11, "imu": {**QUIET_IMU,
                                            "gyro_noise_density_rad_s_rthz": 8.7266e-4,
                                            "accel_noise_density_m_s2_rthz": 6.37e-3}}), rest(n))
    gyro = np.array([f.imu.body_rate_rad_s for f in frames[1:]])
    acc = np.array([f.imu.specific_force_m_s2 for f in frames[1:]]) - (0.0, 0.0, -G)
    for data, density in ((gyro, 8.7266e-4), (acc, 6.37e-3)):
        sigma = density * math.sqrt(HZ)
        assert np.all(np.abs(data.std(axis=0) / sigma - 1.0) < 0.05)
        assert np.all(np.abs(data.mean(axis=0)) < 4.0 * sigma / math.sqrt(n))
        lag1 = np.mean(data[1:] * data[:-1], axis=0) / data.var(axis=0)
        assert np.all(np.abs(lag1) < 0.05)  # white


def test_imu_turn_on_bias_sigma_over_seeds():
    seeds = 4000
    gyro, acc = [], []
    table = {**QUIET_IMU, "gyro_turn_on_bias_sigma_rad_s": 0.0087,
             "accel_turn_on_bias_sigma_m_s2": 0.196}
    states = rest(2)
    for seed in range(seeds):
        f = fly(suite({"seed": seed, "imu": table}), states)[1]
        gyro.append(f.imu.body_rate_rad_s)
        acc.append(f.imu.specific_force_m_s2)
    gyro = np.array(gyro)
    acc = np.array(acc) - (0.0, 0.0, -G)
    assert abs(gyro.std() / 0.0087 - 1.0) < 0.05
    assert abs(acc.std() / 0.196 - 1.0) < 0.05
    assert np.all(np.abs(gyro.mean(axis=0)) < 4.0 * 0.0087 / math.sqrt(seeds))


def test_imu_bias_random_walk_and_correlation_time():
    n = 20000
    # the stated figures: over 40 s the step from one sample to the next is sigma_rw sqrt(dt)
    frames = fly(suite({"seed": 5, "imu": {**QUIET_IMU,
                                           "gyro_bias_random_walk_rad_s2_rthz": 3.8785e-5,
                                           "accel_bias_random_walk_m_s3_rthz": 6.0e-3}}), rest(n))
    dt = 1.0 / HZ
    gyro = np.array([f.imu.body_rate_rad_s for f in frames[1:]])
    acc = np.array([f.imu.specific_force_m_s2 for f in frames[1:]]) - (0.0, 0.0, -G)
    for b, walk, tau in ((gyro, 3.8785e-5, 1000.0), (acc, 6.0e-3, 300.0)):
        phi = math.exp(-dt / tau)
        steps = b[1:] - phi * b[:-1]
        expected = walk * math.sqrt(tau / 2.0 * (1.0 - phi * phi))
        assert abs(expected / (walk * math.sqrt(dt)) - 1.0) < 1e-3
        assert np.all(np.abs(steps.std(axis=0) / expected - 1.0) < 0.05)
    # a short correlation time: the process settles to sigma_rw sqrt(tau/2), lag-1 corr phi
    tau = 0.01
    frames = fly(suite({"seed": 6, "imu": {**QUIET_IMU, "gyro_bias_random_walk_rad_s2_rthz": 0.1,
                                           "gyro_bias_correlation_time_s": tau}}), rest(n))
    b = np.array([f.imu.body_rate_rad_s for f in frames[1:]])[100:]
    assert np.all(np.abs(b.std(axis=0) / (0.1 * math.sqrt(tau / 2.0)) - 1.0) < 0.05)
    lag1 = np.mean(b[1:] * b[:-1], axis=0) / b.var(axis=0)
    assert np.all(np.abs(lag1 - math.exp(-dt / tau)) < 0.02)


# -- GPS ----------------------------------------------------------------------------------------

def test_gps_measured_on_its_grid_and_delivered_a_delay_later_stamped_on_delivery():
    table = {"gps": {"horizontal_sigma_m": 0.0, "vertical_sigma_m": 0.0,
                     "velocity_sigma_m_s": 0.0, "velocity_vertical_sigma_m_s": 0.0}}
    states = [moving(k) for k in range(700)]
    frames = fly(suite(table), states)
    delivered = [k for k, f in enumerate(frames) if f.gps is not None]
    assert delivered == [60, 160, 260, 360, 460, 560, 660]  # 5 Hz, 0.12 s = 60 ticks at 500 Hz
    for k in delivered:
        fix = frames[k].gps
        assert fix.time_usec == k * 2000  # the delivery time
        assert fix.position_m == states[k - 60].position_m  # the state it was measured at
        assert fix.velocity_m_s == states[k - 60].velocity_m_s
        assert fix.position_m != states[k].position_m
        assert (fix.eph_m, fix.epv_m, fix.fix_type, fix.satellites) == (0.0, 0.0, 3, 10)
    # a delay longer than the period: several fixes in flight at once, still in order
    frames = fly(suite({"gps": {**table["gps"], "rate_hz": 10, "delay_s": 0.25}}), states)
    delivered = [k for k, f in enumerate(frames) if f.gps is not None]
    assert delivered == list(range(125, 700, 50))
    assert all(frames[k].gps.position_m == states[k - 125].position_m for k in delivered)


def test_gps_error_sigma_over_seeds_is_the_stated_one_at_every_fix():
    hz = 50  # 5 Hz fixes, delivered 0.12 s = 6 ticks later
    seeds = 3000
    states = [moving(k, hz) for k in range(27)]
    first, third, vel = [], [], []
    for seed in range(seeds):
        frames = fly(suite({"seed": seed, "gps": {}}, hz), states)
        assert [k for k, f in enumerate(frames) if f.gps is not None] == [6, 16, 26]
        first.append(np.subtract(frames[6].gps.position_m, states[0].position_m))
        third.append(np.subtract(frames[26].gps.position_m, states[20].position_m))
        vel.append(np.subtract(frames[6].gps.velocity_m_s, states[0].velocity_m_s))
        assert (frames[6].gps.eph_m, frames[6].gps.epv_m) == (0.02, 0.035)
    stated = np.array([0.02, 0.02, 0.035])
    for errors in (np.array(first), np.array(third)):
        assert np.all(np.abs(errors.std(axis=0) / stated - 1.0) < 0.05)
        assert np.all(np.abs(errors.mean(axis=0)) < 4.0 * stated / math.sqrt(seeds))
    # the error is a Gauss-Markov process of correlation time 60 s: fixes 0.4 s apart
    for axis in range(3):
        rho = np.corrcoef(np.array(first)[:, axis], np.array(third)[:, axis])[0, 1]
        assert abs(rho - math.exp(-0.4 / 60.0)) < 0.002
    assert np.all(np.abs(np.array(vel).std(axis=0) / (0.05, 0.05, 0.08) - 1.0) < 0.05)


# -- mocap --------------------------------------------------------------------------------------

def test_mocap_stamped_with_the_capture_time_and_delivered_a_latency_later():
    table = {"mocap": {"position_sigma_m": 0.0, "attitude_sigma_rad": 0.0}}
    states = [moving(k) for k in range(100)]
    frames = fly(suite(table), states)
    delivered = [k for k, f in enumerate(frames) if f.mocap is not None]
    assert delivered == list(range(2, 100, 5))  # 100 Hz captures, 4 ms = 2 ticks later
    for k in delivered:
        m = frames[k].mocap
        assert m.time_usec == (k - 2) * 2000  # the capture time
        assert m.position_m == states[k - 2].position_m
        assert quat.angle_between(m.attitude, states[k - 2].attitude) < 1e-7
        assert (m.position_sigma_m, m.attitude_sigma_rad) == (0.0, 0.0)


def test_mocap_noise_sigma_per_axis():
    n = 20000  # 4000 captures
    states = [moving(k) for k in range(n)]
    frames = fly(suite({"seed": 2, "mocap": {}}), states)
    pos, att = [], []
    for k, f in enumerate(frames):
        if f.mocap is None:
            continue
        truth = states[k - 2]
        pos.append(np.subtract(f.mocap.position_m, truth.position_m))
        att.append(quat.to_rotation_vector(quat.multiply(quat.conjugate(truth.attitude),
                                                         f.mocap.attitude)))
        assert (f.mocap.position_sigma_m, f.mocap.attitude_sigma_rad) == (5.0e-4, 1.0e-3)
    assert len(pos) > 3900
    assert np.all(np.abs(np.std(pos, axis=0) / 5.0e-4 - 1.0) < 0.05)
    assert np.all(np.abs(np.std(att, axis=0) / 1.0e-3 - 1.0) < 0.05)


# -- baro ---------------------------------------------------------------------------------------

def test_isa_pressure_matches_the_standard_atmosphere_table_and_round_trips():
    for altitude_m, table_hPa in ((0.0, 1013.25), (500.0, 954.61), (1000.0, 898.76),
                                  (2000.0, 794.95), (5000.0, 540.20), (11000.0, 226.32)):
        assert abs(pressure_hPa(altitude_m) - table_hPa) < 0.02, altitude_m
    for altitude_m in np.linspace(-400.0, 10000.0, 57):
        assert abs(pressure_altitude_m(pressure_hPa(altitude_m)) - altitude_m) < 1e-8


def test_one_pascal_near_the_home_is_about_nine_centimetres():
    h = PX4_SITL_HOME.alt_m
    per_pa_m = pressure_altitude_m(pressure_hPa(h) - 0.01) - h
    temperature_K = ISA_SEA_LEVEL_TEMPERATURE_K - ISA_LAPSE_RATE_K_M * h
    density = pressure_hPa(h) * 100.0 / (ISA_GAS_CONSTANT_J_KG_K * temperature_K)
    assert abs(per_pa_m - 1.0 / (density * 9.80665)) < 1e-4  # hydrostatic: dh = dp / (rho g)
    assert 0.0865 < per_pa_m < 0.0880  # 0.0873 m at 488 m (0.0832 m at sea level)
    # the sample: pressure altitude of the noisy pressure; 1 Pa of noise -> ~0.087 m
    states = [state_at(k, position=(0.0, 0.0, -12.0)) for k in range(20000)]
    frames = fly(suite({"seed": 4, "baro": {}}), states)
    baro = [f.baro for f in frames if f.baro is not None]
    assert len(baro) == 2000  # 50 Hz
    alt = np.array([b.altitude_m for b in baro])
    p = np.array([b.pressure_hPa for b in baro])
    assert abs(alt.std() / per_pa_m - 1.0) < 0.05
    assert abs(p.std() / 0.01 - 1.0) < 0.05
    assert abs(alt.mean() - (h + 12.0)) < 4.0 * per_pa_m / math.sqrt(len(baro))
    assert np.allclose(alt, [pressure_altitude_m(x) for x in p], atol=1e-9, rtol=0)
    assert all(b.temperature_degC == 15.0 for b in baro)
    assert [b.time_usec for b in baro[:3]] == [0, 20000, 40000]


def test_baro_noise_free_reads_the_altitude_amsl_and_its_drift_is_stationary():
    states = [state_at(k, position=(5.0, 1.0, -30.0)) for k in range(30)]
    frames = fly(suite({"baro": {"noise_pa": 0.0}}), states)
    for f in frames[::10]:
        assert abs(f.baro.altitude_m - (PX4_SITL_HOME.alt_m + 30.0)) < 1e-9
        assert f.baro.pressure_hPa == pressure_hPa(PX4_SITL_HOME.alt_m + 30.0)
    drift0, drift1 = [], []
    drift_states = [state_at(k, position=(5.0, 1.0, -30.0)) for k in range(101)]
    for seed in range(2000):
        frames = fly(suite({"seed": seed, "baro": {"noise_pa": 0.0, "drift_sigma_m": 0.5,
                                                    "drift_correlation_time_s": 0.2}}),
                     drift_states)
        drift0.append(frames[0].baro.altitude_m - (PX4_SITL_HOME.alt_m + 30.0))
        drift1.append(frames[100].baro.altitude_m - (PX4_SITL_HOME.alt_m + 30.0))  # 0.2 s on
    for drift in (drift0, drift1):
        assert abs(np.std(drift) / 0.5 - 1.0) < 0.05
    assert abs(np.corrcoef(drift0, drift1)[0, 1] - math.exp(-0.2 / 0.2)) < 0.06


# -- mag ----------------------------------------------------------------------------------------

def test_mag_reads_the_home_field_rotated_into_the_body():
    table = {"mag": {"noise_density_gauss_rthz": 0.0}}
    level = fly(suite(table), rest(6))
    assert [k for k, f in enumerate(level) if f.mag is not None] == [0, 5]  # 100 Hz
    m = level[0].mag.field_gauss
    assert abs(math.sqrt(sum(x * x for x in m)) - 0.482) < 1e-12
    assert abs(math.degrees(math.atan2(m[2], math.hypot(m[0], m[1]))) - 63.5) < 1e-9
    assert abs(math.degrees(math.atan2(m[1], m[0])) - 3.0) < 1e-9
    q = quat.from_euler_zyx(0.5, -0.3, 2.0)
    tilted = fly(suite(table), rest(1, attitude=q))[0].mag
    assert np.allclose(quat.rotate(q, tilted.field_gauss), m, atol=1e-12, rtol=0)
    # yawed 90 deg right: north now lies on the body's left (-y)
    yawed = fly(suite(table), rest(1, attitude=quat.from_euler_zyx(0.0, 0.0, math.pi / 2)))
    assert np.allclose(yawed[0].mag.field_gauss, (m[1], -m[0], m[2]), atol=1e-12)
    noisy = fly(suite({"seed": 9, "mag": {}}), rest(25000))
    field = np.array([f.mag.field_gauss for f in noisy if f.mag is not None])
    assert abs((field - m).std() / (4.0e-4 * math.sqrt(100)) - 1.0) < 0.05


# -- outages ------------------------------------------------------------------------------------

def test_outages_deliver_nothing_inside_the_window_and_resume_after_it_unchanged():
    states = [moving(k) for k in range(400)]
    windows = {"imu": [[0.1, 0.2]], "gps": [[0.3, 0.35]], "mocap": [[0.0, 0.05], [0.5, 9.0]],
               "mag": [[0.2, math.inf]]}
    plain = fly(suite({"seed": 1, **ALL}), states)
    cut = fly(suite({"seed": 1, **{k: {"outages_s": windows.get(k, [])} for k in ALL}}), states)
    for k, (a, b) in enumerate(zip(plain, cut)):
        t = k / HZ
        for name, sample_windows in windows.items():
            inside = any(t0 <= t < t1 for t0, t1 in sample_windows)
            got, reference = getattr(b, name), getattr(a, name)
            if inside:
                assert got is None, (name, k)
            else:
                assert repr(got) == repr(reference), (name, k)  # the same draws as without
        assert repr(a.baro) == repr(b.baro)
    assert cut[49].imu is not None and cut[50].imu is None and cut[99].imu is None
    assert cut[100].imu is not None  # resumes at t1 (the window is half-open)
    assert plain[160].gps is not None and cut[160].gps is None  # delivered 0.32 s
    assert cut[60].gps is not None and cut[260].gps is not None
    assert plain[22].mocap is not None and cut[22].mocap is None
    assert cut[27].mocap is not None


def test_imu_block_draws_are_the_per_sample_draws():
    """The IMU draws its normals IMU_DRAW_BLOCK samples at a time: every sample still gets the
    twelve numbers of its own ``standard_normal(12)`` after the turn-on six, across blocks."""
    from sitl_plant.sensors import IMU_DRAW_BLOCK, _generator
    seed = 7
    count = IMU_DRAW_BLOCK * 2 + 5
    frames = fly(suite({"seed": seed, "imu": {}}), rest(count + 1))
    rng = _generator(seed, SensorKind.IMU)
    rng.standard_normal(6)  # the turn-on biases
    imu = suite({"seed": seed, "imu": {}}).sensors["imu"]
    bg, ba = np.array([0.0] * 3), np.array([0.0] * 3)
    turn_on = _generator(seed, SensorKind.IMU).standard_normal(6)
    bg = imu.config.gyro_turn_on_bias_sigma_rad_s * turn_on[:3]
    ba = imu.config.accel_turn_on_bias_sigma_m_s2 * turn_on[3:]
    for f in frames[1:]:
        n = rng.standard_normal(12)
        bg = imu.gyro_phi * bg + imu.gyro_walk_sigma_rad_s * n[:3]
        ba = imu.accel_phi * ba + imu.accel_walk_sigma_m_s2 * n[3:6]
        gyro = bg + imu.gyro_white_sigma_rad_s * n[6:9]
        assert f.imu.body_rate_rad_s == tuple(gyro.tolist())
        accel = np.array([0.0, 0.0, -G]) + ba + imu.accel_white_sigma_m_s2 * n[9:12]
        assert np.allclose(f.imu.specific_force_m_s2, accel, atol=1e-12, rtol=0)


def _unit(q):
    n = math.sqrt(sum(c * c for c in q))
    return tuple(c / n for c in q)


def imu_states(count: int, seed: int = 3) -> list[PlantState]:
    """States an IMU rarely sees and often does: random attitudes (negative scalar parts, half
    turns between ticks), tiny rotations (the Taylor branches of the log and the exp), none at
    all, velocities of every size, ±0.0."""
    rng = np.random.default_rng(seed)
    out = [state_at(0)]
    q = quat.IDENTITY
    for k in range(1, count):
        kind = k % 5
        if kind == 0:
            q = _unit(tuple(rng.standard_normal(4).tolist()))
        elif kind == 1:
            q = quat.multiply(q, quat.from_rotation_vector(tuple((1e-13 * rng.standard_normal(
                3)).tolist())))
        elif kind == 2:
            q = quat.multiply(q, quat.from_rotation_vector((0.0, 0.0, 0.0)))
        elif kind == 3:
            q = _unit((-q[0], -q[1], -q[2], -q[3]))   # the same rotation, the other sign
        else:
            q = quat.multiply(q, quat.from_rotation_vector(tuple((0.01 * rng.standard_normal(
                3)).tolist())))
        v = tuple((rng.standard_normal(3) * 10.0 ** rng.integers(-6, 3)).tolist())
        if k % 7 == 0:
            v = (0.0, -0.0, 0.0)
        out.append(state_at(k, velocity=v, attitude=q))
    return out


def test_the_compiled_imu_sample_is_the_references_bit_for_bit():
    """``Imu(fast=True)`` (``sitl_plant.sensor_kernels.imu_sample``) gives every sample's gyro,
    specific force and walked biases exactly as the reference, over more than two draw blocks
    and again after a reset (numba or not: without it the kernel runs as Python)."""
    from sitl_plant.sensors import IMU_DRAW_BLOCK
    states = imu_states(2 * IMU_DRAW_BLOCK + 40)
    suites = {fast: suite({"seed": 11, "imu": {}}, fast=fast) for fast in (False, True)}
    assert suites[True].sensors["imu"]._kernel is not None
    assert suites[False].sensors["imu"]._kernel is None
    for flight in range(2):   # the second from a reset of the same suites
        got = {}
        for fast, s in suites.items():
            imu = s.sensors["imu"]
            s.reset(states[0])
            rows = []
            for tick, st in enumerate(states):
                f = s.sample(tick, st).imu
                rows.append(None if f is None else (f.time_usec, f.body_rate_rad_s,
                                                    f.specific_force_m_s2, f.dt_s,
                                                    imu.gyro_bias_rad_s, imu.accel_bias_m_s2))
            got[fast] = rows
        assert got[False][0] is None and len(got[False]) == len(states)
        for tick, (want, have) in enumerate(zip(got[False], got[True])):
            assert want == have, (flight, tick, want, have)
