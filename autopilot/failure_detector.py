"""PX4's attitude failure detector: roll or pitch beyond a limit for longer than a trigger time.

A pure class (no clock, no parameters of its own, no I/O): the commander calls
``FailureDetector.update(now_s, attitude, limits)`` once per step with the measured attitude and
reads whether the vehicle has turned over. What the commander then does (lockdown, flight
termination or a warning) is ``autopilot.commander``'s business.

What PX4 does, and what this reproduces (``src/modules/commander/failure_detector/
FailureDetector.cpp``, ``updateAttitudeStatus``, and ``failure_detector_params.yaml``, in the
PX4 releases that have FD_FAIL_P; read through the PX4-Autopilot repository):

- roll and pitch are the Euler angles of the attitude, ``matrix::Eulerf(Quatf(attitude.q))``:
  the Tait-Bryan z-y-x angles, pitch in [-90°, 90°], roll in (-180°, 180°] (so upside down
  is a roll of ±180°); at pitch ±90° PX4's ``Eulerf`` sets roll to 0 (gimbal lock), and so
  does ``roll_pitch_deg`` here;
- the roll check fails while |roll| > FD_FAIL_R, the pitch check while |pitch| > FD_FAIL_P
  (degrees, 60 by default; a limit of 0 disables its check), each through its own hysteresis
  (``systemlib::Hysteresis``, ``set_hysteresis_time_from(false, TTRI)``): a check is flagged
  once it has failed continuously for at least its trigger time (FD_FAIL_R_TTRI,
  FD_FAIL_P_TTRI, 0.3 s by default), measured from the first failing sample; a passing sample
  clears the flag and restarts the time at once;
- times are whole microseconds (PX4's ``hrt_abstime``), so the comparison ``elapsed >= TTRI``
  has no rounding: with samples every 2 ms from t0, a 0.3 s trigger time flags at t0 + 0.300 s.

Note: PX4's main branch of 2026 replaces the two Euler checks by one tilt-error check
(``FD_FAIL_R`` becomes the largest angle between the vehicle's tilt and the attitude
setpoint's, ``FD_FAIL_R_TTRI`` defaults to 1 s, ``FD_FAIL_P`` is gone;
``FailureDetectorTiltTest.cpp``). This module follows the released behaviour the parameter
names here describe.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.quaternion import Quat

GIMBAL_LOCK_RAD = 1e-3
"""PX4's ``Eulerf`` from a rotation matrix: within this of pitch ±90° roll is set to 0."""


def roll_pitch_deg(attitude: Quat) -> tuple[float, float]:
    """(roll, pitch) in degrees of a body-to-NED attitude (x, y, z, w), as PX4's
    ``matrix::Eulerf`` computes them from the rotation matrix (z-y-x Tait-Bryan angles)."""
    x, y, z, w = attitude
    r20 = 2.0 * (x * z - w * y)              # R[2][0] of the body-to-NED matrix
    r21 = 2.0 * (y * z + w * x)
    r22 = w * w - x * x - y * y + z * z
    pitch = math.asin(max(-1.0, min(1.0, -r20)))
    if abs(pitch - math.pi / 2) < GIMBAL_LOCK_RAD or abs(pitch + math.pi / 2) < GIMBAL_LOCK_RAD:
        roll = 0.0
    else:
        roll = math.atan2(r21, r22)
    return math.degrees(roll), math.degrees(pitch)


class Hysteresis:
    """PX4's ``systemlib::Hysteresis`` with a delay on false -> true only: the state turns true
    once the requested state has been true for ``delay_us`` (inclusive), and false at once."""

    def __init__(self) -> None:
        self.state = False
        self._requested = False
        self._since_us = 0

    def update(self, requested: bool, now_us: int, delay_us: int) -> bool:
        if requested != self.state:
            if requested != self._requested:
                self._requested = requested
                self._since_us = now_us
        else:
            self._requested = self.state
        if self._requested != self.state:
            if not self._requested or now_us - self._since_us >= delay_us:
                self.state = self._requested
        return self.state

    def reset(self) -> None:
        self.state = self._requested = False


@dataclass(frozen=True, slots=True)
class FailureLimits:
    """FD_FAIL_R, FD_FAIL_P (deg; 0 disables that check), FD_FAIL_R_TTRI, FD_FAIL_P_TTRI (s)."""

    roll_deg: float = 60.0
    pitch_deg: float = 60.0
    roll_trigger_s: float = 0.3
    pitch_trigger_s: float = 0.3


@dataclass(frozen=True, slots=True)
class FailureStatus:
    """One step's verdict: the roll and pitch flags (PX4's ``fd_roll``, ``fd_pitch``)."""

    roll: bool
    pitch: bool

    @property
    def failure(self) -> bool:
        """An attitude failure (PX4's ``fd_critical_failure`` from the attitude checks)."""
        return self.roll or self.pitch


_STATUS = {(r, p): FailureStatus(r, p) for r in (False, True) for p in (False, True)}


class FailureDetector:
    """Roll and pitch checks with their trigger times, fed once per step (see the module doc).

    attitude : the last attitude judged; ``angles_deg()`` its roll and pitch.
    """

    def __init__(self) -> None:
        self._roll = Hysteresis()
        self._pitch = Hysteresis()
        self.status = _STATUS[False, False]
        self.attitude: Quat = (0.0, 0.0, 0.0, 1.0)
        self._limits: FailureLimits | None = None
        self._cos_clear = 2.0  # tilt cosine above which neither check can fail (see update)

    def angles_deg(self) -> tuple[float, float]:
        """(roll, pitch) of the last attitude judged, in degrees."""
        return roll_pitch_deg(self.attitude)

    def update(self, now_s: float, attitude: Quat, limits: FailureLimits) -> FailureStatus:
        """Judge ``attitude`` (body to NED, scalar last) at simulation time ``now_s``."""
        self.attitude = attitude
        if limits is not self._limits:
            self._limits = limits
            enabled = [abs(a) for a in (limits.roll_deg, limits.pitch_deg) if a != 0.0]
            # cos(tilt) = cos(roll) cos(pitch): above cos(L), L <= 90 deg, both are under L
            low = min(enabled, default=180.0)
            self._cos_clear = math.cos(math.radians(low)) if low <= 90.0 else 2.0
        x, y, z, w = attitude
        if w * w - x * x - y * y + z * z > self._cos_clear:
            roll_bad = pitch_bad = False
        else:
            roll, pitch = roll_pitch_deg(attitude)
            max_roll, max_pitch = abs(limits.roll_deg), abs(limits.pitch_deg)
            roll_bad = max_roll > 0.0 and abs(roll) > max_roll
            pitch_bad = max_pitch > 0.0 and abs(pitch) > max_pitch
        roll_h, pitch_h = self._roll, self._pitch
        if roll_bad or pitch_bad or roll_h.state or pitch_h.state or roll_h._requested \
                or pitch_h._requested:
            now_us = round(now_s * 1e6)
            self.status = _STATUS[roll_h.update(roll_bad, now_us,
                                                round(limits.roll_trigger_s * 1e6)),
                                  pitch_h.update(pitch_bad, now_us,
                                                 round(limits.pitch_trigger_s * 1e6))]
        return self.status

    def reset(self) -> None:
        self._roll.reset()
        self._pitch.reset()
        self.status = _STATUS[False, False]
