"""``autopilot``: the flight controller as a process, on the plant's clock.

Two UDP links, each through the codec:

- the simulator link: HEARTBEAT to the plant (default 127.0.0.1:4560 + instance) until it
  answers; then for every state it sends (ODOMETRY stamped ``time_usec``), one cascade step at
  attitude tick ``time_usec × attitude_hz / 1e6`` and one HIL_ACTUATOR_CONTROLS with the same
  stamp. A repeated stamp (the plant resending after a loss) is answered from a cache, so a
  lost datagram never steps the controller twice. The controller has no clock of its own.
- the ground-station link: bound to ``--gcs-bind``:``--gcs-port`` (default 127.0.0.1:18570 +
  instance), sending to ``--gcs-remote`` (default 127.0.0.1:14550 + instance, where QGroundControl
  and MAVProxy listen) and answering every address that talks to it. It receives
  SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED; type_mask honoured; position, velocity and
  acceleration act as feed-forward, see ``autopilot.targets``) and sends HEARTBEAT (1 Hz, wall
  clock), and LOCAL_POSITION_NED, ATTITUDE_QUATERNION and POSITION_TARGET_LOCAL_NED at
  ``--telemetry-hz`` of simulation time, stamped with simulation time.

The setpoint: the ground station's targets; before the first one, hold the first position
received; with ``--onboard-trajectory``, the scenario's trajectory as a function of simulation
time (a source inside the lockstep: runs repeat bit for bit). ``--hold-for-target`` puts the
ground station into the lockstep: the actuator message for time t is withheld until a target
stamped t or later has arrived (for at most ``HOLD_MAX_S`` of wall time, then the setpoint is
extrapolated as usual), so the clock starts with the stream and never outruns it — ``sitl demo``
uses it, and its runs repeat bit for bit however loaded the machine is.

MAVLink system id: instance + 1 (PX4's convention), component 1 (autopilot).
"""

from __future__ import annotations

import argparse
import signal
import sys
import time

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from autopilot import quaternion as quat
from autopilot.codec import Codec
from autopilot.control.cascade import Cascade
from autopilot.targets import TargetTracker
from autopilot.udp import UdpEndpoint, parse_address, wait_readable
from sitl_plant.scenario import load_scenario

SIM_PORT_BASE = 4560
GCS_LOCAL_PORT_BASE = 18570
GCS_REMOTE_PORT_BASE = 14550
COMPONENT_ID = mavlink2.MAV_COMP_ID_AUTOPILOT1
HEARTBEAT_PERIOD_S = 1.0
SIM_HELLO_PERIOD_S = 0.2
PLANT_LINK_TIMEOUT_S = 1.0
HOLD_MAX_S = 2.0
PX4_CUSTOM_MAIN_MODE_OFFBOARD = 6
MSG_ODOMETRY = mavlink2.MAVLINK_MSG_ID_ODOMETRY
MSG_HEARTBEAT = mavlink2.MAVLINK_MSG_ID_HEARTBEAT
MSG_SET_POSITION_TARGET_LOCAL_NED = mavlink2.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED


