"""Acceptance over UDP (issue 11, item 3): a forced flip is terminated by PX4's failure detector,
and a vehicle pushed into the ground in OFFBOARD is never left armed with its motors pushing.

Real processes on ephemeral ports (``sitl.supervisor.Pair``), a pymavlink-based ground
station (``gcs_tools.client.Vehicle``) that arms, takes off and streams targets, and the plant's
JSON summary (``--summary``: its ground contacts and ``rotors_last_on_s``, the last step any rotor
was commanded). Every wait is bounded, nothing sleeps a fixed time, the pair is stopped in a
``finally``. Timing is in simulation time: the vehicle's telemetry clock and the plant's steps.

The flip: a test-only ``impulse`` disturbance (``sitl_plant.disturbances``) in a scenario file the
test writes (base ``ground``). How hard a knock turns the vehicle over depends on the actuator the
``ground`` scenario flies: with ``ideal`` actuators the SMC's torque is unbounded and its
stiffness needs ~200 N.m held 0.6 s to keep the vehicle past 60 deg; a rotor model has about
l sin45 x 2 thrust_max = 8.8 N.m of roll authority, so 12 N.m for 0.4 s (1.4 times it) turns it
over whatever the gains. On the rotor model a knock often makes it tumble, and a tumbling
vehicle's roll drops under the limit once a turn: PX4's hysteresis restarts each time, so the
detector acts on the first stretch of FD_FAIL_R_TTRI spent continuously past the limit (often
lying on the ground upside down). The test therefore checks the detector's contract against
telemetry at 500 Hz: the termination comes between FD_FAIL_R_TTRI and FD_FAIL_R_TTRI + 0.2 s
after the start of the stretch past the limit it happens in, no earlier stretch lasted
FD_FAIL_R_TTRI (none was missed); and it reports the delay after the first crossing, which is
the same stretch with the ``ideal`` actuator of today.
"""

from __future__ import annotations

import json
import math
import time

from pymavlink.dialects.v20 import common as mavlink2

from autopilot.commander import LAND_DETECT_S
from autopilot.control.types import PositionSetpoint
from autopilot.px4_modes import FlightMode
from gcs_tools.client import Vehicle
from sitl_plant.scenario import load_scenario
from sitl.supervisor import Pair

SPEED = 4.0                 # simulated seconds per wall second (lockstep, paced): every
                            # check is in simulation time (the telemetry's clock, the plant's)
WAIT_S = 60.0               # wall-clock bound on each wait
ATTITUDE_HZ = 500           # ATTITUDE at every attitude step (SET_MESSAGE_INTERVAL)
IMPULSE_AT_S = 12.0         # simulation time of the knock: well after the takeoff is done
STEP_S = 0.002              # one attitude step
TERMINATE_TEXT = "Critical failure detected: terminate flight"
IMPULSES = {"ideal": (200.0, 0.6)}   # N.m of roll, s; anything else: a rotor model
ROTOR_IMPULSE = (9.0, 1.0)
"""Just above the rotors' 8.8 N.m of roll for a second: the vehicle rolls over and stays over.
A harder, shorter knock (12 N.m for 0.4 s) makes the allocation's roll-first priority spin it
through a full turn and back upright faster than FD_FAIL_R_TTRI (measured in process: 0.16 s
past 60 deg at most), which PX4's detector rightly lets go."""


def write_scenario(tmp_path, name, disturbance: str = "") -> str:
    path = tmp_path / f"{name}.toml"
    path.write_text('base = "ground_truth"\n' + disturbance)
    return str(path)


def start(scenario: str, duration_s: float, summary) -> Pair:
    return Pair(scenario, speed=SPEED, plant_port=0, gcs_port=0, gcs_remote="none",
                duration_s=duration_s, plant_extra=["--summary", str(summary)],
                autopilot_extra=["--no-log"], echo=False)


