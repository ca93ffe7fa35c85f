"""Whole flights in-process: the seed's claims, hover, determinism, scenario files, the CLI."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from autopilot.control.cascade import Cascade
from autopilot.control.position_smc import PositionSMC
from autopilot.control.types import PositionSetpoint, VehicleState
from gcs_tools.metrics import (METRIC_KEYS, ROTOR_METRIC_KEYS, SEED_CLAIMS, below_from,
                                compute_metrics)
from sitl.runner import run_inprocess
from sitl_plant.scenario import builtin_scenarios, load_scenario


def fly(name, overrides=None):
    scenario = load_scenario(name, overrides)
    result = run_inprocess(scenario)
    return result, compute_metrics(result.samples, wall_time_s=result.wall_time_s,
                                   transport="inprocess", scenario=scenario.name)


@pytest.fixture(scope="module")
def seed_run():
    return fly("seed")


def test_seed_scenario_meets_the_seed_claims(seed_run):
    _, m = seed_run
    assert m["max_pos_err_after_3s_m"] <= 1.0e-3
    assert m["pos_err_below_1mm_from_s"] <= 3.0
    assert m["eta_err_below_1e-2_from_s"] <= 1.2
    assert m["q_e_final"] >= 0.9999
    assert m["tau_step_rms_after_3s_Nm"] <= 0.1
    assert m["tau_max_after_3s_Nm"] <= 1.0
    assert all(c.passed(m) for c in SEED_CLAIMS)
    assert set(m) == set(METRIC_KEYS) | set(ROTOR_METRIC_KEYS)


def test_seed_scenario_starts_with_the_stated_attitude_error(seed_run):
    result, _ = seed_run
    q_e0 = result.samples["q_e"][0]
    assert math.degrees(2 * math.acos(q_e0)) >= 20.0


def test_printed_law_also_flies_the_seed(seed_run):
    _, m = fly("seed_printed_law")
    assert all(c.passed(m) for c in SEED_CLAIMS)
    assert m["max_pos_err_after_3s_m"] != seed_run[1]["max_pos_err_after_3s_m"]


def test_without_rate_feedforward_tracking_is_far_worse(seed_run):
    _, m = fly("seed_no_rate_ff")
    assert m["max_pos_err_after_3s_m"] > 10 * seed_run[1]["max_pos_err_after_3s_m"]


def test_in_process_runs_repeat_bit_for_bit(seed_run):
    result, _ = seed_run
    again, _ = fly("seed")
    for key in ("position_m", "torque_Nm", "thrust_N", "eta_e"):
        assert np.array_equal(result.samples[key], again.samples[key])


def test_hover_with_zero_error_stays_put():
    overrides = {"duration_s": 5.0, "disturbance": {"kind": "none"},
                 "trajectory": {"kind": "hover", "origin_m": [1.0, -2.0, -3.0]},
                 "initial": {"position_m": [1.0, -2.0, -3.0], "attitude_rpy_deg": [0.0, 0.0, 0.0]}}
    result, m = fly("seed", overrides)
    err = np.linalg.norm(result.samples["position_m"] - [1.0, -2.0, -3.0], axis=1)
    assert err.max() < 1e-9
    assert np.abs(result.samples["torque_Nm"]).max() < 1e-9
    assert m["u1_min_N"] == pytest.approx(3.0 * 9.81)


def test_bad_rate_ratio_is_refused_with_a_clear_error(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('base = "seed"\n[controller]\nattitude_hz = 300\n')
    with pytest.raises(ValueError, match="physics_hz=1000 is not an integer multiple of attitude_hz=300"):
        load_scenario(bad)
    worse = tmp_path / "worse.toml"
    worse.write_text('base = "seed"\n[controller]\nposition_hz = 150\n[plant]\nphysics_hz = 1500\n'
                     'actuator = "ideal"\n')
    with pytest.raises(ValueError, match="attitude_hz=500 is not an integer multiple of position_hz=150"):
        load_scenario(worse)


def test_scenario_files_are_the_single_source_of_numbers(tmp_path):
    custom = tmp_path / "slow.toml"
    custom.write_text('base = "seed"\nduration_s = 2.0\n[controller]\nk1 = 1.0\n')
    s = load_scenario(custom)
    assert s.duration_s == 2.0 and s.controller.k1 == 1.0 and s.controller.k2 == 5.0
    result = run_inprocess(s)
    assert result.samples["time_s"][-1] == pytest.approx(2.0)


@pytest.mark.parametrize("name", ["calm", "quad_x"])
def test_other_scenarios_fly(name):
    _, m = fly(name)
    assert m["max_pos_err_after_3s_m"] < 5e-3
    assert m["q_e_final"] > 0.9999


def test_builtin_scenarios_all_load():
    names = builtin_scenarios()
    assert {"seed", "calm", "quad_x", "seed_printed_law"} <= set(names)
    for name in names:
        load_scenario(name)


def test_below_from_semantics():
    t = np.arange(5.0)
    assert below_from(t, np.array([5, 0.1, 5, 0.1, 0.1]), 1.0) == 3.0
    assert below_from(t, np.array([0.1] * 5), 1.0) == 0.0
    assert below_from(t, np.array([0.1, 0.1, 0.1, 0.1, 5]), 1.0) is None


def test_position_smc_is_the_seed_formula():
    pos = PositionSMC(3.0, 9.81, 2.0, 5.0, 5.0, 0.05)
    state = VehicleState(position_m=(0.1, -0.2, 0.3), velocity_m_s=(0.5, 0.0, -0.1))
    sp = PositionSetpoint(position_m=(0.0, 0.0, 0.0), velocity_m_s=(0.2, 0.1, 0.0),
                          acceleration_m_s2=(0.0, 1.0, -0.5))
    out = pos.update(state, sp)
    e = np.array([0.1, -0.2, 0.3])
    ev = np.array([0.3, -0.1, -0.1])
    s1 = ev + 2.0 * e
    expected = 3.0 * (np.array([0, 0, 9.81]) - np.array([0.0, 1.0, -0.5]) + 2.0 * ev + 5.0 * s1
                      + 5.0 * s1 / (np.linalg.norm(s1) + 0.05))
    assert np.allclose(out.force_N, expected, atol=1e-12)


def test_cascade_runs_the_position_stage_on_its_divider():
    c = Cascade(load_scenario("seed").controller)
    updates = [c.step(k, VehicleState(), PositionSetpoint()).position_updated for k in range(12)]
    assert updates == [k % 5 == 0 for k in range(12)]


def test_cli_simulate_writes_the_json_and_prints_the_claims(tmp_path):
    out = tmp_path / "seed.json"
    proc = subprocess.run([sys.executable, "-m", "sitl.cli", "simulate", "--scenario",
                           "calm", "--set", "duration_s=4.0", "--json", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "max_pos_err_after_3s_m" in proc.stdout and "seed's claim" in proc.stdout
    data = json.loads(out.read_text())
    assert set(data) == set(METRIC_KEYS) | set(ROTOR_METRIC_KEYS)
    assert data["transport"] == "inprocess" and data["sim_time_s"] == pytest.approx(4.0)


def test_cli_refuses_a_bad_scenario_clearly(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "sitl.cli", "simulate", "--scenario",
                           "no_such_scenario"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "no scenario 'no_such_scenario'" in proc.stderr
