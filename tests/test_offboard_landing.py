"""The land detector in OFFBOARD: a vehicle pushed into the ground by a target below it is
landed, idles, and is disarmed after COM_DISARM_LAND, or lifts off when its target rises above
it; one lying tipped over idles whatever its target. Never armed and pinned.

In-process, no sockets: ``Commander.update(now_s, state, thrust_N)`` at the attitude rate with
synthetic states (NED, z down), the thrust the cascade would command (12 N: the envelope's
MPC_THR_MIN x 4 x 25 N for a target below the ground; 1486 N: the seed's unbounded SMC), and
``idle`` deciding, as the process does, whether the motors run.
"""

import math

import pytest

from autopilot import quaternion as quat
from autopilot.commander import (CBRK_FLIGHTTERM_KEY, LAND_DETECT_S, LAND_SPEED_MAX_M_S,
                                 Commander)
from autopilot.control.types import PositionSetpoint, VehicleState
from autopilot.params import Parameters, build_table
from autopilot.px4_modes import FlightMode
from sitl_plant.scenario import load_scenario

CONTROLLER = load_scenario("ground").controller
HOVER_N = CONTROLLER.mass_kg * CONTROLLER.gravity_m_s2
DT = 0.002
MIN_THRUST_N = 0.12 * 4 * 25.0   # MPC_THR_MIN of four 25 N rotors: what the envelope gives
PINNED_N = 1486.0                # the seed's SMC pushing at a target 50 m under the ground
BELOW = PositionSetpoint(position_m=(0.0, 0.0, 50.0))
HOVER = PositionSetpoint(position_m=(0.0, 0.0, -2.5))


class Flight:
    """A commander in OFFBOARD with a 50 Hz target stream, stepped at 500 Hz."""

    def __init__(self):
        params = Parameters(build_table(CONTROLLER, 1))
        self.cmd = Commander(params, HOVER_N, mode=FlightMode.POSCTL, armed=False)
        self.t = 0.0
        self.target = HOVER
        self.motors_on: list[bool] = []
        ground = VehicleState(position_m=(0.0, 0.0, 0.0))
        self.step(ground, 0.0)
        assert self.cmd.arm(link_ok=True).accepted
        for _ in range(25):
            self.step(ground, 0.0)
        assert self.cmd.set_mode(FlightMode.OFFBOARD).accepted

    def step(self, state, thrust_N):
        if round(self.t / DT) % 10 == 0:
            self.cmd.on_target(self.target, None, self.t)
        sp = self.cmd.update(self.t, state, thrust_N)
        self.motors_on.append(sp is not None and not self.cmd.idle(sp))
        self.t = round(self.t / DT + 1) * DT
        return sp

    def hold(self, state, thrust_N, duration_s, until=lambda: False):
        for _ in range(round(duration_s / DT)):
            self.step(state, thrust_N)
            if until():
                return self.t - DT
        return None

    def fly_up_to_hover(self):
        """Lift off and climb to 2.5 m (synthetic: 1 m/s up), hover 2 s (past the failure
        detector's lockdown window after arming)."""
        z = 0.0
        while z > -2.5:
            z = max(-2.5, z - 1.0 * DT)
            self.step(VehicleState(position_m=(0.0, 0.0, z), velocity_m_s=(0.0, 0.0, -1.0)),
                      HOVER_N * 1.1)
        self.hold(VehicleState(position_m=(0.0, 0.0, -2.5)), HOVER_N, 2.0)
        assert self.cmd.armed and not self.cmd.landed

    def sink_to_the_ground(self, thrust_N):
        """The target goes 50 m under the ground; the vehicle descends at 1 m/s and stops on
        the ground at z = 0. Returns the time it came to rest."""
        self.target = BELOW
        z = -2.5
        while z < 0.0:
            z = min(0.0, z + 1.0 * DT)
            self.step(VehicleState(position_m=(0.0, 0.0, z), velocity_m_s=(0.0, 0.0, 1.0)),
                      thrust_N)
        assert not self.cmd.landed
        return self.t


RESTING = VehicleState(position_m=(0.0, 0.0, 0.0))


