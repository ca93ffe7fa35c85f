"""A flight's telemetry log (``.tlog``): record it, read it back, draw the seed's figures.

    gcs record flight.tlog --duration 30                 # call the autopilot (udpout 18570)
    gcs report flight.tlog --out report/                 # PNGs + claims.md, table on stdout

The log
-------
``.tlog`` records (see ``autopilot.tlog``): 8-byte big-endian wall-clock µs, then one MAVLink
frame. Every message the vehicle sends is stamped with SIMULATION time; the record's wall-clock
stamp is used only for the log's wall-time span. What ``load_tlog`` reads, all in the local NED
frame (x north, y east, z down, metres) unless said otherwise:

=============================  =================================================================
LOCAL_POSITION_NED             time_boot_ms; position (m), velocity (m/s)
POSITION_TARGET_LOCAL_NED      time_boot_ms; the target position (m) being tracked
ATTITUDE_QUATERNION            time_boot_ms; q1..q4 = (w, x, y, z), stored (x, y, z, w)
ATTITUDE_TARGET                time_boot_ms; q = (w, x, y, z), stored (x, y, z, w); thrust 0..1
HEARTBEAT                      PX4 custom_mode -> mode name; MAV_MODE_FLAG_SAFETY_ARMED
DEBUG_VECT "SMC_S1"            time_usec; s1 (m/s), the position sliding variable
DEBUG_VECT "SMC_S2"            time_usec; s2 (rad/s), the attitude sliding variable
DEBUG_VECT "SMC_ETA_E"         time_usec; η_e, vector part of the error quaternion
DEBUG_VECT "SMC_TAU"           time_usec; τ (N·m), body FRD
NAMED_VALUE_FLOAT "SMC_QE"     time_boot_ms; q_e, scalar part of the error quaternion
NAMED_VALUE_FLOAT "SMC_U1"     time_boot_ms; u1 (N), total thrust
SERVO_OUTPUT_RAW (port 0)      time_usec (uint32, unwrapped); servo1..4_raw, the rotor commands
ACTUATOR_OUTPUT_STATUS         time_usec; actuator[0:4], the rotor commands (float µs)
HIL_STATE_QUATERNION           time_usec; the GROUND TRUTH when the vehicle flies on its
                               estimate: lat, lon (1e-7 deg), alt (mm AMSL) -> NED about the
                               origin (``PX4_SITL_HOME``); attitude_quaternion (w, x, y, z),
                               stored (x, y, z, w); body rates rad/s; vx, vy, vz cm/s -> m/s
ESTIMATOR_STATUS               time_usec; flags (ESTIMATOR_STATUS_FLAGS), the six innovation
                               test ratios (> 1: rejected by the gate), pos_horiz_accuracy,
                               pos_vert_accuracy (m)
ODOMETRY (MAV_FRAME_LOCAL_NED) time_usec; the estimate's position and its 1σ per axis, the
                               square roots of pose_covariance[0], [6], [11] (var x, y, z)
=============================  =================================================================

When the vehicle flies on its estimate, LOCAL_POSITION_NED and ATTITUDE_QUATERNION are the
ESTIMATE and HIL_STATE_QUATERNION the truth. Logs of flights on the true state have none of the
last three messages, and their report is unchanged.

The rotor commands come in PX4 SITL's unit and order (``autopilot.codec``): PWM µs, 1000 = zero
thrust, 2000 = thrust_max, 900 = disarmed; outputs 1-4 = rotors front right, rear left, front
left, rear right (PX4's quad X). They are kept as fractions of thrust_max (NaN while disarmed).

Only the vehicle's system id is read (the log also holds the ground station's own messages):
the ``system_id`` given, else the first system that sent a HEARTBEAT of type QUADROTOR, else the
first system that sent LOCAL_POSITION_NED. A stamp repeated within one stream (a resend) keeps
the last message; each stream is sorted by its stamp. Values are float32 on the wire and are
kept as the float64 of that float32.

The figures
-----------
``log_metrics`` feeds ``gcs_tools.metrics.compute_metrics`` with the telemetry: one sample per
position message that has a target, the target matched by stamp (the latest at or before it),
η_e, q_e, u1 and τ the latest at or before it. They are the same figures as ``sitl simulate``'s
with the same definitions, but at the telemetry's rate: the step figures (``*_step_rms_*``)
compare consecutive position messages (50 Hz from this autopilot), not consecutive attitude
steps (500 Hz), so they are not comparable to the in-process runner's. Times count from the
first position sample with a target ("after 3 s" = 3 s after it).

With a truth (HIL_STATE_QUATERNION) in the log, the tracking figures use the TRUE position
(linearly interpolated onto the position stamps), not the estimate; ``estimate_errors`` compares
the estimate with the truth, and ``write_report`` adds estimate_vs_truth.png, innovations.png
(with ESTIMATOR_STATUS) and claims.md's "Estimation" section. The truth's position is the
DEBUG_VECT "GT_POS" (NED, float32) this autopilot sends beside each HIL_STATE_QUATERNION; a log
without it (another simulator's) falls back on HIL_STATE_QUATERNION's integers: 1e-7 deg (1.11 cm
north, 0.75 cm east at the SITL home) and 1 mm, so errors below about a centimetre are then at
its resolution.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import signal
import sys
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from autopilot.codec import (PWM_DISARMED_US, PWM_MAX_US, PWM_MIN_US, PX4_SITL_HOME,
                             TRUTH_POSITION_NAME, Codec, GeoPoint, pwm_us_rotor_fraction,
                             wxyz_to_xyzw)
from autopilot.px4_modes import decode_custom_mode, mode_name
from autopilot.tlog import TlogWriter
from autopilot.udp import wait_readable
from gcs_tools.client import (GCS_COMPONENT_ID, GCS_SYSTEM_ID, HEARTBEAT_PERIOD_S,
                              INSTANCE_HELP, MASTER_HELP, MASTER_METAVAR, default_master,
                              open_link)
from gcs_tools.metrics import claims_table, compute_metrics, format_value

POLL_PERIOD_S = 0.2
PROGRESS_EVERY_MESSAGES = 2000

DEBUG_VECT_NAMES = {"SMC_S1": "s1_m_s", "SMC_S2": "s2_rad_s", "SMC_ETA_E": "eta_e",
                    "SMC_TAU": "tau_Nm"}
NAMED_VALUE_NAMES = {"SMC_QE": "q_e", "SMC_U1": "u1_N"}
REPORT_INSTALL_HINT = "pip install 'smc-quad-sitl[report]'"
ROTOR_NAMES = ("1 front right", "2 rear left", "3 front left", "4 rear right")
"""The rotors on outputs 1-4, PX4's quad-X order (``autopilot.mixer``)."""
ROTOR_SATURATION_TOLERANCE = 0.5 / (PWM_MAX_US - PWM_MIN_US)
"""A rotor command within this of 0 or 1 (half a PWM µs: what SERVO_OUTPUT_RAW rounds onto the
limit), or beyond, counts as saturated."""
ROTOR_VIEW = (-0.25, 1.25)
"""The rotor panel's widest vertical range (fractions of thrust_max): commands beyond it (an
unbounded allocation on the ``ideal`` actuator) are cut off and their range noted, so the
limits 0 and 1 stay readable."""
_U32 = 1 << 32

ESTIMATOR_RATIOS = ("vel_ratio", "pos_horiz_ratio", "pos_vert_ratio", "mag_ratio",
                    "hagl_ratio", "tas_ratio")
"""ESTIMATOR_STATUS's innovation test ratios, the columns of ``FlightLog.estimator_ratios``."""
ESTIMATOR_FLAG_BITS = (
    ("ATTITUDE", mavlink2.ESTIMATOR_ATTITUDE),
    ("VELOCITY_HORIZ", mavlink2.ESTIMATOR_VELOCITY_HORIZ),
    ("POS_HORIZ_ABS", mavlink2.ESTIMATOR_POS_HORIZ_ABS),
    ("POS_VERT_ABS", mavlink2.ESTIMATOR_POS_VERT_ABS),
    ("CONST_POS_MODE", mavlink2.ESTIMATOR_CONST_POS_MODE),
    ("GPS_GLITCH", mavlink2.ESTIMATOR_GPS_GLITCH),
    ("ACCEL_ERROR", mavlink2.ESTIMATOR_ACCEL_ERROR),
)
"""The ESTIMATOR_STATUS_FLAGS bits the innovations figure and claims.md follow."""
GATE_RATIO = 1.0
RATIO_VIEW_MAX = 5.0
"""The innovations panel's highest ratio shown (larger ones are cut off and noted)."""
GAUSSIAN_WITHIN = {1: 0.6827, 3: 0.9973}
"""The share of a Gaussian within ±1σ and ±3σ, for the consistency figures."""

# metrics that need a series beyond positions and targets
_METRICS_OF_SERIES = {
    "eta_e": ("eta_err_below_1e-2_from_s",),
    "q_e": ("q_e_final",),
    "u1_N": ("u1_min_N", "u1_max_N", "u1_step_rms_after_3s_N"),
    "tau_Nm": ("tau_max_after_3s_Nm", "tau_step_rms_after_3s_Nm"),
}


# --- reading ------------------------------------------------------------------------------------

