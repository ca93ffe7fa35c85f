"""PX4's attitude failure detector (``autopilot.failure_detector``) and what the commander does
when it trips: lockdown early after arming, flight termination later, a warning with the circuit
breaker set; arming refused after a termination and while the vehicle lies tilted.

In-process, no sockets: ``FailureDetector.update`` and ``Commander.update`` with synthetic
attitudes at the attitude rate (2 ms steps), as the process feeds them.
"""

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from autopilot import quaternion as quat
from autopilot.commander import (CBRK_FLIGHTTERM_KEY, CRITICAL, DENIED, TAKEOFF_LOCKDOWN_S,
                                 WARNING, Commander)
from autopilot.control.types import VehicleState
from autopilot.failure_detector import (FailureDetector, FailureLimits, Hysteresis,
                                        roll_pitch_deg)
from autopilot.params import Parameters, build_table
from autopilot.px4_modes import FlightMode
from sitl_plant.scenario import load_scenario

CONTROLLER = load_scenario("ground").controller
HOVER_N = CONTROLLER.mass_kg * CONTROLLER.gravity_m_s2
DT = 0.002
PX4 = FailureLimits()  # PX4's defaults: 60 deg, 60 deg, 0.3 s, 0.3 s


def rpy(roll_deg=0.0, pitch_deg=0.0, yaw_deg=0.0):
    return quat.from_euler_zyx(math.radians(roll_deg), math.radians(pitch_deg),
                               math.radians(yaw_deg))


def feed(detector, t0, t1, attitude, limits=PX4):
    """update() every DT from t0 (inclusive) to t1 (exclusive); the statuses."""
    n = round((t1 - t0) / DT)
    return [detector.update(t0 + i * DT, attitude, limits) for i in range(n)]


# --- the angles ------------------------------------------------------------------------------


@pytest.mark.parametrize("roll, pitch, yaw", [(0, 0, 0), (30, -20, 170), (-75, 10, -90),
                                              (179, 0, 45), (10, 89, 0), (-120, -60, 30)])
def test_roll_and_pitch_are_the_euler_angles(roll, pitch, yaw):
    r, p = roll_pitch_deg(rpy(roll, pitch, yaw))
    assert r == pytest.approx(roll, abs=1e-9) and p == pytest.approx(pitch, abs=1e-9)


def test_upside_down_is_a_roll_of_180_and_yaw_is_ignored():
    for yaw in (0.0, 90.0, -135.0):
        r, p = roll_pitch_deg(rpy(180.0, 0.0, yaw))
        assert abs(r) == pytest.approx(180.0) and p == pytest.approx(0.0, abs=1e-9)
    # a pure yaw never trips, whatever its size
    det = FailureDetector()
    assert not any(s.failure for s in feed(det, 0.0, 1.0, rpy(yaw_deg=179.0)))


def test_at_gimbal_lock_roll_is_zero_as_px4s_eulerf():
    r, p = roll_pitch_deg(rpy(0.0, 90.0, 0.0))
    assert r == 0.0 and p == pytest.approx(90.0)


def test_a_large_tilt_shows_in_roll_or_pitch_not_only_as_tilt():
    # 45 deg of roll and 45 deg of pitch: a 60-deg tilt, but neither Euler angle is past 60
    det = FailureDetector()
    assert not any(s.failure for s in feed(det, 0.0, 1.0, rpy(45.0, 45.0)))


# --- hysteresis: under TTRI nothing, at TTRI the flag ----------------------------------------


def test_a_tilt_over_the_limit_for_less_than_the_trigger_time_does_not_trigger():
    det = FailureDetector()
    feed(det, 0.0, 0.1, rpy())
    over = feed(det, 0.1, 0.1 + 0.298, rpy(roll_deg=70.0))  # 149 samples: 0.296 s after the first
    assert not any(s.failure for s in over)
    after = feed(det, 0.398, 1.0, rpy(roll_deg=10.0))
    assert not any(s.failure for s in after)


def test_the_flag_rises_exactly_trigger_time_after_the_first_sample_over_the_limit():
    det = FailureDetector()
    feed(det, 0.0, 0.5, rpy())
    t_first = 0.5
    statuses = feed(det, t_first, t_first + 0.4, rpy(roll_deg=61.0))
    flagged = [i for i, s in enumerate(statuses) if s.roll]
    assert flagged and flagged[0] * DT == pytest.approx(0.3, abs=1e-12)  # sample 150: t0 + 0.300
    assert all(statuses[i].roll for i in range(flagged[0], len(statuses)))
    assert not any(s.pitch for s in statuses)
    assert det.angles_deg()[0] == pytest.approx(61.0)


