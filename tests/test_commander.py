"""The commander as a pure state machine: arming, takeoff and land setpoints, the land detector,
auto-disarm, the offboard switch and its loss failsafe, parameters read live, landed_state.

No sockets and no controller: every test drives ``Commander.update(now_s, state, thrust_N)``
with synthetic states (NED, z down) and the thrust the cascade would have commanded.
"""

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from autopilot import commander as commander_mod
from autopilot.commander import (ACCEPTED, DENIED, FORCE_MAGIC, LAND_DETECT_S,
                                 LAND_THRUST_FRACTION, TAKEOFF_DONE_TOLERANCE_M, Commander)
from autopilot.control.types import PositionSetpoint, VehicleState
from autopilot.trajectory import Brake
from autopilot.params import Parameters, build_table
from autopilot.px4_modes import FlightMode
from sitl_plant.scenario import load_scenario

CONTROLLER = load_scenario("ground").controller
HOVER_N = CONTROLLER.mass_kg * CONTROLLER.gravity_m_s2
DT = 0.002  # one attitude step at 500 Hz

ON_GROUND = mavlink2.MAV_LANDED_STATE_ON_GROUND
TAKEOFF_STATE = mavlink2.MAV_LANDED_STATE_TAKEOFF
IN_AIR = mavlink2.MAV_LANDED_STATE_IN_AIR
LANDING = mavlink2.MAV_LANDED_STATE_LANDING


def make(mode=FlightMode.POSCTL, armed=False):
    params = Parameters(build_table(CONTROLLER, 1))
    return Commander(params, HOVER_N, mode=mode, armed=armed)


def at(x=0.0, y=0.0, z=0.0, vz=0.0):
    return VehicleState(position_m=(x, y, z), velocity_m_s=(0.0, 0.0, vz))


def run(cmd, t0, t1, state, thrust=HOVER_N, step=0.01):
    """update() from t0 to t1 inclusive at ``step``; returns the last setpoint and time."""
    n = max(1, round((t1 - t0) / step))
    sp = None
    for i in range(n + 1):
        t = t0 + (t1 - t0) * i / n
        sp = cmd.update(t, state, thrust)
    return sp, t1


def texts(cmd):
    return [text for _sev, text in cmd.events]


def stream(cmd, t0, t1, state, target=PositionSetpoint(position_m=(0.0, 0.0, -3.0)),
           rate_hz=20.0):
    """Targets at ``rate_hz`` from t0 to t1 with an update() after each; returns t1."""
    n = round((t1 - t0) * rate_hz)
    for i in range(n + 1):
        t = t0 + i / rate_hz
        cmd.on_target(target, None, t)
        cmd.update(t, state, HOVER_N)
    return t0 + n / rate_hz


def airborne(mode=FlightMode.POSCTL, x=0.0, y=0.0, z=-3.0):
    """Armed and hovering at (x, y, z) from t = 0 (a flight that starts in the air), with the
    mode's setpoint where the vehicle is."""
    cmd = make(mode=mode, armed=True)
    here = at(x=x, y=y, z=z)
    for t in (0.0, 0.01, 0.02):
        cmd.update(t, here, HOVER_N)
    assert cmd.armed and not cmd.landed
    return cmd


# --- arming -----------------------------------------------------------------------------------


def test_arming_denied_without_plant_link():
    cmd = make()
    cmd.update(0.0, at(), 0.0)
    res = cmd.arm(link_ok=False)
    assert res.result == DENIED and "simulator link" in res.reason
    assert not cmd.armed


def test_arming_denied_without_a_state():
    cmd = make()
    res = cmd.arm(link_ok=True)
    assert res.result == DENIED and "vehicle state" in res.reason
    assert not cmd.armed


def test_arming_denied_with_an_invalid_state():
    cmd = make()
    cmd.update(0.0, VehicleState(position_m=(math.nan, 0.0, 0.0)), 0.0)
    res = cmd.arm(link_ok=True)
    assert res.result == DENIED and "vehicle state" in res.reason


def test_arming_denied_when_not_landed():
    cmd = make()
    cmd.update(0.0, at(), 0.0)
    cmd.update(0.1, at(z=-1.0), 0.0)  # lifted 1 m: no longer on the ground
    assert not cmd.landed
    res = cmd.arm(link_ok=True)
    assert res.result == DENIED and "not landed" in res.reason
    assert not cmd.armed