class Recorder:
    """Everything the test reads from the link, stamped with the vehicle's clock (s)."""

    def __init__(self, vehicle: Vehicle) -> None:
        self.v = vehicle
        self.attitude: list[tuple[float, float, float]] = []   # (t, roll deg, pitch deg)
        self.texts: list[tuple[float | None, int, str]] = []   # (t, severity, text)
        self.beats: list[tuple[float | None, int, bool]] = []  # (t, system_status, armed)
        vehicle.listeners.append(self.on_msg)

    def clock(self) -> float | None:
        ms = self.v.vehicle_time_ms
        return None if ms is None else ms / 1000.0

    def on_msg(self, msg) -> None:
        kind = msg.get_type()
        if kind == "ATTITUDE":
            self.attitude.append((msg.time_boot_ms / 1000.0, math.degrees(msg.roll),
                                  math.degrees(msg.pitch)))
        elif kind == "STATUSTEXT":
            self.texts.append((self.clock(), msg.severity, msg.text.split("\0", 1)[0]))
        elif kind == "HEARTBEAT":
            self.beats.append((self.clock(), msg.system_status,
                               bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)))


def take_off(vehicle: Vehicle) -> None:
    vehicle.wait_vehicle(WAIT_S)
    ack = vehicle.command_long(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
                               (mavlink2.MAVLINK_MSG_ID_ATTITUDE, 1e6 / ATTITUDE_HZ), WAIT_S)
    assert ack.accepted, ack
    assert vehicle.arm(timeout_s=WAIT_S).accepted
    assert vehicle.takeoff(timeout_s=WAIT_S).accepted
    vehicle.wait_until(lambda: vehicle.mode_name == "AUTO.LOITER", WAIT_S,
                       "takeoff not done (AUTO.LOITER)")


def run_until_exit(pair: Pair, vehicle: Vehicle, summary) -> dict:
    """Keep the link serviced until the plant ends its run; its summary."""
    deadline = time.monotonic() + WAIT_S
    while pair.plant.alive():
        assert time.monotonic() < deadline, "the plant did not end its run"
        vehicle.pump(0.05)
    vehicle.linger(0.3)  # the last datagrams
    assert pair.plant.wait(timeout_s=WAIT_S) == 0
    return json.loads(summary.read_text())


class Stretch:
    """ATTITUDE samples past the limit in a row: the sample before (last under it), the first
    and last past it, the sample after (None: still past it at the end). The true crossing lies
    in (before, first], the true return in (last, after]; a lost sample only widens that."""

    def __init__(self, before: float, first: float) -> None:
        self.before, self.first, self.last = before, first, first
        self.after: float | None = None

    def __repr__(self) -> str:
        return f"Stretch({self.before:.3f}, {self.first:.3f}..{self.last:.3f}, {self.after})"


def stretches(samples, limit_deg: float, after_s: float) -> list[Stretch]:
    out: list[Stretch] = []
    current, previous = None, after_s
    for t, roll, pitch in samples:
        if t < after_s:
            continue
        over = abs(roll) > limit_deg or abs(pitch) > limit_deg
        if over:
            if current is None:
                current = Stretch(previous, t)
                out.append(current)
            current.last = t
        elif current is not None:
            current.after, current = t, None
        previous = t
    return out


