"""The telemetry log: TlogWriter's records, load_tlog, the report and `gcs record` end to end.

The logs are synthetic: real MAVLink 2 frames encoded with pymavlink, a vehicle tracking a known
path with a known error, so every figure read back can be checked against its truth.
"""

from __future__ import annotations

import argparse
import math
import os
import queue
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v10 import common as mavlink1
from pymavlink.dialects.v20 import common as mavlink2

from autopilot.px4_modes import FlightMode
from autopilot.tlog import TlogWriter, split_frames
from gcs_tools import report
from gcs_tools.report import BOUND_LINE, load_tlog, log_metrics, register, write_report
from gcs_tools.metrics import format_value
from sitl.supervisor import die_with_parent

REPO = Path(__file__).resolve().parents[1]
WALL0_S = 1.7e9
RATE_HZ = 50
DURATION_S = 6.0
OFFSET_M = np.array([0.0025, 0.0, 0.0])  # the steady tracking error injected
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
TIMEOUT_S = 20.0
ARMED = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED | mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def mav(system_id: int = 1, component_id: int = 1) -> mavlink2.MAVLink:
    return mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)


def target_at(t: float) -> np.ndarray:
    return np.array([math.cos(t), math.sin(t), -0.5 * t])


def error_at(t: float) -> np.ndarray:
    """Injected p − p_target: a decaying transient along east plus OFFSET_M."""
    return OFFSET_M + np.array([0.0, 0.05 * math.exp(-2.0 * t), 0.0])


def eta_at(t: float) -> np.ndarray:
    return np.array([0.1 * math.exp(-5.0 * t), 0.0, 0.0])


def heartbeat(m: mavlink2.MAVLink, mode: FlightMode, armed: bool,
              vehicle_type: int = mavlink2.MAV_TYPE_QUADROTOR) -> bytes:
    return m.heartbeat_encode(vehicle_type, mavlink2.MAV_AUTOPILOT_PX4,
                              ARMED if armed else mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                              mode.custom_mode, mavlink2.MAV_STATE_ACTIVE).pack(m)


def bundle(m: mavlink2.MAVLink, tick: int) -> bytes:
    """One telemetry bundle, as the autopilot sends it: 9 frames with equal stamps."""
    ms = tick * 1000 // RATE_HZ
    t = ms / 1000.0
    target = target_at(t)
    p = target + error_at(t)
    eta = eta_at(t)
    frames = [
        m.local_position_ned_encode(ms, *p, 0.1, 0.2, 0.3),
        m.position_target_local_ned_encode(ms, mavlink2.MAV_FRAME_LOCAL_NED, 0b110111111000,
                                           *target, 0, 0, 0, 0, 0, 0, 0, 0),
        m.attitude_quaternion_encode(ms, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [0.0] * 4),
        m.debug_vect_encode(b"SMC_S1", ms * 1000, 0.01, 0.02, 0.03),
        m.debug_vect_encode(b"SMC_S2", ms * 1000, 0.1, 0.2, 0.3),
        m.debug_vect_encode(b"SMC_ETA_E", ms * 1000, *eta),
        m.debug_vect_encode(b"SMC_TAU", ms * 1000, 0.01 * math.sin(t), 0.0, 0.0),
        m.named_value_float_encode(ms, b"SMC_QE", math.sqrt(1.0 - float(eta @ eta))),
        m.named_value_float_encode(ms, b"SMC_U1", 19.6 + 0.1 * t),
    ]
    return b"".join(f.pack(m) for f in frames)


def rotors_at(t: float) -> list[float]:
    """Injected rotor commands (fractions of thrust_max): rotor 1 steady, rotor 2 ramping past
    thrust_max at t = 5 s, rotor 3 at zero thrust, rotor 4 swinging inside the range."""
    return [0.2, 1.2 * t / DURATION_S, 0.0, 0.5 + 0.3 * math.sin(t)]