def test_arming_in_offboard_denied_without_a_stream():
    cmd = make(mode=FlightMode.OFFBOARD)
    cmd.update(0.0, at(), 0.0)
    res = cmd.arm(link_ok=True)
    assert res.result == DENIED and "offboard" in res.reason.lower()
    assert not cmd.armed


def test_arming_in_offboard_accepted_with_a_stream():
    cmd = make(mode=FlightMode.OFFBOARD)
    cmd.update(0.0, at(), 0.0)
    t = stream(cmd, 0.0, 0.5, at())
    assert cmd.now_s == pytest.approx(t)
    assert cmd.arm(link_ok=True).result == ACCEPTED
    assert cmd.armed


def test_arming_accepted_on_the_ground_with_link_and_state():
    cmd = make()
    cmd.update(0.0, at(x=1.0, y=2.0), 0.0)
    res = cmd.arm(link_ok=True)
    assert res.result == ACCEPTED and res.reason == ""
    assert cmd.armed
    assert cmd.home_m == (1.0, 2.0, 0.0)
    assert "Armed by external command" in texts(cmd)
    sp = cmd.update(0.01, at(x=1.0, y=2.0), HOVER_N)
    assert sp is not None and sp.position_m == (1.0, 2.0, 0.0)  # POSCTL holds where it stands


def test_disarmed_update_returns_no_setpoint():
    cmd = make()
    assert cmd.update(0.0, at(), 0.0) is None
    assert cmd.update(0.01, at(), 0.0) is None


def test_force_arm_skips_every_check():
    cmd = make(mode=FlightMode.OFFBOARD)
    res = cmd.arm(link_ok=False, force=True)  # no link, no state, offboard without stream
    assert res.result == ACCEPTED and cmd.armed
    cmd2 = make()
    cmd2.update(0.0, at(), 0.0)
    cmd2.update(0.1, at(z=-2.0), 0.0)
    assert cmd2.arm(link_ok=True).result == DENIED
    assert cmd2.arm(link_ok=True, force=True).result == ACCEPTED


def test_force_magic_is_px4s():
    assert FORCE_MAGIC == 21196


def test_disarm_in_the_air_denied_unless_forced():
    cmd = airborne()
    res = cmd.disarm()
    assert res.result == DENIED and "not landed" in res.reason
    assert cmd.armed
    assert cmd.disarm(force=True).result == ACCEPTED
    assert not cmd.armed
    assert cmd.update(0.02, at(z=-3.0), 0.0) is None


def test_disarm_on_the_ground_accepted():
    cmd = make()
    cmd.update(0.0, at(), 0.0)
    cmd.arm(link_ok=True)
    assert cmd.disarm().result == ACCEPTED and not cmd.armed
    assert cmd.disarm().result == ACCEPTED  # already disarmed: nothing to refuse


# --- takeoff ------------------------------------------------------------------------------------


def test_takeoff_denied_while_disarmed():
    cmd = make()
    cmd.update(0.0, at(), 0.0)
    res = cmd.takeoff()
    assert res.result == DENIED and "arm" in res.reason.lower()
    assert cmd.mode is FlightMode.POSCTL


@pytest.mark.parametrize("alt", [0.0, -1.0, math.nan, math.inf])
def test_takeoff_denied_for_a_bad_altitude(alt):
    cmd = make()
    cmd.update(0.0, at(), 0.0)
    cmd.arm(link_ok=True)
    assert cmd.takeoff(alt).result == DENIED
    assert cmd.mode is FlightMode.POSCTL


