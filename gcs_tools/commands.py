"""The ``gcs`` subcommands: each a function of the parsed arguments and a connected-to
``Vehicle``, returning the exit status (0 done, 1 refused or timed out). ``TimeoutError``
escapes to ``gcs_tools.cli``, which reports it and exits 1; ``ValueError`` means a usage
error (exit 2).
"""

from __future__ import annotations

import array
import json
import math
import sys
import time

from pymavlink.dialects.v20 import common as mavlink2

from autopilot.codec import Codec
from autopilot.control.types import PositionSetpoint
from autopilot.px4_modes import FlightMode, parse_mode_name
from autopilot.targets import QUEUE_MAX
from autopilot.trajectory import Lissajous, SmoothStart
from gcs_tools.client import TRACKED_MESSAGES, CommandAck, Vehicle, check_param_name
from gcs_tools.progress import Progress

LINK_TIMEOUT_S = 5.0
REASON_LINGER_S = 0.3      # after a refusal, how long to listen for its STATUSTEXT reason
TAKEOFF_TOLERANCE_M = 0.2
LANDED_STATE_WAIT_S = 2.0   # watch: how long the first line waits for a landed state
OFFBOARD_PRESTREAM_S = 0.5  # PX4 wants a live setpoint stream before it enters OFFBOARD
END_CLOCK_WAIT_S = 1.0
"""lissajous: once the last target is sent, how long (wall time) the vehicle's clock may stand
still before the flight counts as over without the telemetry of its final time: that datagram
was lost, or the simulation stopped there (a lockstep pair whose plant ran its duration). A
vehicle still flying sends its clock 50 times a simulated second (``--telemetry-rate``: that
rate), so any later message ends the wait at once; heartbeats carry no clock and do not prolong
it."""
CLOCK_STREAMS = (mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                 mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION)
"""The streams ``lissajous --telemetry-rate`` asks for at its rate: the offboard-API link's
50 Hz ones (PX4's ``onboard`` MAVLink mode; its others run at 10 Hz and less), of which
LOCAL_POSITION_NED is the clock and the position this script reads."""
DEFAULT_CLOCK_HZ = 50.0
"""The vehicle's default rate of LOCAL_POSITION_NED, the clock ``TargetStream`` keeps ahead of."""

MIS_TAKEOFF_ALT = "MIS_TAKEOFF_ALT"


ESTIMATOR_NOT_READY = "Preflight Fail"
"""A refusal by the vehicle's preflight checks of its estimator (PX4's "Preflight Fail: ...",
e.g. "ekf2 not aligned"): it is not ready yet."""
ARM_RETRY_S = 1.0


def _report(what: str, ack: CommandAck, vehicle: Vehicle) -> bool:
    """Print ``what: RESULT`` (after any STATUSTEXT reason); True when accepted."""
    if not ack.accepted:
        vehicle.linger(REASON_LINGER_S)
    print(f"{what}: {ack.result_name}", flush=True)
    return ack.accepted


def _connect(args, vehicle: Vehicle) -> None:
    vehicle.wait_heartbeat(args.timeout)


def _fmt_vec(v) -> str:
    return "[" + " ".join("    -  " if math.isnan(x) else f"{x:+7.3f}" for x in v) + "]"


# --- watch ---------------------------------------------------------------------------------------

def status_line(vehicle: Vehicle) -> str:
    """One line of the vehicle's state: sim time, mode, armed, landed, position, target, error."""
    t = "      ?" if vehicle.vehicle_time_ms is None else f"{vehicle.vehicle_time_ms / 1000:8.3f}"
    armed = "armed" if vehicle.armed else "disarmed"
    pos = tgt = None
    if vehicle.local_position is not None:
        pos = vehicle.local_position[1]
    if vehicle.position_target is not None:
        tgt = vehicle.position_target[1].position_m
    err = "-"
    if pos is not None and tgt is not None and not any(math.isnan(x) for x in tgt):
        err = f"{math.dist(pos, tgt) * 1000:.2f} mm"
    return (f"t {t} s  {vehicle.mode_name:<12} {armed:<8}  {vehicle.landed_state_name:<10} "
            f"pos {_fmt_vec(pos) if pos else '-'} m  "
            f"target {_fmt_vec(tgt) if tgt else '-'} m  err {err}")