@dataclass
class FlightLog:
    """One vehicle's telemetry from a ``.tlog``. Times are vehicle (simulation) seconds.

    time_s (N,), position_m (N,3), velocity_m_s (N,3): LOCAL_POSITION_NED, NED.
    target_time_s (M,), target_position_m (M,3): POSITION_TARGET_LOCAL_NED, NED (NaN = not set).
    matched_target_m (N,3): the latest target at or before each position sample (NaN before the
        first target).
    attitude_time_s (K,), attitude (K,4): ATTITUDE_QUATERNION, (x, y, z, w) body FRD -> NED.
    attitude_target_time_s (L,), attitude_target (L,4) (x, y, z, w), thrust_setpoint (L,) 0..1.
    smc_time_s (S,), s1_m_s, s2_rad_s, eta_e, tau_Nm (S,3): DEBUG_VECT SMC_*, one row per stamp
        (NaN where a vector was not sent at that stamp).
    q_e_time_s, q_e; u1_time_s, u1_N: NAMED_VALUE_FLOAT SMC_QE, SMC_U1.
    servo_time_s (A,), servo_rotor (A,4): SERVO_OUTPUT_RAW port 0, outputs 1-4 as fractions of
        thrust_max (whole PWM µs, saturated at 0 and 1), NaN rows while disarmed.
    actuator_time_s (B,), actuator_rotor (B,4): ACTUATOR_OUTPUT_STATUS outputs 1-4, the same
        (unrounded, unsaturated).
    truth_time_s (T,), truth_position_m (T,3) NED about the origin, truth_velocity_m_s (T,3),
        truth_attitude (T,4) (x, y, z, w) body FRD -> NED, truth_body_rate_rad_s (T,3) FRD:
        HIL_STATE_QUATERNION, the ground truth (empty when the log has none).
    estimator_time_s (E,), estimator_flags (E,) int, estimator_ratios (E,6) (the columns of
        ESTIMATOR_RATIOS), estimator_accuracy_m (E,2) (pos_horiz_accuracy, pos_vert_accuracy):
        ESTIMATOR_STATUS.
    odometry_time_s (O,), odometry_position_m (O,3), odometry_sigma_m (O,3): ODOMETRY in
        MAV_FRAME_LOCAL_NED, the estimate and the square roots of its pose covariance's
        diagonal x, y, z (NaN where unknown).
    mode_changes: (time_s, PX4 mode name, armed) at the first HEARTBEAT and at every change.
    message_counts: messages of the vehicle per type. wall_start_s, wall_end_s: record stamps
        (Unix s) of its first and last message.
    """

    path: str
    system_id: int
    time_s: np.ndarray
    position_m: np.ndarray
    velocity_m_s: np.ndarray
    target_time_s: np.ndarray
    target_position_m: np.ndarray
    matched_target_m: np.ndarray
    attitude_time_s: np.ndarray
    attitude: np.ndarray
    attitude_target_time_s: np.ndarray
    attitude_target: np.ndarray
    thrust_setpoint: np.ndarray
    smc_time_s: np.ndarray
    s1_m_s: np.ndarray
    s2_rad_s: np.ndarray
    eta_e: np.ndarray
    tau_Nm: np.ndarray
    q_e_time_s: np.ndarray
    q_e: np.ndarray
    u1_time_s: np.ndarray
    u1_N: np.ndarray
    mode_changes: list[tuple[float, str, bool]] = field(default_factory=list)
    servo_time_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    servo_rotor: np.ndarray = field(default_factory=lambda: np.zeros((0, len(ROTOR_NAMES))))
    actuator_time_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    actuator_rotor: np.ndarray = field(default_factory=lambda: np.zeros((0, len(ROTOR_NAMES))))
    message_counts: dict[str, int] = field(default_factory=dict)
    wall_start_s: float = math.nan
    wall_end_s: float = math.nan
    truth_time_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    truth_position_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    truth_velocity_m_s: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    truth_position_float: bool = False
    """truth_position_m is DEBUG_VECT GT_POS's float32, not HIL_STATE_QUATERNION's integers."""
    truth_attitude: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    truth_body_rate_rad_s: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    estimator_time_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    estimator_flags: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    estimator_ratios: np.ndarray = field(
        default_factory=lambda: np.zeros((0, len(ESTIMATOR_RATIOS))))
    estimator_accuracy_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    odometry_time_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    odometry_position_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    odometry_sigma_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    @property
    def has_truth(self) -> bool:
        """Whether the log holds a ground truth (HIL_STATE_QUATERNION)."""
        return self.truth_time_s.size > 0

    @property
    def has_estimator(self) -> bool:
        """Whether the log holds any of the estimator's messages (or the truth)."""
        return bool(self.has_truth or self.estimator_time_s.size or self.odometry_time_s.size)

    @property
    def true_position_m(self) -> np.ndarray:
        """The truth at each position sample's stamp (N,3), linearly interpolated (NaN outside
        the truth's span, all NaN without a truth)."""
        return _interp_rows(self.truth_time_s, self.truth_position_m, self.time_s)

    @property
    def tracked_position_m(self) -> np.ndarray:
        """The position the tracking figures use (N,3): the truth at the position stamps when
        the log has one, else LOCAL_POSITION_NED (then the vehicle flew on it)."""
        return self.true_position_m if self.has_truth else self.position_m

    @property
    def tracking_error_m(self) -> np.ndarray:
        """‖p − p_target‖ (N,) per position sample, m (NaN before the first target); p is the
        TRUE position when the log has one (``tracked_position_m``)."""
        return np.linalg.norm(self.tracked_position_m - self.matched_target_m, axis=1)

    @property
    def duration_s(self) -> float:
        """Vehicle time from the first to the last position sample (0 with fewer than two)."""
        return float(self.time_s[-1] - self.time_s[0]) if self.time_s.size > 1 else 0.0


class _SystemAccumulator:
    """Everything one system id sent, keyed by stamp (a repeated stamp keeps the last)."""

    def __init__(self) -> None:
        self.position: dict[int, tuple] = {}
        self.target: dict[int, tuple] = {}
        self.attitude: dict[int, tuple] = {}
        self.attitude_target: dict[int, tuple] = {}
        self.debug: dict[str, dict[int, tuple]] = {k: {} for k in DEBUG_VECT_NAMES}
        self.named: dict[str, dict[int, float]] = {k: {} for k in NAMED_VALUE_NAMES}
        self.servo: dict[int, tuple] = {}     # unwrapped µs -> rotor outputs (PWM µs)
        self.actuator: dict[int, tuple] = {}  # µs -> rotor outputs (PWM µs)
        self.truth: dict[int, tuple] = {}     # µs -> lat, lon, alt, q (x,y,z,w), rates, v
        self.truth_float: dict[int, tuple] = {}  # µs -> DEBUG_VECT GT_POS, NED m (float32)
        self.estimator: dict[int, tuple] = {}  # µs -> flags, 6 ratios, 2 accuracies
        self.odometry: dict[int, tuple] = {}  # µs -> x, y, z, var x, var y, var z
        self.heartbeats: list[list] = []  # [time_s or None, mode name, armed]
        self.last_time_s: float | None = None
        self.counts: dict[str, int] = {}
        self.wall_start_s = math.nan
        self.wall_end_s = math.nan

    def stamp(self, time_s: float) -> None:
        self.last_time_s = time_s
        for hb in self.heartbeats:  # heartbeats heard before any stamp take the first one
            if hb[0] is None:
                hb[0] = time_s

    def unwrap_u32_us(self, stamp_us: int) -> int:
        """A uint32 µs stamp (SERVO_OUTPUT_RAW's, which wraps every 71.6 min) as the full µs
        stamp nearest to the latest stamp of this system's other messages."""
        if self.last_time_s is None:
            return stamp_us
        turns = round((round(self.last_time_s * 1e6) - stamp_us) / _U32)
        return stamp_us + max(0, turns) * _U32

    def add(self, msg) -> None:
        kind = msg.get_type()
        self.counts[kind] = self.counts.get(kind, 0) + 1
        wall = getattr(msg, "_timestamp", math.nan)
        if math.isnan(self.wall_start_s):
            self.wall_start_s = wall
        self.wall_end_s = wall
        if kind == "LOCAL_POSITION_NED":
            ms, p, v = Codec.decode_local_position_ned(msg)
            self.position[ms] = p + v
            self.stamp(ms / 1000.0)
        elif kind == "POSITION_TARGET_LOCAL_NED":
            ms, setpoint, _, _ = Codec.decode_position_target(msg)
            self.target[ms] = setpoint.position_m
            self.stamp(ms / 1000.0)
        elif kind == "ATTITUDE_QUATERNION":
            try:
                ms, q, _ = Codec.decode_attitude_quaternion(msg)
            except ValueError:  # an invalid (zero) quaternion: not an attitude
                return
            self.attitude[ms] = q
            self.stamp(ms / 1000.0)
        elif kind == "ATTITUDE_TARGET":
            self.attitude_target[msg.time_boot_ms] = (wxyz_to_xyzw(msg.q)
                                                      + (float(msg.thrust),))
            self.stamp(msg.time_boot_ms / 1000.0)
        elif kind == "DEBUG_VECT" and msg.name == TRUTH_POSITION_NAME:
            self.truth_float[msg.time_usec] = (float(msg.x), float(msg.y), float(msg.z))
        elif kind == "DEBUG_VECT":
            series = self.debug.get(msg.name)
            if series is not None:
                series[msg.time_usec] = (float(msg.x), float(msg.y), float(msg.z))
                self.stamp(msg.time_usec / 1e6)
        elif kind == "NAMED_VALUE_FLOAT":
            series = self.named.get(msg.name)
            if series is not None:
                series[msg.time_boot_ms] = float(msg.value)
                self.stamp(msg.time_boot_ms / 1000.0)
        elif kind == "SERVO_OUTPUT_RAW":
            stamp, port, raw = Codec.decode_servo_output_raw(msg)
            if port == 0:
                us = self.unwrap_u32_us(stamp)
                self.servo[us] = raw[:len(ROTOR_NAMES)]
                self.stamp(us / 1e6)
        elif kind == "ACTUATOR_OUTPUT_STATUS":
            us, values = Codec.decode_actuator_output_status(msg)
            if len(values) >= len(ROTOR_NAMES):
                self.actuator[us] = values[:len(ROTOR_NAMES)]
                self.stamp(us / 1e6)
        elif kind == "HIL_STATE_QUATERNION":
            self.truth[msg.time_usec] = (
                (msg.lat, msg.lon, msg.alt) + wxyz_to_xyzw(msg.attitude_quaternion)
                + (float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed),
                   msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0))
            self.stamp(msg.time_usec / 1e6)
        elif kind == "ESTIMATOR_STATUS":
            self.estimator[msg.time_usec] = ((msg.flags,)
                                             + tuple(float(getattr(msg, name))
                                                     for name in ESTIMATOR_RATIOS)
                                             + (float(msg.pos_horiz_accuracy),
                                                float(msg.pos_vert_accuracy)))
            self.stamp(msg.time_usec / 1e6)
        elif kind == "ODOMETRY":
            if msg.frame_id == mavlink2.MAV_FRAME_LOCAL_NED:
                cov = msg.pose_covariance
                self.odometry[msg.time_usec] = (float(msg.x), float(msg.y), float(msg.z),
                                                float(cov[0]), float(cov[6]), float(cov[11]))
                self.stamp(msg.time_usec / 1e6)
        elif kind == "HEARTBEAT":
            name = mode_name(*decode_custom_mode(msg.custom_mode))
            armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
            last = self.heartbeats[-1] if self.heartbeats else None
            if last is None or (last[1], last[2]) != (name, armed):
                self.heartbeats.append([self.last_time_s, name, armed])


