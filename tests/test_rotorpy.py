"""The test nothing here wrote: rotorpy 3.0.0's PX4Multirotor (its own integrator, IMU, drag and
ground, unmodified) flown by the autopilot over PX4's simulator API. Needs the interop extra
(``pip install -e '.[interop]'``): skipped without it, failed under CI=true. Marker
``interop``, deselected by default (pyproject's addopts): ``pytest -m interop
tests/test_rotorpy.py``; rerun by hand with ``python -m tests.rotorpy_flight`` (prints the
figures).

- ``test_rotorpy_body_rates_are_flu``: the departure from PX4's protocol the autopilot works
  around, shown on rotorpy's own bytes: HIL_STATE_QUATERNION's pitchspeed and yawspeed have the
  opposite sign of the HIL_SENSOR gyro's FRD rates (rotorpy sends its FLU body rates there),
  roll agrees. The autopilot's rates come from the gyro only.
- ``test_rotorpy_flight``: arm, take off to 2.5 m, hover 10 s within 5 cm, the seed's
  Lissajous (RMS after 5 s <= 2 cm), land, disarm; measured on rotorpy's own state.
"""

from __future__ import annotations

import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from tests.helpers import missing_dependency
from tests.rotorpy_flight import PY, Proc, fly

pytestmark = pytest.mark.interop

try:
    import rotorpy.vehicles.px4_multirotor  # noqa: F401
    MISSING = None
except ImportError as exc:  # checked in each test: a deselected module must not fail CI
    MISSING = f"rotorpy[px4]==3.0.0 (the interop extra) is not installed: {exc}"


@pytest.fixture(autouse=True)
def rotorpy_installed():
    if MISSING is not None:
        missing_dependency(MISSING)

HOVER_MAX_M = 0.05
LISSAJOUS_RMS_M = 0.02


@pytest.mark.timeout(120)
def test_rotorpy_body_rates_are_flu(tmp_path):
    sim = Proc([PY, "-m", "sitl.rotorpy_sim", "--port", "0", "--z0", "5", "--no-ground"],
               "rotorpy", tmp_path)
    sock = None
    try:
        port = int(sim.wait_line(r"ROTORPY_LISTENING \S+ (\d+)", 60.0).group(1))
        sock = socket.create_connection(("127.0.0.1", port), timeout=10.0)
        sock.settimeout(10.0)
        mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        parser = mavlink2.MAVLink(None)
        sock.sendall(mav.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR,
                                          mavlink2.MAV_AUTOPILOT_PX4, 0, 0, 0).pack(mav))
        # hover commands (0.70036) with front rotors and the CCW pair up: nose-up pitch and yaw
        u = [0.78, 0.72, 0.74, 0.68] + [0.0] * 12
        pairs = []
        state = None
        deadline = time.monotonic() + 60.0
        while len(pairs) < 100 and time.monotonic() < deadline:
            for msg in parser.parse_buffer(sock.recv(65536)) or []:
                if msg.get_type() == "HIL_STATE_QUATERNION":
                    state = msg
                elif msg.get_type() == "HIL_SENSOR":
                    sock.sendall(mav.hil_actuator_controls_encode(msg.time_usec, u, 128, 1)
                                 .pack(mav))
                    if state is not None and state.time_usec == msg.time_usec:
                        pairs.append(((msg.xgyro, msg.ygyro, msg.zgyro),
                                      (state.rollspeed, state.pitchspeed, state.yawspeed)))
        assert len(pairs) == 100, "rotorpy did not step"
        gyro, sent = pairs[-1]
        print(f"rotorpy after 0.4 s: HIL_SENSOR gyro (FRD) {gyro}, HIL_STATE_QUATERNION "
              f"rates {sent}")
        assert abs(gyro[1]) > 0.05 and abs(gyro[2]) > 0.02  # the commands turned it
        # pitch and yaw: opposite signs, same size (FLU, not FRD); gyro noise ~0.0016 rad/s
        assert sent[1] == pytest.approx(-gyro[1], abs=0.01)
        assert sent[2] == pytest.approx(-gyro[2], abs=0.01)
        assert sent[0] == pytest.approx(gyro[0], abs=0.01)
    finally:
        if sock is not None:
            sock.close()
        sim.stop()


@pytest.mark.timeout(900)
def test_rotorpy_flight(tmp_path):
    figures = fly(tmp_path)
    print(f"rotorpy flight ({figures.integrator}): hover max {figures.hover_max_error_m * 100:.2f}"
          f" cm (RMS {figures.hover_rms_error_m * 100:.2f} cm), Lissajous RMS after 5 s "
          f"{figures.lissajous_rms_m * 100:.2f} cm (max {figures.lissajous_max_m * 100:.2f} cm),"
          f" {figures.motor_off_steps} steps rotorpy flew with its motors off (no answer within "
          f"its 10 ms), {figures.sim_time_s:.1f} s simulated in {figures.wall_time_s:.1f} s")
    assert figures.landed, "no clean landing and disarm (see autopilot.log)"
    assert figures.hover_max_error_m <= HOVER_MAX_M
    assert figures.lissajous_rms_m <= LISSAJOUS_RMS_M