def cmd_watch(args, vehicle: Vehicle) -> int:
    """Status lines at ``--rate`` per wall-clock second, until ``--count`` lines or Ctrl-C
    (its normal end: exit 0, as ``gcs record``)."""
    if not args.rate > 0:
        raise ValueError("--rate must be > 0")
    if args.count is not None and args.count < 1:
        raise ValueError("--count must be >= 1")
    try:
        return _watch(args, vehicle)
    except KeyboardInterrupt:
        return 0


def _watch(args, vehicle: Vehicle) -> int:
    vehicle.wait_vehicle(args.timeout)
    try:  # PX4 sends EXTENDED_SYS_STATE at a low rate; a vehicle that does not shows "?"
        vehicle.wait_until(lambda: vehicle.landed_state is not None,
                           min(args.timeout, LANDED_STATE_WAIT_S), "no EXTENDED_SYS_STATE")
    except TimeoutError:
        pass
    period_s = 1.0 / args.rate
    printed = 0
    next_line = time.monotonic()
    while args.count is None or printed < args.count:
        now = time.monotonic()
        if now - vehicle.last_heard > args.timeout:
            raise TimeoutError(f"vehicle silent for {args.timeout:g} s")
        if now >= next_line:
            print(status_line(vehicle), flush=True)
            printed += 1
            next_line += period_s
            continue
        vehicle.pump(min(next_line - now, 0.1))
    return 0


# --- commands --------------------------------------------------------------------------------

def cmd_arm(args, vehicle: Vehicle) -> int:
    """Arm. A vehicle whose estimator is not ready yet refuses ("Preflight Fail: ..."): that
    refusal is transient, so the arm is asked again once a second for up to ``--wait-ready``
    wall seconds (any other refusal is final), as a user watching QGroundControl's "Ready To
    Fly" would."""
    _connect(args, vehicle)
    deadline = time.monotonic() + max(0.0, args.wait_ready)
    waiting = unheard_before = False
    while True:
        heard = len(vehicle.statustexts)
        ack = vehicle.arm(force=args.force, timeout_s=args.timeout)
        if ack.accepted or args.force:
            break
        vehicle.linger(REASON_LINGER_S)
        reasons = vehicle.statustexts[heard:]
        # no reason heard: the vehicle tells a repeated refusal once a second at most (a refusal
        # just before, by another ground station): ask again to hear it, but only once
        unheard = not reasons and not unheard_before
        unheard_before = not reasons
        transient = unheard or any(ESTIMATOR_NOT_READY in text for text in reasons)
        if not transient or time.monotonic() + ARM_RETRY_S > deadline:
            break
        if not waiting:
            waiting = True
            print("gcs: the vehicle's estimator is not ready yet; asking again every "
                  f"{ARM_RETRY_S:g} s for up to {args.wait_ready:g} s", flush=True)
        vehicle.linger(ARM_RETRY_S - REASON_LINGER_S)
    ok = _report("arm", ack, vehicle)
    return 0 if ok else 1


def cmd_disarm(args, vehicle: Vehicle) -> int:
    _connect(args, vehicle)
    ok = _report("disarm", vehicle.disarm(force=args.force, timeout_s=args.timeout), vehicle)
    return 0 if ok else 1


def cmd_mode(args, vehicle: Vehicle) -> int:
    mode = parse_mode_name(args.name)
    _connect(args, vehicle)
    ack = vehicle.set_mode(mode, timeout_s=args.timeout)
    return 0 if _report(f"mode {mode.px4_name}", ack, vehicle) else 1


def _altitude_m(vehicle: Vehicle, home_z_m: float) -> float | None:
    if vehicle.local_position is None:
        return None
    return home_z_m - vehicle.local_position[1][2]