def test_one_sample_under_the_limit_restarts_the_trigger_time():
    det = FailureDetector()
    over, under = rpy(roll_deg=-100.0), rpy(roll_deg=-59.0)
    assert not any(s.failure for s in feed(det, 0.0, 0.29, over))
    assert not det.update(0.29, under, PX4).failure        # a short recovery
    assert not any(s.failure for s in feed(det, 0.292, 0.292 + 0.298, over))
    assert det.update(0.292 + 0.3, over, PX4).roll          # 0.3 s after the restart


def test_the_flag_clears_at_once_when_the_attitude_recovers():
    det = FailureDetector()
    assert feed(det, 0.0, 0.4, rpy(pitch_deg=75.0))[-1].pitch
    assert not det.update(0.4, rpy(pitch_deg=50.0), PX4).failure


def test_each_axis_has_its_own_limit_and_trigger_time_and_zero_disables():
    limits = FailureLimits(roll_deg=60.0, pitch_deg=30.0, roll_trigger_s=0.3, pitch_trigger_s=0.1)
    det = FailureDetector()
    statuses = feed(det, 0.0, 0.2, rpy(pitch_deg=35.0), limits)
    assert [i for i, s in enumerate(statuses) if s.pitch][0] * DT == pytest.approx(0.1)
    det = FailureDetector()
    off = FailureLimits(roll_deg=0.0, pitch_deg=0.0)
    assert not any(s.failure for s in feed(det, 0.0, 1.0, rpy(roll_deg=180.0), off))


def test_the_trigger_time_is_counted_in_whole_microseconds():
    """Float times (tick / 500) that add up to 0.29999999... still count as 0.3 s."""
    h = Hysteresis()
    assert not h.update(True, round(1.234 * 1e6), 300_000)
    assert h.update(True, round((1.234 + 0.3) * 1e6), 300_000)


# --- the commander's action ------------------------------------------------------------------


def make_commander():
    params = Parameters(build_table(CONTROLLER, 1))
    return Commander(params, HOVER_N, mode=FlightMode.POSCTL, armed=False)


def state(attitude=quat.IDENTITY, z=0.0):
    return VehicleState(position_m=(0.0, 0.0, z), attitude=attitude)


def flying(cmd, t_arm=0.0, until=10.0):
    """Armed on the ground at t_arm, then (a stand-in for a takeoff) hovering at 2.5 m level
    until ``until``; returns the next time."""
    t = t_arm
    cmd.update(t, state(), 0.0)
    assert cmd.arm(link_ok=True).accepted
    while t < until - 1e-9:
        t += DT
        cmd.update(t, state(z=-2.5), HOVER_N)
    assert cmd.armed and not cmd.landed
    return t + DT


def tip(cmd, t0, attitude, duration_s):
    """Update with ``attitude`` at 2.5 m for ``duration_s``; the time the vehicle disarmed
    (None if it did not)."""
    t = t0
    for _ in range(round(duration_s / DT)):
        sp = cmd.update(t, state(attitude, z=-2.5), HOVER_N)
        if sp is None:
            return t
        t += DT
    return None


def test_a_flip_in_flight_is_terminated_trigger_time_after_the_tilt_crossed_the_limit():
    cmd = make_commander()
    t0 = flying(cmd)
    cmd.events.clear()
    t_off = tip(cmd, t0, rpy(roll_deg=150.0), 1.0)
    assert t_off is not None and t_off - t0 == pytest.approx(0.3, abs=1e-9)
    assert cmd.terminated and cmd.terminated_at_s == t_off and not cmd.armed
    assert (CRITICAL, "Critical failure detected: terminate flight") in cmd.events
    assert any(sev == CRITICAL and text.startswith("Attitude failure detected: roll 150")
               for sev, text in cmd.events)
    # the motors stay off: no setpoint any more, whatever the attitude does
    assert cmd.update(t_off + DT, state(z=-2.5), 0.0) is None


def test_a_terminated_vehicle_refuses_to_arm_even_forced_until_restarted():
    cmd = make_commander()
    t = flying(cmd)
    t = tip(cmd, t, rpy(pitch_deg=-80.0), 1.0)
    assert cmd.terminated
    for s in (0.5, 5.0):  # lying level on the ground again: still terminated
        cmd.update(t + s, state(), 0.0)
    for force in (False, True):
        result = cmd.arm(link_ok=True, force=force)
        assert result.result == DENIED and "terminated" in result.reason
    assert not cmd.armed and cmd.terminated
    assert cmd.takeoff().result == DENIED