def _takeoff_profile(cmd, alt, t_arm=1.0):
    """Arm at t_arm on the ground, take off, and check the minimum-jerk climb while the vehicle
    stays on the ground (so the switch to LOITER cannot happen early); returns its duration."""
    speed = cmd.params.get("MPC_TKO_SPEED")
    cmd.update(t_arm, at(x=0.5, y=-0.5), 0.0)
    assert cmd.arm(link_ok=True).accepted
    assert cmd.takeoff(alt).accepted
    assert cmd.mode is FlightMode.TAKEOFF
    goal = alt if alt is not None else cmd.params.get("MIS_TAKEOFF_ALT")
    duration = commander_mod.QUINTIC_PEAK * goal / speed
    previous = None
    for k in range(0, 101):
        t = duration * k / 100
        sp = cmd.update(t_arm + t, at(x=0.5, y=-0.5), HOVER_N)
        u = t / duration
        assert sp.position_m[0] == 0.5 and sp.position_m[1] == -0.5
        assert sp.position_m[2] == pytest.approx(-goal * u ** 3 * (10 - 15 * u + 6 * u * u),
                                                 abs=1e-9)
        assert -speed - 1e-9 <= sp.velocity_m_s[2] <= 0.0   # climbs, never faster than the param
        if previous is not None:                            # v is the derivative of p
            dt = duration / 100
            mid_v = 0.5 * (sp.velocity_m_s[2] + previous.velocity_m_s[2])
            assert (sp.position_m[2] - previous.position_m[2]) / dt == pytest.approx(mid_v,
                                                                                     abs=2e-3)
        assert cmd.mode is FlightMode.TAKEOFF
        previous = sp
    mid = cmd.update(t_arm + duration / 2, at(x=0.5, y=-0.5), HOVER_N)
    assert mid.velocity_m_s[2] == pytest.approx(-speed)         # the peak is the climb speed
    sp = cmd.update(t_arm + duration + 0.01, at(x=0.5, y=-0.5), HOVER_N)
    assert sp.position_m == pytest.approx((0.5, -0.5, -goal))
    assert sp.velocity_m_s == pytest.approx((0.0, 0.0, 0.0))
    assert sp.acceleration_m_s2 == pytest.approx((0.0, 0.0, 0.0))
    assert cmd.mode is FlightMode.TAKEOFF  # still 'goal' metres away: not done
    return duration


def test_takeoff_ramps_to_mis_takeoff_alt_then_loiters():
    cmd = make()
    duration = _takeoff_profile(cmd, None)
    assert cmd.params.get("MIS_TAKEOFF_ALT") == 2.5
    t = 1.0 + duration + 0.02
    sp = cmd.update(t, at(x=0.5, y=-0.5, z=-2.5 + 0.5 * TAKEOFF_DONE_TOLERANCE_M), HOVER_N)
    assert cmd.mode is FlightMode.LOITER
    assert sp.position_m == pytest.approx((0.5, -0.5, -2.5))
    assert "Takeoff done: Mode AUTO.LOITER" in texts(cmd)
    assert any("Takeoff to 2.5 m" in s for s in texts(cmd))
    sp = cmd.update(t + 0.01, at(x=0.6, y=-0.4, z=-2.45), HOVER_N)
    assert sp.position_m == pytest.approx((0.5, -0.5, -2.5))  # holds the takeoff point


def test_takeoff_to_a_commanded_altitude():
    cmd = make()
    duration = _takeoff_profile(cmd, 4.0)
    assert duration == pytest.approx(1.875 * 4.0 / 1.5)
    sp = cmd.update(1.0 + duration + 0.02, at(x=0.5, y=-0.5, z=-3.9), HOVER_N)
    assert cmd.mode is FlightMode.LOITER
    assert sp.position_m[2] == pytest.approx(-4.0)


def test_takeoff_is_relative_to_home():
    cmd = make()
    cmd.update(0.0, at(z=-10.0), 0.0)  # on a roof 10 m up
    assert cmd.arm(link_ok=True).accepted
    assert cmd.takeoff().accepted
    sp = cmd.update(10.0, at(z=-10.0), HOVER_N)
    assert sp.position_m[2] == pytest.approx(-12.5)


def test_takeoff_not_done_until_within_tolerance():
    cmd = make()
    cmd.update(0.0, at(), 0.0)
    cmd.arm(link_ok=True)
    cmd.takeoff()
    cmd.update(5.0, at(z=-2.5 + 2 * TAKEOFF_DONE_TOLERANCE_M), HOVER_N)
    assert cmd.mode is FlightMode.TAKEOFF
    cmd.update(5.01, at(z=-2.5 + 0.5 * TAKEOFF_DONE_TOLERANCE_M), HOVER_N)
    assert cmd.mode is FlightMode.LOITER


# --- land ---------------------------------------------------------------------------------------