def motors(m: mavlink2.MAVLink, tick: int, armed: bool, servo: bool = True,
           actuator: bool = True) -> bytes:
    """SERVO_OUTPUT_RAW and ACTUATOR_OUTPUT_STATUS as PX4 SITL scales them (900 us disarmed;
    1000 + 1000 f, whole and saturated in SERVO_OUTPUT_RAW)."""
    us = tick * 1_000_000 // RATE_HZ
    pwm = [1000.0 + 1000.0 * f for f in rotors_at(us / 1e6)] if armed else [900.0] * 4
    frames = []
    if servo:
        raw = [min(2000, max(900, math.floor(x + 0.5))) for x in pwm]
        frames.append(m.servo_output_raw_encode(us & 0xFFFFFFFF, 0, *raw, 0, 0, 0, 0))
    if actuator:
        frames.append(m.actuator_output_status_encode(us, 4, pwm + [0.0] * 28))
    return b"".join(f.pack(m) for f in frames)


def write_flight(path: Path, other_system: bool = True, servo: bool = True,
                 actuator: bool = True) -> None:
    """A 6 s flight of system 1 at 50 Hz (armed from 1 s), a ground station (255) and another
    vehicle (2)."""
    vehicle, gcs, other = mav(1), mav(255, 190), mav(2)
    with TlogWriter(path) as w:
        for tick in range(round(DURATION_S * RATE_HZ) + 1):
            wall = WALL0_S + tick / RATE_HZ
            if tick % RATE_HZ == 0:
                w.write(gcs.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID,
                                             0, 0, 0).pack(gcs), wall)
                armed = tick >= RATE_HZ
                mode = FlightMode.OFFBOARD if tick >= 2 * RATE_HZ else FlightMode.POSCTL
                w.write(heartbeat(vehicle, mode, armed), wall)
                if other_system:
                    w.write(heartbeat(other, FlightMode.LOITER, True), wall)
            w.write(bundle(vehicle, tick), wall)
            w.write(motors(vehicle, tick, tick >= RATE_HZ, servo, actuator), wall)
            if other_system:
                ms = tick * 1000 // RATE_HZ
                w.write(other.local_position_ned_encode(ms, 100.0, 200.0, -5.0, 0, 0, 0)
                        .pack(other), wall)
                w.write(gcs.local_position_ned_encode(ms, -9.0, -9.0, -9.0, 0, 0, 0)
                        .pack(gcs), wall)
        assert w.dropped_bytes == 0


def read_all(path: Path) -> list:
    conn = mavutil.mavlink_connection(str(path))
    out = []
    while (msg := conn.recv_match(blocking=False)) is not None:
        out.append(msg)
    conn.close()
    return out


# --- TlogWriter --------------------------------------------------------------------------------

def test_writer_splits_a_bundle_into_one_record_per_frame(tmp_path):
    m = mav()
    frames = [m.heartbeat_encode(2, 12, 0, 0, 4).pack(m),
              m.local_position_ned_encode(20, 1.0, 2.0, 3.0, 0, 0, 0).pack(m),
              m.named_value_float_encode(20, b"SMC_U1", 19.5).pack(m)]
    path = tmp_path / "deep" / "dir" / "a.tlog"
    with TlogWriter(path) as w:
        assert w.write(b"".join(frames), wall_time_s=WALL0_S + 0.25) == 3
        assert w.write(frames[1], wall_time_s=WALL0_S + 0.5) == 1
    raw = path.read_bytes()
    # the records, byte for byte: 8-byte big-endian µs, then the frame
    offset = 0
    for frame, t in zip(frames + [frames[1]], [0.25] * 3 + [0.5]):
        (usec,) = struct.unpack(">Q", raw[offset:offset + 8])
        assert usec == round((WALL0_S + t) * 1e6)
        assert raw[offset + 8:offset + 8 + len(frame)] == frame
        offset += 8 + len(frame)
    assert offset == len(raw)
    msgs = read_all(path)
    assert [x.get_type() for x in msgs] == ["HEARTBEAT", "LOCAL_POSITION_NED",
                                           "NAMED_VALUE_FLOAT", "LOCAL_POSITION_NED"]
    assert [x._timestamp for x in msgs] == pytest.approx([WALL0_S + 0.25] * 3 + [WALL0_S + 0.5],
                                                         abs=1e-5)
    assert msgs[2].name == "SMC_U1" and msgs[2].value == pytest.approx(19.5)


