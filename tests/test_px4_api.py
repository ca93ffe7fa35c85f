"""``sitl-plant --px4-api``: the plant as a simulator of PX4's simulator API (issue 14, part 2).

The server tests drive the real plant process over a real TCP socket on loopback with a small
client written here on pymavlink alone (PX4's ``simulator_mavlink`` side, nothing of this
project's codec): the port, the messages of each step, their ``fields_updated`` bits, the GPS
rate, lockstep, the command-to-thrust map, free running, a closed link and the refusals.

The acceptance test flies ``seed_gps`` with the pair over PX4's protocol (``sitl demo
--px4-api``: ``sitl-plant --px4-api`` + ``autopilot --simulator tcp:HOST:PORT``) and compares
its figures with the same flight over this project's own UDP link.
"""

from __future__ import annotations

import json
import math
import re
import select
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from autopilot.mixer import allocation_matrix
from sitl.supervisor import Child, python_module
from sitl_plant.px4_api import rotor_fractions
from sitl_plant.scenario import load_scenario
from tests.helpers import free_instance

WAIT_S = 10.0
"""Every wait's timeout (s)."""
QUIET_S = 0.3
"""How long a step that must not come is watched for."""
TCP_LINE = r"\(PX4's simulator API\) on tcp (\S+):(\d+)"
HIL_SENSOR_IMU = 0x3F          # accel 0x7 | gyro 0x38
HIL_SENSOR_MAG = 0x1C0
HIL_SENSOR_BARO = 0x200 | 0x800 | 0x1000  # abs_pressure, pressure_alt, temperature
ATTITUDE_HZ = 500
SITL_MAIN = "import sys; from sitl.cli import main; sys.exit(main())"
"""``sitl`` as its console script runs it (the package has no ``__main__``)."""


def _plant(*args: str) -> tuple[Child, int]:
    plant = Child("sitl-plant", python_module("sitl_plant", "--px4-api", "--port", "0", *args),
                  echo=False)
    try:
        m = plant.wait_for_line(TCP_LINE, WAIT_S)
    except BaseException:
        plant.stop()
        raise
    return plant, int(m.group(2))


class Px4Client:
    """PX4's simulator_mavlink in miniature: connects, sends HEARTBEAT, reads the simulator's
    steps (every message up to and including a HIL_SENSOR) from the byte stream and answers
    with HIL_ACTUATOR_CONTROLS."""

    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=WAIT_S)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        self.out = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self.pending: list = []
        self.sock.sendall(self.out.heartbeat_encode(
            mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, 0, 0,
            mavlink2.MAV_STATE_STANDBY).pack(self.out))

    def close(self) -> None:
        self.sock.close()

    def readable(self, timeout_s: float) -> bool:
        if self.pending:
            return True
        return bool(select.select([self.sock], [], [], timeout_s)[0])

    def step(self, timeout_s: float = WAIT_S) -> list:
        """The messages of the next step: all up to its HIL_SENSOR (last)."""
        deadline = time.monotonic() + timeout_s
        while True:
            for i, msg in enumerate(self.pending):
                if msg.get_type() == "HIL_SENSOR":
                    got, self.pending = self.pending[:i + 1], self.pending[i + 1:]
                    return got
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self.sock], [], [], left)[0]:
                raise TimeoutError("no step from the simulator")
            data = self.sock.recv(65536)
            if not data:
                raise ConnectionError("the simulator closed the connection")
            for msg in self.parser.parse_buffer(data) or ():
                assert msg.get_type() != "BAD_DATA", msg
                self.pending.append(msg)

    def answer(self, time_usec: int, controls, armed: bool = True, lockstep: bool = True
               ) -> None:
        c = [float(x) for x in controls] + [0.0] * (16 - len(controls))
        mode = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
        flags = mavlink2.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP if lockstep else 0
        self.sock.sendall(self.out.hil_actuator_controls_encode(time_usec, c, mode, flags)
                          .pack(self.out))


def _sensor(step: list):
    assert step[-1].get_type() == "HIL_SENSOR"
    return step[-1]


def _hover_u(name: str = "seed_gps") -> float:
    v = load_scenario(name).vehicle
    return math.sqrt(v.mass_kg * v.gravity_m_s2 / 4.0 / v.thrust_max_N)


