"""``sitl-plant``: the simulated vehicle as a process, owner of the simulation clock.

It binds a UDP port (default 4560 + instance) and waits for the flight controller's first
datagram (its HEARTBEAT). Then, once per attitude period of the scenario, it sends the vehicle
state stamped with simulation time — ODOMETRY (float metres: sub-millimetre feedback, SPEC §5)
and HIL_SENSOR (IMU) in one datagram; with sensors (``[sensors]``, ``sitl_plant.sensors``) the
HIL_SENSOR carries their noisy IMU, magnetometer and barometer samples instead, followed by
HIL_GPS and the motion capture's ODOMETRY (frame MAV_FRAME_LOCAL_FRD) at the ticks they are
delivered, the first ODOMETRY staying the true state — and advances the physics only when the
HIL_ACTUATOR_CONTROLS stamped with that same time has arrived (lockstep). Its rotor commands are
``controls[0:4]`` as a fraction of the vehicle's ``thrust_max_N`` (unbounded for ``ideal``).

At exit it prints (and with ``--summary`` writes) a JSON summary: the link counters below, and
what the vehicle did: ``touchdowns`` (``count``, ``max_speed_m_s`` the fastest downward contact
speed, ``tipped`` whether it lies toppled, ``events`` the first ones with time, speed, tilt and
tipped; ``sitl_plant.dynamics``) and ``rotors_last_on_s``, the start of the last step for which
any rotor was commanded a non-zero thrust (None: never), so a test sees that the motors stopped.
``wall_time_s`` runs from the controller's first datagram; ``held_start_s`` is the part of it
before the controller answered the first step (``autopilot --hold-for-target`` holds t = 0 until
the ground station's first target, which includes that process's start), and ``speed_factor``
is simulated s per wall s from that answer on: the pair's own pace, without the held start.

A lost or late datagram never deadlocks the pair: after ``RESEND_FIRST_S`` (2 ms) of silence the
state is sent again, ``RESEND_QUICK`` + 1 times at that pace, then after twice as long each time up
to ``RESEND_S`` (50 ms, ``--resend``); the controller answers a repeated stamp from its cache,
without stepping again. A resend whose step's first answer turns up after all was not needed,
nor was one after the controller said it holds the state (a HEARTBEAT since the last send, as
``autopilot --hold-for-target`` sends for each copy of a held step that it reads), nor one made
before a loaded controller had read a state it then held, when more copies were acknowledged
than the held resends account for: ``lost_datagrams`` in the summary counts
the others (``resends`` all of them, ``needless_resends`` and ``held_resends`` the two kinds;
after the last step the plant waits up to ``RESEND_S`` for the late answers still owed to its
resends, which would otherwise count as lost). After
``LINK_TIMEOUT_S`` without an answer the plant reports the controller lost and exits with status 3.
A flight controller restarted within that time greets it (HEARTBEAT) from a new address: once the
old one has been silent for ``PEER_SILENT_S`` (a live autopilot greets its plant every second, even
while it holds the clock for a ground station) the plant adopts the new one and sends it the state
it is waiting on, so the flight goes on (``tests/test_faults.py``).

``--speed 0`` runs as fast as the pair can, ``--speed N`` paces simulated time at N × the wall
clock. The flight is identical at any speed: only the waiting changes. When a paced run falls
behind its schedule by more than ``--max-lag`` (default ``MAX_LAG_S``: the machine paused the
process, a ground station hogged the CPU), it does not race to catch up — that would compress
the lost time into a burst of late steps; it takes up the schedule from the late step on, as
Gazebo and PX4's lockstep do, and counts the lost wall time in the summary (``resyncs``,
``lag_s``). ``--max-lag 0`` catches up instead.

``--px4-api``: the same plant serves PX4's simulator API instead (TCP, HIL_SENSOR / HIL_GPS /
HIL_STATE_QUATERNION, rotor commands in [0, 1]): ``sitl_plant.px4_api``.

``--fast``: the physics step runs as the compiled kernel (``sitl_plant.dynamics_kernels``,
numba), the same floats as the pure-Python plant (the default, the reference) to the last bit;
a scenario it does not cover (``dynamics_kernels.supports``), or a machine without numba, is
refused with the reason (exit status 2).

``--busy-wait``: wait for the flight controller's answer by polling
(``autopilot.udp.Readiness``'s busy wait; after ``BUSY_SPIN_S`` without one it sleeps): the
plant keeps its CPU busy while the pair flies and sees the answer within microseconds. For a
lockstep pair at full speed with a CPU for each process (``sitl demo --busy-wait`` puts them
so); the flight is the same bit for bit, only the waiting changes.
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import signal
import sys
import time

import numpy as np

from autopilot import timing
from autopilot.codec import (Codec, decode_actuators_fast, encode_state_datagram,
                             encode_true_odometry)
from autopilot.udp import Readiness, UdpEndpoint, wait_readable
from pymavlink.dialects.v20 import common as mavlink2
from sitl_plant.plant import make_plant
from sitl_plant.scenario import load_scenario
from sitl_plant.sensors import SensorSuite

PLANT_PORT_BASE = 4560
PLANT_SYSTEM_ID = 1
PLANT_COMPONENT_ID = mavlink2.MAV_COMP_ID_ALL  # the simulator, as PX4's simulator_mavlink
MAX_LAG_S = 0.004
"""Behind schedule by more than this (two 500 Hz periods), a paced run takes it up anew."""
RESEND_FIRST_S = 0.002
"""The state goes out again after this much silence, ``RESEND_QUICK`` + 1 times (a datagram
lost at random comes back at once), then after twice as long each time ..."""
RESEND_QUICK = 4
RESEND_S = 0.05
"""... up to this (``--resend``): a controller holding the clock, or gone, is not flooded."""
RESENT_KEPT = 64
"""How many recently resent steps are remembered, to recognise their late answers."""
PEER_SILENT_S = 1.5
"""A new flight controller takes over only from one silent this long: a live autopilot greets
its plant every second (HEARTBEAT), even while it holds the clock for a ground station."""
LINK_TIMEOUT_S = 5.0
EXIT_LINK_LOST = 3
TOUCHDOWNS_LISTED = 20
"""The summary lists this many touchdowns (the first ones); it counts them all."""


def resend_wait_s(resent: int, cap_s: float = RESEND_S) -> float:
    """How long the plant waits for the answer after ``resent`` resends of the same step (0:
    after the first send): ``RESEND_FIRST_S`` for the first ``RESEND_QUICK`` + 1 waits, then
    doubling, never more than ``cap_s``."""
    return min(RESEND_FIRST_S * 2.0 ** max(0, resent - RESEND_QUICK), cap_s)


class PlantProcess:
    def __init__(self, scenario, host: str, port: int, speed: float, duration_s: float | None,
                 link_timeout_s: float = LINK_TIMEOUT_S, resend_s: float = RESEND_S,
                 timing_enabled: bool = False, max_lag_s: float = 0.0,
                 keep_samples: bool = False, fast: bool = False,
                 busy_wait: bool = False) -> None:
        self.max_lag_s = max_lag_s
        self.busy_wait = busy_wait
        self.bad_actuators = 0
        self.rotors_last_on_s: float | None = None  # the last step any rotor was commanded
        self.resyncs = 0
        self.lag_s = 0.0
        self.pace_start = 0.0
        self.scenario = scenario
        self._readiness = None  # await_actuators' (on the endpoint), made at its first wait
        self.fast = fast
        self.plant = make_plant(scenario, fast=fast)  # fast: the compiled kernel, same floats
        self.codec = Codec(PLANT_SYSTEM_ID, PLANT_COMPONENT_ID)
        # the vehicle's sensors (None: the truth world, where HIL_SENSOR carries the exact IMU)
        self.sensors = SensorSuite.from_config(scenario.sensors_config,
                                               scenario.controller.attitude_hz,
                                               gravity_m_s2=scenario.vehicle.gravity_m_s2,
                                               fast=fast)
        if self.sensors is not None:
            self.sensors.reset(self.plant.state)
        self.endpoint = self.open_endpoint(host, port)
        self.speed = speed
        self.duration_s = duration_s
        self.link_timeout_s = link_timeout_s
        self.resend_s = resend_s
        self._first_wait_s = resend_wait_s(0, resend_s)  # await_actuators' at every step
        self.attitude_hz = scenario.controller.attitude_hz
        self.substeps = scenario.physics_steps_per_attitude_step
        self.thrust_scale_N = scenario.vehicle.thrust_max_N
        self.peer = None
        self.tick = 0
        self.resends = 0
        self.needless_resends = 0  # resends whose step's first answer came after all
        self.held_resends = 0  # resends of a state the controller had said it holds
        # steps resent lately -> how many of their resends no answer has shown needless yet
        self._resent_usec: collections.OrderedDict[int, int] = collections.OrderedDict()
        # steps held lately -> answers still owed to copies a hold did not acknowledge
        # (``_acknowledged``), before an answer shows one of the steps' resends needless
        self._owed_usec: collections.OrderedDict[int, int] = collections.OrderedDict()
        self.duplicates = 0
        self.peer_heard = 0.0  # monotonic time of the last datagram from the flight controller
        self.foreign_greetings = 0  # HEARTBEATs of other flight controllers while it was live
        self._refused: set = set()
        self.stop_requested = False
        # --samples: the true state per step (None when not asked: a long run must not grow)
        self.samples: list[tuple] | None = [] if keep_samples else None
        # --fast in the truth world: the state datagram filled in by a kernel straight from
        # the plant kernel's arrays (autopilot.codec_kernels; the same bytes), no PlantState
        # built between steps
        self.state_kernel = None
        if fast and self.sensors is None and \
                type(self).state_datagram is PlantProcess.state_datagram:
            from autopilot.codec_kernels import StateDatagramKernel
            from sitl_plant import dynamics_kernels as dk
            self.state_kernel = StateDatagramKernel(self.codec, (
                dk.S_POS, dk.S_POS + 1, dk.S_POS + 2, dk.S_ATT + 3, dk.S_ATT, dk.S_ATT + 1,
                dk.S_ATT + 2, dk.S_VEL, dk.S_VEL + 1, dk.S_VEL + 2, dk.S_RATE, dk.S_RATE + 1,
                dk.S_RATE + 2, dk.S_SPECIFIC, dk.S_SPECIFIC + 1, dk.S_SPECIFIC + 2))
            # record's row from the same arrays: position, attitude, u1, τ, on the ground
            self._row_index = (dk.S_POS, dk.S_ATT, dk.S_THRUST, dk.S_TORQUE, dk.S_ON_GROUND)
        self.wall_start = 0.0
        self.wall_end = 0.0  # monotonic s the last step was answered (0: not yet)
        self.speed_start = 0.0  # monotonic s of the first step's answer: the speed clock's origin
        # --timing: wall-clock stamps per step (autopilot.timing); None when off
        self.timing = None
        if timing_enabled:
            self.timing = timing.TimingRecorder(
                ("tick", "state_sent_ns", "actuator_received_ns", "due_ns"),
                attitude_hz=self.attitude_hz, speed=speed, start_ns=0)
            self._t_tick = self.timing.append("tick")
            self._t_sent = self.timing.append("state_sent_ns")
            self._t_received = self.timing.append("actuator_received_ns")
            self._t_due = self.timing.append("due_ns")

    def open_endpoint(self, host: str, port: int):
        """The simulator link's socket: a UDP port (``--px4-api``: a TCP listener,
        ``sitl_plant.px4_api``)."""
        return UdpEndpoint(host, port)

    def send_state(self, datagram: bytes) -> None:
        """Send one step's messages to the flight controller."""
        self.endpoint.send(datagram, self.peer)

    def time_usec(self, tick: int) -> int:
        return tick * 1_000_000 // self.attitude_hz

    def state_datagram(self) -> bytes:
        t = self.time_usec(self.tick)
        st = None if self.state_kernel is not None else self.plant.state
        if self.sensors is not None:  # once per tick: a resend repeats this datagram
            frame = self.sensors.sample(self.tick, st)
            # the true ODOMETRY (encode_odometry's bytes), then the samples
            return (encode_true_odometry(self.codec, t, st)
                    + self.codec.encode_sensor_frame(t, frame))
        # ODOMETRY + HIL_SENSOR, as encode_odometry and encode_hil_sensor give them
        if self.state_kernel is not None:
            data = self.state_kernel.encode(t, self.plant.arrays_state)
            if data is not None:
                return data
            st = self.plant.state  # a float beyond float32: the reference says why
        return encode_state_datagram(self.codec, t, st)

    def wait_for_controller(self) -> bool:
        print(f"sitl-plant: waiting for the flight controller on udp "
              f"{self.endpoint.address[0]}:{self.endpoint.address[1]}", flush=True)
        while not self.stop_requested:
            if not wait_readable([self.endpoint], 0.2):
                continue
            got = self.endpoint.recv()
            if got is None:
                continue
            data, addr = got
            if self.codec.parse(data):
                self.peer = addr
                self.peer_heard = time.monotonic()
                print(f"sitl-plant: flight controller at {addr[0]}:{addr[1]}", flush=True)
                return True
        return False

    def await_actuators(self, expected_usec: int, datagram: bytes) -> tuple | None:
        """Wait for HIL_ACTUATOR_CONTROLS stamped ``expected_usec``; resend the state on
        silence (after ``resend_wait_s``). Returns the 16 controls, or None when the link is
        lost or a stop was asked."""
        last_heard = time.monotonic()
        last_sent = last_heard
        resent = 0
        wait_s = first_wait_s = self._first_wait_s
        endpoint = self.endpoint
        # -> what is readable (empty: nothing) after at most the timeout given, s: epoll on the
        # endpoint, registered once (no descriptor sets built per wait, as select builds
        # them), or --busy-wait's polling, or select where the system has no epoll
        readiness = self._readiness
        if readiness is None:
            readiness = self._readiness = Readiness([endpoint], busy=self.busy_wait)
        if self.busy_wait:  # --busy-wait: poll, do not sleep
            ready_within = readiness.wait
        elif readiness.epoll is not None:
            ready_within = readiness.epoll.poll
        else:
            ready_within = readiness.wait
        heard = False  # a HEARTBEAT from the controller since the state last went out
        acks = 0  # HEARTBEATs from the controller since the state first went out
        adopted = False  # a new controller adopted during this step
        while not self.stop_requested:
            now = time.monotonic()
            wait = min(last_sent + wait_s, last_heard + self.link_timeout_s) - now
            try:
                ready = ready_within(wait if wait > 0.0 else 0.0)
            except InterruptedError:
                ready = ()
            if ready:
                got = endpoint.recv()
                while got is not None:
                    data, addr = got
                    if addr == self.peer:
                        self.peer_heard = time.monotonic()
                        fast = decode_actuators_fast(data)  # decode_actuators_datagram's
                        if fast is not None:  # the plain case, without message objects
                            if fast[0] == expected_usec:
                                if acks and not adopted:
                                    self._acknowledged(expected_usec, resent, acks)
                                return self._received(fast[1])
                            self._duplicate(fast[0])
                            got = endpoint.recv()
                            continue
                    for msg in self.codec.parse(data):
                        if msg.get_msgId() == mavlink2.MAVLINK_MSG_ID_HEARTBEAT:
                            if addr == self.peer:
                                heard = True  # it has the state (or is just alive)
                                acks += 1
                                if self.tick == 0:
                                    # at t = 0 a live controller may hold the clock for its
                                    # first target as long as a ground station takes to come
                                    # (--hold-for-target): its greeting keeps the link
                                    last_heard = time.monotonic()
                                continue
                            if time.monotonic() - self.peer_heard > PEER_SILENT_S:
                                # the flight controller went silent and a new one greets
                                self.adopt(addr, datagram)
                                last_heard = last_sent = time.monotonic()
                                resent, heard = 0, False
                                adopted = True  # copies went to the one before: acks unmatched
                                wait_s = first_wait_s
                            else:
                                self.refuse(addr)
                            continue
                        if msg.get_msgId() != mavlink2.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
                            continue
                        stamp, controls, _armed = Codec.decode_actuators(msg)
                        if stamp == expected_usec:
                            if acks and not adopted:
                                self._acknowledged(expected_usec, resent, acks)
                            return self._received(controls)
                        self._duplicate(stamp)
                    got = endpoint.recv()
                continue
            now = time.monotonic()
            if now - last_heard >= self.link_timeout_s:
                print(f"sitl-plant: flight controller link lost: no actuator message for "
                      f"{self.link_timeout_s:g} s at t = {expected_usec / 1e6:.3f} s",
                      file=sys.stderr, flush=True)
                return None
            endpoint.send(datagram, self.peer)
            if self.tick > 0:  # at t = 0 the controller may hold the clock for its first target
                self.resends += 1
                if heard:  # the state arrived: the controller holds it (it said so), not lost
                    self.held_resends += 1
                else:  # lost, unless a second answer to this step shows it needless
                    kept = self._resent_usec
                    kept[expected_usec] = kept.get(expected_usec, 0) + 1
                    if len(kept) > RESENT_KEPT:
                        kept.popitem(last=False)
            last_sent = now
            heard = False
            resent += 1
            wait_s = resend_wait_s(resent, self.resend_s)
        return None

    def _received(self, controls: tuple) -> tuple:
        if self.timing is not None:  # --timing
            self._t_received(timing.now_ns())
        return controls

    def _acknowledged(self, stamp: int, resent: int, acks: int) -> None:
        """The answer to the step at ``stamp``, sent ``resent`` + 1 times, has come after
        ``acks`` HEARTBEATs from the controller. A controller holding a state
        (``--hold-for-target``) says so for each copy of it that it reads, and its answer at
        the release is one more message, so at least ``acks`` copies have arrived. A resend
        made after such a HEARTBEAT is counted held; one made before a loaded controller had
        read the state is counted lost when it is made, unless the copies acknowledged show it
        needless. A copy read after the release gets an answer of its own (from the cache):
        the first answers of that kind are owed to the copies not yet acknowledged, and only
        those beyond them show a resend made before the HEARTBEAT needless (``_duplicate``)."""
        kept = self._resent_usec.get(stamp, 0)
        if not kept:
            return
        unacknowledged = max(0, resent + 1 - acks)  # copies none of the messages accounts for
        if unacknowledged < kept:  # more copies arrived than the state and the held resends
            self.needless_resends += kept - unacknowledged
            self._resent_usec[stamp] = unacknowledged
        elif unacknowledged > kept:  # held copies still to be answered from the cache
            owed = self._owed_usec
            owed[stamp] = unacknowledged - kept
            if len(owed) > RESENT_KEPT:
                owed.popitem(last=False)

    def _duplicate(self, stamp: int) -> None:
        """An actuator message of another step: a late or duplicated one. Each extra answer
        of a step resent lately shows one of its resends needless (its first answer was slow,
        not lost)."""
        self.duplicates += 1
        owed = self._owed_usec.get(stamp, 0)
        if owed > 0:  # the cache's answer to a copy read after a hold's release
            self._owed_usec[stamp] = owed - 1
            return
        left = self._resent_usec.get(stamp, 0)
        if left > 0:
            self.needless_resends += 1
            self._resent_usec[stamp] = left - 1

    def refuse(self, addr) -> None:
        """A second flight controller greets while the one flying is live: it is ignored
        (said once per address, counted in the summary as ``foreign_greetings``)."""
        self.foreign_greetings += 1
        if addr not in self._refused:
            self._refused.add(addr)
            print(f"sitl-plant: ignoring a flight controller at {addr[0]}:{addr[1]}: the one at "
                  f"{self.peer[0]}:{self.peer[1]} is live", flush=True)

    def adopt(self, addr, datagram: bytes) -> None:
        """A flight controller greets from a new address (it was restarted): send it the
        state of the step in progress; the lockstep goes on with it."""
        print(f"sitl-plant: flight controller now at {addr[0]}:{addr[1]} (was "
              f"{self.peer[0]}:{self.peer[1]}) at t = {self.tick / self.attitude_hz:.3f} s",
              flush=True)
        self.peer = addr
        self.peer_heard = time.monotonic()
        self.endpoint.send(datagram, addr)

    def record(self, stamp_usec: int) -> None:
        """The samples row (``--samples``) of the step at ``stamp_usec`` (its state datagram's
        stamp): the true state, the thrust and torque last applied, on the ground or not."""
        if self.samples is None:
            return
        if self.state_kernel is not None:  # the kernel's arrays, not a PlantState: the same row
            v = self.plant.arrays_state.tolist()
            p, a, th, tq, g = self._row_index
            self.samples.append((stamp_usec, v[p], v[p + 1], v[p + 2], v[a],
                                 v[a + 1], v[a + 2], v[a + 3], v[th], v[tq], v[tq + 1],
                                 v[tq + 2], 1.0 if v[g] != 0.0 else 0.0))
            return
        st = self.plant.state
        self.samples.append((stamp_usec, *st.position_m, *st.attitude,
                             self.plant.last_thrust_N, *self.plant.last_torque_Nm,
                             float(st.on_ground)))

    def run(self) -> int:
        if not self.wait_for_controller():
            return 0
        self.wall_start = self.pace_start = time.monotonic()
        if self.timing is not None:  # --timing: the pacing's origin, on the stamps' clock
            self.timing.meta["start_ns"] = round(self.wall_start * 1e9)
        last_tick = None if self.duration_s is None else round(self.duration_s * self.attitude_hz)
        status = 0
        due = 0.0
        while not self.stop_requested:
            if self.speed > 0:
                due = self.pace_start + self.tick / self.attitude_hz / self.speed
                delay = due - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                elif self.max_lag_s > 0 and -delay > self.max_lag_s:
                    # fallen behind (the process was paused): take up the schedule from this
                    # step rather than racing through the backlog
                    self.pace_start -= delay
                    self.lag_s -= delay
                    self.resyncs += 1
            stamp = self.time_usec(self.tick)  # the step's (state_datagram stamps it too)
            datagram = self.state_datagram()
            if self.timing is not None:  # --timing
                self._t_sent(timing.now_ns())
                self._t_tick(self.tick)
                self._t_due(round(due * 1e9))
            self.send_state(datagram)
            self.record(stamp)  # the step's samples row while the flight controller computes
            if last_tick is not None and self.tick >= last_tick:
                self.wall_end = time.monotonic()
                self.settle_resends()
                break
            controls = self.await_actuators(stamp, datagram)
            if controls is None:
                status = 0 if self.stop_requested else EXIT_LINK_LOST
                break
            if not self.speed_start:  # the first step answered: the flight is under way
                self.speed_start = time.monotonic()
            scale = self.thrust_scale_N
            rotors = (controls[0] * scale, controls[1] * scale, controls[2] * scale,
                      controls[3] * scale)
            if not all(map(math.isfinite, rotors)):
                # NaN or ±inf from the controller: that rotor stops (its safe output) rather
                # than poisoning the state; counted in the summary
                rotors = tuple(r if math.isfinite(r) else 0.0 for r in rotors)
                self.bad_actuators += 1
            if rotors[0] or rotors[1] or rotors[2] or rotors[3]:
                self.rotors_last_on_s = self.tick / self.attitude_hz
            # the attitude period's physics steps (no PlantState between them; --fast: the
            # kernel's)
            self.plant.advance(rotors, self.substeps)
            self.tick += 1
        return status

    def settle_resends(self, timeout_s: float = RESEND_S) -> None:
        """After the last step: wait (at most ``timeout_s``) for the answers still owed to steps
        resent lately, so that a slow first answer's twin counts its resend needless rather
        than lost, as it would have at the next step (``_duplicate``). Returns at once when no
        resend is outstanding (the usual end)."""
        deadline = time.monotonic() + timeout_s
        endpoint = self.endpoint
        while any(self._resent_usec.values()) and not self.stop_requested:
            wait = deadline - time.monotonic()
            if wait <= 0.0 or not wait_readable([endpoint], wait):
                return
            got = endpoint.recv()
            while got is not None:
                data, addr = got
                fast = decode_actuators_fast(data) if addr == self.peer else None
                if fast is not None and self._resent_usec.get(fast[0], 0) > 0:
                    self._duplicate(fast[0])  # (the answer to the last state sent is not one)
                got = endpoint.recv()

    def summary(self) -> dict:
        end = self.wall_end or time.monotonic()
        wall = end - self.wall_start if self.wall_start else 0.0
        sim = self.tick / self.attitude_hz
        # the held start: from the controller's greeting to its answer to the first step (an
        # autopilot --hold-for-target holds it until the ground station's first target); the
        # speed clock runs from that answer, over the ticks flown since
        held = self.speed_start - self.wall_start if self.speed_start else 0.0
        flown = end - self.speed_start if self.speed_start else 0.0
        return {"sim_time_s": sim, "wall_time_s": wall,
                "speed_factor": sim / flown if flown > 0 else None,
                "held_start_s": held,
                "lost_datagrams": self.resends - self.needless_resends - self.held_resends,
                "resends": self.resends, "needless_resends": self.needless_resends,
                "held_resends": self.held_resends,
                "duplicate_datagrams": self.duplicates,
                "foreign_greetings": self.foreign_greetings,
                "rx_errors": self.codec.rx_errors, "bad_actuators": self.bad_actuators,
                "resyncs": self.resyncs,
                "lag_s": self.lag_s,
                "touchdowns": self.touchdowns(),
                "rotors_last_on_s": self.rotors_last_on_s}

    def touchdowns(self) -> dict:
        """The ground contacts of the run (``sitl_plant.dynamics.Contact``): how many, the
        fastest, whether the vehicle lies toppled, and the first TOUCHDOWNS_LISTED."""
        contacts = self.plant.contacts
        return {"count": len(contacts),
                "max_speed_m_s": max((c.speed_m_s for c in contacts), default=None),
                "tipped": self.plant.tipped,
                "events": [{"time_s": c.time_s, "speed_m_s": c.speed_m_s,
                            "tilt_deg": c.tilt_deg, "tipped": c.tipped}
                           for c in contacts[:TOUCHDOWNS_LISTED]]}

    def write_samples(self, path: str) -> None:
        rows = np.asarray(self.samples, dtype=float).reshape(-1, 13)
        np.savez(path, time_usec=rows[:, 0].astype(np.int64), position_m=rows[:, 1:4],
                 attitude=rows[:, 4:8], thrust_N=rows[:, 8], torque_Nm=rows[:, 9:12],
                 on_ground=rows[:, 12])


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sitl-plant", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="seed", help="built-in scenario name or .toml path")
    p.add_argument("--instance", type=int, default=0, help="shifts the port by this number")
    p.add_argument("--bind", default="127.0.0.1", help="address to bind (default loopback)")
    p.add_argument("--port", type=int, default=None,
                   help=f"UDP port, or TCP with --px4-api (default {PLANT_PORT_BASE} + instance; "
                        "0 picks a free one)")
    p.add_argument("--px4-api", action="store_true",
                   help="serve PX4's simulator API instead of this project's UDP link: listen on "
                        "TCP, accept one PX4-style flight controller (PX4's simulator_mavlink, "
                        "autopilot --simulator tcp:HOST:PORT), send HIL_SENSOR, HIL_GPS and "
                        "HIL_STATE_QUATERNION each step, rotor commands u in [0, 1] with thrust "
                        "thrust_max_N u^2 (sitl_plant/px4_api.py)")
    p.add_argument("--fast", action="store_true",
                   help="step the physics with the compiled kernel (numba; "
                        "sitl_plant/dynamics_kernels.py): the same floats as the default "
                        "pure-Python plant, to the last bit; refused, with the reason, for a "
                        "scenario it does not cover or without numba")
    p.add_argument("--busy-wait", action="store_true",
                   help="wait for the flight controller's answer by polling (sleeping only "
                        "after 2 ms without one): a CPU kept busy while the pair flies, the "
                        "answer seen within microseconds; for a lockstep "
                        "pair at full speed with a CPU for each process (sitl demo "
                        "--busy-wait). The same flight, bit for bit")
    p.add_argument("--speed", type=float, default=0.0,
                   help="0: as fast as possible (default); N: N x real time")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S simulated seconds (default: run until stopped)")
    p.add_argument("--link-timeout", type=float, default=LINK_TIMEOUT_S, metavar="S",
                   help="give up on a silent flight controller after S wall seconds")
    p.add_argument("--resend", type=float, default=RESEND_S, metavar="S",
                   help=f"longest wait for the actuator message before the state is resent: "
                        f"the first {RESEND_QUICK + 1} resends come {RESEND_FIRST_S:g} s apart "
                        f"(or S when less), each next one twice as long after the last, up to "
                        f"S (default {RESEND_S:g})")
    p.add_argument("--samples", metavar="PATH.npz", help="write the true state per step here")
    p.add_argument("--summary", metavar="PATH.json", help="write the run's counters here")
    p.add_argument("--max-lag", type=float, default=MAX_LAG_S, metavar="S",
                   help=f"paced runs: fallen behind by more than S wall seconds, take up the "
                        f"schedule from there instead of catching up (default {MAX_LAG_S:g}; "
                        "0 always catches up)")
    p.add_argument("--timing", metavar="PATH.npz",
                   help="write wall-clock stamps per step here (state sent, actuator received;"
                        " autopilot.timing)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.speed < 0:
        print("sitl-plant: error: --speed must be >= 0", file=sys.stderr)
        return 2
    try:
        scenario = load_scenario(args.scenario)
    except (ValueError, FileNotFoundError) as exc:
        print(f"sitl-plant: error: {exc}", file=sys.stderr)
        return 2
    port = PLANT_PORT_BASE + args.instance if args.port is None else args.port
    if args.max_lag < 0:
        print("sitl-plant: error: --max-lag must be >= 0", file=sys.stderr)
        return 2
    if not args.resend > 0:
        print("sitl-plant: error: --resend must be > 0", file=sys.stderr)
        return 2
    if args.fast:
        from autopilot import jit
        from sitl_plant.dynamics_kernels import supports
        reason = supports(scenario) or (None if jit.AVAILABLE else jit.MISSING_REASON)
        if reason is not None:
            print(f"sitl-plant: error: --fast: scenario {scenario.name}: {reason}",
                  file=sys.stderr)
            return 2
        jit.announce_compiles("sitl-plant")
    kind = PlantProcess
    if args.px4_api and args.busy_wait:
        print("sitl-plant: error: --busy-wait works on this project's own UDP link, not "
              "--px4-api", file=sys.stderr)
        return 2
    if args.px4_api:
        from sitl_plant.px4_api import Px4ApiError, Px4ApiPlant, check_scenario
        try:
            check_scenario(scenario)
        except Px4ApiError as exc:
            print(f"sitl-plant: error: {exc}", file=sys.stderr)
            return 2
        kind = Px4ApiPlant
    proc = kind(scenario, args.bind, port, args.speed, args.duration, args.link_timeout,
                resend_s=args.resend, timing_enabled=bool(args.timing),
                max_lag_s=args.max_lag,
                keep_samples=bool(args.samples), fast=args.fast, busy_wait=args.busy_wait)

    if args.fast:
        print("sitl-plant: physics on the compiled kernel (--fast, "
              "sitl_plant/dynamics_kernels.py)", flush=True)
    if args.busy_wait:
        print("sitl-plant: busy-waiting for the flight controller's answers (--busy-wait: this "
              "process keeps its CPU busy)", flush=True)

    def stop(_signum, _frame):
        proc.stop_requested = True
    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    status = proc.run()
    summary = proc.summary()
    if args.samples:
        proc.write_samples(args.samples)
    if args.timing:
        proc.timing.save(args.timing)
    if args.summary:
        with open(args.summary, "w") as f:
            json.dump(summary, f)
    print(f"sitl-plant: stopped at t = {summary['sim_time_s']:.3f} s: "
          f"{json.dumps(summary)}", flush=True)
    return status


if __name__ == "__main__":
    sys.exit(main())
