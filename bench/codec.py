"""The codec's per-step work, in microseconds per call (``timeit``, best of 5 repeats).

    python bench/codec.py [--number N]

The datagrams of a lockstep step as the pair exchanges them: the plant's state (ODOMETRY +
HIL_SENSOR) and the autopilot's HIL_ACTUATOR_CONTROLS, decoded through the general path
(``Codec.parse`` builds pymavlink message objects, then ``decode_odometry`` /
``decode_actuators``) and through the per-step fast decoders the processes use
(``decode_state_datagram`` / ``decode_actuators_datagram``), and encoded: the state by the
general encoders and by the plant's ``encode_state_datagram``, the actuators (armed, four
rotors) as the autopilot does at every step.
Both decode paths give the same values (``tests/test_codec.py``).

The sensor world's datagram (``decode_sim_datagram``, ``tests/test_codec_sensors.py``) in two
shapes: the common tick (truth ODOMETRY + an IMU HIL_SENSOR) and the fullest one (truth +
HIL_SENSOR with IMU, magnetometer and barometer + HIL_GPS + motion-capture ODOMETRY), against
the general path (``parse`` + ``decode_sim_messages``), and its encoder.
"""

from __future__ import annotations

import argparse
import sys
import timeit
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from autopilot import quaternion as quat  # noqa: E402
from autopilot.codec import Codec, encode_state_datagram  # noqa: E402
from autopilot.estimation.samples import (BaroSample, GpsSample, ImuSample, MagSample,  # noqa: E402
                                          MocapSample, SensorFrame)
from sitl_plant.plant import make_plant  # noqa: E402
from sitl_plant.scenario import load_scenario  # noqa: E402


def cases() -> dict:
    plant_codec, ap_codec = Codec(1, 0), Codec(1, 1)
    st = make_plant(load_scenario("seed")).state
    state = (plant_codec.encode_odometry(2000, st)
             + plant_codec.encode_hil_sensor(2000, st.specific_force_m_s2, st.body_rate_rad_s))
    actuators = ap_codec.encode_actuators(2000, (0.3, 0.3, 0.3, 0.3), True, lockstep=True)
    imu = ImuSample(2000, st.specific_force_m_s2, st.body_rate_rad_s, 0.002)
    full = SensorFrame(imu, MagSample(2000, (0.21, 0.017, 0.43)),
                       BaroSample(2000, 955.1, 488.9, 15.0),
                       GpsSample(1800, (1.0, -2.0, -3.0), (0.5, 0.1, -0.2), 0.8, 1.2),
                       MocapSample(1900, (1.0, -2.0, -3.0), quat.IDENTITY, 0.001, 0.01))
    imu_tick = plant_codec.encode_odometry(2000, st) + plant_codec.encode_sensor_frame(
        2000, SensorFrame(imu))
    full_tick = (plant_codec.encode_odometry(2000, st)
                 + plant_codec.encode_sensor_frame(2000, full))
    return {
        "state: parse + decode_odometry": lambda: Codec.decode_odometry(ap_codec.parse(state)[0]),
        "state: decode_state_datagram": lambda: Codec.decode_state_datagram(state),
        "actuators: parse + decode_actuators":
            lambda: Codec.decode_actuators(plant_codec.parse(actuators)[0]),
        "actuators: decode_actuators_datagram": lambda: Codec.decode_actuators_datagram(actuators),
        "state: encode (ODOMETRY + HIL_SENSOR)":
            lambda: (plant_codec.encode_odometry(2000, st) + plant_codec.encode_hil_sensor(
                2000, st.specific_force_m_s2, st.body_rate_rad_s)),
        "state: encode_state_datagram (the plant's per-step encoder, the same bytes)":
            lambda: encode_state_datagram(plant_codec, 2000, st),
        "actuators: encode": lambda: ap_codec.encode_actuators(2000, (0.3, 0.3, 0.3, 0.3), True,
                                                               lockstep=True),
        "sim (truth + IMU): parse + decode_sim_messages":
            lambda: Codec.decode_sim_messages(ap_codec.parse(imu_tick), 0.002),
        "sim (truth + IMU): decode_sim_datagram":
            lambda: Codec.decode_sim_datagram(imu_tick, 0.002),
        "sim (truth + IMU + mag + baro + GPS + mocap): parse + decode_sim_messages":
            lambda: Codec.decode_sim_messages(ap_codec.parse(full_tick), 0.002),
        "sim (truth + IMU + mag + baro + GPS + mocap): decode_sim_datagram":
            lambda: Codec.decode_sim_datagram(full_tick, 0.002),
        "sim: encode (ODOMETRY + encode_sensor_frame, IMU)":
            lambda: (plant_codec.encode_odometry(2000, st)
                     + plant_codec.encode_sensor_frame(2000, SensorFrame(imu))),
        "sim: encode (ODOMETRY + encode_sensor_frame, all parts)":
            lambda: (plant_codec.encode_odometry(2000, st)
                     + plant_codec.encode_sensor_frame(2000, full)),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench/codec.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--number", type=int, default=20000, help="calls per repeat (default 20000)")
    args = p.parse_args(argv)
    print("| call | µs |\n|---|---|")
    for name, fn in cases().items():
        best = min(timeit.repeat(fn, number=args.number, repeat=5)) / args.number
        print(f"| {name} | {best * 1e6:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
