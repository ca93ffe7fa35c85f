"""The envelope in closed loop: the `ground` scenario's vehicle (four rotors, PX4's default
limits) flown by the cascade in process against position steps a ground station might send,
and the `quad_x` scenario against the seed's claims (issue 11's acceptance figures). The same
steps over UDP through the autopilot process: tests/test_envelope_udp.py."""

import math

import numpy as np
import pytest

from autopilot.control.cascade import Cascade
from autopilot.control.types import PositionSetpoint
from gcs_tools.metrics import claims_passed, compute_metrics
from sitl.runner import run_inprocess
from sitl_plant.plant import make_plant
from sitl_plant.scenario import load_scenario

HOVER = [0.0, 0.0, -2.5]
ROTOR_MAX_N = 25.0       # seed_quad's rotors (the vehicle file), pinned here


def fly_step(goal, seconds):
    """The ground scenario's vehicle hovering at 2.5 m (ground out of reach), sent one
    position-only target: per-step speeds, tilt and rotor commands, and the final error."""
    scenario = load_scenario("ground_truth", {"plant": {"ground_z_m": 1e9},
                                        "initial": {"position_m": HOVER}})
    plant = make_plant(scenario)
    cascade = Cascade(scenario.controller)
    cascade.reset(plant.state.vehicle_state())
    target = PositionSetpoint(position_m=goal)
    rows = []
    for tick in range(round(seconds * scenario.controller.attitude_hz)):
        state = plant.state
        out = cascade.step(tick, state.vehicle_state(), target)
        x, y = state.attitude[0], state.attitude[1]
        rows.append((*state.velocity_m_s, math.degrees(math.acos(1.0 - 2.0 * (x * x + y * y))),
                     min(out.rotor_thrust_N), max(out.rotor_thrust_N)))
        for _ in range(scenario.physics_steps_per_attitude_step):
            plant.step(out.rotor_thrust_N)
    return scenario, np.array(rows), math.dist(plant.state.position_m, goal), cascade


@pytest.mark.parametrize("goal, seconds", [
    ((30.0, 0.0, -2.5), 15.0),          # 30 m north
    ((0.0, 0.0, -10.5), 10.0),          # 8 m up
    ((0.0, 0.0, 5.5), 12.0),            # 8 m down
    ((707.1, 707.1, -2.5), 95.0),       # 1 km diagonal: inside the limits all the way
])
def test_a_position_step_is_flown_inside_px4s_envelope(goal, seconds):
    """Measured: peak 8.241 / 12.003 m/s horizontal (30 m, 1 km), 3.002 up, 1.503 down, tilt
    26.8 deg at most, arrival within 1.0-1.6 mm, commands within [0, 22.5] N."""
    scenario, rows, error_m, cascade = fly_step(goal, seconds)
    env = scenario.controller.envelope
    assert (env.xy_vel_max_m_s, env.z_vel_max_up_m_s, env.z_vel_max_dn_m_s) == (12.0, 3.0, 1.5)
    assert env.tilt_max_deg == 45.0
    assert np.hypot(rows[:, 0], rows[:, 1]).max() <= 12.0 * 1.05
    assert -rows[:, 2].min() <= 3.0 * 1.05
    assert rows[:, 2].max() <= 1.5 * 1.05
    assert rows[:, 3].max() <= 45.0 + 2.0
    assert error_m < 0.05 and cascade.governor.locked
    assert rows[:, 4].min() >= 0.0 and rows[:, 5].max() <= ROTOR_MAX_N


def test_quad_x_meets_the_seeds_claims_on_rotors():
    """The seed's claims, flown on four rotors in the envelope (issue 11, item 4). Measured:
    0.619 mm after 3 s, 1 mm from 2.81 s, eta_e below 1e-2 from 0.90 s, tau step RMS 0.0053."""
    result = run_inprocess(load_scenario("quad_x"))
    m = compute_metrics(result.samples, wall_time_s=result.wall_time_s, transport="inprocess",
                        scenario="quad_x")
    assert claims_passed(m), m
    assert m["max_pos_err_after_3s_m"] <= 1.0e-3 and m["pos_err_below_1mm_from_s"] <= 3.0
    assert m["rotor_cmd_min_N"] >= 0.0 and m["rotor_cmd_max_N"] <= ROTOR_MAX_N
    assert m["tilt_max_deg"] <= 45.0 + 2.0


def test_quad_x_with_px4s_default_jerk_catches_the_seeds_start_later():
    """Physics before tuning: the seed's trajectory starts at 1.7 m/s with the vehicle at rest,
    and the reference can only catch it at the jerk limit. With PX4's default 8 m/s^3 the
    1 mm level is reached at 3.15 s (measured), past the seed's 3 s; quad_x's 20 m/s^3 makes
    it 2.81 s. The figure moves with the limit, not with the SMC's gains."""
    result = run_inprocess(load_scenario("quad_x", {"envelope": {"jerk_max_m_s3": 8.0}}))
    m = compute_metrics(result.samples, wall_time_s=result.wall_time_s, transport="inprocess",
                        scenario="quad_x")
    assert 3.0 < m["pos_err_below_1mm_from_s"] < 3.5
    assert m["rms_pos_err_after_5s_m"] < 1.0e-3