def test_truncated_trailing_frame_and_stray_bytes_are_dropped_and_counted(tmp_path):
    m = mav()
    a = m.local_position_ned_encode(20, 1.0, 2.0, 3.0, 0, 0, 0).pack(m)
    b = m.local_position_ned_encode(40, 4.0, 5.0, 6.0, 0, 0, 0).pack(m)
    path = tmp_path / "t.tlog"
    with TlogWriter(path) as w:
        assert w.write(b"\x00\x42" + a + b[:-3], WALL0_S) == 1
        assert w.dropped_bytes == 2 + len(b) - 3
        assert w.write(b[:2], WALL0_S) == 0  # not even a header
        assert w.dropped_bytes == 2 + len(b) - 3 + 2
        assert w.frames_written == 1
    msgs = read_all(path)
    assert [(x.get_type(), x.time_boot_ms) for x in msgs] == [("LOCAL_POSITION_NED", 20)]


def test_split_frames_handles_signed_mavlink2_and_mavlink1():
    signed = mav()
    signed.signing.secret_key = bytes(range(32))
    signed.signing.sign_outgoing = True
    signed.signing.link_id = 0
    signed.signing.timestamp = 1
    s = signed.heartbeat_encode(2, 12, 0, 0, 4).pack(signed)
    assert s[2] & 0x01 and len(s) == 10 + s[1] + 2 + 13
    v1 = mavlink1.MAVLink(None, srcSystem=1, srcComponent=1)
    one = v1.heartbeat_encode(2, 12, 0, 0, 4).pack(v1)
    assert one[0] == 0xFE
    plain = mav().heartbeat_encode(2, 12, 0, 0, 4).pack(mav())
    bad_flags = bytes([0xFD, 9, 0x80]) + plain[3:]  # unknown incompat bit: not a frame
    frames, dropped = split_frames(s + one + bad_flags + plain)
    assert frames == [s, one, plain]
    assert dropped == 1 + len(bad_flags) - 1  # the 0xFD, then its bytes up to ``plain``


def test_writer_flushes_after_its_period(tmp_path):
    m = mav()
    frame = m.local_position_ned_encode(20, 1.0, 2.0, 3.0, 0, 0, 0).pack(m)
    path = tmp_path / "f.tlog"
    w = TlogWriter(path, flush_period_s=0.0)
    try:
        w.write(frame, WALL0_S)
        assert path.stat().st_size == 8 + len(frame)  # on disk without close
    finally:
        w.close()
    with pytest.raises(ValueError):
        TlogWriter(tmp_path / "g.tlog", flush_period_s=-1.0)


# --- load_tlog and the figures -----------------------------------------------------------------