def test_a_forced_flip_is_terminated_trigger_time_after_the_tilt_passes_the_limit(tmp_path):
    actuator = load_scenario("ground").actuator
    torque_Nm, duration_s = IMPULSES.get(actuator, ROTOR_IMPULSE)
    scenario = write_scenario(tmp_path, "flip", f"""
[disturbance]
kind = "impulse"
start_s = {IMPULSE_AT_S}
duration_s = {duration_s}
torque_Nm = [{torque_Nm}, 0.0, 0.0]
plus = {{ kind = "seed" }}
""")
    summary_path = tmp_path / "summary.json"
    pair = start(scenario, IMPULSE_AT_S + 5.0, summary_path)
    try:
        host, port = pair.gcs_address
        with Vehicle(f"udpout:{host}:{port}", echo=None) as vehicle:
            rec = Recorder(vehicle)
            take_off(vehicle)
            assert rec.clock() < IMPULSE_AT_S - 1.0, (
                f"took off only at t = {rec.clock():.2f} s: the knock at {IMPULSE_AT_S} s "
                "would not find it hovering")
            ttri = float(vehicle.param_get("FD_FAIL_R_TTRI", WAIT_S).value)
            limit = float(vehicle.param_get("FD_FAIL_R", WAIT_S).value)
            assert float(vehicle.param_get("FD_FAIL_P", WAIT_S).value) == limit
            summary = run_until_exit(pair, vehicle, summary_path)
            # a terminated vehicle refuses to arm again, even forced (it needs a restart)
            for force in (False, True):
                ack = vehicle.arm(force=force, timeout_s=WAIT_S)
                assert ack.result == mavlink2.MAV_RESULT_DENIED
    finally:
        pair.stop()

    # the termination: its text, CRITICAL, and its time from the plant's commands (the first
    # step whose rotor commands were all zero; after it every one stayed zero to the end)
    term = [(t, sev) for t, sev, text in rec.texts if text == TERMINATE_TEXT]
    assert len(term) == 1 and term[0][1] == mavlink2.MAV_SEVERITY_CRITICAL, rec.texts
    t_term = summary["rotors_last_on_s"] + STEP_S
    assert abs(term[0][0] - t_term) <= STEP_S + 1e-9  # the text came with that step's telemetry
    assert summary["sim_time_s"] > t_term + 2.0       # ... and the motors stayed off after it
    # disarmed, and the HEARTBEAT says FLIGHT_TERMINATION from then on
    after = [(status, armed) for t, status, armed in rec.beats if t is not None and t >= t_term]
    assert after and all(s == mavlink2.MAV_STATE_FLIGHT_TERMINATION and not a for s, a in after)

    # the tilt, from ATTITUDE at every step: the detector acts exactly FD_FAIL_R_TTRI after the
    # first step of the stretch past the limit the termination falls in, and no earlier stretch
    # lasted that long
    over = stretches(rec.attitude, limit, IMPULSE_AT_S)
    assert over, "the knock never tilted the vehicle past the limit"
    acting = [s for s in over if s.before < t_term and (s.after is None or s.after > t_term)]
    assert len(acting) == 1, (over, t_term)
    stretch = acting[0]
    assert t_term - stretch.first <= ttri + 1e-6 <= t_term - stretch.before, (stretch, t_term)
    delay = t_term - stretch.first
    assert delay <= ttri + 0.2
    for s in over[:over.index(stretch)]:
        assert s.last - s.first < ttri, f"{s}: past the limit for {ttri:g} s, not acted on"
    first_crossing = over[0].first
    if actuator == "ideal":  # today's vehicle: the first stretch is the one the detector acts on
        assert stretch is over[0] and t_term - first_crossing <= ttri + 0.2

    # and it ends on the ground, toppled
    touch = summary["touchdowns"]
    assert touch["count"] >= 1 and touch["tipped"] and touch["events"][-1]["tipped"]
    last = touch["events"][-1]
    print(f"\nflip ({actuator}, {torque_Nm:g} N.m for {duration_s:g} s): past {limit:g} deg at "
          f"t = {first_crossing:.3f} s, terminated at {t_term:.3f} s: {delay:.3f} s after the "
          f"stretch it acted on began ({t_term - first_crossing:.3f} s after the first "
          f"crossing, {len(over)} stretch(es)); touchdown at {last['time_s']:.3f} s, "
          f"{last['speed_m_s']:.2f} m/s, tilt {last['tilt_deg']:.0f} deg, tipped")