def cmd_takeoff(args, vehicle: Vehicle) -> int:
    if args.alt is not None and not (math.isfinite(args.alt) and args.alt > 0):
        raise ValueError("--alt must be a positive number of metres")
    _connect(args, vehicle)
    target_m = args.alt
    if args.wait:
        if target_m is None:
            target_m = float(vehicle.param_get(MIS_TAKEOFF_ALT, args.timeout).value)
        vehicle.wait_until(lambda: vehicle.local_position is not None, args.timeout,
                           "no LOCAL_POSITION_NED heard")
    # Home: HOME_POSITION when the vehicle sends it, else where it stands on the ground, else
    # the local origin.
    if vehicle.home_position_m is not None:
        home_z_m = vehicle.home_position_m[2]
    elif vehicle.landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND and \
            vehicle.local_position is not None:
        home_z_m = vehicle.local_position[1][2]
    else:
        home_z_m = 0.0
    ack = vehicle.takeoff(args.alt, timeout_s=args.timeout)
    if not _report("takeoff", ack, vehicle) or not args.wait:
        return 0 if ack.accepted else 1
    print(f"takeoff: climbing to {target_m:g} m", flush=True)
    vehicle.wait_until(
        lambda: abs(_altitude_m(vehicle, home_z_m) - target_m) <= TAKEOFF_TOLERANCE_M,
        args.timeout, f"not within {TAKEOFF_TOLERANCE_M:g} m of {target_m:g} m")
    print(f"takeoff: at {_altitude_m(vehicle, home_z_m):.2f} m, "
          f"t = {vehicle.vehicle_time_ms / 1000:.3f} s", flush=True)
    return 0


def cmd_land(args, vehicle: Vehicle) -> int:
    _connect(args, vehicle)
    ack = vehicle.land(timeout_s=args.timeout)
    if not _report("land", ack, vehicle) or not args.wait:
        return 0 if ack.accepted else 1
    print("land: descending", flush=True)
    vehicle.wait_until(
        lambda: not vehicle.armed or vehicle.landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND,
        args.timeout, "not landed")
    what = "disarmed" if not vehicle.armed else "on the ground"
    print(f"land: {what}, t = {(vehicle.vehicle_time_ms or 0) / 1000:.3f} s", flush=True)
    return 0


# --- parameters ----------------------------------------------------------------------------------

def cmd_param_list(args, vehicle: Vehicle) -> int:
    _connect(args, vehicle)
    params = vehicle.param_list(timeout_s=args.timeout)
    if args.json:
        print(json.dumps({p.name: p.value for p in params}, indent=2), flush=True)
        return 0
    width = max((len(p.name) for p in params), default=0)
    for p in params:
        print(f"{p.name:<{width}}  {p.text:>12}  {p.type_name}")
    print(f"{len(params)} parameters", flush=True)
    return 0


def cmd_param_get(args, vehicle: Vehicle) -> int:
    check_param_name(args.name)
    _connect(args, vehicle)
    p = vehicle.param_get(args.name, timeout_s=args.timeout)
    print(f"{p.name} = {p.text}", flush=True)
    return 0


def _parse_value(text: str) -> int | float:
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"parameter value {text!r} is not a number") from None


def cmd_param_set(args, vehicle: Vehicle) -> int:
    check_param_name(args.name)
    value = _parse_value(args.value)
    _connect(args, vehicle)
    current = vehicle.param_get(args.name, timeout_s=args.timeout)
    echo, applied = vehicle.param_set(args.name, value, current.param_type,
                                      timeout_s=args.timeout)
    if not applied:
        vehicle.linger(REASON_LINGER_S)
        print(f"refused: {echo.name} stays {echo.text}", flush=True)
        return 1
    print(f"{echo.name} = {echo.text}", flush=True)
    return 0


# --- lissajous -----------------------------------------------------------------------------------

