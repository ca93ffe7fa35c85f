"""``autopilot``: the flight controller as a process, on the plant's clock, presented to ground
stations as PX4 SITL is.

Links (UDP, MAVLink 2, each through the codec):

- the simulator link: HEARTBEAT to the plant (default 127.0.0.1:4560 + instance) until it
  answers; then for every state it sends (ODOMETRY stamped ``time_usec``), one controller step
  at attitude tick ``time_usec × attitude_hz / 1e6`` and one HIL_ACTUATOR_CONTROLS with the same
  stamp (zeros while disarmed). A repeated stamp (the plant resending after a loss) is answered
  from a cache, so a lost datagram never steps the controller twice. The controller has no
  clock of its own.
- or, with ``--simulator tcp:HOST:PORT``, PX4's simulator API (``autopilot.px4_simulator``):
  the autopilot connects to the simulator over TCP as PX4's simulator_mavlink does, takes
  its clock from HIL_SENSOR.time_usec, runs the cascade at attitude_hz on that clock, feeds
  the estimator HIL_SENSOR (IMU integrated per attitude tick, mag and baro by their
  fields_updated bits), HIL_GPS and, when the description file says so
  (``[simulator] external_position``), HIL_STATE_QUATERNION's pose as an external position
  source, and answers every HIL_SENSOR with one HIL_ACTUATOR_CONTROLS (lockstep flag, armed
  bit, the rotor commands through the thrust model THR_MDL_FAC).
- the ground-station links (``autopilot.gcs_server``): ``gcs`` bound to ``--gcs-bind``:
  ``--gcs-port`` (default 127.0.0.1:18570 + instance) sending to ``--gcs-remote`` (default
  127.0.0.1:14550 + instance: QGroundControl, MAVProxy), and ``api`` bound to ``--api-port``
  (14580 + instance) sending to ``--api-remote`` (14540 + instance: MAVSDK). Both answer every
  address that talks to them. Modes, arming and failsafes: ``autopilot.commander``;
  parameters: ``autopilot.params``, saved in ``--data-dir``; every flight's telemetry log
  (.tlog) goes to ``--data-dir``/logs unless ``--log`` says otherwise. With
  ``--signing-passphrase-file`` both links are MAVLink 2 signed (``autopilot.signing``): all
  they send is signed, and only correctly signed, fresh messages are acted on.

The setpoint comes from the commander's mode. In OFFBOARD it is the ground station's targets
(before the first one, hold the position at start); with ``--onboard-trajectory``, the scenario's
trajectory as a function of simulation time (a source inside the lockstep: runs repeat bit for
bit). ``--hold-for-target`` puts the ground station into the lockstep: in OFFBOARD, the actuator
message for time t is withheld until a target stamped t or later has arrived (for at most
``HOLD_MAX_S`` of wall time, then the setpoint is extrapolated as usual and no step is held again
until a new target arrives: a stream that ended does not slow the rest of the flight), so the clock
starts with the stream and never outruns it — ``sitl demo`` uses it, and its runs repeat bit for
bit however loaded the machine is.

The main loop waits on every link at once (an epoll over the simulator link and the two
ground-station links) except while a lockstep pair steps at full speed (a state stepped, the
turn before begun within ``STEPPING_GAP_S``): then one system call a turn, a blocking read of
the simulator link (at most ``SIM_WAIT_S``), the ground-station links looked at every
``LINK_POLL_TURNS`` turns (well under a millisecond of wall time). Paced, holding for a target,
idle or with the plant link lost, it is the wait on every link again.

``--busy-wait``: the main loop polls its links instead of sleeping on them, for up to
``autopilot.udp.BUSY_SPIN_S`` at a time (``Readiness``'s busy wait): a CPU kept busy while the
pair flies, each state seen within microseconds of its arrival. For a lockstep pair at full
speed with a CPU for each process (``sitl demo --busy-wait``); the same flight, bit for bit.

MAVLink system id: instance + 1 (PX4's convention), component 1 (autopilot).
"""

from __future__ import annotations

import argparse
import array
import datetime
import os
import signal
import socket
import sys
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from autopilot import timing
from autopilot import px4_simulator
from autopilot.codec import (PX4_SITL_HOME, Codec, SimulatorOrigin, MavlinkStream,
                             decode_px4_hil_gps, decode_px4_hil_sensor, decode_px4_state,
                             external_pose, simulator_origin_of)
from autopilot.commander import Commander
from autopilot.control.cascade import Cascade
from autopilot.control.types import VehicleState
from autopilot.estimation.onboard import (error_record, errors_from_records, estimator_config,
                                          make_estimator)
from autopilot.estimation.samples import SensorFrame
from autopilot.gcs_server import GroundStationServer, Link
from autopilot.params import Parameters, build_table
from autopilot.px4_modes import FlightMode, parse_mode_name
from autopilot.signing import SigningGate, key_from_file
from autopilot.tlog import TlogWriter
from autopilot.udp import (API_LOCAL_PORT_BASE, API_REMOTE_PORT_BASE, GCS_LOCAL_PORT_BASE,
                           GCS_REMOTE_PORT_BASE, SIM_PORT_BASE, Readiness, UdpEndpoint,
                           parse_address, wait_readable)
from autopilot.airframe import load_airframe

COMPONENT_ID = mavlink2.MAV_COMP_ID_AUTOPILOT1
HEARTBEAT_PERIOD_S = 1.0
SIM_HELLO_PERIOD_S = 0.2
PLANT_LINK_TIMEOUT_S = 1.0
HOLD_MAX_S = 2.0
GCS_DATAGRAMS_PER_WAKE = 64
STEPPING_GAP_S = 0.0005
"""A turn of the main loop that began within this much wall time of the one before, after a
state was stepped, is a lockstep pair at full speed: the next turn reads the simulator link
with one blocking call (``SIM_WAIT_S`` at most) instead of waiting on every link."""
SIM_WAIT_S = 0.01
"""How long such a blocking read of the simulator link waits before the loop goes back to
waiting on every link (in the kernel's jiffies: a jiffy more or less; nothing is timed by it)."""
LINK_POLL_TURNS = 8
"""While the pair steps so, the ground-station links are read (without waiting) every this many
turns: 16 ms of simulated time, well under a millisecond of wall time at full speed."""
MSG_ODOMETRY = mavlink2.MAVLINK_MSG_ID_ODOMETRY
MSG_HIL_SENSOR = mavlink2.MAVLINK_MSG_ID_HIL_SENSOR
MSG_HIL_GPS = mavlink2.MAVLINK_MSG_ID_HIL_GPS
MSG_HIL_STATE_QUATERNION = mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION
EXTERNAL_POSITION_TEXT = "using HIL_STATE_QUATERNION as external position"
PREVIEW = (mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
           mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
           mavlink2.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED)