def _series(table: dict[int, tuple], scale: float, width: int) -> tuple[np.ndarray, np.ndarray]:
    """(times (n,) s, values (n, width)) sorted by stamp; ``scale`` turns a stamp into s."""
    stamps = np.array(sorted(table), dtype=np.int64)
    values = np.array([table[s] for s in stamps], dtype=float).reshape(-1, width)
    return stamps / scale, values


def _hold(src_time_s: np.ndarray, src: np.ndarray, time_s: np.ndarray) -> np.ndarray:
    """The latest ``src`` row at or before each of ``time_s`` (NaN before the first).

    Stamps are compared as whole microseconds, so ms and µs stamps of one instant match.
    """
    shape = (time_s.size,) + src.shape[1:]
    out = np.full(shape, np.nan)
    if src_time_s.size == 0 or time_s.size == 0:
        return out
    idx = np.searchsorted(np.rint(src_time_s * 1e6), np.rint(time_s * 1e6), side="right") - 1
    ok = idx >= 0
    out[ok] = src[idx[ok]]
    return out


def _interp_rows(src_time_s: np.ndarray, src: np.ndarray, time_s: np.ndarray) -> np.ndarray:
    """``src`` (n, k) linearly interpolated onto ``time_s`` per column, NaN outside the span of
    ``src_time_s`` (no extrapolation); on whole-µs stamps, so equal instants match exactly."""
    out = np.full((time_s.size, src.shape[1]), np.nan)
    if src_time_s.size == 0 or time_s.size == 0:
        return out
    su, tu = np.rint(src_time_s * 1e6), np.rint(time_s * 1e6)
    inside = (tu >= su[0]) & (tu <= su[-1])
    for k in range(src.shape[1]):
        out[inside, k] = np.interp(tu[inside], su, src[:, k])
    return out


def _interp_quaternions(src_time_s: np.ndarray, src: np.ndarray,
                        time_s: np.ndarray) -> np.ndarray:
    """Unit quaternions (n, 4) interpolated onto ``time_s`` (normalised linear interpolation of
    the sign-continuous series; NaN outside its span; NaN rows, unknown attitudes, left out).
    Exact where the stamps match."""
    known = np.isfinite(src).all(axis=1)
    src_time_s, q = src_time_s[known], np.array(src[known], dtype=float)
    if len(q) > 1:  # flip each sample onto its predecessor's hemisphere (q and −q: one attitude)
        flips = np.concatenate([[False], np.einsum("ij,ij->i", q[1:], q[:-1]) < 0.0])
        q[np.cumsum(flips) % 2 == 1] *= -1.0
    out = _interp_rows(src_time_s, q.reshape(-1, 4), time_s)
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def quaternion_angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The rotation angle (deg) between unit quaternions ``a`` and ``b`` (n, 4), (x, y, z, w):
    2·atan2(‖vec(b* ⊗ a)‖, |scalar(b* ⊗ a)|), accurate for small angles too."""
    av, aw = a[:, :3], a[:, 3]
    bv, bw = b[:, :3], b[:, 3]
    scalar = bw * aw + np.einsum("ij,ij->i", bv, av)
    vector = bw[:, None] * av - aw[:, None] * bv - np.cross(bv, av)
    return np.degrees(2.0 * np.arctan2(np.linalg.norm(vector, axis=1), np.abs(scalar)))


def geodetic_to_local(lat_e7: np.ndarray, lon_e7: np.ndarray, alt_mm: np.ndarray,
                      origin: GeoPoint = PX4_SITL_HOME) -> np.ndarray:
    """The local NED position (n, 3) m of WGS84 points in MAVLink's integers (1e-7 deg, mm
    AMSL): the inverse of ``GeoPoint.to_global`` (its equirectangular approximation)."""
    r = origin.EARTH_RADIUS_M
    d_lat = (np.asarray(lat_e7, dtype=float) - origin.lat_deg * 1e7) * 1e-7
    d_lon = (np.asarray(lon_e7, dtype=float) - origin.lon_deg * 1e7) * 1e-7
    north = np.radians(d_lat) * r
    east = np.radians(d_lon) * r * math.cos(math.radians(origin.lat_deg))
    down = origin.alt_m - np.asarray(alt_mm, dtype=float) / 1000.0
    return np.column_stack([north, east, down])


def _rotor_series(table: dict[int, tuple]) -> tuple[np.ndarray, np.ndarray]:
    """(times (n,) s, rotor commands (n, 4) as fractions of thrust_max) from µs stamp -> PWM
    µs rows; a row of disarmed values is NaN, as is an unused (0) output."""
    t, pwm = _series(table, 1e6, len(ROTOR_NAMES))
    fraction = pwm_us_rotor_fraction(pwm)
    fraction[(pwm == PWM_DISARMED_US).all(axis=1)] = np.nan
    fraction[pwm == 0] = np.nan
    return t, fraction


def _progress_bar(total_bytes: int):
    """A tqdm bar on stderr when tqdm is installed and stderr is a terminal, else None."""
    if total_bytes <= 0 or not sys.stderr.isatty():
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total_bytes, unit="B", unit_scale=True, desc="reading tlog", leave=False)


def _choose_system(systems: dict[int, _SystemAccumulator], quad_order: list[int],
                   system_id: int | None, path: str) -> int:
    if system_id is not None:
        if system_id not in systems:
            seen = ", ".join(str(s) for s in sorted(systems)) or "none"
            raise ValueError(f"{path}: no messages from system {system_id} (systems: {seen})")
        return system_id
    if quad_order:
        return quad_order[0]
    for sid, acc in systems.items():  # dicts keep first-seen order
        if acc.position:
            return sid
    raise ValueError(f"{path}: no vehicle in the log (no QUADROTOR heartbeat, no "
                     f"LOCAL_POSITION_NED)")


def load_tlog(path: str | os.PathLike, system_id: int | None = None,
              origin: GeoPoint = PX4_SITL_HOME) -> FlightLog:
    """Read a ``.tlog`` and return the telemetry of one vehicle (see the module docstring).
    ``origin``: the local NED frame's origin, for the truth's lat/lon/alt.

    Raises FileNotFoundError for a missing file, ValueError when no vehicle is found.
    """
    from pymavlink import mavutil

    path = str(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"no such log: {path}")
    conn = mavutil.mavlink_connection(path, robust_parsing=True)
    systems: dict[int, _SystemAccumulator] = {}
    quad_order: list[int] = []
    bar = _progress_bar(os.path.getsize(path))
    done_bytes = 0
    count = 0
    try:
        while True:
            msg = conn.recv_match(blocking=False)
            if msg is None:
                break
            count += 1
            if bar is not None and count % PROGRESS_EVERY_MESSAGES == 0:
                pos = conn.f.tell()
                bar.update(pos - done_bytes)
                done_bytes = pos
            if msg.get_type() == "BAD_DATA":
                continue
            sid = msg.get_srcSystem()
            acc = systems.get(sid)
            if acc is None:
                acc = systems[sid] = _SystemAccumulator()
            if (msg.get_type() == "HEARTBEAT" and msg.type == mavlink2.MAV_TYPE_QUADROTOR
                    and sid not in quad_order):
                quad_order.append(sid)
            acc.add(msg)
    finally:
        conn.close()
        if bar is not None:
            bar.close()
    sid = _choose_system(systems, quad_order, system_id, path)
    acc = systems[sid]

    t, pv = _series(acc.position, 1000.0, 6)
    tt, target = _series(acc.target, 1000.0, 3)
    # match targets to positions on the integer ms stamps (exact, no float comparison)
    pos_ms = np.array(sorted(acc.position), dtype=np.int64)
    tgt_ms = np.array(sorted(acc.target), dtype=np.int64)
    matched = np.full((t.size, 3), np.nan)
    if tgt_ms.size:
        idx = np.searchsorted(tgt_ms, pos_ms, side="right") - 1
        ok = idx >= 0
        matched[ok] = target[idx[ok]]
    at_t, att = _series(acc.attitude, 1000.0, 4)
    att_t_t, att_t = _series(acc.attitude_target, 1000.0, 5)

    smc_us = sorted(set().union(*(acc.debug[name] for name in DEBUG_VECT_NAMES)))
    smc = {}
    for name, key in DEBUG_VECT_NAMES.items():
        table = acc.debug[name]
        smc[key] = np.array([table.get(us, (math.nan,) * 3) for us in smc_us],
                            dtype=float).reshape(-1, 3)
    qe_t, qe = _series(acc.named["SMC_QE"], 1000.0, 1)
    u1_t, u1 = _series(acc.named["SMC_U1"], 1000.0, 1)
    servo_t, servo = _rotor_series(acc.servo)
    actuator_t, actuator = _rotor_series(acc.actuator)

    truth_t, truth = _series(acc.truth, 1e6, 13)
    truth_q = truth[:, 3:7]
    norm = np.linalg.norm(truth_q, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        truth_q = np.where(norm > 0.0, truth_q / norm, np.nan)  # a zero quaternion: unknown
    est_t, est = _series(acc.estimator, 1e6, 1 + len(ESTIMATOR_RATIOS) + 2)
    odo_t, odo = _series(acc.odometry, 1e6, 6)
    with np.errstate(invalid="ignore"):
        odo_sigma = np.sqrt(np.where(odo[:, 3:] >= 0.0, odo[:, 3:], np.nan))

    modes = [(float(hb[0]) if hb[0] is not None else math.nan, hb[1], hb[2])
             for hb in acc.heartbeats]
    return FlightLog(
        path=path, system_id=sid, time_s=t, position_m=pv[:, :3], velocity_m_s=pv[:, 3:],
        target_time_s=tt, target_position_m=target, matched_target_m=matched,
        attitude_time_s=at_t, attitude=att, attitude_target_time_s=att_t_t,
        attitude_target=att_t[:, :4], thrust_setpoint=att_t[:, 4],
        smc_time_s=np.array(smc_us, dtype=np.int64) / 1e6, s1_m_s=smc["s1_m_s"],
        s2_rad_s=smc["s2_rad_s"], eta_e=smc["eta_e"], tau_Nm=smc["tau_Nm"],
        q_e_time_s=qe_t, q_e=qe[:, 0], u1_time_s=u1_t, u1_N=u1[:, 0],
        mode_changes=modes, message_counts=dict(sorted(acc.counts.items())),
        wall_start_s=acc.wall_start_s, wall_end_s=acc.wall_end_s,
        servo_time_s=servo_t, servo_rotor=servo, actuator_time_s=actuator_t,
        actuator_rotor=actuator,
        truth_time_s=truth_t,
        truth_position_m=_truth_position(acc, truth, origin),
        truth_position_float=_has_float_truth(acc),
        truth_attitude=truth_q, truth_body_rate_rad_s=truth[:, 7:10],
        truth_velocity_m_s=truth[:, 10:13],
        estimator_time_s=est_t, estimator_flags=est[:, 0].astype(np.int64),
        estimator_ratios=est[:, 1:1 + len(ESTIMATOR_RATIOS)],
        estimator_accuracy_m=est[:, 1 + len(ESTIMATOR_RATIOS):],
        odometry_time_s=odo_t, odometry_position_m=odo[:, :3], odometry_sigma_m=odo_sigma)


def _has_float_truth(acc) -> bool:
    return bool(acc.truth) and all(t in acc.truth_float for t in acc.truth)


def _truth_position(acc, truth: np.ndarray, origin: GeoPoint) -> np.ndarray:
    """The true position at HIL_STATE_QUATERNION's stamps: DEBUG_VECT GT_POS's float32 (sub-mm)
    when the log has it for every stamp, else the message's degE7 / mm (1.1 cm × 0.75 cm)."""
    if _has_float_truth(acc):
        return np.array([acc.truth_float[t] for t in sorted(acc.truth)],
                        dtype=float).reshape(-1, 3)
    return geodetic_to_local(truth[:, 0], truth[:, 1], truth[:, 2], origin)


