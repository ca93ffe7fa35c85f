"""smc_dob: the figures it was built for, its composite Lyapunov functions, its observers."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from autopilot import quaternion as quat
from autopilot import vec
from autopilot.control.cascade import Cascade
from autopilot.control.position_smc import PositionSMC
from autopilot.control.smc_dob import GAIN_DEFAULTS, AttitudeDOB, PositionDOB
from autopilot.control.types import PositionSetpoint, VehicleState
from gcs_tools.metrics import compute_metrics
from sitl.runner import run_inprocess
from sitl_plant.plant import make_plant
from sitl_plant.scenario import load_scenario
from tests.test_attitude_smc import advance

RNG = np.random.default_rng(13)

MAX_AFTER_3S_M, RMS_AFTER_5S_M, TAU_STEP_RMS_NM = 1.0e-4, 5.0e-5, 0.1


def figures(name: str, overrides: dict | None = None) -> dict:
    result = run_inprocess(load_scenario(name, overrides))
    return compute_metrics(result.samples, wall_time_s=result.wall_time_s, transport="inprocess",
                           scenario=name)


# --- the acceptance figures -----------------------------------------------------------------------

def test_seed_dob_meets_the_figures_under_the_seeds_disturbances():
    m = figures("seed_dob")
    assert m["max_pos_err_after_3s_m"] <= MAX_AFTER_3S_M
    assert m["rms_pos_err_after_5s_m"] <= RMS_AFTER_5S_M
    assert m["tau_step_rms_after_3s_Nm"] <= TAU_STEP_RMS_NM


def test_quad_x_dob_meets_the_steady_figures_on_rotors():
    """On rotors the 3-s maximum is the reference governor's catch-up (README), not the
    disturbance's: the steady RMS and the smooth torques are met, the seed's claims too."""
    m = figures("quad_x_dob")
    assert m["rms_pos_err_after_5s_m"] <= RMS_AFTER_5S_M
    assert m["tau_step_rms_after_3s_Nm"] <= TAU_STEP_RMS_NM
    assert m["max_pos_err_after_3s_m"] <= 1.0e-3
    assert 0.0 <= m["rotor_cmd_min_N"] and m["rotor_cmd_max_N"] <= 25.0 + 1e-9


def test_without_its_observers_the_same_scenario_misses_the_figures():
    """The figures can fail: seed_dob flown by the seed's law (same k1 = 3), or by smc_dob with
    both observers all but switched off, misses the RMS figure by a factor of five or more."""
    for overrides in ({"controller": {"kind": "smc"}},
                      {"controller": {"gains": {"dob_force_rad_s": 1e-9,
                                                "dob_torque_rad_s": 1e-9}}}):
        m = figures("seed_dob", overrides)
        assert m["rms_pos_err_after_5s_m"] > 5.0 * RMS_AFTER_5S_M, overrides


@pytest.mark.parametrize("mismatch", [
    {"controller": {"model": {"mass_kg": 3.45, "inertia_kg_m2": [0.045, 0.033, 0.045]}}},
    {"controller": {"model": {"mass_kg": 2.6, "inertia_kg_m2": [0.033, 0.045, 0.035]}}},
    {"disturbance": {"scale": 1.4}},
], ids=["plant-13%-lighter", "plant-15%-heavier", "disturbance-x1.4"])
def test_on_rotors_the_observers_keep_their_advantage_off_the_model(mismatch):
    """quad_x and quad_x_dob on a vehicle the model has wrong (mass, inertia) or under a larger
    disturbance (within the rotors' yaw authority): both smooth, smc_dob's RMS after 5 s at
    least 10x smaller and within 1e-4 m (bench/dob_robustness.py draws many such flights)."""
    seed_law, dob = figures("quad_x", mismatch), figures("quad_x_dob", mismatch)
    assert seed_law["tau_step_rms_after_3s_Nm"] <= TAU_STEP_RMS_NM
    assert dob["tau_step_rms_after_3s_Nm"] <= TAU_STEP_RMS_NM
    assert dob["rms_pos_err_after_5s_m"] <= 1.0e-4
    assert dob["rms_pos_err_after_5s_m"] * 10.0 < seed_law["rms_pos_err_after_5s_m"]


# --- the composite Lyapunov functions -------------------------------------------------------------
# Each stage is built with a tiny period: its discrete observer (α = 1 − exp(−L T), the one
# flown) then is the continuous one over one step, and (W(T) − W(0))/T along the true dynamics
# is Ẇ(0) up to O(T).

H = 1e-7  # s


def _rand(sigma):
    return tuple(float(x) for x in RNG.normal(0.0, sigma, 3))


def position_stage(bandwidth=20.0):
    c = load_scenario("seed_dob").controller
    return PositionDOB(c.mass_kg, c.gravity_m_s2, c.k1, c.k2, c.rho1, c.eps1, bandwidth, H, 1e9)


def body_z_attitude(direction):
    """A quaternion whose body z axis (FRD down) points along ``direction`` (NED)."""
    z = np.asarray(direction) / np.linalg.norm(direction)
    rot, _ = Rotation.align_vectors([z], [[0.0, 0.0, 1.0]])
    return tuple(rot.as_quat())


def set_estimate(stage, v, d_hat):
    stage.aux = vec.sub(d_hat, vec.scale(stage.gain_v, v))
    stage.thrust_half = 0.0


def position_w(stage, s1, d, d_hat):
    d_err = vec.sub(d, d_hat)
    return 0.5 * vec.dot(s1, s1) + vec.dot(d_err, d_err) / (2.0 * stage.bandwidth * stage.k2)


def position_step(stage, state, setpoint, d_of_t):
    """One step of T = H from ``state`` with d(t): (W(0), W(H), s1, d̃, ḋ). The vehicle's thrust
    axis is along F (the seed's perfect-attitude assumption); ``d_of_t`` is the disturbance."""
    m, g = stage.mass_kg, stage.gravity_m_s2
    d_hat = stage.estimate(state.velocity_m_s)
    force = stage.update(state, setpoint).force_N   # F does not depend on the attitude ...
    state = VehicleState(state.position_m, state.velocity_m_s, body_z_attitude(force))
    set_estimate(stage, state.velocity_m_s, d_hat)
    out = stage.update(state, setpoint)             # ... so this is the same F, along b_z
    assert np.allclose(out.force_N, force, rtol=1e-12)
    e_p, s1 = out.error_m, out.sliding_m_s
    w0 = position_w(stage, s1, d_of_t(0.0), d_hat)

    def rhs(t, x):
        p, v = x[:3], x[3:]
        d = d_of_t(t)
        return np.concatenate([v, [-force[0] / m + d[0], -force[1] / m + d[1],
                                   g - force[2] / m + d[2]]])
    x = np.array(state.position_m + state.velocity_m_s)
    k1 = rhs(0, x)
    k2 = rhs(H / 2, x + H / 2 * k1)
    k3 = rhs(H / 2, x + H / 2 * k2)
    k4 = rhs(H, x + H * k3)
    x1 = x + H / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    p1, v1 = tuple(x1[:3]), tuple(x1[3:])
    d_hat1 = stage.estimate(v1, quat.rotate(state.attitude, vec.E3))
    t1 = H
    sp1 = PositionSetpoint(vec.add(setpoint.position_m,
                                   vec.add(vec.scale(t1, setpoint.velocity_m_s),
                                           vec.scale(0.5 * t1 * t1, setpoint.acceleration_m_s2))),
                           vec.add(setpoint.velocity_m_s, vec.scale(t1, setpoint.acceleration_m_s2)),
                           setpoint.acceleration_m_s2)
    e1 = vec.sub(p1, sp1.position_m)
    s1_next = vec.add(vec.sub(v1, sp1.velocity_m_s), vec.scale(stage.k1, e1))
    w1 = position_w(stage, s1_next, d_of_t(t1), d_hat1)
    return w0, w1, s1, vec.sub(d_of_t(0.0), d_hat), e_p


def random_position_case():
    state = VehicleState(_rand(1.0), _rand(1.0))
    setpoint = PositionSetpoint(_rand(1.0), _rand(1.0), _rand(2.0))
    d = _rand(0.3)
    d_hat = vec.add(d, _rand(0.3))
    return state, setpoint, d, d_hat


def test_position_composite_function_decreases_as_derived_for_a_constant_disturbance():
    """W1 = ½ s1ᵀs1 + d̃ᵀd̃/(2 L_F k2):
    Ẇ1 = −k2‖s1‖² − ρ1‖s1‖²/(‖s1‖+ε1) + s1ᵀd̃ − ‖d̃‖²/k2
       ≤ −(k2/2)‖s1‖² − ρ1‖s1‖²/(‖s1‖+ε1) − ‖d̃‖²/(2 k2) < 0."""
    for _ in range(40):
        stage = position_stage()
        state, setpoint, d, d_hat = random_position_case()
        set_estimate(stage, state.velocity_m_s, d_hat)
        w0, w1, s1, d_err, _ = position_step(stage, state, setpoint, lambda t: d)
        numeric = (w1 - w0) / H
        ss = vec.dot(s1, s1)
        switching = stage.rho1 * ss / (math.sqrt(ss) + stage.eps1)
        predicted = (-stage.k2 * ss - switching + vec.dot(s1, d_err)
                     - vec.dot(d_err, d_err) / stage.k2)
        bound = -0.5 * stage.k2 * ss - switching - vec.dot(d_err, d_err) / (2.0 * stage.k2)
        assert numeric == pytest.approx(predicted, rel=1e-4, abs=1e-6)
        assert numeric <= bound + 1e-4 * abs(bound)
        assert numeric < 0.0


def test_position_composite_function_with_a_drifting_disturbance_keeps_its_bound():
    """With ḋ ≠ 0 the derivative gains d̃ᵀḋ/(L_F k2), bounded by ‖d̃‖‖ḋ‖/(L_F k2)."""
    for _ in range(30):
        stage = position_stage()
        state, setpoint, d, d_hat = random_position_case()
        d_dot = _rand(1.0)
        set_estimate(stage, state.velocity_m_s, d_hat)
        w0, w1, s1, d_err, _ = position_step(stage, state, setpoint,
                                             lambda t: vec.add(d, vec.scale(t, d_dot)))
        numeric = (w1 - w0) / H
        ss = vec.dot(s1, s1)
        switching = stage.rho1 * ss / (math.sqrt(ss) + stage.eps1)
        lk = stage.bandwidth * stage.k2
        predicted = (-stage.k2 * ss - switching + vec.dot(s1, d_err)
                     - vec.dot(d_err, d_err) / stage.k2 + vec.dot(d_err, d_dot) / lk)
        bound = (-0.5 * stage.k2 * ss - switching - vec.dot(d_err, d_err) / (2.0 * stage.k2)
                 + vec.norm(d_err) * vec.norm(d_dot) / lk)
        assert numeric == pytest.approx(predicted, rel=1e-4, abs=1e-6)
        assert numeric <= bound + 1e-4 * abs(bound) + 1e-6


def test_position_lyapunov_check_catches_a_wrong_sign_of_the_feedforward():
    """The same check on a stage that adds −m d̂ (the estimate's sign flipped) fails."""
    class Flipped(PositionDOB):
        def update(self, state, setpoint):
            out = super().update(state, setpoint)             # F_seed + m d̂
            seed = PositionSMC.update(self, state, setpoint)  # F_seed
            force = vec.sub(vec.scale(2.0, seed.force_N), out.force_N)   # F_seed − m d̂
            return type(out)(force, out.sliding_m_s, out.error_m)
    c = load_scenario("seed_dob").controller
    mismatches = 0
    for _ in range(20):
        stage = Flipped(c.mass_kg, c.gravity_m_s2, c.k1, c.k2, c.rho1, c.eps1, 20.0, H, 1e9)
        state, setpoint, d, d_hat = random_position_case()
        set_estimate(stage, state.velocity_m_s, d_hat)
        w0, w1, s1, d_err, _ = position_step(stage, state, setpoint, lambda t: d)
        ss = vec.dot(s1, s1)
        predicted = (-stage.k2 * ss - stage.rho1 * ss / (math.sqrt(ss) + stage.eps1)
                     + vec.dot(s1, d_err) - vec.dot(d_err, d_err) / stage.k2)
        mismatches += abs((w1 - w0) / H - predicted) > 1e-3 * max(1.0, abs(predicted))
    assert mismatches >= 15


def attitude_stage(bandwidth=50.0, scenario="seed_dob"):
    c = load_scenario(scenario).controller
    return AttitudeDOB(c.inertia_kg_m2, c.lambda_1_s, c.k_omega_Nms, c.rho2_Nm, c.eps2_rad_s,
                       c.k_q_Nm, bandwidth, H, 1e9)


@pytest.mark.parametrize("scenario", ["seed_dob", "quad_x_dob"])
def test_attitude_composite_function_decreases_as_derived(scenario):
    """W2 = V2 + d̃_τᵀd̃_τ/(2 L_τ κ), κ = min K_Ω, for a constant δ_τ:
    Ẇ2 = −s2ᵀK_Ωs2 − ρ2‖s2‖²/(‖s2‖+ε2) − k_q η_eᵀΛη_e + s2ᵀd̃_τ − ‖d̃_τ‖²/κ
       ≤ −s2ᵀ(K_Ω − κ/2)s2 − ρ2‖s2‖²/(‖s2‖+ε2) − k_q η_eᵀΛη_e − ‖d̃_τ‖²/(2κ) < 0."""
    checked = 0
    while checked < 30:
        stage = attitude_stage(scenario=scenario)
        q = tuple(Rotation.random(random_state=RNG).as_quat())
        q_d = tuple(Rotation.random(random_state=RNG).as_quat())
        if stage.error_quaternion(q, q_d)[3] < 0.2:
            continue  # away from q_e = 0, where the short-rotation choice switches
        omega, omega_d, omega_d_dot = _rand(2.0), _rand(1.0), _rand(3.0)
        d_tau = _rand(0.3)
        d_hat = vec.add(d_tau, _rand(0.3))
        stage.aux = vec.sub(d_hat, vec.scale(stage.gain_h, vec.mul(stage.inertia, omega)))
        out = stage.update(q, omega, q_d, omega_d, omega_d_dot)
        kappa = min(stage.k_omega)
        lk = stage.bandwidth * kappa
        d_err = vec.sub(d_tau, d_hat)
        w0 = stage.lyapunov(q, omega, q_d, omega_d) + vec.dot(d_err, d_err) / (2.0 * lk)
        q1, omega1, q_d1, omega_d1, _ = advance(stage, (q, omega, q_d, omega_d, omega_d_dot),
                                                vec.add(out.torque_Nm, d_tau), H, steps=1)
        d_err1 = vec.sub(d_tau, stage.estimate(omega1))
        w1 = stage.lyapunov(q1, omega1, q_d1, omega_d1) + vec.dot(d_err1, d_err1) / (2.0 * lk)
        numeric = (w1 - w0) / H
        s2, eta = out.sliding_rad_s, out.error[:3]
        ss = vec.dot(s2, s2)
        switching = stage.rho2 * ss / (math.sqrt(ss) + stage.eps2)
        kq = stage.k_q * vec.dot(eta, vec.mul(stage.lam, eta))
        predicted = (-vec.dot(s2, vec.mul(stage.k_omega, s2)) - switching - kq
                     + vec.dot(s2, d_err) - vec.dot(d_err, d_err) / kappa)
        bound = (-vec.dot(s2, vec.mul(tuple(k - kappa / 2 for k in stage.k_omega), s2))
                 - switching - kq - vec.dot(d_err, d_err) / (2.0 * kappa))
        assert numeric == pytest.approx(predicted, rel=2e-4, abs=1e-5)
        assert numeric <= bound + 2e-4 * abs(bound) + 1e-5
        assert numeric < 0.0
        checked += 1


# --- the observers in flight ----------------------------------------------------------------------

def fly(scenario, seconds, cascade=None):
    """The in-process runner's loop, keeping the cascade: returns (cascade, times, d̂, d̂_τ)."""
    plant = make_plant(scenario)
    if cascade is None:
        cascade = Cascade(scenario.controller)
    cascade.reset(plant.state.vehicle_state())
    trajectory = scenario.trajectory()
    hz = scenario.controller.attitude_hz
    substeps = scenario.physics_steps_per_attitude_step
    times, force_est, torque_est, positions = [], [], [], []
    setpoint = trajectory.setpoint(0.0)
    for tick in range(round(seconds * hz)):
        state = plant.state.vehicle_state()
        if tick % cascade.position_divider == 0:
            setpoint = trajectory.setpoint(tick / hz)
            # the estimate this position step flies with (held between position steps)
            d_hat = cascade.position.estimate(state.velocity_m_s,
                                              quat.rotate(state.attitude, vec.E3))
        torque_est.append(cascade.attitude.estimate(state.body_rate_rad_s))
        force_est.append(d_hat)
        times.append(tick / hz)
        out = cascade.step(tick, state, setpoint)
        positions.append(plant.state.position_m)
        for _ in range(substeps):
            plant.step(out.rotor_thrust_N)
    return cascade, np.array(times), np.array(force_est), np.array(torque_est), np.array(positions)


def test_the_observers_converge_to_a_constant_disturbance():
    force, torque = (0.6, -0.9, 1.2), (0.25, -0.15, 0.1)
    scenario = load_scenario("seed_dob", {"disturbance": {
        "kind": "sinusoids", "force_N": [[], [], []], "torque_Nm": [[], [], []],
        "force_offset_N": list(force), "torque_offset_Nm": list(torque)}})
    _, t, d_hat, d_tau_hat, _ = fly(scenario, 8.0)
    late = t >= 6.0
    m = scenario.controller.mass_kg
    assert np.max(np.abs(d_hat[late] - np.array(force) / m)) < 2e-3          # m/s², of 0.5
    assert np.max(np.abs(d_tau_hat[late] - np.array(torque))) < 2e-3         # N·m, of 0.3


def test_the_estimates_track_and_stay_bounded_under_the_seeds_disturbance():
    scenario = load_scenario("seed_dob")
    _, t, d_hat, d_tau_hat, _ = fly(scenario, 20.0)
    disturbance = scenario.disturbance()
    wrench = [disturbance.wrench(x) for x in t]
    d_true = np.array([w[0] for w in wrench]) / scenario.controller.mass_kg
    tau_true = np.array([w[1] for w in wrench])
    bound = GAIN_DEFAULTS["dob_force_max_m_s2"]
    assert np.all(np.linalg.norm(d_hat, axis=1) <= bound + 1e-12)
    assert np.all(np.linalg.norm(d_tau_hat, axis=1) <= GAIN_DEFAULTS["dob_torque_max_Nm"] + 1e-12)
    after = t >= 3.0
    # ḋ ≤ 0.2π × 0.1 m/s³: the lag error D′/L_F is 3e-3 m/s²; the attitude's share adds to it
    assert np.max(np.linalg.norm(d_hat[after] - d_true[after], axis=1)) < 0.01
    assert np.max(np.linalg.norm(d_tau_hat[after] - tau_true[after], axis=1)) < 0.01
    assert np.max(np.linalg.norm(d_hat[after], axis=1)) < 1.2 * np.max(
        np.linalg.norm(d_true, axis=1)) + 0.01


def test_reset_clears_the_observers_and_reflies_the_same_flight_bit_for_bit():
    scenario = load_scenario("seed_dob")
    cascade, _, d_hat, d_tau_hat, p = fly(scenario, 2.0)
    assert np.linalg.norm(d_hat[-1]) > 1e-3 and np.linalg.norm(d_tau_hat[-1]) > 1e-3
    cascade.reset(make_plant(scenario).state.vehicle_state())
    assert cascade.position.aux is None and cascade.attitude.aux is None
    assert cascade.position.estimate((1.0, 2.0, 3.0)) == vec.ZERO
    assert cascade.attitude.estimate((1.0, 2.0, 3.0)) == vec.ZERO
    _, _, d_hat2, d_tau_hat2, p2 = fly(scenario, 2.0, cascade)   # fly() resets it again
    assert np.array_equal(p2, p) and np.array_equal(d_hat2, d_hat)
    assert np.array_equal(d_tau_hat2, d_tau_hat)


# --- configuration ----------------------------------------------------------------------------------

def test_unknown_or_bad_gains_raise():
    for gains in ({"dob_force_hz": 3.0}, {"dob_force_rad_s": 0.0}, {"dob_torque_max_Nm": -1.0},
                  {"dob_torque_rad_s": float("nan")}):
        scenario = load_scenario("seed_dob", {"controller": {"gains": gains}})
        with pytest.raises(ValueError):
            Cascade(scenario.controller)


def test_the_observers_are_stable_at_their_stages_rates():
    """L T well below 1 at the defaults (position 100 Hz, attitude 500 Hz); the sampled SMC
    loops keep the seed's (k2 + ρ1/ε1) T < 2 and (K_Ω + ρ2/ε2) T / J < 2."""
    for name in ("seed_dob", "quad_x_dob"):
        c = load_scenario(name).controller
        cascade = Cascade(c)
        pos, att = cascade.position, cascade.attitude
        assert pos.bandwidth * pos.period_s == pytest.approx(0.2)
        assert att.bandwidth * att.period_s == pytest.approx(0.1)
        assert 0.0 < 1.0 - pos.alpha < 1.0 and 0.0 < 1.0 - att.alpha < 1.0
        assert pos.loop_gain_times_period(1.0 / c.position_hz) < 2.0
        assert att.loop_gain_times_period(1.0 / c.attitude_hz) < 2.0