class AutopilotProcess:
    def __init__(self, scenario, instance: int, sim_address, gcs_bind, gcs_remote,
                 telemetry_hz: int, onboard_trajectory: bool, hold_for_target: bool) -> None:
        self.scenario = scenario
        self.system_id = instance + 1
        self.codec = Codec(self.system_id, COMPONENT_ID)
        self.cascade = Cascade(scenario.controller)
        self.attitude_hz = scenario.controller.attitude_hz
        self.thrust_scale_N = scenario.vehicle.thrust_max_N
        if telemetry_hz <= 0 or self.attitude_hz % telemetry_hz:
            raise ValueError(f"--telemetry-hz {telemetry_hz} must divide attitude_hz "
                             f"{self.attitude_hz}")
        self.telemetry_divider = self.attitude_hz // telemetry_hz
        self.sim = UdpEndpoint("127.0.0.1" if sim_address[0] in ("127.0.0.1", "localhost")
                               else "0.0.0.0", 0)
        self.sim_address = sim_address
        self.gcs = UdpEndpoint(*gcs_bind)
        self.gcs_peers: list = [gcs_remote] if gcs_remote is not None else []
        self.trajectory = scenario.trajectory() if onboard_trajectory else None
        self.hold_for_target = hold_for_target and not onboard_trajectory
        self.targets = TargetTracker()
        self.pending = None
        self.pending_since = 0.0
        self.last_stamp_usec = -1
        self.last_reply = b""
        self.last_state_wall = None
        self.plant_link_lost = False
        self.started = False
        self.now_s = 0.0
        self.state = None
        self.setpoint = None
        self.stop_requested = False
        self.rejected = 0
        self.samples: list[tuple] = []

    # --- simulator link -------------------------------------------------------------------
    def on_state(self, msg) -> None:
        stamp, state = Codec.decode_odometry(msg)
        if stamp == self.last_stamp_usec:
            self.sim.send(self.last_reply, self.sim_address)
            return
        if stamp < self.last_stamp_usec:
            return
        self.now_s = stamp / 1e6
        self.state = state
        if not self.started:
            self.started = True
            self.cascade.reset(state)
            yaw = quat.to_euler_zyx(state.attitude)[2]
            self.targets.hold(state.position_m, yaw, self.now_s)
        if self.hold_for_target and not self.targets.covers(self.now_s):
            if self.pending is None or self.pending[0] != stamp:
                self.pending_since = time.monotonic()
                self.send_telemetry(stamp, state, self.targets.setpoint(self.now_s))
            self.pending = (stamp, state)
            return
        self.pending = None
        self.step(stamp, state)

    def release_pending(self, force: bool = False) -> None:
        """Step the held state once the stream covers its time (or when ``force``)."""
        if self.pending is None:
            return
        stamp, state = self.pending
        if force or self.targets.covers(stamp / 1e6):
            self.pending = None
            self.step(stamp, state)

    def step(self, stamp: int, state) -> None:
        tick, rem = divmod(stamp * self.attitude_hz, 1_000_000)
        if rem:
            raise ValueError(f"state stamp {stamp} us is not on the attitude grid of "
                             f"{self.attitude_hz} Hz: plant and controller scenarios disagree")
        time_s = tick / self.attitude_hz
        if self.trajectory is not None:
            setpoint = self.trajectory.setpoint(time_s)
        else:
            setpoint = self.targets.setpoint(time_s)
        self.setpoint = setpoint
        out = self.cascade.step(tick, state, setpoint)
        scale = 1.0 / self.thrust_scale_N
        r = out.rotor_thrust_N
        reply = self.codec.encode_actuators(stamp, (r[0] * scale, r[1] * scale, r[2] * scale,
                                                    r[3] * scale), True, lockstep=True)
        self.sim.send(reply, self.sim_address)
        self.last_stamp_usec = stamp
        self.last_reply = reply
        err = out.attitude.error
        self.samples.append((stamp, *err, out.thrust_N, *out.torque_Nm, *setpoint.position_m))
        if tick % self.telemetry_divider == 0:
            self.send_telemetry(stamp, state, setpoint)

    # --- ground-station link --------------------------------------------------------------
    def send_telemetry(self, stamp_usec: int, state, setpoint) -> None:
        if not self.gcs_peers:
            return
        ms = stamp_usec // 1000
        c = self.codec
        data = (c.encode_local_position_ned(ms, state.position_m, state.velocity_m_s)
                + c.encode_attitude_quaternion(ms, state.attitude, state.body_rate_rad_s)
                + c.encode_position_target_local_ned(ms, setpoint))
        for peer in self.gcs_peers:
            self.gcs.send(data, peer)

    def send_heartbeat(self) -> None:
        hb = self.codec.encode_heartbeat(
            type=mavlink2.MAV_TYPE_QUADROTOR, autopilot=mavlink2.MAV_AUTOPILOT_PX4,
            base_mode=(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                       | mavlink2.MAV_MODE_FLAG_SAFETY_ARMED),
            custom_mode=PX4_CUSTOM_MAIN_MODE_OFFBOARD << 16,
            system_status=mavlink2.MAV_STATE_ACTIVE)
        for peer in self.gcs_peers:
            self.gcs.send(hb, peer)

    def on_gcs(self, msg, addr) -> None:
        if addr not in self.gcs_peers:
            self.gcs_peers.append(addr)
            self.send_heartbeat()
            if self.state is not None:
                self.send_telemetry(int(self.now_s * 1e6), self.state,
                                    self.setpoint or self.targets.setpoint(self.now_s))
        msg_id = msg.get_msgId()
        if msg_id == MSG_SET_POSITION_TARGET_LOCAL_NED:
            if msg.target_system not in (0, self.system_id):
                return
            stamp_ms, setpoint, _mask, frame = Codec.decode_position_target(msg)
            if frame != mavlink2.MAV_FRAME_LOCAL_NED:
                self.rejected += 1
                return
            self.targets.accept(setpoint, stamp_ms, self.now_s)
            self.release_pending()

    # --- main loop --------------------------------------------------------------------------
    def run(self) -> int:
        print(f"autopilot: system {self.system_id}; simulator link udp "
              f"{self.sim.address[0]}:{self.sim.address[1]} -> "
              f"{self.sim_address[0]}:{self.sim_address[1]}; ground-station link udp "
              f"{self.gcs.address[0]}:{self.gcs.address[1]}"
              + (f" (sending to {self.gcs_peers[0][0]}:{self.gcs_peers[0][1]})"
                 if self.gcs_peers else ""), flush=True)
        next_heartbeat = 0.0
        next_hello = 0.0
        endpoints = [self.sim, self.gcs]
        while not self.stop_requested:
            now = time.monotonic()
            if now >= next_heartbeat:
                self.send_heartbeat()
                next_heartbeat = now + HEARTBEAT_PERIOD_S
            if not self.started and now >= next_hello:
                self.sim.send(self.codec.encode_heartbeat(), self.sim_address)
                next_hello = now + SIM_HELLO_PERIOD_S
            self.check_plant_link(now)
            if self.pending is not None and self.targets.received and \
                    now - self.pending_since > HOLD_MAX_S:
                self.release_pending(force=True)  # the stream stopped: fly on without it
            ready = wait_readable(endpoints, min(next_heartbeat - now, 0.2))
            if self.sim in ready:
                self.drain_sim()
            if self.gcs in ready:
                self.drain_gcs()
        return 0

    def drain_sim(self) -> None:
        got = self.sim.recv()
        while got is not None:
            self.last_state_wall = time.monotonic()
            for msg in self.codec.parse(got[0]):
                if msg.get_msgId() == MSG_ODOMETRY:
                    self.on_state(msg)
            got = self.sim.recv()

    def drain_gcs(self) -> None:
        got = self.gcs.recv()
        while got is not None:
            data, addr = got
            for msg in self.codec.parse(data):
                self.on_gcs(msg, addr)
            got = self.gcs.recv()

    def check_plant_link(self, now: float) -> None:
        if self.last_state_wall is None:
            return
        silent = now - self.last_state_wall > PLANT_LINK_TIMEOUT_S
        if silent and not self.plant_link_lost:
            self.plant_link_lost = True
            print(f"autopilot: plant link lost: no state for {PLANT_LINK_TIMEOUT_S:g} s "
                  f"(last t = {self.now_s:.3f} s)", file=sys.stderr, flush=True)
        elif not silent and self.plant_link_lost:
            self.plant_link_lost = False
            print(f"autopilot: plant link back at t = {self.now_s:.3f} s", file=sys.stderr,
                  flush=True)

    def write_samples(self, path: str) -> None:
        rows = np.asarray(self.samples, dtype=float).reshape(-1, 12)
        np.savez(path, time_usec=rows[:, 0].astype(np.int64), eta_e=rows[:, 1:4],
                 q_e=rows[:, 4], thrust_N=rows[:, 5], torque_Nm=rows[:, 6:9],
                 setpoint_m=rows[:, 9:12])


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="autopilot", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="seed",
                   help="scenario whose controller section (gains, rates) to fly")
    p.add_argument("--instance", type=int, default=0,
                   help="shifts every port by this number; system id = instance + 1")
    p.add_argument("--sim", metavar="HOST:PORT", default=None,
                   help=f"the plant (default 127.0.0.1:{SIM_PORT_BASE} + instance)")
    p.add_argument("--gcs-bind", default="127.0.0.1", help="ground-station link bind address")
    p.add_argument("--gcs-port", type=int, default=None,
                   help=f"ground-station link local port (default {GCS_LOCAL_PORT_BASE} + "
                        "instance; 0 picks a free one)")
    p.add_argument("--gcs-remote", default=None, metavar="HOST:PORT|none",
                   help=f"where to send telemetry unasked (default 127.0.0.1:"
                        f"{GCS_REMOTE_PORT_BASE} + instance)")
    p.add_argument("--telemetry-hz", type=int, default=50,
                   help="telemetry rate in simulation time (must divide the attitude rate)")
    p.add_argument("--onboard-trajectory", action="store_true",
                   help="fly the scenario's trajectory onboard instead of ground-station targets")
    p.add_argument("--hold-for-target", action="store_true",
                   help="hold the lockstep clock at its first step until a target arrives")
    p.add_argument("--samples", metavar="PATH.npz", help="write per-step controller samples")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        scenario = load_scenario(args.scenario)
        sim = parse_address(args.sim) if args.sim else ("127.0.0.1", SIM_PORT_BASE + args.instance)
        gcs_port = GCS_LOCAL_PORT_BASE + args.instance if args.gcs_port is None else args.gcs_port
        if args.gcs_remote is None:
            remote = ("127.0.0.1", GCS_REMOTE_PORT_BASE + args.instance)
        elif args.gcs_remote == "none":
            remote = None
        else:
            remote = parse_address(args.gcs_remote)
        proc = AutopilotProcess(scenario, args.instance, sim, (args.gcs_bind, gcs_port), remote,
                                args.telemetry_hz, args.onboard_trajectory, args.hold_for_target)
    except (ValueError, FileNotFoundError, OSError) as exc:
        print(f"autopilot: error: {exc}", file=sys.stderr)
        return 2

    def stop(_signum, _frame):
        proc.stop_requested = True
    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    status = proc.run()
    if args.samples:
        proc.write_samples(args.samples)
    print(f"autopilot: stopped at t = {proc.now_s:.3f} s", flush=True)
    return status


if __name__ == "__main__":
    sys.exit(main())