def default_data_dir(instance: int) -> Path:
    """Where parameters and logs live: $XDG_STATE_HOME (or ~/.local/state)/smc-quad-sitl/
    instance_I, one directory per instance as PX4 SITL keeps one rootfs per instance."""
    base = os.environ.get("XDG_STATE_HOME") or os.path.join(os.path.expanduser("~"), ".local",
                                                            "state")
    return Path(base) / "smc-quad-sitl" / f"instance_{instance}"


def _kernel_refuses(config) -> bool:
    """The compiled cascade has no kernel for ``config`` (a CTRL_KIND other than the SMC)."""
    from autopilot.control import cascade_kernels
    return cascade_kernels.supports(config) is not None


class AutopilotProcess:
    def __init__(self, airframe, instance: int, sim_address, gcs_bind, gcs_remote, api_bind,
                 api_remote, telemetry_hz: int, onboard_trajectory: bool, hold_for_target: bool,
                 data_dir: Path, log_path: Path | None, timing_enabled: bool = False,
                 keep_samples: bool = False, signing_key: bytes | None = None,
                 simulator: tuple[str, int] | None = None,
                 simulator_timeout_s: float | None = None, fast: bool = False,
                 busy_wait: bool = False) -> None:
        self.airframe = airframe
        self.busy_wait = busy_wait
        self.system_id = instance + 1
        self.codec = Codec(self.system_id, COMPONENT_ID)
        # the ground-station links' codec: the same one unsigned; signed, one of their own (the
        # simulator link is never signed)
        self.gcs_codec = (self.codec if signing_key is None else
                          Codec(self.system_id, COMPONENT_ID, signing_key=signing_key))
        self.signing = signing_key is not None
        self.base_config = airframe.controller
        self.attitude_hz = airframe.controller.attitude_hz
        self.thrust_scale_N = airframe.link_thrust_scale_N
        if telemetry_hz <= 0 or self.attitude_hz % telemetry_hz:
            raise ValueError(f"--telemetry-hz {telemetry_hz} must divide attitude_hz "
                             f"{self.attitude_hz}")
        self.params = Parameters(param_table(airframe, self.system_id), data_dir / "params.json")
        self.param_warnings = self.params.load()
        self.applied_params = self.params.version
        config = self.params.controller_config(self.base_config)
        self.fast = fast
        if fast:  # the compiled cascade (numba): the same commands bit for bit
            from autopilot import jit  # numba is loaded only here, never on the reference
            jit.require()
            jit.announce_compiles("autopilot")
            from autopilot.control import cascade_kernels
            reason = cascade_kernels.supports(config)
            if reason is not None:
                raise ValueError(f"--fast: {reason}")
            self.cascade = cascade_kernels.FastCascade(config)
            from autopilot.codec_kernels import SensorDecodeKernel, StateDecodeKernel
            self.decode_state = StateDecodeKernel().decode  # the same answers, compiled
            self.decode_sim = SensorDecodeKernel().decode
        else:
            self.cascade = Cascade(config)
            self.decode_state = Codec.decode_state_datagram
            self.decode_sim = Codec.decode_sim_datagram
        trajectory = airframe.trajectory() if onboard_trajectory else None
        self.commander = Commander(self.params, self.base_config.mass_kg *
                                   self.base_config.gravity_m_s2,
                                   parse_mode_name(airframe.initial.mode),
                                   airframe.initial.armed, trajectory)
        self.sim = UdpEndpoint("127.0.0.1" if sim_address[0] in ("127.0.0.1", "localhost")
                               else "0.0.0.0", 0)
        self.sim_address = sim_address
        # where the plant's datagrams come from (its one port): states from anywhere else are
        # not the vehicle's and are ignored, counted in foreign_states
        self.sim_peer = (socket.gethostbyname(sim_address[0]), sim_address[1])
        self.foreign_states = 0
        # datagrams from the simulator link read by the main loop in one blocking call (the
        # pair stepping at full speed) and after a wait on every link (run)
        self.sim_reads = self.sim_waits = 0
        self.links = [Link("gcs", UdpEndpoint(*gcs_bind), [gcs_remote] if gcs_remote else []),
                      Link("api", UdpEndpoint(*api_bind), [api_remote] if api_remote else [])]
        if signing_key is not None:
            for link in self.links:
                link.signing = SigningGate(signing_key)
        self.log_path = log_path
        self.log = TlogWriter(log_path) if log_path is not None else None
        self.server = GroundStationServer(
            self.gcs_codec, self.commander, self.params, self.links, self.attitude_hz, telemetry_hz,
            PX4_SITL_HOME, self.log, self.plant_link_ok,
            thrust_total_N=4 * self.thrust_scale_N)
        # the onboard estimator (None: the controller flies on the plant's true state)
        self.estimator = make_estimator(airframe, self.params, fast=fast)
        self.imu_dt_s = 1.0 / self.attitude_hz
        self.position_valid = True
        self.server.estimator = self.estimator
        if self.estimator is not None:
            self.commander.preflight = self.estimator.why_not_ready
        self.server.on_target = self.release_pending
        self.server.on_new_peer = self.preview_pending
        self.server.check_params = self.check_gains
        self.hold_for_target = hold_for_target and not onboard_trajectory
        self.pending = None
        self.pending_since = 0.0
        # targets.received when a hold was given up (HOLD_MAX_S): no hold until it changes
        self.released_at_received: int | None = None
        self.last_stamp_usec = -1
        self.last_reply = b""
        self.last_state_wall = None  # monotonic time of the last state from the plant
        self.bad_states = 0  # ODOMETRY on the simulator link that could not be flown on
        self.last_thrust_N = 0.0
        self.was_flying = False
        self.termination_sent = False  # the HEARTBEAT announcing a flight termination
        self.plant_link_lost = False
        self.started = False
        self.now_s = 0.0
        self.stop_requested = False
        # --samples: per-step controller samples (None when not asked: a long run must not grow)
        self.samples: list[tuple] | None = [] if keep_samples else None
        # with an estimator, each row's error_record (ERROR_RECORD_LENGTH floats): its error
        # against the truth is computed once the flight is over (write_samples), not per step
        self._error_records = array.array("d")
        self._sample = None  # the last step's row, kept until its reply has gone out
        # --timing: wall-clock stamps per step (autopilot.timing); None when off
        self.timing = None
        self._rx_ns = 0
        if timing_enabled:
            self.timing = timing.TimingRecorder(
                ("tick", "state_received_ns", "actuator_sent_ns", "step_done_ns"),
                attitude_hz=self.attitude_hz, position_hz=airframe.controller.position_hz)
            self._t_tick = self.timing.append("tick")
            self._t_received = self.timing.append("state_received_ns")
            self._t_sent = self.timing.append("actuator_sent_ns")
            self._t_done = self.timing.append("step_done_ns")
        self.px4 = None  # PX4's simulator API (--simulator): the TCP link, else None
        if simulator is not None:
            self.px4_setup(simulator, simulator_timeout_s)

    def plant_link_ok(self) -> bool:
        return self.last_state_wall is not None and not self.plant_link_lost

    # --- simulator link -------------------------------------------------------------------
    def on_state(self, stamp: int, state, frame=None) -> None:
        """The plant's state for ``stamp`` (µs of simulation time) and its sensors' ``frame``
        (a SensorFrame, or None): step, answer a resend from the cache, or hold it for the
        target stream (``--hold-for-target``)."""
        self.last_state_wall = time.monotonic()
        if stamp == self.last_stamp_usec:
            self.sim.send(self.last_reply, self.sim_address)
            return
        if stamp < self.last_stamp_usec:
            return
        self.now_s = stamp / 1e6
        self.started = True
        cmd = self.commander
        waiting = (self.hold_for_target and cmd.armed and cmd.mode is FlightMode.OFFBOARD
                   and not cmd.targets.covers(self.now_s)
                   and cmd.targets.received != self.released_at_received)
        if waiting:
            if self.pending is None or self.pending[0] != stamp:
                self.pending_since = time.monotonic()
                if cmd.state is None:  # take the state: hold it until targets
                    cmd.update(self.now_s, self.flown_state(state), 0.0)
            # show the clock to the waiting stream, again at each resend of the held state (a
            # lost preview would otherwise stall the pair for HOLD_MAX_S)
            self.server.on_step(0, stamp, self.flown_state(state),
                                cmd.targets.setpoint(self.now_s), only=PREVIEW)
            # and tell the plant its state arrived and is held: its resends are not losses
            self.sim.send(self.codec.encode_heartbeat(), self.sim_address)
            self.pending = (stamp, state, frame)
            return
        self.pending = None
        self.step(stamp, state, frame)

    def flown_state(self, truth):
        """What the controller flies on: the estimate, or with no estimator the true state."""
        return truth if self.estimator is None else self.estimator.vehicle_state()

    def estimate(self, stamp: int, frame) -> None:
        """Give the estimator this step's sensor samples; report what it says (STATUSTEXT), and
        hand the commander a position that is no longer valid (PX4's failsafe)."""
        est = self.estimator
        est.check_timeouts(stamp)
        if frame is not None:
            est.on_frame(frame)
        for severity, text in est.events():
            print(f"autopilot: t = {self.now_s:.3f} s: {text}", flush=True)
            self.server.statustext(severity, text)
        # the flag itself, not ``status()`` (13 µs a step: the accuracies and the preflight
        # checks of the full status, for the one field that is this attribute)
        valid = est.position_valid
        if self.position_valid and not valid:
            self.commander.position_lost()
        self.position_valid = valid

    def check_gains(self) -> list[str]:
        """Warnings for gains that make a sampled loop chatter (SPEC §4: the boundary layer's
        loop gain times the period must stay below 2). Accepted anyway: tuning may want it."""
        config = self.params.controller_config(self.base_config)
        trial = Cascade(config)
        out = []
        for stage, period_s in ((trial.position, 1.0 / config.position_hz),
                                (trial.attitude, 1.0 / config.attitude_hz)):
            value = stage.loop_gain_times_period(period_s)
            if value >= 2.0:
                kind = "position" if stage is trial.position else "attitude"
                out.append(f"SMC {kind} loop gain x T = {value:.2f} >= 2: it will chatter")
        return out

    def preview_pending(self) -> None:
        """Show a held state's clock to a ground station that has just joined (it waits for
        the vehicle's time before it streams)."""
        if self.pending is not None:
            stamp, state, _frame = self.pending
            self.server.on_step(0, stamp, self.flown_state(state),
                                self.commander.targets.setpoint(stamp / 1e6), only=PREVIEW)

    def release_pending(self, force: bool = False) -> None:
        """Step the held state once the stream covers its time (or when ``force``)."""
        if self.pending is None:
            return
        stamp, state, frame = self.pending
        if force or self.commander.targets.covers(stamp / 1e6):
            self.pending = None
            if force:  # the stream stopped: hold no step for it again until a new target comes
                self.released_at_received = self.commander.targets.received
            self.step(stamp, state, frame)

    def step(self, stamp: int, truth, frame=None) -> None:
        """One controller step at ``stamp`` on the plant's true state ``truth`` (flown as is
        with no estimator) and its sensors' ``frame`` (fed to the estimator, whose estimate
        is then flown)."""
        tick, rem = divmod(stamp * self.attitude_hz, 1_000_000)
        if rem:
            raise ValueError(f"state stamp {stamp} us is not on the attitude grid of "
                             f"{self.attitude_hz} Hz: plant and controller scenarios disagree")
        if self.estimator is not None:
            self.estimate(stamp, frame)
            self.server.truth = truth  # ground truth for HIL_STATE_QUATERNION only
        state = truth if self.estimator is None else self.estimator.vehicle_state()
        controls, out, telemetry_setpoint = self.control(tick, stamp, state, truth)
        cmd = self.commander
        reply = self.codec.encode_actuators(stamp, controls, cmd.armed, lockstep=True)
        if self.timing is not None:  # --timing
            self._t_sent(timing.now_ns())
            self._t_received(self._rx_ns)
            self._t_tick(tick)
        self.sim.send(reply, self.sim_address)
        self.last_stamp_usec = stamp
        self.last_reply = reply
        self.after_step(tick, stamp, state, telemetry_setpoint, out, controls)
        if self.timing is not None:  # --timing: the step's telemetry and news done too
            self._t_done(timing.now_ns())

    def control(self, tick: int, stamp: int, state, truth):
        """The commander and the cascade at attitude tick ``tick`` on the flown ``state``:
        (the four rotor commands as fractions of thrust_max_N, PX4's order; the cascade's
        output or None when idle; the setpoint telemetry shows)."""
        time_s = tick / self.attitude_hz
        if self.params.version != self.applied_params:
            self.applied_params = self.params.version
            config = self.params.controller_config(self.base_config)
            if self.fast and type(self.cascade) is not Cascade and \
                    _kernel_refuses(config):
                # a controller kind the compiled cascade has no kernel for (CTRL_KIND): the
                # reference flies it from here, started afresh on the current state
                self.cascade = Cascade(config)
                self.was_flying = False
                text = (f"--fast: CTRL_KIND {config.kind} flies on the reference cascade (the "
                        "compiled one is the SMC's)")
                print(f"autopilot: t = {time_s:.3f} s: {text}", flush=True)
                self.server.statustext(mavlink2.MAV_SEVERITY_INFO, text)
            else:
                self.cascade.configure(config)
        cmd = self.commander
        setpoint = cmd.update(time_s, state, self.last_thrust_N)
        out = None
        if setpoint is None or cmd.idle(setpoint):
            controls = (0.0, 0.0, 0.0, 0.0)
            self.last_thrust_N = 0.0
            telemetry_setpoint = setpoint or cmd.hold_setpoint()
            setpoint = None  # idle: start the cascade afresh when it flies again
        else:
            if not self.was_flying:
                self.cascade.reset(state)
            cascade = self.cascade
            # the compiled cascade's step_lean: the same values, its tuples built only when
            # telemetry or --samples reads them
            out = getattr(cascade, "step_lean", cascade.step)(tick, state, setpoint)
            scale = 1.0 / self.thrust_scale_N
            r = out.rotor_thrust_N
            controls = (r[0] * scale, r[1] * scale, r[2] * scale, r[3] * scale)
            self.last_thrust_N = out.thrust_N
            # on a real vehicle, the setpoint flown is the reference governor's
            telemetry_setpoint = (setpoint if self.cascade.governor is None
                                  else out.setpoint or setpoint)
            if self.samples is not None:  # its row once the reply has gone out (after_step)
                self._sample = (stamp, out, setpoint, truth, state)
        self.was_flying = setpoint is not None
        return controls, out, telemetry_setpoint

    def after_step(self, tick: int, stamp: int, state, telemetry_setpoint, out,
                   controls) -> None:
        """The step's samples row (``--samples``), telemetry and the commander's news, after
        its reply has gone out: in lockstep, while the plant steps its physics."""
        if self._sample is not None:
            self.record_sample(*self._sample)
            self._sample = None
        cmd = self.commander
        self.server.on_step(tick, stamp, state, telemetry_setpoint, out, rotors=controls,
                            armed=cmd.armed)
        if cmd.events:
            self.announce(self.server.flush_events())
        if cmd.terminated and not self.termination_sent:
            self.termination_sent = True
            self.server.heartbeat(self.plant_link_ok())  # FLIGHT_TERMINATION now, not 1 s later

    def record_sample(self, stamp: int, out, setpoint, truth, state) -> None:
        """The ``--samples`` row of the step at ``stamp``: the cascade's ``out`` on the flown
        ``state`` towards ``setpoint`` (and, with an estimator, the estimate against the
        ``truth``)."""
        row = (stamp, *out.attitude_error, out.thrust_N, *out.torque_Nm, *setpoint.position_m)
        if self.estimator is not None:  # the estimate, and what its error against the truth
            row += (*state.position_m, *state.attitude)  # needs: computed by write_samples
            self._error_records.extend(error_record(self.estimator, truth))
        self.samples.append(row)

    def announce(self, events) -> None:
        for _severity, text in events:
            print(f"autopilot: t = {self.now_s:.3f} s: {text}", flush=True)


    # --- PX4's simulator API (--simulator tcp:HOST:PORT) ------------------------------------
    def px4_setup(self, simulator: tuple[str, int], timeout_s: float | None) -> None:
        if self.hold_for_target:
            raise ValueError("--hold-for-target works on this project's own simulator link only")
        if self.busy_wait:
            raise ValueError("--busy-wait works on this project's own simulator link only")
        config = self.airframe.simulator
        self.px4 = px4_simulator.SimulatorConnection(*simulator)
        self.px4_timeout_s = timeout_s
        self.px4_parser = MavlinkStream(accept_mavlink1=True)
        self.px4_clock = px4_simulator.TickClock(self.attitude_hz)
        self.px4_imu = px4_simulator.ImuIntegrator(1.0 / self.attitude_hz)
        self.px4_origin = (None if config.origin == "first" else
                           SimulatorOrigin(PX4_SITL_HOME.lat_deg, PX4_SITL_HOME.lon_deg,
                                           PX4_SITL_HOME.alt_m, config.earth_radius_m))
        self.px4_external = config.external_position == "hil_state_quaternion"
        self.px4_truth = None            # the latest HIL_STATE_QUATERNION
        self.px4_pending: dict[str, object] = {}  # samples for the next attitude tick
        self.px4_gyro = (0.0, 0.0, 0.0)  # the latest HIL_SENSOR gyro (rad/s FRD)
        self.px4_controls = (0.0, 0.0, 0.0, 0.0)  # the commands answering every HIL_SENSOR
        self.px4_fractions = (0.0, 0.0, 0.0, 0.0)  # their thrust fractions (of thrust_max_N)
        self.px4_sensors = 0             # HIL_SENSOR received
        self.px4_ticks = 0               # attitude ticks run
        self.px4_told_external = False
        if self.px4_external and self.estimator is not None and \
                not self.estimator.config.has_mocap:
            raise ValueError("[simulator] external_position = 'hil_state_quaternion' needs a "
                             "[sensors.mocap] table (the noise it is fused with)")

    def px4_external_sigma_m(self) -> float:
        """The 1σ the external position is fused with: the file's, at least the wire's
        quantisation (degE7, mm)."""
        sigma = self.estimator.config.mocap_position_sigma_m if self.estimator else 0.0
        return max(sigma, self.px4_origin.quantisation_sigma_m())

    def px4_connect(self) -> bool:
        result = self.px4.connect(self.px4_timeout_s, stop=lambda: self.stop_requested)
        if not result.connected:
            if result.reason != "stopped":
                print(f"autopilot: error: simulator: {result.reason}", file=sys.stderr,
                      flush=True)
            return False
        self.px4.send(self.codec.encode_heartbeat())  # rotorpy waits for it before stepping
        return True

    def drain_px4(self) -> bool:
        """Everything waiting on the simulator's stream; False when the simulator closed it."""
        data = self.px4.recv()
        if data is None:
            return False
        if self.timing is not None:
            self._rx_ns = timing.now_ns()
        for msg in self.px4_parser.feed(data):
            msg_id = msg.get_msgId()
            if msg_id == MSG_HIL_SENSOR:
                self.px4_on_sensor(msg)
            elif msg_id == MSG_HIL_STATE_QUATERNION:
                self.px4_on_state(msg)
            elif msg_id == MSG_HIL_GPS:
                self.px4_set_origin(msg)
                self.px4_pending["gps"] = decode_px4_hil_gps(msg, self.px4_origin)
        return True

    def px4_set_origin(self, msg) -> None:
        if self.px4_origin is None:
            self.px4_origin = simulator_origin_of(msg, self.airframe.simulator.earth_radius_m)
            o = self.px4_origin
            print(f"autopilot: simulator origin (local NED 0) at lat {o.lat_deg:.7f} lon "
                  f"{o.lon_deg:.7f} alt {o.alt_m:.3f} m", flush=True)

    def px4_on_state(self, msg) -> None:
        """HIL_STATE_QUATERNION: the ground truth, and the external position source."""
        self.px4_set_origin(msg)
        try:
            stamp, truth = decode_px4_state(msg, self.px4_origin)
        except ValueError:
            self.bad_states += 1
            return
        self.px4_truth = truth
        if self.px4_external and self.estimator is not None:
            self.px4_pending["mocap"] = external_pose(
                stamp, truth, self.px4_external_sigma_m(),
                self.estimator.config.mocap_attitude_sigma_rad)
            if not self.px4_told_external:
                self.px4_told_external = True
                print(f"autopilot: {EXTERNAL_POSITION_TEXT} (quantised to "
                      f"{self.px4_origin.quantum_m()[0] * 100:.2f} cm north; fused with sigma "
                      f"{self.px4_external_sigma_m() * 1000:.1f} mm)", flush=True)
                self.server.statustext(mavlink2.MAV_SEVERITY_INFO, EXTERNAL_POSITION_TEXT)

    def px4_on_sensor(self, msg) -> None:
        """HIL_SENSOR: the clock. Feed the IMU integration; at an attitude tick run the
        estimator and the cascade; answer with exactly one HIL_ACTUATOR_CONTROLS."""
        stamp, imu, mag, baro, _reset = decode_px4_hil_sensor(msg, 1.0 / self.attitude_hz)
        self.last_state_wall = time.monotonic()
        self.started = True
        self.px4_sensors += 1
        if stamp / 1e6 > self.now_s:
            self.now_s = stamp / 1e6
        if imu is not None:
            self.px4_imu.add(stamp, imu.specific_force_m_s2, imu.body_rate_rad_s)
            self.px4_gyro = imu.body_rate_rad_s
        if mag is not None:
            self.px4_pending["mag"] = mag
        if baro is not None:
            self.px4_pending["baro"] = baro
        tick = self.px4_clock.due(stamp)
        stepped = None if tick is None else self.px4_tick(tick, stamp)
        cmd = self.commander
        reply = self.codec.encode_actuators(stamp, self.px4_controls, cmd.armed, lockstep=True)
        self.px4.send(reply)
        if self.timing is not None and tick is not None:
            self._t_sent(timing.now_ns())
            self._t_received(self._rx_ns)
            self._t_tick(tick)
        if stepped is not None:
            self.after_step(*stepped)
        if self.timing is not None and tick is not None:
            self._t_done(timing.now_ns())

    def px4_tick(self, tick: int, stamp: int):
        """One attitude tick at HIL_SENSOR time ``stamp``: the estimator on what came since the
        last tick, then the commander and the cascade; sets px4_controls. Returns the
        ``after_step`` arguments."""
        self.px4_ticks += 1
        pending, self.px4_pending = self.px4_pending, {}
        truth = self.px4_truth
        if self.estimator is not None:
            frame = SensorFrame(self.px4_imu.take(stamp), pending.get("mag"), pending.get("baro"),
                                pending.get("gps"), pending.get("mocap"))
            self.estimate(stamp, frame)
            self.server.truth = truth
            state = self.estimator.vehicle_state()
        elif truth is not None:  # on the simulator's truth, the rates from the gyro (as PX4)
            state = VehicleState(truth.position_m, truth.velocity_m_s, truth.attitude,
                                 self.px4_gyro)
        else:
            state = VehicleState(body_rate_rad_s=self.px4_gyro)
        controls, out, telemetry_setpoint = self.control(tick, stamp, state,
                                                         truth if truth is not None else state)
        factor = float(self.params.get("THR_MDL_FAC"))
        self.px4_fractions = controls
        self.px4_controls = px4_simulator.rotor_commands(controls, factor)
        return tick, stamp, state, telemetry_setpoint, out, controls

    def run_px4(self) -> int:
        """The main loop on PX4's simulator API: connect, then wait on the simulator's stream
        and the ground-station links together."""
        gcs, api = (link.endpoint.address for link in self.links)
        print(f"autopilot: system {self.system_id}; simulator tcp {self.px4.host}:"
              f"{self.px4.port} (PX4 simulator API); offboard-API link udp {api[0]}:{api[1]}; "
              f"ground-station link udp {gcs[0]}:{gcs[1]}", flush=True)
        print(f"autopilot: parameters {self.params.path} ({len(self.params)}); log "
              f"{self.log_path or 'off'}", flush=True)
        for warning in self.param_warnings:
            print(f"autopilot: parameters: {warning}", file=sys.stderr, flush=True)
        status = 0
        try:
            if not self.px4_connect():
                return 0 if self.stop_requested else 1
            next_heartbeat = 0.0
            endpoints = [self.px4] + [link.endpoint for link in self.links]
            while not self.stop_requested:
                now = time.monotonic()
                if now >= next_heartbeat:
                    self.server.heartbeat(self.plant_link_ok())
                    self.px4.send(self.codec.encode_heartbeat())
                    if self.plant_link_lost:
                        self.send_sys_status()
                    next_heartbeat = now + HEARTBEAT_PERIOD_S
                self.check_plant_link(now)
                ready = wait_readable(endpoints, min(next_heartbeat - now, 0.2))
                if self.px4 in ready and not self.drain_px4():
                    print(f"autopilot: the simulator closed the connection at t = "
                          f"{self.now_s:.3f} s", flush=True)
                    break
                for link in self.links:
                    if link.endpoint in ready:
                        self.drain_link(link)
        finally:
            self.px4.close()
            if self.log is not None:
                self.log.close()
            print(f"autopilot: simulator: {self.px4_sensors} HIL_SENSOR answered, "
                  f"{self.px4_ticks} attitude ticks, {self.px4_parser.rx_errors} bad frames",
                  flush=True)
        return status

    # --- main loop --------------------------------------------------------------------------
    def run(self) -> int:
        if self.fast:
            print("autopilot: cascade on the compiled kernel (--fast, "
                  "autopilot.control.cascade_kernels"
                  + (", and the estimator's predict" if self.estimator is not None else "")
                  + ")", flush=True)
        if self.px4 is not None:
            return self.run_px4()
        if self.busy_wait:
            print("autopilot: busy-waiting for the plant's states (--busy-wait: this process "
                  "keeps its CPU busy)", flush=True)
        gcs, api = (link.endpoint.address for link in self.links)
        sends = ", ".join(f"{link.name} -> {link.peers[0][0]}:{link.peers[0][1]}"
                          for link in self.links if link.peers)
        print(f"autopilot: system {self.system_id}; simulator link udp "
              f"{self.sim.address[0]}:{self.sim.address[1]} -> "
              f"{self.sim_address[0]}:{self.sim_address[1]}; offboard-API link udp "
              f"{api[0]}:{api[1]}; ground-station link udp {gcs[0]}:{gcs[1]}"
              + (f" (sending {sends})" if sends else ""), flush=True)
        print("autopilot: MAVLink 2 signing "
              + ("on: ground-station links accept only correctly signed messages" if self.signing
                 else "off: anything that reaches the ground-station ports commands the vehicle"),
              flush=True)
        print(f"autopilot: parameters {self.params.path} ({len(self.params)}); log "
              f"{self.log_path or 'off'}", flush=True)
        for warning in self.param_warnings:
            print(f"autopilot: parameters: {warning}", file=sys.stderr, flush=True)
        next_heartbeat = 0.0
        next_hello = 0.0
        # one wait per turn of the loop (a step, at most): the simulator link first, then the
        # ground-station links in order, each when a datagram waits on it
        readiness = Readiness([self.sim] + [link.endpoint for link in self.links],
                              busy=self.busy_wait)  # --busy-wait: poll, do not sleep
        sim_fd = self.sim.fileno()
        link_fds = [(link, link.endpoint.fileno()) for link in self.links]
        # While the pair steps at full speed (a state stepped, the turn before began within
        # STEPPING_GAP_S), one system call per turn: a blocking read of the simulator link,
        # the ground-station links read every LINK_POLL_TURNS turns. Else (paced, holding,
        # idle, --busy-wait) one wait on every link, as below.
        blocking_read = readiness.epoll is not None and not self.busy_wait
        link_readiness = links_ready = None
        if blocking_read:
            self.sim.set_receive_timeout(SIM_WAIT_S)
            # -> the ground-station links' (fd, events) with a datagram waiting, at once
            link_readiness = Readiness([link.endpoint for link in self.links])
            links_ready = link_readiness.epoll.poll
        fd_links = {fd: link for link, fd in link_fds}
        stepping = False
        last_turn = 0.0
        polled = 0
        try:
            while not self.stop_requested:
                now = time.monotonic()
                if stepping and now - last_turn < STEPPING_GAP_S and self.pending is None \
                        and now < next_heartbeat and not self.plant_link_lost:
                    last_turn = now
                    got = self.sim.recv_waiting()
                    if got is None:  # nothing within SIM_WAIT_S: wait on every link again
                        stepping = False
                        continue
                    self.sim_reads += 1
                    self.drain_sim(got)
                    polled += 1
                    if polled >= LINK_POLL_TURNS:
                        polled = 0
                        for fd, _ in links_ready(0.0):  # (a read that finds none raises)
                            self.drain_link(fd_links[fd])
                    continue
                last_turn = now
                if now >= next_heartbeat:
                    self.server.heartbeat(self.plant_link_ok())
                    if self.started:  # still here (the plant adopts no other while it hears us)
                        self.sim.send(self.codec.encode_heartbeat(), self.sim_address)
                    if self.plant_link_lost:
                        self.send_sys_status()
                    next_heartbeat = now + HEARTBEAT_PERIOD_S
                if not self.started and now >= next_hello:
                    self.sim.send(self.codec.encode_heartbeat(), self.sim_address)
                    next_hello = now + SIM_HELLO_PERIOD_S
                last = self.last_state_wall
                if last is not None and (now - last > PLANT_LINK_TIMEOUT_S) != self.plant_link_lost:
                    self.check_plant_link(now)  # the link lost, or back
                if self.pending is not None and self.commander.targets.received and \
                        now - self.pending_since > HOLD_MAX_S:
                    self.release_pending(force=True)  # the stream stopped: fly on without it
                wait_s = next_heartbeat - now
                ready = readiness.wait(wait_s if wait_s < 0.2 else 0.2)
                stepping = blocking_read and sim_fd in ready
                if stepping:
                    polled = 0
                if sim_fd in ready:
                    self.sim_waits += 1
                    self.drain_sim()
                for link, fd in link_fds:
                    if fd in ready:
                        self.drain_link(link)
        finally:
            readiness.close()
            if link_readiness is not None:
                link_readiness.close()
            if self.log is not None:
                self.log.close()
            if self.foreign_states or self.bad_states:
                print(f"autopilot: simulator link: ignored {self.foreign_states} datagrams "
                      f"from elsewhere than the plant, {self.bad_states} bad ODOMETRY",
                      file=sys.stderr, flush=True)
        return 0

    def drain_sim(self, got: tuple | None = None) -> None:
        """One datagram from the plant, ``got`` (data, address) or the one waiting (the main loop
        comes back at once when more wait)."""
        if got is None:
            got = self.sim.recv()
            if got is None:
                return
        if got[1] != self.sim_peer:
            self.foreign_states += 1
            if self.foreign_states == 1:
                print(f"autopilot: ignoring datagrams on the simulator link from "
                      f"{got[1][0]}:{got[1][1]}, not the plant at {self.sim_peer[0]}:"
                      f"{self.sim_peer[1]}; counting the rest", file=sys.stderr, flush=True)
            return
        if self.timing is not None:  # --timing
            self._rx_ns = timing.now_ns()
        if self.estimator is None:
            fast = self.decode_state(got[0])
            if fast is not None:  # the plain case, without message objects
                self.on_state(*fast)
                return
        sim = self.decode_sim(got[0], self.imu_dt_s)
        if sim is not None:  # the sensor world: the truth and the sensors' samples
            stamp, truth, frame = sim
            if truth is not None:
                self.on_state(stamp, truth, frame)
                return
        for msg in self.codec.parse(got[0]):
            if msg.get_msgId() == MSG_ODOMETRY and msg.frame_id == mavlink2.MAV_FRAME_LOCAL_FRD:
                continue  # motion capture, taken by decode_sim_datagram above (or not flown)
            if msg.get_msgId() == MSG_ODOMETRY:
                try:
                    decoded = Codec.decode_odometry(msg)
                except ValueError as exc:  # a frame or attitude we cannot fly on: not a state
                    self.bad_states += 1
                    if self.bad_states == 1:
                        print(f"autopilot: ignoring a bad ODOMETRY on the simulator link "
                              f"({exc}); counting the rest", file=sys.stderr, flush=True)
                    continue
                self.on_state(*decoded)

    def drain_link(self, link: Link) -> None:
        """Handle what waits on a ground-station link, at most GCS_DATAGRAMS_PER_WAKE at a time
        (a flood must not starve the simulator link: the loop comes back to both)."""
        got = link.endpoint.recv()
        budget = GCS_DATAGRAMS_PER_WAKE
        while got is not None:
            data, addr = got
            for msg in self.gcs_codec.parse(data):
                accepted = self.server.received
                self.server.handle(link, msg, addr)
                if self.server.received != accepted:  # past the signing gate: a live station
                    self.commander.on_gcs_message(self.now_s)
            if self.commander.events:
                self.announce(self.server.flush_events())
            budget -= 1
            got = link.endpoint.recv() if budget > 0 else None

    def check_plant_link(self, now: float) -> None:
        if self.last_state_wall is None:
            return
        silent = now - self.last_state_wall > PLANT_LINK_TIMEOUT_S
        if silent and not self.plant_link_lost:
            self.plant_link_lost = True
            print(f"autopilot: plant link lost: no state for {PLANT_LINK_TIMEOUT_S:g} s "
                  f"(last t = {self.now_s:.3f} s)", file=sys.stderr, flush=True)
            self.server.statustext(mavlink2.MAV_SEVERITY_CRITICAL, "Simulator link lost: no "
                                   f"vehicle state for {PLANT_LINK_TIMEOUT_S:g} s")
            self.server.heartbeat(False)  # system_status CRITICAL now, not up to 1 s later
            self.send_sys_status()
        elif not silent and self.plant_link_lost:
            self.plant_link_lost = False
            print(f"autopilot: plant link back at t = {self.now_s:.3f} s", file=sys.stderr,
                  flush=True)
            self.server.statustext(mavlink2.MAV_SEVERITY_INFO, "Simulator link regained")

    def send_sys_status(self) -> None:
        """SYS_STATUS (sensors unhealthy) to every ground station: while the plant is silent no
        step carries the telemetry, so the process sends it once a second of wall time."""
        data = self.server.one_message(mavlink2.MAVLINK_MSG_ID_SYS_STATUS)
        if data:
            self.server.broadcast(data)

    def write_samples(self, path: str) -> None:
        samples = self.samples
        if self.estimator is not None:  # each step's estimate against the truth (its record)
            errors = errors_from_records(self._error_records,
                                         ((row[12:15], row[15:19]) for row in self.samples))
            samples = [(*row, *dp, *dtheta, nees_p, nees_a)
                       for row, (dp, dtheta, nees_p, nees_a) in zip(self.samples, errors)]
        width = 12 if self.estimator is None else 12 + 15
        rows = np.asarray(samples, dtype=float).reshape(-1, width)
        extra = {}
        if self.estimator is not None:  # the SampleLog's ESTIMATE_FIELDS (sitl.runner)
            extra = dict(est_position_m=rows[:, 12:15], est_attitude=rows[:, 15:19],
                         est_error_position_m=rows[:, 19:22],
                         est_error_attitude_rad=rows[:, 22:25], nees_position=rows[:, 25],
                         nees_attitude=rows[:, 26])
        np.savez(path, time_usec=rows[:, 0].astype(np.int64), eta_e=rows[:, 1:4],
                 q_e=rows[:, 4], thrust_N=rows[:, 5], torque_Nm=rows[:, 6:9],
                 setpoint_m=rows[:, 9:12], **extra)