def test_a_target_under_the_ground_lands_the_vehicle_and_com_disarm_land_disarms_it():
    f = Flight()
    f.fly_up_to_hover()
    t_rest = f.sink_to_the_ground(MIN_THRUST_N)
    t_landed = f.hold(RESTING, MIN_THRUST_N, 1.0, until=lambda: f.cmd.landed)
    assert t_landed == pytest.approx(t_rest + LAND_DETECT_S, abs=2 * DT)
    assert f.cmd.mode is FlightMode.OFFBOARD
    assert "Landing detected" in [text for _, text in f.cmd.events]
    assert f.motors_on[-1] is False  # idling on the ground, not pushing into it
    delay = float(f.cmd.params.get("COM_DISARM_LAND"))
    t_off = f.hold(RESTING, 0.0, delay + 1.0, until=lambda: not f.cmd.armed)
    assert t_off == pytest.approx(t_landed + delay, abs=2 * DT)
    assert "Disarmed by auto disarm after landing" in [text for _, text in f.cmd.events]


def test_a_vehicle_landed_in_offboard_lifts_off_when_its_target_rises_above_it():
    f = Flight()
    f.fly_up_to_hover()
    f.sink_to_the_ground(MIN_THRUST_N)
    f.hold(RESTING, MIN_THRUST_N, 1.0, until=lambda: f.cmd.landed)
    f.hold(RESTING, 0.0, 1.5)   # idling on the ground 1.5 s of the 2 s countdown
    f.target = HOVER            # the hover target again
    # The motors run at once, and the countdown stops while they do, even before the vehicle
    # has risen (a slow spool-up): 3 s more on the ground, still armed.
    f.hold(RESTING, HOVER_N * 0.95, 3.0)
    assert f.cmd.armed and all(f.motors_on[-1000:])
    f.fly_up_to_hover()
    assert f.cmd.armed and not f.cmd.landed and f.cmd.mode is FlightMode.OFFBOARD


@pytest.mark.parametrize("roll_deg", [90.0, 180.0])
def test_a_vehicle_lying_tipped_is_landed_and_idles_even_with_its_target_above(roll_deg):
    """The issue's pinned vehicle: upside down (or on its side) on the ground, its controller
    asking 1486 N, the hover target 2.5 m above streaming. With the failure detector's
    termination disabled (CBRK_FLIGHTTERM = 121212, PX4's default), the land detector still
    sees it: the thrust's vertical part is negative, yet it does not fall."""
    f = Flight()
    assert f.cmd.params.set("CBRK_FLIGHTTERM", CBRK_FLIGHTTERM_KEY).ok
    f.fly_up_to_hover()
    lying = VehicleState(position_m=(0.0, 0.0, 0.0),
                         attitude=quat.from_euler_zyx(math.radians(roll_deg), 0.0, 0.0))
    assert f.target is HOVER
    t_landed = f.hold(lying, PINNED_N, 1.0, until=lambda: f.cmd.landed)
    assert t_landed is not None
    t_off = f.hold(lying, PINNED_N, 3.0, until=lambda: not f.cmd.armed)
    assert not f.cmd.terminated and "Disarmed by auto disarm after landing" in [
        text for _, text in f.cmd.events]
    assert t_off == pytest.approx(t_landed + float(f.cmd.params.get("COM_DISARM_LAND")),
                                  abs=2 * DT)
    assert not any(f.motors_on[-round((t_off - t_landed) / DT):])  # idle all along


def test_hover_in_the_air_is_never_taken_for_a_landing():
    f = Flight()
    f.fly_up_to_hover()
    slow = VehicleState(position_m=(0.0, 0.0, -2.5),
                        velocity_m_s=(0.0, 0.0, 0.5 * LAND_SPEED_MAX_M_S),
                        attitude=quat.from_euler_zyx(math.radians(30.0), 0.0, 0.0))
    # tilted 30 deg, u1 cos(30) = hover: it holds itself up
    f.hold(slow, HOVER_N / math.cos(math.radians(30.0)), 5.0)
    assert not f.cmd.landed and f.cmd.armed