def test_land_setpoint_descends_at_mpc_land_speed_and_holds_xy():
    cmd = airborne(x=1.0, y=-2.0, z=-3.0)
    assert cmd.land().accepted and cmd.mode is FlightMode.LAND
    assert "Mode AUTO.LAND" in texts(cmd)
    speed = cmd.params.get("MPC_LAND_SPEED")
    assert speed == 0.7
    # the vertical speed may be blended in (a smooth mode change); steady after a few seconds
    t, z = 0.02, -3.0
    while t < 4.0:
        t, z = round(t + 0.01, 9), z + 0.01 * speed
        sp = cmd.update(t, at(x=1.0, y=-2.0, z=z, vz=speed), HOVER_N)
        assert sp.position_m[2] == pytest.approx(z)          # z on the vehicle's own height
        assert sp.position_m[:2] == pytest.approx((1.0, -2.0), abs=1e-6)
        assert 0.0 <= sp.velocity_m_s[2] <= speed + 1e-9       # never climbs, never overshoots
    assert sp.velocity_m_s == pytest.approx((0.0, 0.0, speed), abs=0.01)
    sp = cmd.update(t + 0.01, at(x=1.3, y=-1.8, z=z, vz=speed), HOVER_N)  # drifted: x, y held
    assert sp.position_m[:2] == pytest.approx((1.0, -2.0), abs=1e-6)
    assert cmd.landed_state == LANDING


def test_a_changed_param_acts_on_the_next_update():
    cmd = airborne()
    cmd.land()
    sp, t = run(cmd, 0.03, 8.0, at(z=-3.0))   # the brake into the descent has settled
    assert sp.velocity_m_s[2] == pytest.approx(0.7, abs=0.01)
    assert cmd.params.set("MPC_LAND_SPEED", 1.2).ok
    assert cmd.update(t + 0.01, at(z=-3.0), HOVER_N).velocity_m_s[2] == pytest.approx(1.2,
                                                                                      abs=0.01)


def test_a_changed_takeoff_altitude_acts_on_the_next_takeoff():
    cmd = make()
    cmd.update(0.0, at(), 0.0)
    cmd.arm(link_ok=True)
    assert cmd.params.set("MIS_TAKEOFF_ALT", 5.0).ok
    cmd.takeoff()
    sp = cmd.update(20.0, at(), HOVER_N)
    assert sp.position_m[2] == pytest.approx(-5.0)


# --- land detector and auto-disarm --------------------------------------------------------------


def _land_at(cmd, t0, thrust=0.5 * LAND_THRUST_FRACTION * HOVER_N):
    """At rest on the ground with low thrust from t0 until landing is detected; returns t."""
    t = t0
    while not cmd.landed:
        cmd.update(t, at(), thrust)
        t = round(t + DT, 9)
        assert t < t0 + 2 * LAND_DETECT_S, "landing never detected"
    return t - DT


def test_land_detector_needs_land_detect_s_at_rest_with_low_thrust():
    cmd = airborne()
    cmd.land()
    t_landed = _land_at(cmd, 1.0)
    assert t_landed == pytest.approx(1.0 + LAND_DETECT_S, abs=1.5 * DT)
    assert "Landing detected" in texts(cmd)
    assert cmd.landed_state == ON_GROUND
    assert cmd.armed


def test_land_detector_not_fooled_by_hover_thrust_or_motion():
    cmd = airborne()
    run(cmd, 1.0, 3.0, at(z=-3.0), thrust=HOVER_N)           # hovering still: not landed
    assert not cmd.landed
    run(cmd, 3.0, 5.0, at(z=-3.0, vz=0.5), thrust=0.1)       # falling: not landed
    assert not cmd.landed


def test_auto_disarm_after_com_disarm_land():
    cmd = airborne()
    cmd.land()
    t_landed = _land_at(cmd, 1.0)
    limit = cmd.params.get("COM_DISARM_LAND")
    assert limit == 2.0
    run(cmd, t_landed, t_landed + limit - 0.05, at(), thrust=0.0)
    assert cmd.armed
    run(cmd, t_landed + limit - 0.05, t_landed + limit + 0.05, at(), thrust=0.0)
    assert not cmd.armed
    assert "Disarmed by auto disarm after landing" in texts(cmd)
    assert cmd.update(t_landed + limit + 0.1, at(), 0.0) is None