def _remote(text: str | None, base: int, instance: int):
    if text is None:
        return ("127.0.0.1", base + instance)
    if text == "none":
        return None
    return parse_address(text)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="autopilot", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="ground",
                   help="scenario whose controller section (gains, rates) and initial mode to "
                        "fly (default ground: landed, disarmed)")
    p.add_argument("--instance", type=int, default=0,
                   help="shifts every port by this number; system id = instance + 1")
    p.add_argument("--sim", metavar="HOST:PORT", default=None,
                   help=f"the plant (default 127.0.0.1:{SIM_PORT_BASE} + instance)")
    p.add_argument("--simulator", metavar="tcp:HOST:PORT", default=None,
                   help="fly a simulator speaking PX4's simulator API (Gazebo, jMAVSim, "
                        "rotorpy's PX4Multirotor, sitl-plant --px4-api): connect to it over "
                        "TCP as PX4 does, e.g. tcp:127.0.0.1:4560 (default: this project's own "
                        "UDP link, --sim)")
    p.add_argument("--simulator-timeout", metavar="S", type=float, default=None,
                   help="with --simulator: give up (exit 1) when no simulator has accepted the "
                        "connection after S wall seconds (default: retry forever, as PX4)")
    p.add_argument("--gcs-bind", default="127.0.0.1",
                   help="bind address of both ground-station links (default loopback)")
    p.add_argument("--gcs-port", type=int, default=None,
                   help=f"ground-station link local port (default {GCS_LOCAL_PORT_BASE} + "
                        "instance; 0 picks a free one)")
    p.add_argument("--gcs-remote", default=None, metavar="HOST:PORT|none",
                   help=f"where to send telemetry unasked (default 127.0.0.1:"
                        f"{GCS_REMOTE_PORT_BASE} + instance: QGroundControl, MAVProxy)")
    p.add_argument("--api-port", type=int, default=None,
                   help=f"offboard-API link local port (default {API_LOCAL_PORT_BASE} + "
                        "instance; 0 picks a free one)")
    p.add_argument("--api-remote", default=None, metavar="HOST:PORT|none",
                   help=f"where the offboard-API link sends unasked (default 127.0.0.1:"
                        f"{API_REMOTE_PORT_BASE} + instance: MAVSDK)")
    p.add_argument("--telemetry-hz", type=int, default=50,
                   help="rate of the fast streams (position, attitude, target, SMC internals) "
                        "in simulation time; must divide the attitude rate")
    p.add_argument("--onboard-trajectory", action="store_true",
                   help="in OFFBOARD, fly the scenario's trajectory instead of ground-station "
                        "targets")
    p.add_argument("--hold-for-target", action="store_true",
                   help="in OFFBOARD, hold the lockstep clock until the target stream covers it "
                        f"(once targets have come, at most {HOLD_MAX_S:g} s of wall time; after "
                        "a hold given up, none until a new target arrives)")
    p.add_argument("--data-dir", metavar="DIR", default=None,
                   help="parameters and logs (default $XDG_STATE_HOME/smc-quad-sitl/instance_I)")
    p.add_argument("--log", metavar="PATH.tlog", default=None,
                   help="telemetry log path (default DATA_DIR/logs/<UTC time>.tlog)")
    p.add_argument("--no-log", action="store_true", help="write no telemetry log")
    p.add_argument("--samples", metavar="PATH.npz", help="write per-step controller samples")
    p.add_argument("--timing", metavar="PATH.npz",
                   help="write wall-clock stamps per step here (state received, actuator "
                        "sent; autopilot.timing)")
    p.add_argument("--signing-passphrase-file", metavar="PATH", default=None,
                   help="MAVLink 2 signing on the ground-station links: the key is SHA-256 of "
                        "the passphrase in PATH (one trailing newline ignored), as MAVProxy's "
                        "'signing setup PASSPHRASE' and QGroundControl derive it. Telemetry "
                        "goes out signed; unsigned, wrongly signed and replayed messages are "
                        "refused. Default: no signing")
    p.add_argument("--fast", action="store_true",
                   help="the compiled cascade (numba, the fast extra): the same commands bit for "
                        "bit as the reference, less CPU a step; the SMC only (another "
                        "CTRL_KIND set in flight goes to the reference cascade)")
    p.add_argument("--busy-wait", action="store_true",
                   help="wait for the plant's state (and the ground stations) by polling "
                        "(sleeping only after 2 ms without one): a CPU kept busy at 100 %% "
                        "while the pair flies, each state seen within "
                        "microseconds; for a lockstep pair at full speed with a CPU for each "
                        "process (sitl demo --busy-wait). The same flight, bit for bit; this "
                        "project's simulator link only (not --simulator)")
    p.add_argument("--list-params", action="store_true",
                   help="print the parameter table (name, type, default, range, unit, "
                        "description) for the scenario as Markdown, and exit")
    return p