# --- figures ------------------------------------------------------------------------------------

_TIMED_FIELDS = {
    "time_s": ("position_m", "velocity_m_s", "matched_target_m"),
    "target_time_s": ("target_position_m",),
    "attitude_time_s": ("attitude",),
    "attitude_target_time_s": ("attitude_target", "thrust_setpoint"),
    "smc_time_s": ("s1_m_s", "s2_rad_s", "eta_e", "tau_Nm"),
    "q_e_time_s": ("q_e",),
    "u1_time_s": ("u1_N",),
    "servo_time_s": ("servo_rotor",),
    "actuator_time_s": ("actuator_rotor",),
    "truth_time_s": ("truth_position_m", "truth_velocity_m_s", "truth_attitude",
                     "truth_body_rate_rad_s"),
    "estimator_time_s": ("estimator_flags", "estimator_ratios", "estimator_accuracy_m"),
    "odometry_time_s": ("odometry_position_m", "odometry_sigma_m"),
}


def time_window(log: FlightLog, start_s: float, end_s: float) -> FlightLog:
    """The part of ``log`` with vehicle time in [start_s, end_s] (mode changes kept whole)."""
    changes = {}
    for time_field, fields in _TIMED_FIELDS.items():
        t = getattr(log, time_field)
        keep = (t >= start_s) & (t <= end_s)
        changes[time_field] = t[keep]
        for name in fields:
            changes[name] = getattr(log, name)[keep]
    return replace(log, **changes)


def offboard_window(log: FlightLog) -> tuple[float, float] | None:
    """(start, end) vehicle s of the longest stretch flown armed in OFFBOARD, or None."""
    best = None
    end_of_log = float(log.time_s[-1]) if log.time_s.size else math.inf
    changes = log.mode_changes
    for i, (t, mode, armed) in enumerate(changes):
        if mode != "OFFBOARD" or not armed:
            continue
        end = changes[i + 1][0] if i + 1 < len(changes) else end_of_log
        if best is None or end - t > best[1] - best[0]:
            best = (t, end)
    return best


def select_window(log: FlightLog, spec: str) -> tuple[FlightLog, str]:
    """``spec``: "all", "offboard" (the longest armed OFFBOARD stretch; all when none) or
    "START:END" in vehicle seconds. Returns the log part and a description of it."""
    if spec == "all":
        return log, "the whole log"
    if spec == "offboard":
        found = offboard_window(log)
        if found is None:
            return log, "the whole log (no armed OFFBOARD stretch in it)"
        return time_window(log, *found), (f"the longest armed OFFBOARD stretch, vehicle time "
                                          f"{found[0]:.3f}–{found[1]:.3f} s")
    start, sep, end = spec.partition(":")
    try:
        t0, t1 = float(start or "-inf"), float(end or "inf")
    except ValueError:
        raise ValueError(f"--window {spec!r}: expected all, offboard or START:END") from None
    if not sep or t1 <= t0:
        raise ValueError(f"--window {spec!r}: expected all, offboard or START:END")
    return time_window(log, t0, t1), f"vehicle time {t0:g}–{t1:g} s"