@pytest.mark.parametrize("value", [0.0, -1.0])
def test_no_auto_disarm_when_com_disarm_land_not_positive(value):
    cmd = airborne()
    assert cmd.params.set("COM_DISARM_LAND", value).ok
    cmd.land()
    t = _land_at(cmd, 1.0)
    run(cmd, t, t + 30.0, at(), thrust=0.0, step=0.1)
    assert cmd.armed and cmd.landed


def test_preflight_auto_disarm_after_com_disarm_prflt():
    cmd = make()
    cmd.update(0.0, at(), 0.0)
    run(cmd, 0.0, 3.0, at(), thrust=0.0)
    assert cmd.arm(link_ok=True).accepted  # armed at t = 3 s, never takes off
    limit = cmd.params.get("COM_DISARM_PRFLT")
    assert limit == 10.0
    run(cmd, 3.0, 3.0 + limit - 0.05, at(), thrust=HOVER_N, step=0.05)
    assert cmd.armed
    run(cmd, 3.0 + limit - 0.05, 3.0 + limit + 0.05, at(), thrust=HOVER_N)
    assert not cmd.armed
    assert "Disarmed by auto preflight disarming" in texts(cmd)


def test_no_preflight_disarm_during_a_takeoff():
    cmd = make()
    cmd.update(0.0, at(), 0.0)
    cmd.arm(link_ok=True)
    cmd.takeoff()
    run(cmd, 0.0, 15.0, at(), thrust=HOVER_N, step=0.05)  # stuck on the ground in TAKEOFF
    assert cmd.armed


# --- offboard -----------------------------------------------------------------------------------


def test_offboard_switch_denied_without_a_stream():
    cmd = airborne()
    res = cmd.set_mode(FlightMode.OFFBOARD)
    assert res.result == DENIED and "offboard signal" in res.reason.lower()
    assert cmd.mode is FlightMode.POSCTL


def test_offboard_switch_denied_when_the_last_target_is_older_than_the_min_rate_allows():
    cmd = airborne()
    cmd.on_target(PositionSetpoint(position_m=(0.0, 0.0, -3.0)), None, 0.5)
    cmd.update(0.5 + 1.0 / commander_mod.OFFBOARD_MIN_RATE_HZ + 0.05, at(z=-3.0), HOVER_N)
    assert cmd.set_mode(FlightMode.OFFBOARD).result == DENIED
    assert cmd.mode is FlightMode.POSCTL


def test_offboard_switch_accepted_with_one_fresh_target():
    """As PX4 (and what MAVSDK's Offboard.start needs): one target just before the switch."""
    cmd = airborne()
    cmd.on_target(PositionSetpoint(position_m=(0.0, 0.0, -3.0)), None, 0.5)
    cmd.update(0.55, at(z=-3.0), HOVER_N)
    assert cmd.set_mode(FlightMode.OFFBOARD).result == ACCEPTED


def test_offboard_switch_denied_when_the_targets_are_stale():
    cmd = airborne()
    stream(cmd, 0.02, 0.5, at(z=-3.0))
    cmd.update(2.0, at(z=-3.0), HOVER_N)  # last target 1.5 s ago > COM_OF_LOSS_T
    assert cmd.set_mode(FlightMode.OFFBOARD).result == DENIED


def test_offboard_switch_accepted_with_two_targets_in_the_last_second():
    cmd = airborne()
    target = PositionSetpoint(position_m=(1.0, 1.0, -3.0))
    cmd.on_target(target, None, 0.2)
    cmd.on_target(target, None, 0.6)
    cmd.update(0.7, at(z=-3.0), HOVER_N)
    res = cmd.set_mode(FlightMode.OFFBOARD)
    assert res.result == ACCEPTED and cmd.mode is FlightMode.OFFBOARD
    assert "Mode OFFBOARD" in texts(cmd)
    sp = cmd.update(0.71, at(z=-3.0), HOVER_N)
    assert sp.position_m == pytest.approx((1.0, 1.0, -3.0))


def _offboard_then_loss(action=None):
    """Airborne in OFFBOARD with a 20 Hz stream that stops at t_last; returns (cmd, t_last)."""
    cmd = airborne()
    if action is not None:
        assert cmd.params.set("COM_OBL_RC_ACT", action).ok
    t = stream(cmd, 0.05, 0.5, at(z=-3.0))
    assert cmd.set_mode(FlightMode.OFFBOARD).accepted
    t_last = stream(cmd, t + 0.05, 2.0, at(z=-3.0))
    cmd.events.clear()
    return cmd, t_last