def param_table(airframe, system_id: int):
    """The parameter table of ``airframe``'s autopilot (its gains, estimator and settings)."""
    return build_table(airframe.controller, system_id, airframe.estimator,
                       estimator_config(airframe), airframe.thrust_model_factor)


def params_markdown(table) -> str:
    """The parameter table as a Markdown table (``autopilot --list-params``)."""
    rows = ["| name | type | default | min | max | unit | description |",
            "|---|---|---|---|---|---|---|"]
    for spec in table:
        kind = spec.kind + (", read-only" if spec.read_only else "")
        text = spec.description
        if spec.choices:
            text += " (" + ", ".join(f"{k} {v}" for k, v in spec.choices.items()) + ")"
        rows.append(f"| `{spec.name}` | {kind} | {spec.default:g} | {spec.min:g} | "
                    f"{spec.max:g} | {spec.unit} | {text} |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        airframe = load_airframe(args.scenario)
        i = args.instance
        if args.list_params:
            print(params_markdown(param_table(airframe, i + 1)))
            return 0
        sim = parse_address(args.sim) if args.sim else ("127.0.0.1", SIM_PORT_BASE + i)
        gcs_port = GCS_LOCAL_PORT_BASE + i if args.gcs_port is None else args.gcs_port
        api_port = API_LOCAL_PORT_BASE + i if args.api_port is None else args.api_port
        data_dir = Path(args.data_dir) if args.data_dir else default_data_dir(i)
        signing_key = (key_from_file(args.signing_passphrase_file)
                       if args.signing_passphrase_file else None)
        log_path = None
        if not args.no_log:
            stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d_%H-%M-%S")
            log_path = Path(args.log) if args.log else data_dir / "logs" / f"{stamp}.tlog"
        simulator = (px4_simulator.parse_simulator_address(args.simulator)
                     if args.simulator else None)
        proc = AutopilotProcess(airframe, i, sim, (args.gcs_bind, gcs_port),
                                _remote(args.gcs_remote, GCS_REMOTE_PORT_BASE, i),
                                (args.gcs_bind, api_port),
                                _remote(args.api_remote, API_REMOTE_PORT_BASE, i),
                                args.telemetry_hz, args.onboard_trajectory, args.hold_for_target,
                                data_dir, log_path, timing_enabled=bool(args.timing),
                                keep_samples=bool(args.samples), signing_key=signing_key,
                                simulator=simulator,
                                simulator_timeout_s=args.simulator_timeout, fast=args.fast,
                                busy_wait=args.busy_wait)
    except (ValueError, FileNotFoundError, OSError, RuntimeError) as exc:
        print(f"autopilot: error: {exc}", file=sys.stderr)
        return 2

    def stop(_signum, _frame):
        proc.stop_requested = True
    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    status = proc.run()
    if args.samples:
        proc.write_samples(args.samples)
    if args.timing:
        proc.timing.save(args.timing)
    print(f"autopilot: stopped at t = {proc.now_s:.3f} s (simulator link: {proc.sim_reads} "
          f"datagrams read in one call, {proc.sim_waits} after a wait on every link)",
          flush=True)
    return status


if __name__ == "__main__":
    sys.exit(main())
