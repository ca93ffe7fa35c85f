"""Sensor samples: what the plant's sensor models measure and the onboard estimator fuses.

SI units, frames in the names' docstrings: positions and velocities in the local NED frame
whose origin is the home (``autopilot.codec.PX4_SITL_HOME``), body vectors in FRD, quaternions
scalar-last (x, y, z, w) body FRD -> NED. Times are simulation microseconds (the plant's clock).
The codec converts each sample to its MAVLink message and back (degE7, mm, cm/s, hPa, gauss) at
the wire's precision; the models and the estimator never see the wire's units.
"""

from __future__ import annotations

from dataclasses import dataclass

from autopilot.frozen import slot_init
from autopilot.quaternion import Quat
from autopilot.vec import Vec3


@slot_init
@dataclass(frozen=True, slots=True)
class ImuSample:
    """One accelerometer + gyroscope sample, integrated over the attitude period that ends at
    ``time_usec`` (as PX4's integrated IMU: delta velocity and delta angle over ``dt_s``).

    specific_force_m_s2 : (3,) FRD, mean non-gravitational acceleration over the period (the
        accelerometer: −g·R^T e3 at rest on level ground, i.e. (0, 0, −9.81))
    body_rate_rad_s : (3,) FRD, mean body rate over the period (delta angle / dt_s)
    dt_s : the period the sample covers (s)
    """

    time_usec: int
    specific_force_m_s2: Vec3
    body_rate_rad_s: Vec3
    dt_s: float


@slot_init
@dataclass(frozen=True, slots=True)
class MagSample:
    """Magnetometer: the earth field in the body frame. field_gauss : (3,) FRD, gauss."""

    time_usec: int
    field_gauss: Vec3


@slot_init
@dataclass(frozen=True, slots=True)
class BaroSample:
    """Barometer. pressure_hPa : static pressure (hPa = mbar); altitude_m : the pressure
    altitude above mean sea level it implies (m, up); temperature_degC."""

    time_usec: int
    pressure_hPa: float
    altitude_m: float
    temperature_degC: float


@slot_init
@dataclass(frozen=True, slots=True)
class GpsSample:
    """A GPS fix, delivered at ``time_usec`` and measured ``delay`` earlier (the receiver's
    latency; the estimator knows it only as its EKF2_GPS_DELAY parameter, as PX4's does).

    position_m : (3,) NED relative to the home (the codec maps it to lat/lon degE7, alt mm AMSL)
    velocity_m_s : (3,) NED
    eph_m, epv_m : the receiver's stated 1σ horizontal / vertical position accuracy (m)
    fix_type : GPS_FIX_TYPE (3 = 3D fix; 0/1 = none); satellites : number visible
    """

    time_usec: int
    position_m: Vec3
    velocity_m_s: Vec3
    eph_m: float
    epv_m: float
    fix_type: int = 3
    satellites: int = 10


@slot_init
@dataclass(frozen=True, slots=True)
class MocapSample:
    """A motion-capture pose, captured at ``time_usec`` (the stamp is the capture time; it
    arrives a latency later) in the arena frame, which is the local NED frame.

    position_m : (3,) NED; attitude : (4,) (x, y, z, w) body FRD -> NED
    position_sigma_m, attitude_sigma_rad : the stated 1σ per axis
    """

    time_usec: int
    position_m: Vec3
    attitude: Quat
    position_sigma_m: float
    attitude_sigma_rad: float


@slot_init
@dataclass(frozen=True, slots=True)
class SensorFrame:
    """What the plant's sensors deliver with the state of one attitude tick: the IMU sample
    always (when an IMU is fitted), the others when one is due at this tick (else None)."""

    imu: ImuSample | None = None
    mag: MagSample | None = None
    baro: BaroSample | None = None
    gps: GpsSample | None = None
    mocap: MocapSample | None = None