def test_a_target_under_the_ground_in_offboard_never_leaves_the_motors_pushing(tmp_path):
    """From a 2.5 m hover in OFFBOARD, a target 50 m under the ground from then on: the vehicle
    (PX4's envelope) descends, lands upright at its minimum thrust, idles, and COM_DISARM_LAND
    disarms it; the motors are off within LAND_DETECT_S + 0.2 s of the first touchdown and stay
    off, and the vehicle ends disarmed. (The same target for 3 s and then the hover again,
    where the vehicle takes off back to the hover: tests/test_envelope_udp.py.)"""
    scenario = write_scenario(tmp_path, "under")
    summary_path = tmp_path / "summary.json"
    below_s, end_s = 12.0, 22.0
    pair = start(scenario, end_s, summary_path)
    try:
        host, port = pair.gcs_address
        with Vehicle(f"udpout:{host}:{port}", echo=None) as vehicle:
            rec = Recorder(vehicle)
            take_off(vehicle)
            # offboard loss is not under test (as in tests/test_envelope_udp.py): a loaded host
            # may pause this script, and the stream with it, for longer than COM_OF_LOSS_T's
            # 1 s of simulated time (0.25 s of wall time at 4x)
            _echo, applied = vehicle.param_set("COM_OF_LOSS_T", 10.0, timeout_s=WAIT_S)
            assert applied
            hover, under = (PositionSetpoint(position_m=(0.0, 0.0, -2.5),
                                             velocity_m_s=(math.nan,) * 3,
                                             acceleration_m_s2=(math.nan,) * 3),
                            PositionSetpoint(position_m=(0.0, 0.0, 50.0),
                                             velocity_m_s=(math.nan,) * 3,
                                             acceleration_m_s2=(math.nan,) * 3))
            sent = {"t": -1.0}

            def stream() -> None:  # 20 Hz of the vehicle's clock, the target of the moment
                t = rec.clock()
                if t is None or t - sent["t"] < 0.05:
                    return
                sent["t"] = t
                sp = under if below_s <= t else hover
                vehicle.send(vehicle.codec.encode_set_position_target_local_ned(
                    vehicle.vehicle_time_ms, vehicle.system_id,
                    mavlink2.MAV_COMP_ID_AUTOPILOT1, sp))
            vehicle.tick_hooks.append(stream)
            vehicle.wait_until(lambda: rec.clock() >= 8.0, WAIT_S, "no stream time")
            # one target just before the switch, as MAVSDK's Offboard.start sends: a loaded host
            # may pause this script within one pump for longer than the stream's 0.5 s window
            sent["t"] = -1.0
            stream()
            assert vehicle.set_mode(FlightMode.OFFBOARD, timeout_s=WAIT_S).accepted
            assert rec.clock() < below_s - 1.0, "OFFBOARD too late for the test's schedule"
            summary = run_until_exit(pair, vehicle, summary_path)
    finally:
        pair.stop()
    touch = [e for e in summary["touchdowns"]["events"] if e["time_s"] >= below_s]
    assert touch, "it never touched the ground"
    t_touch = touch[0]["time_s"]
    commanded_until = summary["rotors_last_on_s"]
    assert commanded_until <= t_touch + LAND_DETECT_S + 0.2, (commanded_until, t_touch)
    assert summary["sim_time_s"] >= end_s - STEP_S
    beats = [(t, armed) for t, _status, armed in rec.beats if t is not None]
    assert beats and not beats[-1][1], "still armed at the end"
    texts = [text for _t, _sev, text in rec.texts]
    path = ("terminated" if TERMINATE_TEXT in texts else
            "auto-disarmed" if "Disarmed by auto disarm after landing" in texts else "?")
    assert path != "?", texts
    print(f"\ntarget under the ground: first touchdown at {t_touch:.3f} s, "
          f"{touch[0]['speed_m_s']:.2f} m/s, tilt {touch[0]['tilt_deg']:.0f} deg "
          f"({'tipped' if touch[0]['tipped'] else 'upright'}); rotors off from "
          f"{commanded_until + STEP_S:.3f} s; {path}")