def truth_times() -> np.ndarray:
    return np.arange(round(DURATION_S * RATE_HZ) + 1) * (1000 // RATE_HZ) / 1000.0


def test_load_tlog_recovers_the_flight(tmp_path):
    path = tmp_path / "flight.tlog"
    write_flight(path)
    log = load_tlog(path)
    t = truth_times()
    assert log.system_id == 1
    np.testing.assert_array_equal(log.time_s, t)
    np.testing.assert_array_equal(log.target_time_s, t)
    targets = np.array([target_at(x) for x in t])
    positions = targets + np.array([error_at(x) for x in t])
    np.testing.assert_allclose(log.position_m, positions.astype(np.float32), rtol=0, atol=0)
    np.testing.assert_allclose(log.matched_target_m, targets, rtol=0, atol=5e-7)
    np.testing.assert_allclose(log.velocity_m_s[0], [0.1, 0.2, 0.3], rtol=1e-6)
    expected_err = np.linalg.norm([error_at(x) for x in t], axis=1)
    np.testing.assert_allclose(log.tracking_error_m, expected_err, rtol=0, atol=1e-6)
    # SMC internals on their own stamps
    np.testing.assert_array_equal(log.smc_time_s, t)
    np.testing.assert_allclose(log.eta_e[:, 0], [eta_at(x)[0] for x in t], rtol=1e-6)
    np.testing.assert_allclose(log.s2_rad_s[-1], [0.1, 0.2, 0.3], rtol=1e-6)
    np.testing.assert_allclose(log.u1_N, 19.6 + 0.1 * t, rtol=1e-6)
    np.testing.assert_array_equal(log.q_e_time_s, t)
    np.testing.assert_allclose(log.attitude[0], [0.0, 0.0, 0.0, 1.0])  # (x, y, z, w)
    # a HEARTBEAT has no stamp: it takes the vehicle time last seen (each one here is written
    # just before its second's bundle), the first one the first stamp after it
    assert log.mode_changes == [(0.0, "POSCTL", False), (0.98, "POSCTL", True),
                                (1.98, "OFFBOARD", True)]
    # nothing of the ground station (255) or of vehicle 2 leaked in
    assert log.message_counts["LOCAL_POSITION_NED"] == t.size
    assert log.message_counts["HEARTBEAT"] == round(DURATION_S) + 1
    assert np.all(np.abs(log.position_m[:, 0]) < 2.0)
    assert log.duration_s == pytest.approx(DURATION_S)
    assert log.wall_end_s - log.wall_start_s == pytest.approx(DURATION_S, abs=1e-5)


def test_other_systems_are_ignored_or_chosen(tmp_path):
    path = tmp_path / "two.tlog"
    write_flight(path)
    other = load_tlog(path, system_id=2)
    assert other.system_id == 2
    np.testing.assert_allclose(other.position_m[:, :2], [[100.0, 200.0]] * other.time_s.size)
    assert other.target_time_s.size == 0 and other.mode_changes == [(0.0, "AUTO.LOITER", True)]
    with pytest.raises(ValueError, match="system 7"):
        load_tlog(path, system_id=7)
    with pytest.raises(FileNotFoundError):
        load_tlog(tmp_path / "missing.tlog")


def test_first_quadrotor_heartbeat_picks_the_vehicle(tmp_path):
    """Without a system_id, a system that sends positions but no QUADROTOR heartbeat is not
    taken even when its messages come first."""
    path = tmp_path / "order.tlog"
    early, vehicle = mav(3), mav(1)
    with TlogWriter(path) as w:
        w.write(early.local_position_ned_encode(0, 50.0, 0, 0, 0, 0, 0).pack(early), WALL0_S)
        w.write(heartbeat(early, FlightMode.POSCTL, False, mavlink2.MAV_TYPE_GROUND_ROVER),
                WALL0_S)
        w.write(bundle(vehicle, 0), WALL0_S)  # stamps before the heartbeat still count
        w.write(heartbeat(vehicle, FlightMode.POSCTL, False), WALL0_S)
        w.write(bundle(vehicle, 1), WALL0_S)
    log = load_tlog(path)
    assert log.system_id == 1
    assert log.time_s.size == 2 and log.position_m[0, 0] == pytest.approx(1.0, abs=1e-2)


def test_targets_match_the_latest_at_or_before_and_repeats_are_tolerated(tmp_path):
    m = mav()
    path = tmp_path / "match.tlog"

    def pos(ms, x):
        return m.local_position_ned_encode(ms, x, 0.0, 0.0, 0, 0, 0).pack(m)

    def tgt(ms, x):
        return m.position_target_local_ned_encode(ms, 1, 0b110111111000, x, 0.0, 0.0,
                                                  0, 0, 0, 0, 0, 0, 0, 0).pack(m)

    with TlogWriter(path) as w:
        w.write(pos(0, 0.5), WALL0_S)                      # before any target
        w.write(tgt(10, 1.0) + pos(20, 1.25), WALL0_S)     # target 10 ms earlier
        w.write(pos(20, 1.25) + tgt(40, 2.0), WALL0_S)     # a resent stamp
        w.write(pos(40, 2.5), WALL0_S)
    log = load_tlog(path)
    np.testing.assert_array_equal(log.time_s, [0.0, 0.02, 0.04])
    assert np.isnan(log.matched_target_m[0]).all()
    np.testing.assert_allclose(log.matched_target_m[1:, 0], [1.0, 2.0])
    np.testing.assert_allclose(log.tracking_error_m[1:], [0.25, 0.5])
    metrics = log_metrics(log)
    assert metrics["max_pos_err_after_3s_m"] is None  # only 0.02 s of targets
    assert metrics["q_e_final"] is None and metrics["tau_max_after_3s_Nm"] is None


def test_metrics_from_the_log_match_the_injected_error(tmp_path):
    path = tmp_path / "flight.tlog"
    write_flight(path)
    metrics = log_metrics(load_tlog(path))
    t = truth_times()
    err = np.linalg.norm([error_at(x) for x in t], axis=1)
    assert metrics["max_pos_err_after_3s_m"] == pytest.approx(err[t >= 3.0].max(), abs=1e-6)
    assert metrics["rms_pos_err_after_5s_m"] == pytest.approx(
        math.sqrt(np.mean(err[t >= 5.0] ** 2)), abs=1e-6)
    assert metrics["pos_err_below_1mm_from_s"] is None  # 2.5 mm stays
    # 0.1 e^{-5t} < 1e-2 for t > ln(10)/5 = 0.4605: the first 50 Hz sample after it
    assert metrics["eta_err_below_1e-2_from_s"] == pytest.approx(0.48)
    assert metrics["q_e_final"] == pytest.approx(1.0, abs=1e-6)
    assert metrics["u1_min_N"] == pytest.approx(19.6) and metrics["u1_max_N"] == pytest.approx(20.2)
    tau_x = 0.01 * np.sin(t)
    assert metrics["tau_max_after_3s_Nm"] == pytest.approx(np.abs(tau_x[t >= 3.0]).max(),
                                                           rel=1e-5)
    # step figures at the telemetry's rate: consecutive 50 Hz samples
    assert metrics["tau_step_rms_after_3s_Nm"] == pytest.approx(
        math.sqrt(np.mean(np.diff(tau_x)[t[1:] >= 3.0] ** 2)), rel=1e-4)
    assert metrics["sim_time_s"] == pytest.approx(DURATION_S)
    assert metrics["transport"] == "tlog"


def test_write_report_writes_pngs_and_claims(tmp_path):
    path = tmp_path / "flight.tlog"
    write_flight(path)
    log = load_tlog(path)
    paths = write_report(log, tmp_path / "out" / "r", title="synthetic")
    names = [p.name for p in paths]
    assert names == ["path_3d.png", "tracking_error.png", "attitude_error.png", "inputs.png",
                     "rotors.png", "claims.md"]
    for p in paths[:5]:
        data = p.read_bytes()
        assert data[:8] == PNG_SIGNATURE and len(data) > 5000, p
    claims = paths[5].read_text()
    injected = log_metrics(log)["max_pos_err_after_3s_m"]
    assert injected == pytest.approx(float(np.linalg.norm(error_at(3.0))), abs=1e-6)
    assert f"| `max_pos_err_after_3s_m` | {format_value(injected)} |" in claims
    assert "0.002503" in claims and "FAIL" in claims  # 2.5 mm breaks the seed's 1 mm claim
    assert "telemetry at its rate" in claims
    assert "| 1.980 | OFFBOARD | yes |" in claims
    assert f"| position samples | {truth_times().size} |" in claims


def test_write_report_without_smc_or_targets(tmp_path):
    m = mav()
    path = tmp_path / "bare.tlog"
    with TlogWriter(path) as w:
        for tick in range(10):
            w.write(m.local_position_ned_encode(tick * 20, tick * 0.1, 0, -1.0, 0, 0, 0).pack(m),
                    WALL0_S + tick)
    paths = write_report(load_tlog(path), tmp_path / "out")
    assert all(p.stat().st_size > 0 for p in paths)
    assert "no figures" in paths[-1].read_text()


# --- the rotor commands --------------------------------------------------------------------------

ARMED_TICKS = np.arange(RATE_HZ, round(DURATION_S * RATE_HZ) + 1)  # armed from 1 s


def test_load_tlog_reads_the_rotor_commands_of_both_messages(tmp_path):
    path = tmp_path / "flight.tlog"
    write_flight(path)
    log = load_tlog(path)
    t = truth_times()
    truth = np.array([rotors_at(x) for x in t])
    truth[t < 1.0] = np.nan  # disarmed: 900 us
    for times, rotor, saturated in ((log.actuator_time_s, log.actuator_rotor, False),
                                    (log.servo_time_s, log.servo_rotor, True)):
        np.testing.assert_array_equal(times, t)
        assert np.isnan(rotor[t < 1.0]).all() and np.isfinite(rotor[t >= 1.0]).all()
        want = np.clip(truth, 0.0, 1.0) if saturated else truth
        tol = 5e-4 if saturated else 1e-6  # whole us, or a float32 of ~1500 us
        np.testing.assert_allclose(rotor, want, rtol=0, atol=tol)
    assert log.actuator_rotor[-1, 1] == pytest.approx(1.2, abs=1e-6)  # unsaturated
    assert log.servo_rotor[-1, 1] == 1.0                              # saturated at 2000 us
    source, times, commands = report.rotor_commands(log)
    assert source == "ACTUATOR_OUTPUT_STATUS" and commands is log.actuator_rotor
    # the window keeps them with the rest
    part = report.time_window(log, 2.0, 3.0)
    assert part.actuator_time_s[0] == 2.0 and part.actuator_time_s[-1] == 3.0
    assert part.servo_rotor.shape == (51, 4)


def test_rotor_figures_count_the_armed_time_at_the_limits(tmp_path):
    path = tmp_path / "flight.tlog"
    write_flight(path)
    log = load_tlog(path)
    figures = report.rotor_figures(log.actuator_rotor)
    armed = ARMED_TICKS.size
    at_max = int(np.sum(ARMED_TICKS >= 5 * RATE_HZ))  # rotor 2 from t = 5 s
    assert [f.samples for f in figures] == [armed] * 4
    assert [f.low for f in figures] == [0.0, 0.0, 1.0, 0.0]
    assert [f.high for f in figures] == [0.0, at_max / armed, 0.0, 0.0]
    assert figures[1].saturated == pytest.approx(51 / 251)
    assert figures[1].max == pytest.approx(1.2, abs=1e-6) and figures[2].max == 0.0
    claims = write_report(log, tmp_path / "out")[-1].read_text()
    assert "## Rotor commands" in claims and "From ACTUATOR_OUTPUT_STATUS (50 Hz" in claims
    assert "| 2 rear left | 0.2 | 1.2 | 0.0 % | 20.3 % | 20.3 % |" in claims
    assert "| 3 front left | 0 | 0 | 100.0 % | 0.0 % | 100.0 % |" in claims


def test_a_log_with_servo_output_raw_only_draws_it_saturated(tmp_path):
    """PX4's own log on its ground-station link: SERVO_OUTPUT_RAW only (whole us, saturated):
    the panel uses it, and a command beyond thrust_max reads as thrust_max."""
    path = tmp_path / "px4.tlog"
    write_flight(path, other_system=False, actuator=False)
    log = load_tlog(path)
    assert log.actuator_time_s.size == 0
    source, _, commands = report.rotor_commands(log)
    assert source == "SERVO_OUTPUT_RAW"
    figures = report.rotor_figures(commands)
    assert figures[1].max == 1.0 and figures[1].high == pytest.approx(51 / 251)
    paths = write_report(log, tmp_path / "out")
    assert (tmp_path / "out" / "rotors.png").read_bytes()[:8] == PNG_SIGNATURE
    assert "From SERVO_OUTPUT_RAW (50 Hz" in paths[-1].read_text()


def test_servo_output_raw_stamps_are_unwrapped_past_71_minutes(tmp_path):
    """SERVO_OUTPUT_RAW's time_usec is a uint32: the report takes the full stamp nearest to
    the vehicle's clock (the other messages' stamps)."""
    m = mav()
    path = tmp_path / "long.tlog"
    ms0 = (1 << 32) // 1000 - 40  # 40 ms before the wrap
    with TlogWriter(path) as w:
        for k in range(5):
            ms = ms0 + 20 * k
            w.write(m.local_position_ned_encode(ms, 0, 0, -1.0, 0, 0, 0).pack(m), WALL0_S)
            w.write(m.servo_output_raw_encode((ms * 1000) & 0xFFFFFFFF, 0, 1500, 1500, 1500,
                                              1500, 0, 0, 0, 0).pack(m), WALL0_S)
    log = load_tlog(path)
    np.testing.assert_allclose(log.servo_time_s, (ms0 + 20 * np.arange(5)) / 1000.0)
    np.testing.assert_array_equal(log.servo_rotor, np.full((5, 4), 0.5))


def test_a_log_without_motor_outputs_says_so(tmp_path):
    m = mav()
    path = tmp_path / "bare.tlog"
    with TlogWriter(path) as w:
        for tick in range(10):
            w.write(m.local_position_ned_encode(tick * 20, 0, 0, -1.0, 0, 0, 0).pack(m), WALL0_S)
    log = load_tlog(path)
    assert report.rotor_commands(log) is None
    paths = write_report(log, tmp_path / "out")
    assert (tmp_path / "out" / "rotors.png").stat().st_size > 0
    assert "No SERVO_OUTPUT_RAW or ACTUATOR_OUTPUT_STATUS" in paths[-1].read_text()


def test_missing_matplotlib_is_a_clear_error(tmp_path, monkeypatch):
    path = tmp_path / "flight.tlog"
    write_flight(path, other_system=False)
    log = load_tlog(path)
    monkeypatch.setitem(sys.modules, "matplotlib.figure", None)
    with pytest.raises(RuntimeError, match=r"smc-quad-sitl\[report\]"):
        write_report(log, tmp_path / "out")


# --- the gcs subcommands -----------------------------------------------------------------------

def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gcs")
    register(p.add_subparsers(dest="command", required=True))
    return p


def test_register_adds_record_and_report_with_help(capsys):
    args = parser().parse_args(["record", "x.tlog", "--instance", "2", "--duration", "3"])
    assert args.func is report.cmd_record and args.instance == 2 and args.duration == 3.0
    args = parser().parse_args(["report", "x.tlog", "--out", "d", "--system-id", "4"])
    assert args.func is report.cmd_report and args.system_id == 4
    for command in ("record", "report"):
        with pytest.raises(SystemExit):
            parser().parse_args([command, "--help"])
        text = capsys.readouterr().out
        assert "FILE.tlog" in text and len(text) > 600


def test_report_command_prints_the_table_and_paths(tmp_path, capsys):
    path = tmp_path / "flight.tlog"
    write_flight(path)
    args = parser().parse_args(["report", str(path), "--out", str(tmp_path / "o"),
                                "--window", "all"])
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "the whole log" in out
    assert "`max_pos_err_after_3s_m` | 0.002503" in out
    assert str(tmp_path / "o" / "claims.md") in out
    args = parser().parse_args(["report", str(path), "--out", str(tmp_path / "w")])
    assert args.func(args) == 0                    # default: the armed OFFBOARD stretch only
    out = capsys.readouterr().out
    assert "the longest armed OFFBOARD stretch, vehicle time 1.980" in out
    args = parser().parse_args(["report", str(path), "--out", str(tmp_path / "w"), "--window",
                                "sideways"])
    assert args.func(args) == 1
    args = parser().parse_args(["report", str(tmp_path / "nope.tlog"), "--out", str(tmp_path)])
    assert args.func(args) == 1


RUN_RECORD = ("import argparse, sys\n"
              "from gcs_tools.report import register\n"
              "p = argparse.ArgumentParser(prog='gcs')\n"
              "register(p.add_subparsers(dest='command', required=True))\n"
              "a = p.parse_args(sys.argv[1:])\n"
              "sys.exit(a.func(a))\n")


class Recorder:
    """`gcs record` in a subprocess, its stdout lines in a queue."""

    def __init__(self, *argv: str) -> None:
        env = dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen([sys.executable, "-c", RUN_RECORD, "record", *argv],
                                     cwd=REPO, env=env, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True,
                                     preexec_fn=die_with_parent)  # no orphan if pytest dies
        self.lines: queue.Queue[str | None] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line)
        self.lines.put(None)

    def line(self) -> str:
        try:
            line = self.lines.get(timeout=TIMEOUT_S)
        except queue.Empty:
            pytest.fail("gcs record printed nothing")
        if line is None:
            pytest.fail(f"gcs record exited: {self.proc.wait(TIMEOUT_S)} "
                        f"{self.proc.stderr.read()}")
        return line

    def bound_port(self) -> int:
        match = BOUND_LINE.search(self.line())
        assert match, "the first line names the bound address"
        return int(match["port"])

    def finish(self) -> tuple[int, str]:
        """Wait for the exit; (status, the rest of stdout)."""
        try:
            rc = self.proc.wait(TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            pytest.fail("gcs record did not stop")
        rest = []
        while (line := self.lines.get(timeout=TIMEOUT_S)) is not None:
            rest.append(line)
        return rc, "".join(rest)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(TIMEOUT_S)


def receive_heartbeat(sock: socket.socket) -> tuple[mavlink2.MAVLink_message, tuple]:
    """The first GCS HEARTBEAT that reaches ``sock`` (fails after TIMEOUT_S)."""
    parser_ = mavlink2.MAVLink(None)
    deadline = time.monotonic() + TIMEOUT_S
    while time.monotonic() < deadline:
        sock.settimeout(max(0.01, deadline - time.monotonic()))
        try:
            data, addr = sock.recvfrom(65535)
        except socket.timeout:
            break
        for msg in parser_.parse_buffer(data) or ():
            if msg.get_type() == "HEARTBEAT":
                return msg, addr
    pytest.fail("no GCS heartbeat from gcs record")


def wait_for_messages(path: Path, count: int) -> list:
    """Poll the log being written until it holds ``count`` messages of system 1."""
    deadline = time.monotonic() + TIMEOUT_S
    while time.monotonic() < deadline:
        if path.exists():
            msgs = [x for x in read_all(path) if x.get_srcSystem() == 1]
            if len(msgs) >= count:
                return msgs
        time.sleep(0.05)  # polling interval, not a wait for an event
    pytest.fail(f"the log never held {count} vehicle messages")


def check_gcs_heartbeat(msg) -> None:
    assert (msg.get_srcSystem(), msg.get_srcComponent()) == (255, 190)
    assert msg.type == mavlink2.MAV_TYPE_GCS and msg.autopilot == mavlink2.MAV_AUTOPILOT_INVALID


@pytest.fixture
def vehicle_socket():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    yield sock
    sock.close()


def test_record_udpin_end_to_end(tmp_path, vehicle_socket):
    path = tmp_path / "rec" / "flight.tlog"
    rec = Recorder(str(path), "--master", "udpin:127.0.0.1:0", "--duration", "60")
    try:
        port = rec.bound_port()
        m = mav()
        vehicle_socket.sendto(heartbeat(m, FlightMode.POSCTL, False), ("127.0.0.1", port))
        hb, _ = receive_heartbeat(vehicle_socket)  # record answers whoever sends
        check_gcs_heartbeat(hb)
        ticks = 20
        for tick in range(ticks):
            vehicle_socket.sendto(bundle(m, tick), ("127.0.0.1", port))
        msgs = wait_for_messages(path, 1 + 9 * ticks)  # flushed within its period
        rec.proc.send_signal(signal.SIGTERM)
        rc, out = rec.finish()
    finally:
        rec.kill()
    assert rc == 0, rec.proc.stderr.read()
    assert "stopped: signal" in out
    recorded = int(out.split("recorded ")[1].split()[0])
    everything = read_all(path)
    assert recorded == len(everything) and recorded >= 1 + 9 * ticks + 1
    assert [x.get_type() for x in msgs[:4]] == ["HEARTBEAT", "LOCAL_POSITION_NED",
                                               "POSITION_TARGET_LOCAL_NED",
                                               "ATTITUDE_QUATERNION"]
    assert [x.time_boot_ms for x in msgs if x.get_type() == "LOCAL_POSITION_NED"] == \
        [tick * 20 for tick in range(ticks)]
    stamps = [x._timestamp for x in everything]
    assert stamps == sorted(stamps) and abs(stamps[-1] - time.time()) < 120
    assert any(x.get_srcSystem() == 255 for x in everything)  # its own heartbeats, logged
    log = load_tlog(path)
    assert log.system_id == 1 and log.time_s.size == ticks
    np.testing.assert_allclose(log.tracking_error_m, [np.linalg.norm(error_at(k / RATE_HZ))
                                                      for k in range(ticks)], atol=1e-6)


def test_record_udpout_calls_the_autopilot_and_stops_on_sigint(tmp_path, vehicle_socket):
    path = tmp_path / "out.tlog"
    host, port = vehicle_socket.getsockname()
    rec = Recorder(str(path), "--master", f"udpout:{host}:{port}", "--duration", "60")
    try:
        rec.bound_port()
        hb, addr = receive_heartbeat(vehicle_socket)  # sent first, unasked
        check_gcs_heartbeat(hb)
        m = mav()
        vehicle_socket.sendto(heartbeat(m, FlightMode.OFFBOARD, True) + bundle(m, 0), addr)
        wait_for_messages(path, 10)
        rec.proc.send_signal(signal.SIGINT)
        rc, out = rec.finish()
    finally:
        rec.kill()
    assert rc == 0 and "recorded" in out and "stopped: signal" in out
    assert load_tlog(path).mode_changes == [(0.0, "OFFBOARD", True)]


def test_record_stops_after_its_duration(tmp_path):
    path = tmp_path / "idle.tlog"
    rec = Recorder(str(path), "--master", "udpin:127.0.0.1:0", "--duration", "0.3")
    try:
        rec.bound_port()
        rc, out = rec.finish()
    finally:
        rec.kill()
    assert rc == 0
    assert "recorded 0 messages" in out and "duration reached" in out
    assert path.exists() and path.stat().st_size == 0