def test_a_flip_within_spoolup_plus_three_seconds_of_arming_is_a_lockdown_not_a_termination():
    cmd = make_commander()
    cmd.update(0.0, state(), 0.0)
    assert cmd.arm(link_ok=True).accepted
    t_off = tip(cmd, DT, rpy(roll_deg=120.0), 1.0)
    assert t_off is not None and t_off < TAKEOFF_LOCKDOWN_S
    assert not cmd.armed and not cmd.terminated
    assert (CRITICAL, "Critical failure detected: lockdown") in cmd.events
    # upright again on the ground, it may arm again (PX4's Disarm action does not latch)
    for i in range(300):
        cmd.update(t_off + (i + 1) * DT, state(), 0.0)
    assert cmd.arm(link_ok=True).accepted


def test_with_the_circuit_breaker_set_a_flip_only_warns_once():
    cmd = make_commander()
    assert cmd.params.set("CBRK_FLIGHTTERM", CBRK_FLIGHTTERM_KEY).ok
    t = flying(cmd)
    cmd.events.clear()
    assert tip(cmd, t, rpy(roll_deg=170.0), 1.0) is None
    assert cmd.armed and not cmd.terminated
    warnings = [text for sev, text in cmd.events if sev == WARNING]
    assert len(warnings) == 1 and "CBRK_FLIGHTTERM" in warnings[0]


def test_a_tilt_under_the_trigger_time_leaves_the_flight_alone():
    cmd = make_commander()
    t = flying(cmd)
    assert tip(cmd, t, rpy(roll_deg=90.0), 0.29) is None
    assert tip(cmd, t + 0.29, rpy(), 1.0) is None
    assert cmd.armed and not cmd.terminated


def test_fd_parameters_are_read_live():
    cmd = make_commander()
    t = flying(cmd)
    assert cmd.params.set("FD_FAIL_R", 170).ok
    assert tip(cmd, t, rpy(roll_deg=150.0), 1.0) is None      # under the raised limit
    assert cmd.params.set("FD_FAIL_R_TTRI", 0.1).ok
    t_off = tip(cmd, t + 1.0, rpy(roll_deg=175.0), 1.0)
    assert t_off == pytest.approx(t + 1.0 + 0.1, abs=1e-9)


def test_a_disarmed_vehicle_lying_tilted_refuses_to_arm_unless_forced():
    cmd = make_commander()
    for i in range(200):
        cmd.update(i * DT, state(rpy(roll_deg=90.0)), 0.0)
    assert cmd.failure.roll
    result = cmd.arm(link_ok=True)
    assert result.result == DENIED and "Attitude failure" in result.reason
    assert cmd.arm(link_ok=True, force=True).accepted


def test_the_heartbeat_says_flight_termination():
    from autopilot.codec import PX4_SITL_HOME, Codec
    from autopilot.gcs_server import GroundStationServer, Link

    class Endpoint:
        def __init__(self):
            self.sent = []

        def send(self, data, peer):
            self.sent.append(data)

    cmd = make_commander()
    endpoint = Endpoint()
    server = GroundStationServer(Codec(1, 1), cmd, cmd.params,
                                 [Link("gcs", endpoint, [("127.0.0.1", 14550)])], 500, 50.0,
                                 PX4_SITL_HOME)
    t = flying(cmd)
    server.heartbeat(True)
    tip(cmd, t, rpy(roll_deg=100.0), 1.0)
    server.heartbeat(True)
    server.heartbeat(False)  # the plant link lost too: still FLIGHT_TERMINATION
    beats = [m for m in Codec(255, 190).parse(b"".join(endpoint.sent))
             if m.get_type() == "HEARTBEAT"]
    assert [m.system_status for m in beats] == [mavlink2.MAV_STATE_ACTIVE,
                                                mavlink2.MAV_STATE_FLIGHT_TERMINATION,
                                                mavlink2.MAV_STATE_FLIGHT_TERMINATION]
    assert not beats[-1].base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED


@pytest.mark.parametrize("limits", [PX4, FailureLimits(30.0, 80.0), FailureLimits(0.0, 45.0),
                                    FailureLimits(120.0, 90.0), FailureLimits(0.0, 0.0)])
def test_the_level_fast_path_judges_as_the_full_computation(limits):
    """Under the smallest limit of tilt, neither check can fail: the detector skips the angles
    there; on a grid of attitudes it flags exactly what the angles say."""
    import itertools
    for r, p, y in itertools.product(range(-180, 181, 15), range(-90, 91, 15), (0, 70)):
        att = rpy(r, p, y)
        det = FailureDetector()
        det.update(0.0, att, limits)
        status = det.update(1.0, att, limits)  # past any trigger time
        roll, pitch = roll_pitch_deg(att)
        assert status.roll == (limits.roll_deg > 0 and abs(roll) > limits.roll_deg), (r, p, y)
        assert status.pitch == (limits.pitch_deg > 0 and abs(pitch) > limits.pitch_deg), (r, p)