@pytest.mark.parametrize("action, final", [(4, FlightMode.LAND), (0, FlightMode.POSCTL),
                                           (5, FlightMode.LOITER)])
def test_offboard_loss_holds_then_takes_com_obl_rc_act(action, final):
    cmd, t_last = _offboard_then_loss(action)
    loss_t = cmd.params.get("COM_OF_LOSS_T")
    hold_t = cmd.params.get("COM_FAIL_ACT_T")
    assert (loss_t, hold_t) == (1.0, 5.0)
    here = at(z=-3.0)  # where the stream had put it
    run(cmd, t_last, t_last + loss_t - 0.02, here)
    assert cmd.mode is FlightMode.OFFBOARD and cmd.events == []
    run(cmd, t_last + loss_t - 0.02, t_last + loss_t + 0.02, here)
    assert cmd.mode is FlightMode.LOITER
    (severity, text), = cmd.events
    assert severity == mavlink2.MAV_SEVERITY_WARNING
    assert "Offboard signal lost" in text and final.px4_name in text
    sp = cmd.update(t_last + loss_t + 0.03, here, HOVER_N)
    assert sp.position_m == pytest.approx(here.position_m, abs=1e-6)  # holds there
    cmd.events.clear()
    t_loss = t_last + loss_t + 0.02
    run(cmd, t_loss + 0.03, t_loss + hold_t - 0.05, here)
    assert cmd.mode is FlightMode.LOITER and cmd.events == []
    run(cmd, t_loss + hold_t - 0.05, t_loss + hold_t + 0.05, here)
    assert cmd.mode is final
    if final is FlightMode.LOITER:
        assert cmd.events == []
    else:
        assert cmd.events == [(mavlink2.MAV_SEVERITY_WARNING, f"Failsafe: Mode {final.px4_name}")]
    assert cmd.armed


def test_offboard_loss_reads_com_of_loss_t_live():
    cmd, t_last = _offboard_then_loss()
    assert cmd.params.set("COM_OF_LOSS_T", 3.0).ok
    run(cmd, t_last, t_last + 2.5, at(z=-3.0))
    assert cmd.mode is FlightMode.OFFBOARD
    run(cmd, t_last + 2.5, t_last + 3.1, at(z=-3.0))
    assert cmd.mode is FlightMode.LOITER


@pytest.mark.parametrize("new_mode", [FlightMode.POSCTL, FlightMode.LOITER])
def test_a_mode_change_during_the_hold_cancels_the_failsafe_action(new_mode):
    cmd, t_last = _offboard_then_loss(4)
    run(cmd, t_last, t_last + 2.0, at(z=-3.0))
    assert cmd.mode is FlightMode.LOITER
    assert cmd.set_mode(new_mode).accepted
    cmd.events.clear()
    run(cmd, t_last + 2.0, t_last + 20.0, at(z=-3.0), step=0.05)
    assert cmd.mode is new_mode
    assert not any("Failsafe" in s for s in texts(cmd))


def test_a_renewed_stream_and_offboard_switch_during_the_hold_cancels_the_action():
    cmd, t_last = _offboard_then_loss(4)
    run(cmd, t_last, t_last + 2.0, at(z=-3.0))
    t = stream(cmd, t_last + 2.0, t_last + 2.5, at(z=-3.0))
    assert cmd.set_mode(FlightMode.OFFBOARD).accepted
    t = stream(cmd, t + 0.05, t_last + 12.0, at(z=-3.0))
    assert cmd.mode is FlightMode.OFFBOARD


def test_a_disarm_during_the_hold_clears_the_failsafe():
    cmd, t_last = _offboard_then_loss(4)
    run(cmd, t_last, t_last + 2.0, at(z=-3.0))
    assert cmd.mode is FlightMode.LOITER
    assert cmd.disarm(force=True).accepted        # operator kills the motors in the hold
    t = _land_at(cmd, t_last + 2.1, thrust=0.0)   # it is on the ground, disarmed
    run(cmd, t, t + 30.0, at(), thrust=0.0, step=0.1)
    cmd.events.clear()
    assert cmd.arm(link_ok=True).accepted         # a new flight, 30 s later, in AUTO.LOITER
    cmd.update(t + 30.1, at(), HOVER_N)
    assert cmd.mode is FlightMode.LOITER
    assert not any("Failsafe" in s for s in texts(cmd))