def test_each_step_carries_the_sensors_the_truth_and_the_gps_at_their_rates(tmp_path):
    steps = ATTITUDE_HZ + 100  # 1.2 s
    plant, port = _plant("--scenario", "seed_gps", "--duration", repr(steps / ATTITUDE_HZ),
                         "--summary", str(tmp_path / "s.json"))
    client = None
    try:
        client = Px4Client(port)
        u = _hover_u()
        got = []
        for tick in range(steps + 1):
            step = client.step()
            got.append(step)
            if tick < steps:
                client.answer(_sensor(step).time_usec, [u] * 4)
        assert plant.wait(WAIT_S) == 0
    finally:
        if client is not None:
            client.close()
        plant.stop()
    mag_ticks, baro_ticks, gps_ticks = [], [], []
    for tick, step in enumerate(got):
        sensor = _sensor(step)
        t = tick * 1_000_000 // ATTITUDE_HZ
        assert sensor.time_usec == t  # simulation time: the flight controller's clock
        kinds = [m.get_type() for m in step]
        assert kinds.count("HIL_STATE_QUATERNION") == 1 and kinds.count("HIL_SENSOR") == 1
        assert set(kinds) <= {"HIL_GPS", "HIL_STATE_QUATERNION", "HIL_SENSOR"}, kinds
        truth = next(m for m in step if m.get_type() == "HIL_STATE_QUATERNION")
        assert truth.time_usec == t
        assert abs(math.sqrt(sum(q * q for q in truth.attitude_quaternion)) - 1.0) < 1e-6
        flags = sensor.fields_updated
        if tick == 0:  # the IMU covers the period before a step: none at t = 0
            assert flags & HIL_SENSOR_IMU == 0 and sensor.zacc == 0.0
            continue
        assert flags & HIL_SENSOR_IMU == HIL_SENSOR_IMU  # the IMU every step
        assert flags & ~(HIL_SENSOR_IMU | HIL_SENSOR_MAG | HIL_SENSOR_BARO) == 0  # no reset
        assert flags & HIL_SENSOR_MAG in (0, HIL_SENSOR_MAG)
        assert flags & HIL_SENSOR_BARO in (0, HIL_SENSOR_BARO)
        if tick > 50:  # the rotors spun up (5 ms lag) to hover: the accelerometer reads -g
            assert -11.0 < sensor.zacc < -8.5
        if flags & HIL_SENSOR_MAG:
            mag_ticks.append(tick)
            assert 0.3 < math.sqrt(sensor.xmag ** 2 + sensor.ymag ** 2 + sensor.zmag ** 2) < 0.6
        else:
            assert sensor.xmag == sensor.ymag == sensor.zmag == 0.0
        if flags & HIL_SENSOR_BARO:
            baro_ticks.append(tick)
            assert 900.0 < sensor.abs_pressure < 1000.0 and sensor.temperature == 15.0
            assert abs(sensor.pressure_alt - truth.alt / 1000.0) < 1.0
        if "HIL_GPS" in kinds:
            gps_ticks.append(tick)
            gps = next(m for m in step if m.get_type() == "HIL_GPS")
            assert gps.fix_type == 3 and gps.satellites_visible > 0
            assert abs(gps.lat - truth.lat) < 2000 and abs(gps.alt - truth.alt) < 2000
    assert np.all(np.diff(mag_ticks) == ATTITUDE_HZ // 100) and len(mag_ticks) >= 119
    assert np.all(np.diff(baro_ticks) == ATTITUDE_HZ // 50) and len(baro_ticks) >= 59
    # seed_gps: 5 Hz, delivered 120 ms after the fix
    assert np.all(np.diff(gps_ticks) == ATTITUDE_HZ // 5) and len(gps_ticks) == 6
    assert gps_ticks[0] == round(0.12 * ATTITUDE_HZ)
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["px4_api"]["lockstep"] is True
    assert summary["px4_api"]["actuator_messages"] == steps
    assert summary["px4_api"]["heartbeats"] == 1
    assert summary["duplicate_datagrams"] == 0 and summary["rx_errors"] == 0


def test_a_step_with_no_sensor_due_still_sends_its_hil_sensor_the_clock(tmp_path):
    # IMU only, with an outage at ticks 2 and 3: those and tick 0 have nothing to carry
    spec = tmp_path / "imu_only.toml"
    spec.write_text('base = "seed_gps"\n[sensors.mag]\nenabled = false\n'
                    '[sensors.baro]\nenabled = false\n'
                    '[sensors.imu]\noutages_s = [[0.004, 0.008]]\n')
    plant, port = _plant("--scenario", str(spec), "--duration", "0.01")
    client = None
    try:
        client = Px4Client(port)
        flags = []
        for _ in range(6):
            sensor = _sensor(client.step())
            flags.append(sensor.fields_updated)
            client.answer(sensor.time_usec, [_hover_u()] * 4)
    finally:
        if client is not None:
            client.close()
        plant.stop()
    assert flags == [0, HIL_SENSOR_IMU, 0, 0, HIL_SENSOR_IMU, HIL_SENSOR_IMU]


def test_lockstep_no_step_without_the_answer_to_its_stamp(tmp_path):
    plant, port = _plant("--scenario", "seed_gps", "--duration", "0.01",
                         "--summary", str(tmp_path / "s.json"))
    client = None
    try:
        client = Px4Client(port)
        first = _sensor(client.step())
        assert first.time_usec == 0
        assert not client.readable(QUIET_S)  # unanswered: the simulation waits
        client.answer(12345, [_hover_u()] * 4)  # an answer to another stamp does not step it
        assert not client.readable(QUIET_S)
        client.answer(0, [_hover_u()] * 4)
        assert _sensor(client.step()).time_usec == 2000
        assert not client.readable(QUIET_S)
        client.answer(2000, [_hover_u()] * 4)
        assert _sensor(client.step()).time_usec == 4000
        client.answer(4000, [_hover_u()] * 4)
        assert _sensor(client.step()).time_usec == 6000
    finally:
        if client is not None:
            client.close()
        plant.stop()
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["duplicate_datagrams"] == 1 and summary["sim_time_s"] == pytest.approx(0.006)


def test_thrust_is_thrust_max_times_the_command_squared(tmp_path):
    # seed_gps's vehicle without its motor lag: the thrust of a step is the command's at once
    spec = tmp_path / "no_lag.toml"
    spec.write_text('base = "seed_gps"\n[vehicle]\nmotor_time_constant_s = 0.0\n')
    vehicle = load_scenario(spec).vehicle
    t_max = vehicle.thrust_max_N
    armed = (0.3, 0.5, 0.7, 1.4)  # the last beyond 1: clipped
    commands = ([(armed, True)] * 5 + [((0.9, 0.9, 0.9, 0.9), False)] * 3  # disarmed: 0
                + [((-0.2, 0.5, 0.5, 0.5), True)] * 2  # below 0: clipped to 0
                + [((math.nan, 0.5, 0.5, 0.5), True)])  # not a number: that rotor stops
    plant, port = _plant("--scenario", str(spec), "--duration", repr(len(commands) / 500),
                         "--samples", str(tmp_path / "p.npz"),
                         "--summary", str(tmp_path / "s.json"))
    client = None
    try:
        client = Px4Client(port)
        for controls, is_armed in commands:
            client.answer(_sensor(client.step()).time_usec, controls, armed=is_armed)
        client.step()
        assert plant.wait(WAIT_S) == 0
    finally:
        if client is not None:
            client.close()
        plant.stop()
    samples = np.load(tmp_path / "p.npz")
    m = allocation_matrix(vehicle.arm_length_m, vehicle.yaw_moment_coeff_m)
    for k, (controls, is_armed) in enumerate(commands):
        u = np.clip(np.nan_to_num(np.float32(controls), nan=0.0), 0.0, 1.0).astype(float)
        f = t_max * u * u if is_armed else np.zeros(4)
        wrench = m @ f
        # the sample of tick k + 1 holds the wrench applied over step k
        assert samples["thrust_N"][k + 1] == pytest.approx(wrench[0], rel=1e-12, abs=1e-12)
        assert samples["torque_Nm"][k + 1] == pytest.approx(wrench[1:], rel=1e-9, abs=1e-12)
    assert samples["thrust_N"][1] == pytest.approx(t_max * (0.09 + 0.25 + 0.49 + 1.0), rel=1e-6)
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["bad_actuators"] == 1


def test_rotor_fractions_are_the_clipped_command_squared_and_zero_when_disarmed():
    assert rotor_fractions((0.5, 0.0, 1.0, 2.0) + (0.7,) * 12, True) == (0.25, 0.0, 1.0, 1.0)
    assert rotor_fractions((0.5, 0.5, 0.5, 0.5), False) == (0.0, 0.0, 0.0, 0.0)
    f = rotor_fractions((math.inf, -1.0, 0.1, math.nan), True)
    assert math.isnan(f[0]) and f[1] == 0.0 and f[2] == pytest.approx(0.01) and math.isnan(f[3])


def test_a_free_running_flight_controller_is_not_waited_for(tmp_path):
    plant, port = _plant("--scenario", "seed_gps", "--duration", "0.02", "--speed", "1",
                         "--summary", str(tmp_path / "s.json"))
    client = None
    try:
        client = Px4Client(port)
        client.answer(_sensor(client.step()).time_usec, [_hover_u()] * 4, lockstep=False)
        stamps = [_sensor(client.step()).time_usec for _ in range(10)]  # unanswered, they come
        assert stamps == [2000 * (k + 1) for k in range(10)]
        plant.wait_for_line(r"runs free \(no lockstep flag\)", WAIT_S)
        assert plant.wait(WAIT_S) == 0
    finally:
        if client is not None:
            client.close()
        plant.stop()
    assert json.loads((tmp_path / "s.json").read_text())["px4_api"]["lockstep"] is False


def test_a_closed_connection_is_a_lost_link():
    plant, port = _plant("--scenario", "seed_gps")
    try:
        client = Px4Client(port)
        client.step()
        client.close()
        plant.wait_for_line(r"link lost: it closed the connection at t = 0.000 s", WAIT_S)
        assert plant.wait(WAIT_S) == 3
    finally:
        plant.stop()


def test_the_default_port_is_4560_plus_the_instance_and_one_controller_only():
    with free_instance() as instance:
        plant = Child("sitl-plant", python_module(
            "sitl_plant", "--px4-api", "--scenario", "seed_gps", "--instance", str(instance)),
            echo=False)
        client = None
        try:
            m = plant.wait_for_line(TCP_LINE, WAIT_S)
            assert (m.group(1), int(m.group(2))) == ("127.0.0.1", 4560 + instance)
            client = Px4Client(4560 + instance)
            client.step()
            with pytest.raises(OSError):  # it listens for one flight controller only
                socket.create_connection(("127.0.0.1", 4560 + instance), timeout=WAIT_S).close()
        finally:
            if client is not None:
                client.close()
            plant.stop()


@pytest.mark.parametrize("scenario, why", [
    ("seed", r"needs a bounded actuator model .* PX4's rotor commands live in \[0, 1\]"),
    ("quad_x", r"needs sensors \(\[sensors.imu\] at least\): PX4's simulator API is sensor "
               r"messages"),
])
def test_scenarios_the_api_cannot_serve_are_refused(scenario, why):
    done = subprocess.run([sys.executable, "-m", "sitl_plant", "--px4-api", "--port", "0",
                           "--scenario", scenario], capture_output=True, text=True,
                          timeout=WAIT_S)
    assert done.returncode == 2
    assert done.stdout == ""
    assert re.search(r"sitl-plant: error: scenario " + scenario + ": --px4-api " + why,
                     done.stderr), done.stderr


def test_sitl_demo_px4_api_refuses_the_seed_with_the_reason(tmp_path):
    done = subprocess.run([sys.executable, "-c", SITL_MAIN, "demo", "--px4-api", "--quiet",
                           "--out", str(tmp_path)], capture_output=True, text=True,
                          timeout=WAIT_S)
    assert done.returncode == 2
    assert "sitl: error: scenario seed: --px4-api needs a bounded actuator model" in done.stderr


# --- acceptance: the pair over PX4's protocol flies seed_gps as over its own link -------------

OWN_LINK_SEED_GPS = {"max_pos_err_after_3s_m": 0.07176, "rms_pos_err_after_5s_m": 0.04892,
                     "tau_step_rms_after_3s_Nm": 0.2414}
"""``sitl demo --scenario seed_gps`` over this project's UDP link (measured 2026-12-15; README,
"Flying on sensors", has the in-process figures 71.5 mm, 48.4 mm, 0.235)."""
RELATIVE_TOLERANCE = {"max_pos_err_after_3s_m": 0.15, "rms_pos_err_after_5s_m": 0.05,
                      "tau_step_rms_after_3s_Nm": 0.15}
"""Within the noise: the same sensor seed, so the same GPS error dominates both (46.6 mm RMS);
what differs: over PX4's API the autopilot flies the trajectory onboard (it holds no clock for a
ground station) where the own link's demo streams it from ``gcs lissajous`` at 50 Hz, and the
rotor command goes through THR_MDL_FAC = 1 and the plant's u² in float32. Measured
(2026-12-15): 71.4 mm, 48.4 mm, 0.235 N m."""


def test_seed_gps_over_px4_protocol_flies_as_over_the_own_link(tmp_path):
    from sitl.demo import run_demo
    metrics, _ = run_demo("seed_gps", echo=False, workdir=tmp_path, px4_api=True)
    assert metrics["transport"] == "px4-api" and metrics["lost_datagrams"] == 0
    for key, own in OWN_LINK_SEED_GPS.items():
        assert metrics[key] == pytest.approx(own, rel=RELATIVE_TOLERANCE[key]), (key, metrics)


def test_sitl_run_px4_api_starts_the_pair_over_tcp():
    sitl = Child("sitl", [sys.executable, "-u", "-c", SITL_MAIN, "run", "--px4-api",
                          "--free-ports", "--scenario", "ground", "--cpu", "none", "--speed",
                          "0"], echo=False)
    want = [r"flight controller connected from tcp 127\.0\.0\.1:\d+",
            r"sitl: the pair talks PX4's simulator API over tcp 127\.0\.0\.1:\d+",
            r"sitl: pair running"]
    try:
        deadline = time.monotonic() + WAIT_S  # the three lines, in whichever order they come
        while not all(any(re.search(w, line) for line in sitl.output) for w in want):
            assert time.monotonic() < deadline and sitl.alive(), "".join(sitl.output)
            time.sleep(0.05)
        assert sitl.alive()
    finally:
        assert sitl.stop() == 0