class TargetStream:
    """The Lissajous as SET_POSITION_TARGET_LOCAL_NED, each target stamped with the vehicle
    time it is valid for and sent ``lead_ms`` before it is due. Before ``t0_s`` (None: not yet
    known) it holds the trajectory's first position, at rest."""

    def __init__(self, vehicle: Vehicle, trajectory, period_ms: int, lead_ms: int,
                 first_ms: int, t0_s: float | None) -> None:
        self.vehicle = vehicle
        self.trajectory = trajectory
        self.period_ms = period_ms
        self.lead_ms = lead_ms
        self.next_ms = first_ms
        self.t0_s = t0_s
        self.end_ms: int | None = None
        self.sent = 0
        self._last: bytes | None = None  # the last target sent, encoded
        start = trajectory.setpoint(0.0)
        self.hold = PositionSetpoint(position_m=start.position_m, velocity_m_s=(0.0, 0.0, 0.0),
                                     acceleration_m_s2=(0.0, 0.0, 0.0), yaw_rad=start.yaw_rad)

    def start_at(self, t0_s: float, duration_s: float) -> None:
        self.t0_s = t0_s
        self.end_ms = round((t0_s + duration_s) * 1000.0)

    @property
    def done(self) -> bool:
        """Every target up to the end has been sent."""
        return self.end_ms is not None and self.next_ms > self.end_ms

    def __call__(self) -> None:
        v = self.vehicle
        if v.vehicle_time_ms is None:
            return
        limit_ms = v.vehicle_time_ms + self.lead_ms
        if self.end_ms is not None:
            limit_ms = min(limit_ms, self.end_ms)
        while self.next_ms <= limit_ms:
            if self.t0_s is None or self.next_ms < round(self.t0_s * 1000.0):
                sp = self.hold
            else:
                sp = self.trajectory.setpoint(self.next_ms / 1000.0 - self.t0_s)
            self._last = v.codec.encode_set_position_target_local_ned(
                self.next_ms, v.system_id, mavlink2.MAV_COMP_ID_AUTOPILOT1, sp)
            v.send(self._last)
            self.sent += 1
            self.next_ms += self.period_ms

    def repeat_last(self) -> None:
        """Send the last target again (same stamp, same target: the vehicle takes it as the
        one it has). Just before the switch to OFFBOARD, as MAVSDK's Offboard.start sends one:
        a loaded host may pause this script past the stream's window between two targets."""
        if self._last is not None:
            self.vehicle.send(self._last)


def _take_over(args, vehicle: Vehicle, stream: TargetStream) -> bool:
    """After OFFBOARD_PRESTREAM_S of vehicle time of stream: OFFBOARD, then arm if disarmed."""
    started_ms = vehicle.vehicle_time_ms
    vehicle.wait_until(lambda: vehicle.vehicle_time_ms - started_ms >=
                       OFFBOARD_PRESTREAM_S * 1000.0, args.timeout,
                       f"vehicle clock did not advance {OFFBOARD_PRESTREAM_S:g} s")
    stream.repeat_last()
    if not _report("lissajous: mode OFFBOARD",
                   vehicle.set_mode(FlightMode.OFFBOARD, timeout_s=args.timeout), vehicle):
        return False
    if not vehicle.armed:
        if not _report("lissajous: arm", vehicle.arm(timeout_s=args.timeout), vehicle):
            return False
    return True


