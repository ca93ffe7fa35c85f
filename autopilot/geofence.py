"""The geofence: a cylinder about home that position targets must stay inside, and the hard
limits every target must keep, fence or no fence. Pure.

PX4's two limits (``GF_MAX_HOR_DIST``, ``GF_MAX_VER_DIST``; 0 turns a limit off):

- horizontal: the target's distance from home in the x-y (north-east) plane, m;
- vertical: the target's height above home, m (NED: home z minus target z). Below home is not
  limited here (the ground is).

Positions are NED metres in the local frame, shape (3,). A component that is NaN ("not set",
e.g. a target whose type_mask ignores x and y) is not checked: a velocity-only target has no
position to fence. PX4 fences the vehicle's own position as well; this autopilot only refuses
targets (and takeoff altitudes) that lie outside, so a vehicle inside never flies out on a
ground station's command.

The hard limits (``out_of_range``, ``altitude_out_of_range``) hold with the fence off (PX4 has
no such check): a finite but absurd target (1e38 m, 1e38 m/s) is no flight plan, and flown it
would drive the cascade to its limits. MAVLink carries positions as float32, whose resolution
(the ulp) is 2**-10 m = 0.98 mm from 8192 m to 16384 m, 7.8 mm at 100 km and 1 m at 1e7 m: a
target more than ``MAX_TARGET_DISTANCE_M`` (10 km) from home could no longer be given, nor its
tracking shown (LOCAL_POSITION_NED is float32 too), to the seed's 1 mm; the fence parameters
go up to the same 10 km. Speeds and accelerations are bounded far above any multicopter (PX4's
MPC_XY_VEL_MAX is at most 20 m/s, MPC_ACC_HOR_MAX at most 15 m/s^2; the seed's 3 kg vehicle
with 4 x 25 N of thrust accelerates at most 33 m/s^2), so no real stream is refused.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

MAX_TARGET_DISTANCE_M = 10_000.0
"""The farthest a target (or a takeoff altitude) may lie from home, m, geofence or not: float32
positions resolve 0.98 mm there (see the module docstring)."""
MAX_TARGET_SPEED_M_S = 100.0
"""The largest speed a target may ask for, m/s (360 km/h: beyond any multicopter)."""
MAX_TARGET_ACCEL_M_S2 = 100.0
"""The largest acceleration a target may ask for, m/s^2 (about 10 g)."""
MAX_TARGET_YAW_RAD = 2000.0 * math.pi
"""The largest yaw a target may give, rad (a thousand turns either way, for a ground station
that sends an unwrapped heading): float32 resolves it to 0.0005 rad; beyond, the heading flown
would be whatever the rounding left (1e38 rad is no heading at all)."""


def _norm_set(values: Sequence[float]) -> float | None:
    """The Euclidean norm of the components that are set (not NaN); None when none is."""
    if len(values) == 3:  # (3,), the one shape used: in line, the same sum of the same squares
        a, b, c = values
        if not (math.isnan(a) or math.isnan(b) or math.isnan(c)):
            return math.sqrt(sum((a * a, b * b, c * c)))
    parts = [v * v for v in values if not math.isnan(v)]
    return math.sqrt(sum(parts)) if parts else None


def out_of_range(home_m: Sequence[float], position_m: Sequence[float],
                 velocity_m_s: Sequence[float], acceleration_m_s2: Sequence[float],
                 yaw_rad: float = math.nan) -> str | None:
    """None when a target keeps the hard limits; else the reason. Applies with the fence off.

    home_m : (3,) NED, m. position_m (3,) m, velocity_m_s (3,) m/s, acceleration_m_s2 (3,)
    m/s^2, yaw_rad (rad) : the target's, NED, NaN for a component not set (it is not checked).
    The distance from home is over the position components that are set.
    """
    offset = (position_m[0] - home_m[0], position_m[1] - home_m[1],
              position_m[2] - home_m[2])  # NaN where not set
    distance, speed, accel = (_norm_set(offset), _norm_set(velocity_m_s),
                              _norm_set(acceleration_m_s2))
    if distance is not None and distance > MAX_TARGET_DISTANCE_M:
        return f"target {distance:.3g} m from home, beyond {MAX_TARGET_DISTANCE_M:g} m"
    if speed is not None and speed > MAX_TARGET_SPEED_M_S:
        return f"speed {speed:.3g} m/s, beyond {MAX_TARGET_SPEED_M_S:g} m/s"
    if accel is not None and accel > MAX_TARGET_ACCEL_M_S2:
        return f"acceleration {accel:.3g} m/s^2, beyond {MAX_TARGET_ACCEL_M_S2:g} m/s^2"
    if abs(yaw_rad) > MAX_TARGET_YAW_RAD:  # (False for NaN)
        return f"yaw {yaw_rad:.3g} rad, beyond {MAX_TARGET_YAW_RAD:.4g} rad"
    return None


def altitude_out_of_range(altitude_m: float) -> str | None:
    """None when a climb to ``altitude_m`` above home keeps MAX_TARGET_DISTANCE_M."""
    if abs(altitude_m) > MAX_TARGET_DISTANCE_M:
        return (f"Takeoff to {altitude_m:.3g} m above home: beyond {MAX_TARGET_DISTANCE_M:g} m")
    return None


def violation(home_m: Sequence[float], target_m: Sequence[float], max_hor_m: float,
              max_ver_m: float) -> str | None:
    """None when ``target_m`` lies inside the fence about ``home_m``; else the reason.

    home_m, target_m : (3,) NED, m. max_hor_m, max_ver_m : the limits, m (<= 0: off).
    """
    dx, dy = target_m[0] - home_m[0], target_m[1] - home_m[1]
    if max_hor_m > 0.0 and not (math.isnan(dx) or math.isnan(dy)):
        hor = math.hypot(dx, dy)
        if hor > max_hor_m:
            return (f"Geofence: target {hor:.1f} m from home, beyond GF_MAX_HOR_DIST "
                    f"{max_hor_m:g} m")
    up = home_m[2] - target_m[2]
    if max_ver_m > 0.0 and not math.isnan(up) and up > max_ver_m:
        return (f"Geofence: target {up:.1f} m above home, beyond GF_MAX_VER_DIST "
                f"{max_ver_m:g} m")
    return None


def altitude_violation(altitude_m: float, max_ver_m: float) -> str | None:
    """None when a climb to ``altitude_m`` above home stays inside the vertical limit."""
    if max_ver_m > 0.0 and altitude_m > max_ver_m:
        return (f"Takeoff to {altitude_m:g} m above home: beyond GF_MAX_VER_DIST "
                f"{max_ver_m:g} m")
    return None