# --- landed_state -------------------------------------------------------------------------------


def test_landed_state_through_a_flight():
    cmd = make()
    cmd.update(0.0, at(), 0.0)
    assert cmd.landed_state == ON_GROUND
    cmd.arm(link_ok=True)
    assert cmd.landed_state == ON_GROUND
    cmd.takeoff()
    assert cmd.landed_state == TAKEOFF_STATE
    cmd.update(0.5, at(z=-0.5, vz=-1.5), HOVER_N)
    assert not cmd.landed and cmd.landed_state == TAKEOFF_STATE
    cmd.update(4.0, at(z=-2.5), HOVER_N)
    assert cmd.mode is FlightMode.LOITER and cmd.landed_state == IN_AIR
    cmd.land()
    assert cmd.landed_state == LANDING
    _land_at(cmd, 5.0)
    assert cmd.landed_state == ON_GROUND


def test_module_constants_as_documented():
    assert commander_mod.OFFBOARD_MIN_RATE_HZ == 2.0
    assert LAND_DETECT_S > 0 and 0 < LAND_THRUST_FRACTION < 1


# PX4's multicopter land detector (src/modules/land_detector/MulticopterLandDetector.cpp):
# ground contact needs "low thrust", a throttle at most MPC_THR_MIN + (MPC_THR_HOVER -
# MPC_THR_MIN) x 0.6 with the hover-thrust estimate (MPC_USE_HTE = 1, the default; 0.3
# without). With PX4's defaults MPC_THR_MIN = 0.12 and MPC_THR_HOVER = 0.5 that is 0.348 of full
# throttle, 0.696 of the hover throttle: the "70 % of hover" the README gives.
PX4_MPC_THR_MIN = 0.12
PX4_MPC_THR_HOVER = 0.5
PX4_LOW_THRUST_OF_HOVER = (PX4_MPC_THR_MIN + (PX4_MPC_THR_HOVER - PX4_MPC_THR_MIN) * 0.6) \
    / PX4_MPC_THR_HOVER                                                     # 0.696
README_LAND_DETECT_S = 0.5   # "speed < 0.1 m/s with thrust < 70 % of hover for 0.5 s"


def _landing_detected(fraction_of_hover: float, seconds: float) -> float | None:
    """Airborne in AUTO.LAND, then at rest (z = 0, speed 0) with the cascade commanding
    ``fraction_of_hover`` x m g from t = 1 s on for ``seconds``: the time landing is detected."""
    cmd = airborne()
    cmd.land()
    t = 1.0
    while t <= 1.0 + seconds + 1e-9:
        cmd.update(t, at(), fraction_of_hover * HOVER_N)
        if cmd.landed:
            return t
        t = round(t + DT, 9)
    return None


def test_land_detector_takes_px4s_low_thrust_not_any_thrust_below_hover():
    """At rest, a thrust a little under PX4's low-thrust line is a landing after the
    detector's time; one a little over it is a vehicle holding itself up (a hover at rest, a
    climb about to start): never a landing, however long it lasts."""
    assert PX4_LOW_THRUST_OF_HOVER == pytest.approx(0.696)
    below = PX4_LOW_THRUST_OF_HOVER - 0.006            # 0.69 of hover
    above = PX4_LOW_THRUST_OF_HOVER + 0.024            # 0.72 of hover
    landed_at = _landing_detected(below, 2 * README_LAND_DETECT_S)
    assert landed_at == pytest.approx(1.0 + README_LAND_DETECT_S, abs=1.5 * DT)
    assert _landing_detected(above, 20.0) is None
    assert _landing_detected(0.9, 20.0) is None        # nearly hover thrust: not landed either


# --- smooth mode changes ------------------------------------------------------------------------


def _derivatives_agree(f, t, h=1e-5):
    """f(t) -> PositionSetpoint: ṗ = v and v̇ = a (central differences), and the jerk."""
    a, b = f(t - h), f(t + h)
    for i in range(3):
        assert (b.position_m[i] - a.position_m[i]) / (2 * h) == pytest.approx(
            f(t).velocity_m_s[i], abs=1e-6)
        assert (b.velocity_m_s[i] - a.velocity_m_s[i]) / (2 * h) == pytest.approx(
            f(t).acceleration_m_s2[i], abs=1e-5)
    return [(b.acceleration_m_s2[i] - a.acceleration_m_s2[i]) / (2 * h) for i in range(3)]