def cmd_lissajous(args, vehicle: Vehicle) -> int:
    z_rate = abs(args.z_rate) * (1.0 if args.z_direction == "down" else -1.0)
    origin = tuple(float(x) for x in args.origin.split(","))
    if len(origin) != 3:
        raise ValueError("--origin takes three numbers: north,east,down in metres")
    trajectory = Lissajous(z_rate_m_s=z_rate, origin_m=origin, yaw_rad=math.radians(args.yaw))
    if args.takeover and args.ramp > 0.0:
        trajectory = SmoothStart(trajectory, args.ramp)  # join from a hover without a step
    if not args.rate > 0:
        raise ValueError("--rate must be > 0")
    clock_hz = DEFAULT_CLOCK_HZ if args.telemetry_rate is None else args.telemetry_rate
    if not (math.isfinite(clock_hz) and clock_hz > 0.0):
        raise ValueError("--telemetry-rate must be a positive number of Hz")
    period_ms = round(1000.0 / args.rate)
    # after each clock message the targets up to clock + lead are sent: as many wait queued
    # on the vehicle at a slower clock as at the default one if the lead grows by the longer
    # period (10 Hz: 200 -> 280 ms at the defaults)
    lead_ms = round(args.lead * period_ms) + max(0, round(1000.0 / clock_hz)
                                                 - round(1000.0 / DEFAULT_CLOCK_HZ))
    if lead_ms / period_ms >= QUEUE_MAX:  # the ones ahead and the one due now
        raise ValueError(f"targets sent {lead_ms} ms ahead at {args.rate:g} Hz are more than "
                         f"the {QUEUE_MAX} the vehicle queues: lower --lead, --rate, or raise "
                         "--telemetry-rate")
    vehicle.wait_vehicle(args.timeout)
    if args.telemetry_rate is not None:
        for msg_id in CLOCK_STREAMS:
            name = mavlink2.mavlink_map[msg_id].msgname
            _report(f"lissajous: {name} at {clock_hz:g} Hz",
                    vehicle.set_message_interval(msg_id, clock_hz, timeout_s=args.timeout),
                    vehicle)
    if args.takeover:
        now_ms = vehicle.vehicle_time_ms
        stream = TargetStream(vehicle, trajectory, period_ms, lead_ms,
                              math.ceil(now_ms / period_ms) * period_ms, args.t0)
        vehicle.tick_hooks.append(stream)
        if not _take_over(args, vehicle, stream):
            return 1
        t0_s = stream.next_ms / 1000.0 if args.t0 is None else args.t0
    else:
        t0_s = vehicle.vehicle_time_ms / 1000.0 if args.t0 is None else args.t0
        first_ms = math.ceil(t0_s * 1000.0 / period_ms) * period_ms
        stream = TargetStream(vehicle, trajectory, period_ms, lead_ms, first_ms, t0_s)
        vehicle.tick_hooks.append(stream)
    stream.start_at(t0_s, args.duration)
    # from here on it reads its clock and LOCAL_POSITION_NED (both tracked): the other
    # telemetry of each datagram is checked, not built (issue 17), and so is the echo of its
    # own targets (POSITION_TARGET_LOCAL_NED: Vehicle.position_target is not read meanwhile)
    vehicle.wanted = TRACKED_MESSAGES - {mavlink2.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED}
    print(f"gcs: flying the Lissajous on system {vehicle.system_id} from t = {t0_s:.3f} s for "
          f"{args.duration:g} s, {args.rate:g} Hz targets", flush=True)
    # (t_s, north, east, down) of each LOCAL_POSITION_NED after 3 s, 32 bytes each: the
    # tracking error is computed from them once flown
    positions = array.array("d")
    stood_still = False
    progress = Progress("gcs", args.duration, "s", lines=args.progress)
    while True:
        now = time.monotonic()
        if now - vehicle.last_heard > LINK_TIMEOUT_S:
            print(f"gcs: error: vehicle silent for {LINK_TIMEOUT_S:g} s", file=sys.stderr)
            return 1
        stream()
        progress.update_to(vehicle.vehicle_time_ms / 1000.0 - t0_s)
        if vehicle.vehicle_time_ms >= stream.end_ms:
            break
        slice_s = 0.5
        if stream.done:  # only the end is left to see; a clock standing still will not show it
            still_s = now - vehicle.clock_heard_at
            if still_s >= END_CLOCK_WAIT_S:
                stood_still = True
                break
            slice_s = min(slice_s, END_CLOCK_WAIT_S - still_s)
        for msg in vehicle.pump(slice_s):
            if msg.get_msgId() != mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
                continue
            t_s = msg.time_boot_ms / 1000.0 - t0_s
            if 3.0 <= t_s <= args.duration:
                positions.extend((t_s, *Codec.decode_local_position_ned(msg)[1]))
    progress.close()
    worst_after_3s_m = 0.0
    for i in range(0, len(positions), 4):
        t_s, position = positions[i], positions[i + 1:i + 4]
        target = trajectory.setpoint(t_s).position_m
        worst_after_3s_m = max(worst_after_3s_m, math.dist(position, target))
    if stood_still:
        print(f"gcs: every target sent; the vehicle's clock stood still at t = "
              f"{vehicle.vehicle_time_ms / 1000.0:.3f} s for {END_CLOCK_WAIT_S:g} s, short of "
              f"the end at {stream.end_ms / 1000.0:.3f} s (its telemetry there lost, or the "
              "simulation stopped): done", flush=True)
    print(f"gcs: sent {stream.sent} targets; vehicle at t = {vehicle.vehicle_time_ms / 1000.0:.3f}"
          f" s; largest tracking error after the first 3 s (from telemetry): "
          f"{worst_after_3s_m * 1000.0:.3f} mm", flush=True)
    return 0


__all__ = ["cmd_watch", "cmd_arm", "cmd_disarm", "cmd_mode", "cmd_takeoff", "cmd_land",
           "cmd_param_list", "cmd_param_get", "cmd_param_set", "cmd_lissajous", "status_line"]