def _present_series(log: FlightLog) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The SMC series the log holds: name -> (times s, values), rows with NaN dropped."""
    out = {}
    for key, t, v in (("eta_e", log.smc_time_s, log.eta_e), ("tau_Nm", log.smc_time_s, log.tau_Nm),
                      ("q_e", log.q_e_time_s, log.q_e), ("u1_N", log.u1_time_s, log.u1_N)):
        ok = ~np.isnan(v.reshape(len(v), -1)).any(axis=1) if len(v) else np.zeros(0, bool)
        if ok.any():
            out[key] = (t[ok], v[ok])
    return out


def telemetry_samples(log: FlightLog) -> tuple[dict[str, np.ndarray], float]:
    """The log as ``compute_metrics`` samples, and t0 (vehicle s) the sample times count from.

    One sample per position message with a target and at or after the first message of every
    SMC series the log holds; eta_e, q_e, thrust_N (u1) and torque_Nm (τ) are the latest at or
    before it, NaN for a series the log lacks. The position is ``log.tracked_position_m``: the
    TRUE position when the log has a truth (then only the samples within the truth's span),
    else LOCAL_POSITION_NED. Raises ValueError with no such sample.
    """
    has_target = ~np.isnan(log.matched_target_m).any(axis=1)
    tracked = log.tracked_position_m
    if log.has_truth:
        has_target &= np.isfinite(tracked).all(axis=1)
    if not has_target.any():
        raise ValueError(f"{log.path}: no position sample with a position target")
    t0 = float(log.time_s[has_target][0])
    series = _present_series(log)
    start = max([t0] + [float(t[0]) for t, _ in series.values()])
    keep = has_target & (log.time_s >= start)
    if not keep.any():
        raise ValueError(f"{log.path}: no position sample after the first SMC telemetry")
    t = log.time_s[keep]
    none = {"eta_e": np.zeros((0, 3)), "tau_Nm": np.zeros((0, 3)), "q_e": np.zeros(0),
            "u1_N": np.zeros(0)}
    held = {key: _hold(*series.get(key, (np.zeros(0), empty)), t)
            for key, empty in none.items()}
    samples = {"time_s": t - t0, "position_m": tracked[keep],
               "target_m": log.matched_target_m[keep], "eta_e": held["eta_e"],
               "q_e": held["q_e"], "thrust_N": held["u1_N"], "torque_Nm": held["tau_Nm"]}
    return samples, t0


def log_metrics(log: FlightLog, scenario: str = "") -> dict:
    """The run's figures (``gcs_tools.metrics.METRIC_KEYS``) from the log's telemetry.

    transport is "tlog", wall_time_s the log's wall-clock span; a figure of a series the log
    lacks is None.
    """
    samples, _ = telemetry_samples(log)
    wall = log.wall_end_s - log.wall_start_s
    metrics = compute_metrics(samples, wall_time_s=wall if wall == wall else 0.0,
                              transport="tlog", scenario=scenario or Path(log.path).name)
    present = _present_series(log)
    for key, names in _METRICS_OF_SERIES.items():
        if key not in present:
            for name in names:
                metrics[name] = None
    for name, value in metrics.items():
        if isinstance(value, float) and math.isnan(value):
            metrics[name] = None
    return metrics


@dataclass(frozen=True)
class EstimateErrors:
    """The estimate against the truth (``estimate_errors``).

    time_s (N,): the position samples (LOCAL_POSITION_NED stamps) within the truth's span.
    position_error_m (N,3): estimate − truth, NED, the truth interpolated onto the stamps.
    sigma_m (N,3): ODOMETRY's 1σ per axis, the latest at or before each stamp (NaN without).
    horiz_sigma_m, vert_sigma_m (N,): the horizontal and vertical 1σ from ESTIMATOR_STATUS's
        pos_horiz_accuracy and pos_vert_accuracy, else from ODOMETRY (√(σx² + σy²), σz); NaN
        without either. accuracy_source names which.
    attitude_time_s (K,), attitude_error_deg (K,): the angle between ATTITUDE_QUATERNION (the
        estimate) and the truth interpolated onto its stamps.
    """

    time_s: np.ndarray
    position_error_m: np.ndarray
    sigma_m: np.ndarray
    horiz_sigma_m: np.ndarray
    vert_sigma_m: np.ndarray
    accuracy_source: str | None
    attitude_time_s: np.ndarray
    attitude_error_deg: np.ndarray

    @property
    def position_error_norm_m(self) -> np.ndarray:
        return np.linalg.norm(self.position_error_m, axis=1)


def estimate_errors(log: FlightLog) -> EstimateErrors | None:
    """The estimate's errors against the log's truth; None when the log has no truth."""
    if not log.has_truth:
        return None
    truth = log.true_position_m
    ok = np.isfinite(truth).all(axis=1)
    t = log.time_s[ok]
    sigma = _hold(log.odometry_time_s, log.odometry_sigma_m, t)
    if log.estimator_time_s.size:
        accuracy = _hold(log.estimator_time_s, log.estimator_accuracy_m, t)
        horiz, vert = accuracy[:, 0], accuracy[:, 1]
        source = "ESTIMATOR_STATUS pos_horiz_accuracy, pos_vert_accuracy"
    elif log.odometry_time_s.size:
        horiz, vert = np.hypot(sigma[:, 0], sigma[:, 1]), sigma[:, 2]
        source = "ODOMETRY pose_covariance"
    else:
        horiz = vert = np.full(t.size, np.nan)
        source = None
    q_true = _interp_quaternions(log.truth_time_s, log.truth_attitude, log.attitude_time_s)
    ok_q = np.isfinite(q_true).all(axis=1)
    return EstimateErrors(
        time_s=t, position_error_m=log.position_m[ok] - truth[ok], sigma_m=sigma,
        horiz_sigma_m=horiz, vert_sigma_m=vert, accuracy_source=source,
        attitude_time_s=log.attitude_time_s[ok_q],
        attitude_error_deg=quaternion_angle_deg(log.attitude[ok_q], q_true[ok_q]))


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else math.nan


def _max(x: np.ndarray) -> float:
    return float(np.max(x)) if x.size else math.nan


def gate_shares(log: FlightLog) -> dict[str, float]:
    """Per ESTIMATOR_STATUS test ratio, the share of its samples above the gate (ratio > 1),
    NaN samples left out (NaN with none). The stream is evenly spaced (10 Hz), so a share of
    the samples is a share of the time."""
    out = {}
    for name, column in zip(ESTIMATOR_RATIOS, log.estimator_ratios.reshape(
            -1, len(ESTIMATOR_RATIOS)).T):
        known = column[np.isfinite(column)]
        out[name] = float(np.mean(known > GATE_RATIO)) if known.size else math.nan
    return out


def _m(x: float) -> str:
    return "—" if math.isnan(x) else f"{format_value(x)} m"


def _deg(x: float) -> str:
    return "—" if math.isnan(x) else f"{format_value(x)} deg"


def truth_resolution_m(origin: GeoPoint = PX4_SITL_HOME) -> tuple[float, float, float]:
    """The step of HIL_STATE_QUATERNION's position (north, east, down) m: 1e-7 deg, 1 mm."""
    step = math.radians(1e-7) * origin.EARTH_RADIUS_M
    return step, step * math.cos(math.radians(origin.lat_deg)), 1e-3


def estimation_markdown(log: FlightLog) -> list[str]:
    """claims.md's "Estimation" section (empty when the log has neither a truth nor the
    estimator's messages): which position the tracking figures use, the position and attitude
    errors of the estimate against the truth, their consistency with the estimator's σ, the
    share of time each innovation test ratio was above the gate and the flags."""
    if not log.has_estimator:
        return []
    lines = ["## Estimation", ""]
    if log.has_truth:
        north, east, down = truth_resolution_m()
        lines.append("The vehicle flew on its estimate: LOCAL_POSITION_NED and "
                     "ATTITUDE_QUATERNION are the estimator's, HIL_STATE_QUATERNION is the "
                     "ground truth. **The tracking figures above are computed against the TRUE "
                     "position** (interpolated onto the position stamps), not the estimate.")
        if log.truth_position_float:
            lines.append("The true position is DEBUG_VECT GT_POS's float32 (sub-millimetre).")
        else:
            lines.append("The true position has the resolution of HIL_STATE_QUATERNION's "
                         f"integers (1e-7 deg, 1 mm): {100 * north:.2f} cm north, "
                         f"{100 * east:.2f} cm east, {1000 * down:.0f} mm down, so errors below "
                         "about a centimetre are at that resolution.")
    else:
        lines.append("Estimator messages but no truth (HIL_STATE_QUATERNION) in the log: the "
                     "tracking figures above are computed from LOCAL_POSITION_NED, the "
                     "ESTIMATE, not the true position.")
    errors = estimate_errors(log)
    if errors is not None:
        e, norm = errors.position_error_m, errors.position_error_norm_m
        angle = errors.attitude_error_deg
        per_axis = " / ".join(format_value(_rms(e[:, k])) if e.size else "—" for k in range(3))
        lines += ["", "| estimate against truth | value |", "|---|---|",
                  f"| position error RMS ‖p̂ − p‖ | {_m(_rms(norm))} |",
                  f"| position error max ‖p̂ − p‖ | {_m(_max(norm))} |",
                  f"| position error RMS north / east / down | {per_axis} m |",
                  f"| attitude error RMS (angle between q̂ and q) | {_deg(_rms(angle))} |",
                  f"| attitude error max | {_deg(_max(angle))} |",
                  f"| samples compared (positions / attitudes) | {errors.time_s.size} / "
                  f"{errors.attitude_time_s.size} |"]
        known = np.isfinite(errors.sigma_m)
        if known.any():
            lines += ["", "Consistency with ODOMETRY's covariance: the share of the samples "
                      "whose error is within ±1σ and ±3σ of its axis (a Gaussian: "
                      f"{_percent(GAUSSIAN_WITHIN[1])} and {_percent(GAUSSIAN_WITHIN[3])}).",
                      "", "| axis | median σ | within ±1σ | within ±3σ |", "|---|---|---|---|"]
            for k, axis in enumerate(("north", "east", "down")):
                ok = known[:, k]
                err, sig = np.abs(e[ok, k]), errors.sigma_m[ok, k]
                if not sig.size:
                    lines.append(f"| {axis} | — | — | — |")
                    continue
                lines.append(f"| {axis} | {_m(float(np.median(sig)))} | "
                             f"{_percent(float(np.mean(err <= sig)))} | "
                             f"{_percent(float(np.mean(err <= 3 * sig)))} |")
    if log.estimator_time_s.size:
        ratios = log.estimator_ratios
        shares = gate_shares(log)
        lines += ["", f"Innovation test ratios (ESTIMATOR_STATUS, "
                  f"{_rate_text(_rate_hz(log.estimator_time_s))}, {log.estimator_time_s.size} "
                  "samples; above 1 = rejected by the gate); the shares are of the samples.", "",
                  "| ratio | max | above 1 |", "|---|---|---|"]
        for k, name in enumerate(ESTIMATOR_RATIOS):
            column = ratios[:, k][np.isfinite(ratios[:, k])]
            lines.append(f"| {name} | {format_value(_max(column)) if column.size else '—'} | "
                         f"{_percent(shares[name])} |")
        lines += ["", "| flag | set | changes | first set (s) |", "|---|---|---|---|"]
        for name, bit in ESTIMATOR_FLAG_BITS:
            on = (log.estimator_flags & bit) != 0
            first = f"{log.estimator_time_s[on][0]:.3f}" if on.any() else "never"
            lines.append(f"| {name} | {_percent(float(np.mean(on)))} | "
                         f"{int(np.count_nonzero(np.diff(on.astype(int))))} | {first} |")
    elif log.odometry_time_s.size:
        lines += ["", "No ESTIMATOR_STATUS in the log: no innovation test ratios."]
    return lines


def estimation_summary(log: FlightLog) -> str:
    """One line for ``gcs report``'s output: the estimate against the truth (the tracking
    figures are the truth's), or "" when the log has no truth."""
    errors = estimate_errors(log)
    if errors is None:
        return ""
    norm = errors.position_error_norm_m
    return (f"estimate against truth: position error RMS {_m(_rms(norm))}, max "
            f"{_m(_max(norm))}; attitude error RMS {_deg(_rms(errors.attitude_error_deg))} "
            "(tracking figures on the TRUE position)")


def _rate_hz(time_s: np.ndarray) -> float | None:
    """Median message rate of a stream, Hz (None with fewer than two samples)."""
    if time_s.size < 2:
        return None
    step = float(np.median(np.diff(time_s)))
    return 1.0 / step if step > 0 else None


def _rate_text(hz: float | None) -> str:
    return "none in the log" if hz is None else f"{hz:.4g} Hz"


def rotor_commands(log: FlightLog) -> tuple[str, np.ndarray, np.ndarray] | None:
    """(message, times s, rotor commands (n, 4) as fractions of thrust_max, NaN while disarmed)
    from whichever of ACTUATOR_OUTPUT_STATUS and SERVO_OUTPUT_RAW the log holds more of (the
    former on a tie: unrounded and unsaturated); None when it holds neither."""
    sources = [("ACTUATOR_OUTPUT_STATUS", log.actuator_time_s, log.actuator_rotor),
               ("SERVO_OUTPUT_RAW", log.servo_time_s, log.servo_rotor)]
    best = max(sources, key=lambda src: src[1].size)
    return best if best[1].size else None


@dataclass(frozen=True)
class RotorFigures:
    """One rotor's commands over the armed samples (fractions of thrust_max): their count, min,
    max, and the fractions of them at or below 0 (``low``) and at or above 1 (``high``), each
    within ROTOR_SATURATION_TOLERANCE; ``saturated`` = low + high. NaN with no armed sample."""

    name: str
    samples: int
    min: float
    max: float
    low: float
    high: float

    @property
    def saturated(self) -> float:
        return self.low + self.high


def rotor_figures(commands: np.ndarray) -> list[RotorFigures]:
    """``RotorFigures`` of each column of ``commands`` (n, 4), NaN rows (disarmed) left out.
    The samples are evenly spaced in vehicle time, so a fraction of samples is a fraction of
    the armed time."""
    out = []
    for name, column in zip(ROTOR_NAMES, commands.reshape(-1, len(ROTOR_NAMES)).T):
        armed = column[np.isfinite(column)]
        if armed.size == 0:
            out.append(RotorFigures(name, 0, math.nan, math.nan, math.nan, math.nan))
            continue
        tol = ROTOR_SATURATION_TOLERANCE
        out.append(RotorFigures(name, int(armed.size), float(armed.min()), float(armed.max()),
                                float(np.mean(armed <= tol)), float(np.mean(armed >= 1.0 - tol))))
    return out


def _percent(x: float) -> str:
    return "—" if math.isnan(x) else f"{100.0 * x:.1f} %"


def rotors_markdown(log: FlightLog) -> list[str]:
    """claims.md's rotor section: where the commands come from, and per rotor its range and the
    fraction of the armed time it spent saturated."""
    lines = ["## Rotor commands", ""]
    found = rotor_commands(log)
    if found is None:
        return lines + ["No SERVO_OUTPUT_RAW or ACTUATOR_OUTPUT_STATUS from the vehicle."]
    source, t, commands = found
    figures = rotor_figures(commands)
    lines.append(f"From {source} ({_rate_text(_rate_hz(t))}, {t.size} samples, "
                 f"{figures[0].samples} armed), PX4's quad-X order, as fractions of thrust_max "
                 f"(PWM {PWM_MIN_US} µs = 0, {PWM_MAX_US} µs = 1; {PWM_DISARMED_US} µs = "
                 "disarmed, left out). Saturated: within half a PWM µs of 0 or 1, or beyond; "
                 "the percentages are of the armed samples.")
    lines += ["", "| rotor | min | max | at or below 0 | at or above thrust_max | saturated |",
              "|---|---|---|---|---|---|"]
    lines += [f"| {f.name} | {format_value(f.min) if f.samples else '—'} | "
              f"{format_value(f.max) if f.samples else '—'} | {_percent(f.low)} | "
              f"{_percent(f.high)} | {_percent(f.saturated)} |" for f in figures]
    return lines


def claims_markdown(log: FlightLog, metrics: dict | None, title: str = "") -> str:
    """claims.md: the seed-claims table from the log (``metrics`` from ``log_metrics``; None
    when the log has no position sample with a target), the log's duration, samples, modes."""
    present = _present_series(log)
    pos_hz = _rate_hz(log.time_s)
    smc_hz = _rate_hz(log.smc_time_s)
    missing = [k for k in _METRICS_OF_SERIES if k not in present]
    lines = [f"# Flight report{': ' + title if title else ''}", "",
             f"Log `{log.path}`, vehicle system id {log.system_id}.", "",
             "Figures from the telemetry at its rate (positions "
             f"{_rate_text(pos_hz)}, SMC internals {_rate_text(smc_hz)}), with "
             "`gcs_tools.metrics` definitions: the step figures compare consecutive position "
             "messages, not consecutive attitude steps, so they are not comparable with "
             "`sitl simulate`'s."]
    if log.has_truth:
        lines[-1] += (" The tracking error uses the TRUE position (HIL_STATE_QUATERNION), not "
                      "the estimate (see Estimation).")
    if metrics is None:
        lines += ["", "No position sample with a position target: no figures."]
    else:
        t0 = telemetry_samples(log)[1]
        lines[-1] += (f" Times count from t0 = {t0:.3f} s of vehicle time (the first position "
                      "sample with a target).")
        if missing:
            lines += ["", "Not in the log (their figures show as never): "
                      + ", ".join(missing) + "."]
        lines += ["", claims_table(metrics)]
    lines += ["", "## The log", "",
              "| item | value |", "|---|---|",
              f"| duration (vehicle time, positions) | {log.duration_s:.3f} s |",
              f"| wall-clock span | {format_value(log.wall_end_s - log.wall_start_s)} s |",
              f"| position samples | {log.time_s.size} |",
              f"| position targets | {log.target_time_s.size} |",
              f"| attitude samples | {log.attitude_time_s.size} |",
              f"| SMC samples (DEBUG_VECT stamps) | {log.smc_time_s.size} |",
              f"| q_e samples | {log.q_e_time_s.size} |",
              f"| u1 samples | {log.u1_time_s.size} |"]
    lines += ["", "| message | count |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in log.message_counts.items()]
    lines += [""] + rotors_markdown(log)
    estimation = estimation_markdown(log)
    if estimation:
        lines += [""] + estimation
    lines += ["", "## Mode changes", ""]
    if log.mode_changes:
        lines += ["| vehicle time (s) | mode | armed |", "|---|---|---|"]
        lines += [f"| {t:.3f} | {name} | {'yes' if armed else 'no'} |"
                  for t, name, armed in log.mode_changes]
    else:
        lines.append("No HEARTBEAT from the vehicle.")
    return "\n".join(lines) + "\n"


def _matplotlib():
    """(Figure, FigureCanvasAgg) without touching pyplot's global backend."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        import mpl_toolkits.mplot3d  # noqa: F401 - registers the "3d" projection
    except ImportError as exc:
        raise RuntimeError(f"the report's figures need matplotlib: {REPORT_INSTALL_HINT}"
                           ) from exc
    return Figure, FigureCanvasAgg


def _no_data(ax, what: str) -> None:
    ax.text(0.5, 0.5, f"no {what} in the log", ha="center", va="center",
            transform=ax.transAxes)


def _plot_series(ax, series: dict, key: str, message: str, labels: list[str],
                 color: str | None = None) -> None:
    """One panel: the series ``key`` (scalar or (N,3)) with ``labels``, or a note that the log
    lacks ``message``; grid on."""
    if key in series:
        t, values = series[key]
        columns = values.reshape(len(values), -1)
        for i, label in enumerate(labels):
            ax.plot(t, columns[:, i], lw=1.0, label=label, color=color)
        ax.legend()
    else:
        _no_data(ax, message)
    ax.grid(True, alpha=0.3)


def _plot_rotors(ax, log: FlightLog, suffix: str) -> None:
    """The rotor-command panel: the four commands (fractions of thrust_max, PWM µs on the right
    axis) with the limits 0 and thrust_max drawn, each rotor's saturated share in the title, or
    a note that the log has no motor outputs."""
    found = rotor_commands(log)
    ax.axhline(0.0, color="k", ls="--", lw=1.0, label=f"0: zero thrust (PWM {PWM_MIN_US} µs)")
    ax.axhline(1.0, color="k", ls="-.", lw=1.0, label=f"1: thrust_max (PWM {PWM_MAX_US} µs)")
    title = "Rotor commands"
    if found is None:
        _no_data(ax, "SERVO_OUTPUT_RAW or ACTUATOR_OUTPUT_STATUS")
    else:
        source, t, commands = found
        for i, name in enumerate(ROTOR_NAMES):
            ax.plot(t, commands[:, i], lw=1.0, label=f"rotor {name}")
        figures = rotor_figures(commands)
        shares = ", ".join(f"{f.name.split()[0]} {_percent(f.saturated)}" for f in figures)
        title += f" ({source}, {_rate_text(_rate_hz(t))})\nsaturated (of armed time): {shares}"
        lowest = min((f.min for f in figures if f.samples), default=0.0)
        highest = max((f.max for f in figures if f.samples), default=1.0)
        low, high = ROTOR_VIEW
        ax.set_ylim(max(low, min(-0.05, lowest - 0.05)), min(high, max(1.05, highest + 0.05)))
        if lowest < low or highest > high:  # the limits stay readable; say what is cut off
            ax.text(0.01, 0.02, f"beyond the view: commands from {format_value(lowest)} to "
                    f"{format_value(highest)} × thrust_max", transform=ax.transAxes,
                    fontsize="small", va="bottom",
                    bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "none"})
    ax.legend(fontsize="small", loc="best")
    ax.secondary_yaxis("right", functions=(
        lambda f: PWM_MIN_US + f * (PWM_MAX_US - PWM_MIN_US),
        lambda us: (us - PWM_MIN_US) / (PWM_MAX_US - PWM_MIN_US))).set_ylabel("PWM (µs)")
    ax.set_xlabel("vehicle time (s)")
    ax.set_ylabel("rotor command / thrust_max")
    ax.set_title(title + suffix, fontsize="medium")
    ax.grid(True, alpha=0.3)


_OUTSIDE_LEGEND = {"fontsize": "small", "loc": "upper left", "bbox_to_anchor": (1.01, 1.0)}


def _headroom(ax, bottom: float) -> None:
    """From ``bottom`` to 10 % above the highest line drawn, so a flat line at the top shows."""
    top = max((float(np.nanmax(line.get_ydata())) for line in ax.get_lines()
               if np.isfinite(np.asarray(line.get_ydata(), dtype=float)).any()),
              default=1.0)
    ax.set_ylim(bottom, top * 1.1 if top > bottom else bottom + 1.0)


def _plot_estimate_vs_truth(fig, log: FlightLog, suffix: str) -> None:
    """estimate_vs_truth.png: per axis the position error (estimate − truth) with ODOMETRY's
    ±1σ (shaded) and ±3σ (dashed); the horizontal and vertical error magnitudes and ‖e‖ with
    the estimator's horizontal and vertical 1σ and 3σ; the attitude error angle."""
    errors = estimate_errors(log)
    axes = [fig.add_subplot(5, 1, 1)]
    axes += [fig.add_subplot(5, 1, k, sharex=axes[0]) for k in range(2, 6)]
    t, e = errors.time_s, errors.position_error_m
    for k, (ax, axis) in enumerate(zip(axes[:3], ("north", "east", "down"))):
        ax.plot(t, e[:, k], lw=1.0, color=f"C{k}", label=f"e_{axis[0].upper()}")
        sigma = errors.sigma_m[:, k]
        if np.isfinite(sigma).any():
            ax.fill_between(t, -sigma, sigma, color="0.6", alpha=0.35, lw=0,
                            label="±1σ (ODOMETRY)")
            ax.plot(t, 3 * sigma, "k--", lw=0.8, label="±3σ")
            ax.plot(t, -3 * sigma, "k--", lw=0.8)
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_ylabel(f"{axis} (m)")
        ax.legend(**_OUTSIDE_LEGEND)
        ax.grid(True, alpha=0.3)
    axes[0].set_title("Estimate against truth: position error p̂ − p (LOCAL_POSITION_NED − "
                      "HIL_STATE_QUATERNION)" + suffix, fontsize="medium")
    ax = axes[3]
    ax.plot(t, errors.position_error_norm_m, lw=1.0, color="k", label="‖e‖")
    ax.plot(t, np.hypot(e[:, 0], e[:, 1]), lw=1.0, color="C4", label="‖e_NE‖ horizontal")
    ax.plot(t, np.abs(e[:, 2]), lw=1.0, color="C2", label="|e_D| vertical")
    if errors.accuracy_source is not None:
        for sigma, color, what in ((errors.horiz_sigma_m, "C4", "horizontal"),
                                   (errors.vert_sigma_m, "C2", "vertical")):
            ax.plot(t, sigma, color=color, ls=":", lw=1.0, label=f"{what} 1σ")
            ax.plot(t, 3 * sigma, color=color, ls="--", lw=0.8, label=f"{what} 3σ")
        ax.set_title(f"σ from {errors.accuracy_source}", fontsize="small")
    ax.set_ylabel("|error| (m)")
    _headroom(ax, 0.0)
    ax.legend(**_OUTSIDE_LEGEND)
    ax.grid(True, alpha=0.3)
    ax = axes[4]
    if errors.attitude_time_s.size:
        ax.plot(errors.attitude_time_s, errors.attitude_error_deg, lw=1.0, color="C3",
                label="angle(q̂, q)")
        ax.legend(**_OUTSIDE_LEGEND)
        _headroom(ax, 0.0)
    else:
        _no_data(ax, "ATTITUDE_QUATERNION within the truth's span")
    ax.set_ylabel("attitude error (deg)")
    ax.set_xlabel("vehicle time (s)")
    ax.grid(True, alpha=0.3)


def _plot_innovations(fig, log: FlightLog, suffix: str) -> None:
    """innovations.png: ESTIMATOR_STATUS's test ratios against the gate at 1 (the ratios that
    are 0 throughout named, not drawn), and a few flag bits as steps."""
    ax1 = fig.add_subplot(2, 1, 1)
    ax2 = fig.add_subplot(2, 1, 2, sharex=ax1)
    t, ratios = log.estimator_time_s, log.estimator_ratios
    shares = gate_shares(log)
    idle = []
    for k, name in enumerate(ESTIMATOR_RATIOS):
        column = ratios[:, k]
        if not np.any(np.nan_to_num(column) != 0.0):
            idle.append(name)
            continue
        ax1.plot(t, column, lw=1.0, color=f"C{k}",
                 label=f"{name} (above 1: {_percent(shares[name])})")
    ax1.axhline(GATE_RATIO, color="r", ls="--", lw=1.2, label="gate (1)")
    highest = float(np.nanmax(ratios)) if np.isfinite(ratios).any() else 0.0
    ax1.set_ylim(0.0, min(RATIO_VIEW_MAX, max(1.5, 1.1 * highest)))
    notes = []
    if highest > RATIO_VIEW_MAX:
        notes.append(f"beyond the view: ratios up to {format_value(highest)}")
    if idle:
        notes.append("0 throughout: " + ", ".join(idle))
    if notes:
        ax1.text(0.01, 0.97, "; ".join(notes), transform=ax1.transAxes, fontsize="small",
                 va="top", bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "none"})
    ax1.set_ylabel("test ratio")
    ax1.set_title("Innovation test ratios (ESTIMATOR_STATUS)" + suffix, fontsize="medium")
    ax1.legend(**_OUTSIDE_LEGEND)
    ax1.grid(True, alpha=0.3)
    step = 1.0 / (_rate_hz(t) or 1.0)  # the last sample holds for one period
    for k, (name, bit) in enumerate(ESTIMATOR_FLAG_BITS):
        on = ((log.estimator_flags & bit) != 0).astype(int)
        edges = np.diff(np.concatenate([[0], on, [0]]))
        starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        ends_s = [t[j] if j < t.size else t[-1] + step for j in ends]
        ax2.broken_barh([(t[i], e - t[i]) for i, e in zip(starts, ends_s)], (k - 0.35, 0.7),
                        color=f"C{k}")
        ax2.axhline(k, color="0.85", lw=0.8, zorder=0)
    ax2.set_yticks(range(len(ESTIMATOR_FLAG_BITS)))
    ax2.set_yticklabels([name for name, _ in ESTIMATOR_FLAG_BITS], fontsize="small")
    ax2.set_ylim(-0.6, len(ESTIMATOR_FLAG_BITS) - 0.4)
    ax2.set_title("ESTIMATOR_STATUS flags (a bar: set)", fontsize="small")
    ax2.set_xlabel("vehicle time (s)")
    ax2.grid(True, axis="x", alpha=0.3)


def write_report(log: FlightLog, out_dir: str | os.PathLike, title: str = "") -> list[Path]:
    """Write path_3d.png, tracking_error.png, attitude_error.png, inputs.png, rotors.png, then
    estimate_vs_truth.png (when the log has a truth) and innovations.png (when it has
    ESTIMATOR_STATUS), and claims.md into ``out_dir`` (created); return their paths. Needs
    matplotlib (RuntimeError if absent)."""
    Figure, FigureCanvasAgg = _matplotlib()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    suffix = f" — {title}" if title else ""
    written: list[Path] = []

    def save(fig, name: str) -> None:
        FigureCanvasAgg(fig)
        fig.tight_layout()
        path = out / name
        fig.savefig(path, dpi=110)
        written.append(path)

    # 3-D path: north, east, altitude (= −z NED)
    fig = Figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    p, tg = log.position_m, log.target_position_m
    if log.has_truth:
        truth = log.truth_position_m
        ax.plot(truth[:, 0], truth[:, 1], -truth[:, 2], label="vehicle (truth)", lw=1.5)
        ax.plot(p[:, 0], p[:, 1], -p[:, 2], ":", label="estimate", lw=1.0)
    else:
        ax.plot(p[:, 0], p[:, 1], -p[:, 2], label="vehicle", lw=1.5)
    if tg.size:
        ax.plot(tg[:, 0], tg[:, 1], -tg[:, 2], "--", label="target", lw=1.0)
    ax.set_xlabel("x north (m)")
    ax.set_ylabel("y east (m)")
    ax.set_zlabel("altitude = −z NED (m)")
    ax.set_title("3-D path against the target" + suffix)
    ax.legend()
    save(fig, "path_3d.png")

    # tracking error
    fig = Figure(figsize=(8, 4))
    ax = fig.add_subplot()
    err = log.tracking_error_m
    ok = np.isfinite(err) & (err > 0)
    if ok.any():
        label = "‖p_true − p_target‖ (truth)" if log.has_truth else "‖p − p_target‖"
        ax.semilogy(log.time_s[ok], err[ok], lw=1.0, label=label)
        ax.axhline(1e-3, color="k", ls=":", lw=0.8, label="1 mm (seed's claim)")
        ax.legend()
    else:
        _no_data(ax, "position sample with a target")
    ax.set_xlabel("vehicle time (s)")
    ax.set_ylabel("tracking error ‖e_p‖ (m)")
    ax.set_title("Tracking error from telemetry" + (" (true position)" if log.has_truth else "")
                 + suffix)
    ax.grid(True, which="both", alpha=0.3)
    save(fig, "tracking_error.png")

    # attitude error
    series = _present_series(log)
    fig = Figure(figsize=(8, 6))
    ax1, ax2 = fig.add_subplot(2, 1, 1), fig.add_subplot(2, 1, 2)
    _plot_series(ax1, series, "eta_e", "SMC_ETA_E", [f"η_e,{a}" for a in "xyz"])
    ax1.set_ylabel("η_e (vector part)")
    ax1.set_title("Attitude error quaternion" + suffix)
    _plot_series(ax2, series, "q_e", "SMC_QE", ["q_e"], color="C3")
    ax2.set_ylabel("q_e (scalar part)")
    ax2.set_xlabel("vehicle time (s)")
    save(fig, "attitude_error.png")

    # inputs
    fig = Figure(figsize=(8, 6))
    ax1, ax2 = fig.add_subplot(2, 1, 1), fig.add_subplot(2, 1, 2)
    _plot_series(ax1, series, "u1_N", "SMC_U1", ["u1"])
    ax1.set_ylabel("u1 thrust (N)")
    ax1.set_title("Control inputs" + suffix)
    _plot_series(ax2, series, "tau_Nm", "SMC_TAU", [f"τ_{a}" for a in "xyz"])
    ax2.set_ylabel("τ body FRD (N·m)")
    ax2.set_xlabel("vehicle time (s)")
    save(fig, "inputs.png")

    # rotor commands
    fig = Figure(figsize=(8, 4.5))
    _plot_rotors(fig.add_subplot(), log, suffix)
    save(fig, "rotors.png")

    if log.has_truth:
        fig = Figure(figsize=(11, 13))
        _plot_estimate_vs_truth(fig, log, suffix)
        save(fig, "estimate_vs_truth.png")
    if log.estimator_time_s.size:
        fig = Figure(figsize=(11, 7))
        _plot_innovations(fig, log, suffix)
        save(fig, "innovations.png")

    claims = out / "claims.md"
    try:
        metrics = log_metrics(log, title)
    except ValueError:  # no position sample with a target: the pictures, no figures
        metrics = None
    claims.write_text(claims_markdown(log, metrics, title), encoding="utf-8")
    written.append(claims)
    return written


# --- the gcs subcommands ------------------------------------------------------------------------

def cmd_record(args) -> int:
    """``gcs record``: write every datagram's frames to a .tlog until --duration or a signal."""
    if args.duration is not None and not args.duration > 0:
        raise ValueError("--duration must be > 0")
    master = args.master or default_master(args.instance)
    try:
        endpoint, peer = open_link(master)
    except OSError as exc:
        print(f"gcs record: error: cannot bind for {master}: {exc}", file=sys.stderr)
        return 1
    codec = Codec(GCS_SYSTEM_ID, GCS_COMPONENT_ID)
    stop: list[int] = []
    old_handlers = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old_handlers[sig] = signal.signal(sig, lambda signum, _frame: stop.append(signum))
    received = datagrams = heartbeats = 0
    learn_peer = peer is None  # udpin: answer whoever sends
    host, port = endpoint.address
    try:
        with TlogWriter(args.file) as writer:
            target = f"; sending to {peer[0]}:{peer[1]}" if peer else ""
            print(f"gcs record: bound udp {host}:{port}{target}; writing {args.file}", flush=True)
            now = time.monotonic()
            deadline = None if args.duration is None else now + args.duration
            next_hb = now
            while not stop:
                now = time.monotonic()
                if deadline is not None and now >= deadline:
                    break
                if peer is not None and now >= next_hb:
                    hb = codec.encode_heartbeat(type=mavlink2.MAV_TYPE_GCS,
                                                autopilot=mavlink2.MAV_AUTOPILOT_INVALID)
                    if endpoint.send(hb, peer):
                        writer.write(hb)  # a ground station logs what it sends, as MAVProxy
                        heartbeats += 1
                    next_hb = now + HEARTBEAT_PERIOD_S
                timeout = POLL_PERIOD_S if deadline is None else min(POLL_PERIOD_S,
                                                                     deadline - now)
                if not wait_readable([endpoint], timeout):
                    continue
                got = endpoint.recv()
                while got is not None:
                    data, addr = got
                    if learn_peer:
                        peer = addr
                    datagrams += 1
                    received += writer.write(data)
                    got = endpoint.recv()
            dropped = writer.dropped_bytes
            total = writer.frames_written
    finally:
        endpoint.close()
        for sig, handler in old_handlers.items():
            signal.signal(sig, handler)
    why = f"signal {stop[0]}" if stop else "duration reached"
    print(f"gcs record: recorded {total} messages ({received} received in {datagrams} "
          f"datagrams, {heartbeats} GCS heartbeats sent), {dropped} bytes dropped; "
          f"stopped: {why}", flush=True)
    return 0


def cmd_report(args) -> int:
    """``gcs report``: load a .tlog, write the figures and claims.md, print the table."""
    try:
        log, what = select_window(load_tlog(args.file, system_id=args.system_id), args.window)
        print(f"gcs report: {Path(args.file).name}: {what}", flush=True)
        paths = write_report(log, args.out, title=Path(args.file).name)
    except (FileNotFoundError, RuntimeError, ValueError) as exc:
        print(f"gcs report: error: {exc}", file=sys.stderr)
        return 1
    try:
        print(claims_table(log_metrics(log, Path(args.file).name)))
    except ValueError as exc:
        print(f"gcs report: no figures: {exc}")
    summary = estimation_summary(log)
    if summary:
        print(summary)
    print()
    for path in paths:
        print(path)
    return 0


RECORD_HELP = """\
Record a flight's telemetry to a .tlog (MAVProxy/QGroundControl format: 8-byte big-endian
wall-clock µs, then one MAVLink frame, per record), as a ground station does. By default it
calls the autopilot's own ground-station port (udpout:127.0.0.1:18570 + instance), which
answers every address that talks to it, so it records beside other gcs commands and beside
QGroundControl or MAVProxy on udp 14550 + instance; --master udpin:HOST:PORT listens instead
(e.g. on 14550 + instance, where the autopilot sends unasked, when nothing else does). A GCS
HEARTBEAT (system 255, component MISSIONPLANNER) goes out once a second to whoever it talks
to, so the vehicle keeps streaming to it (a peer silent for 10 s is forgotten); the heartbeats
are logged too. Stops after --duration seconds of wall
time, or on Ctrl-C / SIGTERM, and prints how many messages it recorded. The first line printed
names the UDP address bound ("bound udp HOST:PORT"), useful with port 0.
"""

REPORT_HELP = """\
Read a .tlog (from `gcs record`, MAVProxy or QGroundControl) and draw the seed's figures into
--out: path_3d.png (3-D path against the target), tracking_error.png (‖p − p_target‖, log
scale), attitude_error.png (η_e and q_e), inputs.png (u1 and τ), rotors.png (the four rotor
commands against 0 and thrust_max, from ACTUATOR_OUTPUT_STATUS or SERVO_OUTPUT_RAW) and
claims.md (the seed's claims from the telemetry, the log's duration, samples, each rotor's
saturated share and mode changes). Prints the claims table and the paths written. Only the
vehicle's messages are read: --system-id, else the first system with a QUADROTOR heartbeat.
Figures come from telemetry at its rate (see claims.md).
A flight on the onboard estimator adds estimate_vs_truth.png (the estimate's position error
against the truth, HIL_STATE_QUATERNION, with the estimator's ±1σ/±3σ, and its attitude
error), innovations.png (ESTIMATOR_STATUS's test ratios against the gate at 1, and its flags)
and an Estimation section in claims.md; with a truth in the log, the tracking error is that of
the TRUE position, not of the estimate.
Needs matplotlib: pip install 'smc-quad-sitl[report]'.
"""


def register(subparsers) -> None:
    """Add the ``record`` and ``report`` subcommands to a ``gcs`` parser's subparsers; each
    sets ``func`` (``args.func(args) -> int``)."""
    rec = subparsers.add_parser("record", help="record the vehicle's telemetry to a .tlog",
                                description=RECORD_HELP,
                                epilog="examples:\n"
                                       "  gcs record flight.tlog                  # until Ctrl-C\n"
                                       "  gcs record flight.tlog --duration 30 --instance 1\n"
                                       "  gcs record f.tlog --master udpin:127.0.0.1:14550",
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    rec.add_argument("file", metavar="FILE.tlog", help="the log to write (replaced if present)")
    rec.add_argument("--master", metavar=MASTER_METAVAR, help=MASTER_HELP)
    rec.add_argument("--instance", type=int, default=0, metavar="I", help=INSTANCE_HELP)
    rec.add_argument("--duration", type=float, default=None, metavar="S",
                     help="stop after S seconds of wall time (default: until Ctrl-C/SIGTERM)")
    rec.set_defaults(func=cmd_record)

    rep = subparsers.add_parser("report", help="draw a .tlog's figures and the seed's claims",
                                description=REPORT_HELP,
                                epilog="examples:\n"
                                       "  gcs report flight.tlog --out report/   # OFFBOARD part\n"
                                       "  gcs report flight.tlog --out all/ --window all\n"
                                       "  gcs report flight.tlog --out w/ --window 12:32",
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    rep.add_argument("file", metavar="FILE.tlog", help="the log to read")
    rep.add_argument("--out", required=True, metavar="DIR",
                     help="directory for the PNGs and claims.md (created)")
    rep.add_argument("--system-id", type=int, default=None, metavar="N",
                     help="the vehicle's MAVLink system id (default: the first QUADROTOR "
                          "heartbeat's)")
    rep.add_argument("--window", default="offboard", metavar="offboard|all|START:END",
                     help="which part of the flight the figures and claims cover: the longest "
                          "armed OFFBOARD stretch (default; the whole log when there is none), "
                          "all of it, or vehicle seconds START:END")
    rep.set_defaults(func=cmd_report)


BOUND_LINE = re.compile(r"bound udp (?P<host>[\d.]+):(?P<port>\d+)")
"""Matches the first line ``gcs record`` prints (for scripts and tests)."""