def test_brake_starts_where_the_setpoint_was_and_comes_to_rest():
    start = PositionSetpoint((1.0, 2.0, -3.0), (1.6, -0.5, 0.3), (1.0, 0.2, -0.4), 0.3)
    brake = Brake(10.0, start, commander_mod.BRAKE_TIME_S)
    at_start = brake.setpoint(10.0)
    assert at_start.position_m == pytest.approx(start.position_m)
    assert at_start.velocity_m_s == pytest.approx(start.velocity_m_s)
    assert at_start.acceleration_m_s2 == pytest.approx(start.acceleration_m_s2)
    jerk = _derivatives_agree(brake.setpoint, 10.0 + 1e-4)
    assert max(abs(j) for j in jerk) < 1e-2        # no jerk step either
    for t in (10.3, 11.0, 12.5):
        _derivatives_agree(brake.setpoint, t)
    late = brake.setpoint(40.0)
    assert max(abs(v) for v in late.velocity_m_s) < 1e-6 and late.yaw_rad == 0.3
    assert brake.setpoint(50.0).position_m == pytest.approx(late.position_m, abs=1e-6)
    down = brake.setpoint(40.0, (0.0, 0.0, 0.7))    # LAND: settles on the descent speed
    assert down.velocity_m_s == pytest.approx((0.0, 0.0, 0.7), abs=1e-6)


def _max_setpoint_step(cmd, t0, t1, state, dt=0.002):
    """The largest change of p − v·dt and of v − a·dt between consecutive 500 Hz steps."""
    prev = cmd.update(t0, state, HOVER_N)
    worst_p = worst_v = 0.0
    t = t0
    while t < t1:
        t += dt
        sp = cmd.update(t, state, HOVER_N)
        for i in range(3):
            worst_p = max(worst_p, abs(sp.position_m[i] - prev.position_m[i]
                                       - 0.5 * dt * (sp.velocity_m_s[i] + prev.velocity_m_s[i])))
            worst_v = max(worst_v, abs(sp.velocity_m_s[i] - prev.velocity_m_s[i] - 0.5 * dt * (
                sp.acceleration_m_s2[i] + prev.acceleration_m_s2[i])))
        prev = sp
    return worst_p, worst_v


def test_the_offboard_failsafe_brakes_from_the_moving_setpoint_without_a_step():
    """A moving target stream that stops: the switch to AUTO.LOITER continues the setpoint
    (not the one of the step before: at 1.6 m/s that is 3 mm, which the boundary layer's gain
    turns into a torque spike)."""
    cmd = airborne()
    moving = PositionSetpoint((0.0, 0.0, -3.0), (1.6, 0.3, -0.5), (0.0, 1.0, 0.0))
    for k in range(0, 26):
        cmd.on_target(moving, None, 0.05 + k * 0.02)
        cmd.update(0.05 + k * 0.02, at(z=-3.0), HOVER_N)
    assert cmd.set_mode(FlightMode.OFFBOARD).accepted
    t_last = 0.6
    cmd.on_target(moving, None, t_last)
    worst_p, worst_v = _max_setpoint_step(cmd, t_last, t_last + 3.0, at(z=-3.0))
    assert cmd.mode is FlightMode.LOITER and any("Offboard signal lost" in x for x in texts(cmd))
    assert worst_p < 1e-5 and worst_v < 1e-4, (worst_p, worst_v)


def test_land_from_a_moving_hold_is_continuous():
    cmd = airborne()
    cmd.on_target(PositionSetpoint((0.0, 0.0, -3.0), (1.0, 0.0, 0.0)), None, 0.03)
    cmd.update(0.03, at(z=-3.0), HOVER_N)
    assert cmd.set_mode(FlightMode.OFFBOARD).accepted
    cmd.update(0.5, at(z=-3.0), HOVER_N)
    assert cmd.land().accepted
    _, worst_v = _max_setpoint_step(cmd, 0.5, 2.0, at(z=-3.0))
    assert worst_v < 1e-4
