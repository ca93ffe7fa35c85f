"""Flying on sensors (``seed_mocap``, ``seed_gps``): the issue's acceptance figures, against the
true state, in-process and over UDP in lockstep.

In-process flights run the same sensors, wire precision (``wire_roundtrip_frame``), estimator
and cascade as the pair over UDP; the UDP flights are ``sitl demo``'s: real processes, real
sockets, the estimator inside the autopilot process, ``gcs lissajous`` streaming the targets.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2
from scipy import stats

from autopilot import jit
from autopilot.estimation import estimator as est
from gcs_tools.report import estimate_errors, load_tlog
from sitl.demo import run_demo
from gcs_tools.metrics import compute_metrics
from sitl.runner import run_inprocess
from sitl_plant.scenario import load_scenario


def fly(name: str, overrides: dict | None = None) -> dict:
    # fast="auto": the kernels where numba is installed, the same samples bit for bit
    # (tests/test_fast_path.py), in two thirds of the time
    run = run_inprocess(load_scenario(name, overrides), fast="auto")
    metrics = compute_metrics(run.samples, wall_time_s=run.wall_time_s, transport="inprocess",
                              scenario=name)
    metrics["samples"] = run.samples
    return metrics


@pytest.fixture(scope="module")
def mocap():
    return fly("seed_mocap")


@pytest.fixture(scope="module")
def gps():
    return fly("seed_gps")


def test_seed_mocap_in_process_meets_the_issue_figures(mocap):
    assert mocap["max_pos_err_after_3s_m"] <= 2.0e-3
    assert mocap["rms_pos_err_after_5s_m"] <= 1.0e-3
    assert mocap["tau_step_rms_after_3s_Nm"] <= 0.3
    assert mocap["est_pos_err_rms_after_5s_m"] <= 0.5e-3
    assert mocap["q_e_final"] >= 0.9999


def test_seed_gps_tracks_within_five_centimetres_and_the_gps_error(gps):
    rms = gps["rms_pos_err_after_5s_m"]
    assert rms <= 0.05
    # no figure worse than the GPS error that drives it: the tracking error is the estimate's
    # error (which follows the receiver's correlated error) plus the control's own
    assert rms <= gps["gps_err_rms_after_5s_m"] * 1.05
    assert gps["tau_step_rms_after_3s_Nm"] <= 0.3
    assert gps["q_e_final"] >= 0.9999


def test_the_estimate_is_consistent_over_seeds():
    """Each flight's time-averaged NEES, averaged over N flights (sensor seeds), lies within the
    95 % bounds of a chi-square mean of 3 N degrees of freedom over N (position and attitude,
    3 each). A flight's time average counts as one draw: its samples are correlated in time
    (the GPS error over 60 s), so this is the conservative form of the test."""
    seeds = (2, 3, 4)
    for name in ("seed_mocap", "seed_gps"):
        runs = [fly(name, {"duration_s": 6.0, "sensors": {"seed": s}}) for s in seeds]
        n = len(runs)
        lo, hi = stats.chi2.ppf([0.025, 0.975], 3 * n) / n
        for key in ("nees_position_mean", "nees_attitude_mean"):
            mean = float(np.mean([r[key] for r in runs]))
            assert lo <= mean <= hi, (name, key, mean, (lo, hi))


def test_flights_on_sensors_repeat_bit_for_bit_and_differ_by_seed():
    short = {"duration_s": 2.0}
    a = run_inprocess(load_scenario("seed_mocap", short)).samples
    b = run_inprocess(load_scenario("seed_mocap", short), fast="auto").samples
    for key in a:
        assert np.array_equal(a[key], b[key]), key
    c = run_inprocess(load_scenario("seed_mocap", {**short, "sensors": {"seed": 9}}),
                      fast="auto").samples
    assert not np.array_equal(a["est_position_m"], c["est_position_m"])
    assert not np.array_equal(a["torque_Nm"], c["torque_Nm"])


@pytest.mark.parametrize("name", ["seed_gps", "ground"])
def test_the_error_computed_after_the_flight_is_the_error_computed_at_each_step(monkeypatch,
                                                                                 name):
    """The in-process runner and the autopilot process record each step's ``error_record`` and
    compute the estimate's error against the truth once the flight is over
    (``error_from_record``): every step of an in-process flight (in the air; on the ground,
    aligning, with no estimate yet) has in its samples the floats ``estimation_error`` gives at
    that step, NaN where it says NaN."""
    from autopilot.estimation import onboard
    from sitl import runner

    def bits(values):
        return np.asarray(values, dtype=float).view(np.uint64)

    at_each_step = []

    def record_and_error(estimator, truth):
        record = onboard.error_record(estimator, truth)
        assert len(record) == onboard.ERROR_RECORD_LENGTH
        dp, dtheta, nees_p, nees_a = onboard.estimation_error(estimator, truth)
        at_each_step.append((*dp, *dtheta, nees_p, nees_a))
        return record

    monkeypatch.setattr(runner, "error_record", record_and_error)
    s = run_inprocess(load_scenario(name, {"duration_s": 1.0})).samples
    assert len(at_each_step) == 501
    after = np.column_stack([s["est_error_position_m"], s["est_error_attitude_rad"],
                             s["nees_position"], s["nees_attitude"]])
    assert np.array_equal(bits(after), bits(at_each_step))
    nan = int(np.isnan(after[:, 6]).sum())
    if name == "seed_gps":  # started in the air on its launch pose: an estimate at every step
        assert nan == 0
    else:  # landed, aligning: no estimate for the first second
        assert nan >= 400


def test_a_sample_columns_array_is_the_one_numpy_builds_from_the_rows():
    """``SampleLog``'s columns from one flat run of floats: the arrays ``np.asarray`` gives,
    shapes and bits, for tuples, floats, bools and no rows at all."""
    from sitl.runner import _column
    rng = np.random.default_rng(3)
    cases = [[tuple(rng.standard_normal(3).tolist()) for _ in range(50)],
             [tuple(rng.standard_normal(4).tolist()) for _ in range(7)],
             rng.standard_normal(20).tolist(), [True, False, True], [], [(1.0, math.nan)]]
    for rows in cases:
        want, got = np.asarray(rows, dtype=float), _column(rows)
        assert got.shape == want.shape and got.dtype == want.dtype
        assert np.array_equal(got.view(np.uint64), want.view(np.uint64))


# --- over UDP, in lockstep: sitl demo's pair and ground station ---------------------------------

def tlog_messages(path) -> list:
    log = mavutil.mavlink_connection(str(path), dialect="common")
    out = []
    while (msg := log.recv_match()) is not None:
        if msg.get_type() != "BAD_DATA" and msg.get_srcSystem() == 1:
            out.append(msg)
    return out


def test_seed_mocap_over_udp_in_lockstep(tmp_path, mocap):
    log = tmp_path / "flight.tlog"
    metrics, samples = run_demo("seed_mocap", echo=False, workdir=tmp_path, log_path=log,
                                fast=jit.AVAILABLE)  # the pair on its kernels: same flight
    assert metrics["transport"] == "udp" and metrics["lost_datagrams"] == 0
    assert metrics["max_pos_err_after_3s_m"] <= 2.0e-3
    assert metrics["rms_pos_err_after_5s_m"] <= 1.0e-3
    assert metrics["tau_step_rms_after_3s_Nm"] <= 0.3
    assert metrics["est_pos_err_rms_after_5s_m"] <= 0.5e-3
    # the same estimator on the same samples as in-process (the targets come from the ground
    # station over the link instead of the trajectory: the flights agree to a few micrometres)
    assert abs(metrics["rms_pos_err_after_5s_m"] - mocap["rms_pos_err_after_5s_m"]) < 2e-5
    messages = tlog_messages(log)
    kinds = {m.get_type() for m in messages}
    assert {"ESTIMATOR_STATUS", "ODOMETRY", "HIL_STATE_QUATERNION"} <= kinds
    status = [m for m in messages if m.get_type() == "ESTIMATOR_STATUS"]
    good = est.ATTITUDE | est.VELOCITY_HORIZ | est.POS_HORIZ_REL | est.POS_VERT_ABS
    assert all(m.flags & good == good for m in status[5:])
    assert max(m.pos_horiz_accuracy for m in status[5:]) < 2e-3
    odometry = [m for m in messages if m.get_type() == "ODOMETRY"]
    assert all(m.frame_id == mavlink2.MAV_FRAME_LOCAL_NED for m in odometry)
    assert all(0.0 < m.pose_covariance[0] < 1e-5 for m in odometry[5:])
    # gcs report: the estimate against the truth, the truth's float position (GT_POS) taken
    flight = load_tlog(log)
    assert flight.has_truth and flight.truth_position_float
    errors = estimate_errors(flight)
    late = errors.time_s >= 5.0
    rms = float(np.sqrt(np.mean(np.sum(errors.position_error_m[late] ** 2, axis=1))))
    assert rms < 1e-3, rms  # the 50 Hz telemetry, float32: the estimate's 0.3 mm, not 1 cm


def outage_scenario(tmp_path, base: str, sensor: str, start_s: float, end_s: float):
    path = tmp_path / f"{base}_{sensor}_loss.toml"
    path.write_text(f'base = "{base}"\nduration_s = {end_s + 4.0}\n'
                    f'[sensors.{sensor}]\noutages_s = [[{start_s}, {end_s}]]\n')
    return path


@pytest.mark.parametrize("base, sensor, start_s, end_s, lost, regained, bit, bound_m", [
    # the fixes delivered at 4.92 s and next at 9.92 s: 5 s without GPS, EKF2_NOAID_TOUT's
    # limit of dead reckoning (on the IMU, barometer and magnetometer)
    ("seed_gps", "gps", 5.0, 9.9, "GPS lost", "GPS regained", est.POS_HORIZ_ABS, 0.5),
    ("seed_mocap", "mocap", 5.0, 6.0, "Mocap lost", "Mocap regained", est.POS_HORIZ_REL, 0.05),
])
def test_a_sensor_that_stops_is_reported_flown_through_and_recovered(
        tmp_path, base, sensor, start_s, end_s, lost, regained, bit, bound_m):
    """GPS loss for 5 s, mocap loss for 1 s, mid-flight over UDP: STATUSTEXT and ESTIMATOR_STATUS
    report it within 1 s, the vehicle keeps flying on the IMU (within EKF2_NOAID_TOUT), and the
    estimate recovers when the sensor returns."""
    log = tmp_path / "flight.tlog"
    scenario = outage_scenario(tmp_path, base, sensor, start_s, end_s)
    metrics, samples = run_demo(str(scenario), echo=False, workdir=tmp_path, log_path=log,
                                fast=jit.AVAILABLE)
    messages = tlog_messages(log)
    # STATUSTEXT carries no time: it is dated by the vehicle's clock in the telemetry before it
    clock_s = 0.0
    said: dict[str, float] = {}
    flag_lost_s = flag_back_s = None
    for m in messages:
        if hasattr(m, "time_boot_ms"):
            clock_s = m.time_boot_ms / 1e3
        if m.get_type() == "ESTIMATOR_STATUS":
            clock_s = m.time_usec / 1e6
            if clock_s >= start_s and flag_lost_s is None and not m.flags & bit:
                flag_lost_s = clock_s
            if flag_lost_s is not None and flag_back_s is None and m.flags & bit:
                flag_back_s = clock_s
        if m.get_type() == "STATUSTEXT":
            said.setdefault(m.text, clock_s)
    assert lost in said and start_s <= said[lost] <= start_s + 1.0, said
    assert regained in said and end_s <= said[regained] <= end_s + 1.0, said
    t = samples["time_s"]
    error = np.linalg.norm(samples["position_m"] - samples["target_m"], axis=1)
    during = (t >= start_s) & (t < end_s + 1.0)
    assert error[during].max() < bound_m  # it kept flying the Lissajous on what remained
    after = t >= end_s + 3.0
    normal = (t >= 3.0) & (t < start_s)
    assert error[after].max() < 3.0 * max(error[normal].max(), 1e-3)  # and recovered
    assert not any(text.startswith("Failsafe") for text in said), said
    # ESTIMATOR_STATUS: the position no longer "good" (only predicted) within 1 s of the loss,
    # good again within 1 s of the return
    assert flag_lost_s is not None and flag_lost_s <= start_s + 1.0, flag_lost_s
    assert flag_back_s is not None and end_s <= flag_back_s <= end_s + 1.0, flag_back_s
    # the sensor's return reset the position to it: ODOMETRY's reset_counter counts it
    odometry = [m for m in messages if m.get_type() == "ODOMETRY"]
    before = {m.reset_counter for m in odometry if m.time_usec < start_s * 1e6}
    after = {m.reset_counter for m in odometry if m.time_usec > (end_s + 1.0) * 1e6}
    assert before == {0} and after and min(after) >= 1, (before, after)


def test_a_gps_loss_beyond_the_dead_reckoning_limit_lands(tmp_path):
    """GPS gone for 7 s: after EKF2_NOAID_TOUT (5 s) without aiding the position estimate is
    invalid, and the vehicle takes PX4's failsafe: it lands (descends) where it is; the GPS's
    return makes the estimate valid again, the landing goes on."""
    log = tmp_path / "flight.tlog"
    scenario = outage_scenario(tmp_path, "seed_gps", "gps", 5.0, 12.0)
    _, samples = run_demo(str(scenario), echo=False, workdir=tmp_path, log_path=log,
                          fast=jit.AVAILABLE)
    texts = [m.text for m in tlog_messages(log) if m.get_type() == "STATUSTEXT"]
    want = ["GPS lost", "position estimate invalid: no aiding for 5 s",
            "Failsafe: no local position: Mode Land", "GPS regained", "position estimate valid"]
    got = [t for t in texts if t in want]
    assert got == want, texts
    t = samples["time_s"]
    p = samples["position_m"]
    landing = t >= 14.0  # braked in x, y (the Lissajous moves at ~1.5 m/s), descending slowly
    velocity = np.diff(p[landing], axis=0) / np.diff(t[landing])[:, None]
    assert float(np.max(np.linalg.norm(velocity[:, :2], axis=1))) < 0.2
    assert 0.3 < float(np.median(velocity[:, 2])) < 1.2  # NED z grows: down, at MPC_LAND_SPEED
