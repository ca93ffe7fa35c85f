"""The geofence: a cylinder about home that position targets must stay inside. Pure.

PX4's two limits (``GF_MAX_HOR_DIST``, ``GF_MAX_VER_DIST``; 0 turns a limit off):

- horizontal: the target's distance from home in the x-y (north-east) plane, m;
- vertical: the target's height above home, m (NED: home z minus target z). Below home is not
  limited here (the ground is).

Positions are NED metres in the local frame, shape (3,). A component that is NaN ("not set",
e.g. a target whose type_mask ignores x and y) is not checked: a velocity-only target has no
position to fence. PX4 fences the vehicle's own position as well; this autopilot only refuses
targets (and takeoff altitudes) that lie outside, so a vehicle inside never flies out on a
ground station's command.
"""

from __future__ import annotations

import math
from collections.abc import Sequence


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
