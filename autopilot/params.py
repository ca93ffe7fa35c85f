"""The autopilot's one parameter table, PX4-style: declared once, validated, persisted.

What it is
----------
Every value a ground station may read or tune over MAVLink's parameter protocol is one
``ParamSpec`` row of the table ``build_table`` returns: name, type, default, range, unit, a
one-line description, and for enumerations the accepted values. ``Parameters`` is the live
store built from that table: it validates every write the same way (from PARAM_SET, from the
saved file, from tests), keeps a ``version`` counter that the flight process polls to apply
new gains on its next controller step, and turns the SMC_* rows back into a
``ControllerConfig`` (``Parameters.controller_config``). This module is pure: no sockets, no
MAVLink messages; the link code encodes its PARAM_VALUE replies with ``to_wire``.

Naming
------
PX4's conventions: at most 16 characters (MAVLink's ``param_id`` field), upper case, a group
prefix (``SMC_`` for this controller's gains, PX4's own names and defaults for the commander,
takeoff/land, failsafe and identity parameters, so that QGroundControl and MAVSDK find what they
look for: ``MIS_TAKEOFF_ALT``, ``COM_DISARM_LAND``, ``MAV_SYS_ID``, ``SYS_AUTOSTART`` ...).
The SMC_* defaults come from the scenario's controller, so an untouched table flies the
scenario exactly.

Persistence
-----------
``Parameters(table, path)`` saves after every accepted ``set``. The file is JSON::

    {"format": "smc-quad-params", "format_version": 1, "params": {"SMC_K1": 2.5}}

holding only the values that differ from the table's defaults (a new default in a later
scenario is picked up for every parameter the user never touched). ``load`` also accepts a
flat object ``{"SMC_K1": 2.5}`` for hand-written files. Every entry goes through the same
validation as ``set``; what is refused (unknown name, read-only, out of range, a corrupt or
empty file) becomes a warning string and the default is kept. ``save`` is atomic: a temporary
file in the same directory, flushed and fsynced, then ``os.replace``-d over the old one, so a
crash leaves either the old file or the new one, never half of one.

Wire encoding
-------------
MAVLink's PARAM_VALUE/PARAM_SET carry every value in one float32 ``param_value``. PX4 sends
INT32 parameters *bytewise*: the int32's four bytes reinterpreted as the float32 (``struct``
``'<i'`` packed, ``'<f'`` unpacked), and REAL32 ones as plain float32. The autopilot advertises
MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE, which is what MAVSDK and QGroundControl expect of
PX4. ``to_wire``/``from_wire`` do that and its inverse. A float parameter set over the wire
arrives float32-rounded (0.1 arrives as 0.100000001490116...) and that is what is stored;
bounds are compared with a float32 tolerance so that a client sending a bound exactly (which
float32 may round just outside it) is accepted, clamped to the bound.

Caveat: an int32 whose bit pattern is a *signalling* float32 NaN (0x7F800001-0x7FBFFFFF and
0xFF800001-0xFFBFFFFF, i.e. 2139095041..2143289343 and -8388607..-4194305) does not survive a
Python float (the CPU quiets the NaN), so no int parameter's range may contain one;
``ParamSpec`` checks that.
"""

from __future__ import annotations

import dataclasses
import json
import math
import numbers
import os
import struct
import tempfile
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20.common import MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32

from autopilot.control.cascade import CONTROLLER_KINDS, ControllerConfig
from autopilot.control.envelope import EnvelopeLimits
from autopilot.control.types import AttitudeLaw
from autopilot.estimation.estimator import EstimatorConfig

PARAM_NAME_MAX_CHARS = 16
"""MAVLink's ``param_id`` is char[16], not NUL-terminated when full."""

FILE_FORMAT = "smc-quad-params"
FILE_FORMAT_VERSION = 1

INT32_MIN = -2**31
INT32_MAX = 2**31 - 1

_SIGNALLING_NAN_INTS = ((0x7F800001, 0x7FBFFFFF), (-0x007FFFFF, -0x00400001))
"""Inclusive int32 ranges whose bit patterns are signalling float32 NaNs (see module docstring)."""

_FLOAT32_REL_TOL = 2.0**-23
"""Relative tolerance on bounds: one float32 ulp, so a bound sent as float32 still counts."""

ATTITUDE_LAW_CODES: dict[int, AttitudeLaw] = {0: AttitudeLaw.CONSISTENT, 1: AttitudeLaw.PRINTED}
"""SMC_ATT_LAW value -> the attitude SMC's law."""

FF_SOURCE_CODES: dict[int, str] = {0: "demand", 1: "reference"}
"""SMC_FF_SRC value -> ControllerConfig.rate_ff_source."""

Value = float | int


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: its name, MAVLink type, default, accepted range and what it means.

    name : at most 16 characters (MAVLink's param_id), unique in a table.
    kind : "float" (MAV_PARAM_TYPE_REAL32) or "int" (MAV_PARAM_TYPE_INT32).
    default, min, max : in ``unit``; min <= default <= max (checked).
    unit : SI unit as text, "" for none. description : one line.
    choices : for enumerations, value -> label; only these values are accepted.
    read_only : refused by ``Parameters.set`` (identity parameters clients read).
    """

    name: str
    kind: str
    default: Value
    min: Value
    max: Value
    unit: str
    description: str
    choices: dict[int, str] | None = None
    read_only: bool = False

    def __post_init__(self) -> None:
        if not (0 < len(self.name) <= PARAM_NAME_MAX_CHARS) or not self.name.isascii():
            raise ValueError(f"parameter name {self.name!r} must be 1 to {PARAM_NAME_MAX_CHARS} "
                             "ASCII characters (MAVLink's param_id)")
        if self.kind not in ("float", "int"):
            raise ValueError(f"{self.name}: kind must be 'float' or 'int', got {self.kind!r}")
        for what in ("default", "min", "max"):
            value = getattr(self, what)
            if not isinstance(value, numbers.Real) or not math.isfinite(value):
                raise ValueError(f"{self.name}: {what} must be a finite number, got {value!r}")
            if self.kind == "int" and value != int(value):
                raise ValueError(f"{self.name}: {what} of an int parameter must be whole, "
                                 f"got {value!r}")
            # Normalise the stored type: ints as int, floats as float.
            object.__setattr__(self, what, int(value) if self.kind == "int" else float(value))
        if not self.min <= self.default <= self.max:
            raise ValueError(f"{self.name}: default {_fmt(self.default)} is outside "
                             f"[{_fmt(self.min)}, {_fmt(self.max)}] {self.unit}".rstrip())
        if self.kind == "int":
            if self.min < INT32_MIN or self.max > INT32_MAX:
                raise ValueError(f"{self.name}: range must fit in an int32")
            for low, high in _SIGNALLING_NAN_INTS:
                if self.min <= high and low <= self.max:
                    raise ValueError(f"{self.name}: range [{self.min}, {self.max}] contains int32 "
                                     "values that do not survive bytewise float32 encoding")
        if self.choices is not None:
            if self.kind != "int" or not self.choices:
                raise ValueError(f"{self.name}: choices need an int parameter and at least one "
                                 "value")
            outside = [c for c in self.choices if not self.min <= c <= self.max]
            if outside:
                raise ValueError(f"{self.name}: choices {outside} are outside [{self.min}, "
                                 f"{self.max}]")
            if self.default not in self.choices:
                raise ValueError(f"{self.name}: default {self.default} is not one of the choices")

    @property
    def mav_type(self) -> int:
        """pymavlink's MAV_PARAM_TYPE_REAL32 or MAV_PARAM_TYPE_INT32 for this parameter."""
        return MAV_PARAM_TYPE_REAL32 if self.kind == "float" else MAV_PARAM_TYPE_INT32


def _float(name: str, default: float, lo: float, hi: float, unit: str, text: str) -> ParamSpec:
    return ParamSpec(name, "float", float(default), lo, hi, unit, text)


def _int(name: str, default: int, lo: int, hi: int, text: str,
         choices: dict[int, str] | None = None, read_only: bool = False,
         unit: str = "") -> ParamSpec:
    return ParamSpec(name, "int", default, lo, hi, unit, text, choices, read_only)


def build_table(controller: ControllerConfig, system_id: int, estimator: str = "truth",
                estimator_config: EstimatorConfig | None = None,
                thrust_model_factor: float = 0.0) -> tuple[ParamSpec, ...]:
    """The autopilot's parameter table: SMC gains defaulting to ``controller``'s, then PX4's
    flight/commander parameters with PX4's defaults, the onboard estimator's (EKF2_EN from
    ``estimator``, "truth" or "eskf"; the others from ``estimator_config``, default
    ``EstimatorConfig()``), then the identity parameters. THR_MDL_FAC defaults to
    ``thrust_model_factor`` (the description file's).

    Raises ValueError when a gain of ``controller`` is outside its parameter's range (a scenario
    the table cannot represent) or ``system_id`` is not 1..255.
    """
    c = controller
    est = estimator_config if estimator_config is not None else EstimatorConfig()
    lam, kom = c.lambda_1_s, c.k_omega_Nms
    e = c.envelope if c.envelope is not None else EnvelopeLimits()
    hover = (c.mass_kg * c.gravity_m_s2 / (4.0 * c.rotor_thrust_max_N)
             if c.rotor_thrust_max_N > 0.0 else 0.5)
    law_code = {law: code for code, law in ATTITUDE_LAW_CODES.items()}[AttitudeLaw(c.attitude_law)]
    return (
        # --- Position SMC (outer loop, position_hz): s = ė + k1 e, F = m(... − k2 s − ρ1 sat(s/ε1))
        _float("SMC_K1", c.k1, 0.01, 100.0, "1/s",
               "Position SMC k1: slope of the sliding surface s = de + k1 e (error decay rate)"),
        _float("SMC_K2", c.k2, 0.01, 100.0, "1/s",
               "Position SMC k2: linear reaching gain driving the surface s to zero"),
        _float("SMC_RHO1", c.rho1, 0.0, 100.0, "m/s^2",
               "Position SMC rho1: switching gain; rho1 >= D_F/m rejects the force disturbance"),
        _float("SMC_EPS1", c.eps1, 0.001, 10.0, "m/s",
               "Position SMC eps1: boundary layer of sat(s/eps1); wider is smoother, less exact"),
        # --- Attitude SMC (inner loop, attitude_hz): S = Ω̃ + Λ q̃, torque with K_Ω, ρ2, ε2, k_q
        _float("SMC_LAM_X", lam[0], 0.01, 1000.0, "1/s",
               "Attitude SMC Lambda x: sliding-surface weight of the roll quaternion error"),
        _float("SMC_LAM_Y", lam[1], 0.01, 1000.0, "1/s",
               "Attitude SMC Lambda y: sliding-surface weight of the pitch quaternion error"),
        _float("SMC_LAM_Z", lam[2], 0.01, 1000.0, "1/s",
               "Attitude SMC Lambda z: sliding-surface weight of the yaw quaternion error"),
        _float("SMC_KOM_X", kom[0], 0.001, 1000.0, "N.m.s",
               "Attitude SMC K_Omega x: linear reaching gain on the roll sliding variable"),
        _float("SMC_KOM_Y", kom[1], 0.001, 1000.0, "N.m.s",
               "Attitude SMC K_Omega y: linear reaching gain on the pitch sliding variable"),
        _float("SMC_KOM_Z", kom[2], 0.001, 1000.0, "N.m.s",
               "Attitude SMC K_Omega z: linear reaching gain on the yaw sliding variable"),
        _float("SMC_RHO2", c.rho2_Nm, 0.0, 1000.0, "N.m",
               "Attitude SMC rho2: switching torque; rho2 >= D_tau rejects the torque disturbance"),
        _float("SMC_EPS2", c.eps2_rad_s, 0.001, 100.0, "rad/s",
               "Attitude SMC eps2: boundary layer of sat(S/eps2) against chattering"),
        _float("SMC_KQ", c.k_q_Nm, 0.0, 1000.0, "N.m",
               "Attitude SMC k_q: torque on the quaternion scalar error eta_e"),
        _int("SMC_ATT_LAW", law_code, 0, 1,
             "Attitude SMC torque law: consistent (provably stable) or as the seed prints it",
             choices={0: "consistent", 1: "printed"}),
        _int("SMC_RATE_FF", int(bool(c.rate_feedforward)), 0, 1,
             "Feed the desired body rate and its derivative (from differencing Q_d) forward",
             choices={0: "off", 1: "on"}),
        _float("SMC_FF_CUTOFF", c.rate_ff_cutoff_hz, 0.0, 50.0, "Hz",
               "Low-pass cutoff of that rate feed-forward (flying on an estimate, differencing "
               "amplifies its noise); 0: none"),
        _int("CTRL_KIND", list(CONTROLLER_KINDS).index(c.kind), 0, len(CONTROLLER_KINDS) - 1,
             "Which controller flies (its gains from the scenario's [controller.gains]); "
             "applies from the next step, the cascade's envelope and allocation kept",
             choices={i: k for i, k in enumerate(CONTROLLER_KINDS)}),
        _int("SMC_FF_SRC", {s: k for k, s in FF_SOURCE_CODES.items()}[c.rate_ff_source], 0, 1,
             "Rate feed-forward from the force demand's attitude (the seed's) or from the "
             "setpoint's own (noise-free on an estimated state)",
             choices={0: "demand", 1: "reference"}),
        # --- Flight envelope and allocation (PX4's names, meanings, defaults and ranges, from
        # PX4's mc_pos_control and control_allocator parameter files; the defaults are the
        # scenario's [envelope], PX4's where it says nothing). No effect in the seed's
        # idealized world (a scenario with controller.envelope = false).
        _float("MPC_XY_VEL_MAX", e.xy_vel_max_m_s, 0.5, 20.0, "m/s",
               "Maximum horizontal velocity: the reference governor's limit"),
        _float("MPC_Z_VEL_MAX_UP", e.z_vel_max_up_m_s, 0.5, 8.0, "m/s",
               "Maximum ascent velocity"),
        _float("MPC_Z_VEL_MAX_DN", e.z_vel_max_dn_m_s, 0.5, 4.0, "m/s",
               "Maximum descent velocity"),
        _float("MPC_ACC_HOR_MAX", e.acc_hor_max_m_s2, 2.0, 15.0, "m/s^2",
               "Maximum horizontal acceleration of the reference"),
        _float("MPC_ACC_UP_MAX", e.acc_up_max_m_s2, 2.0, 15.0, "m/s^2",
               "Maximum upwards acceleration of the reference"),
        _float("MPC_ACC_DOWN_MAX", e.acc_down_max_m_s2, 2.0, 15.0, "m/s^2",
               "Maximum downwards acceleration of the reference"),
        _float("MPC_JERK_MAX", e.jerk_max_m_s3, 0.5, 500.0, "m/s^3",
               "Maximum jerk of the reference"),
        _float("MPC_XY_ERR_MAX", e.xy_err_max_m, 0.0, 10.0, "m",
               "Horizontal lead of the reference over the vehicle at which it waits; 0 disables"),
        _float("MPC_Z_ERR_MAX", e.z_err_max_m, 0.0, 10.0, "m",
               "Vertical lead of the reference over the vehicle at which it waits; 0 disables"),
        _float("MPC_YAWRAUTO_MAX", e.yaw_rate_max_deg_s, 5.0, 360.0, "deg/s",
               "Maximum yaw rate of the reference heading"),
        _float("MPC_YAWRAUTO_ACC", e.yaw_acc_max_deg_s2, 5.0, 360.0, "deg/s^2",
               "Maximum yaw acceleration of the reference heading"),
        _float("MPC_TILTMAX_AIR", e.tilt_max_deg, 20.0, 89.0, "deg",
               "Maximum tilt of the thrust vector in the air"),
        _float("MPC_THR_MIN", e.thrust_min, 0.05, 0.5, "norm",
               "Minimum collective thrust, a fraction of the rotors' total"),
        _float("MPC_THR_MAX", e.thrust_max, 0.0, 1.0, "norm",
               "Maximum collective thrust, a fraction of the rotors' total"),
        ParamSpec("MPC_THR_HOVER", "float", hover, min(0.1, hover), max(0.8, hover), "norm",
                  "Hover thrust of the controller's model (m g over the rotors' total); "
                  "read-only: it follows the vehicle model", read_only=True),
        _int("MC_AIRMODE", int(bool(c.airmode)), 0, 1,
             "Airmode: raise the collective thrust to keep roll/pitch authority",
             choices={0: "Disabled", 1: "Roll/Pitch"}),
        _float("THR_MDL_FAC", thrust_model_factor, 0.0, 1.0, "norm",
               "Thrust model of the rotor commands on PX4's simulator API: thrust = (1 - f) u + "
               "f u^2 of command u (0 linear, 1 quadratic: command = rotor speed)"),
        # --- Takeoff, landing, commander (PX4 names and defaults)
        _float("MIS_TAKEOFF_ALT", 2.5, 0.0, 100.0, "m",
               "Takeoff altitude above the takeoff point"),
        _float("MPC_TKO_SPEED", 1.5, 0.1, 5.0, "m/s", "Climb speed during takeoff"),
        _float("MPC_LAND_SPEED", 0.7, 0.1, 3.0, "m/s", "Descent speed during landing"),
        _float("COM_DISARM_LAND", 2.0, -1.0, 20.0, "s",
               "Disarm this long after landing is detected; -1 disables auto-disarm"),
        _float("COM_DISARM_PRFLT", 10.0, -1.0, 60.0, "s",
               "Disarm this long after arming if no takeoff follows; -1 disables"),
        _float("COM_OF_LOSS_T", 1.0, 0.0, 60.0, "s",
               "Offboard setpoints older than this count as offboard loss"),
        _int("COM_OBL_RC_ACT", 4, 0, 5,
             "Action after offboard loss, once the vehicle has held for COM_FAIL_ACT_T",
             choices={0: "Position", 4: "Land", 5: "Hold"}),
        _float("COM_FAIL_ACT_T", 5.0, 0.0, 25.0, "s",
               "Hold position this long after a failsafe triggers before taking its action"),
        # --- Data-link-loss failsafe (PX4 names and defaults; autopilot.commander)
        _float("COM_DL_LOSS_T", 10.0, 5.0, 300.0, "s",
               "No message from any ground station for this long (simulation time) counts as "
               "data link loss"),
        _int("NAV_DLL_ACT", 0, 0, 3, "Action on data link loss while armed",
             choices={0: "Disabled", 1: "Hold", 3: "Land"}),
        # --- Geofence (PX4 names): a cylinder about home that targets must stay inside
        _float("GF_MAX_HOR_DIST", 0.0, 0.0, 10000.0, "m",
               "Geofence: maximum horizontal distance of a target from home; 0 disables"),
        _float("GF_MAX_VER_DIST", 0.0, 0.0, 10000.0, "m",
               "Geofence: maximum height of a target or takeoff above home; 0 disables"),
        # --- Failure detector (PX4 names and defaults; autopilot.failure_detector, commander)
        _int("FD_FAIL_R", 60, 0, 180,
             "FailureDetector max roll: a roll beyond +/- this for FD_FAIL_R_TTRI is an "
             "attitude failure (lockdown within 4 s of arming, else flight termination); "
             "0 disables", unit="deg"),
        _int("FD_FAIL_P", 60, 0, 180,
             "FailureDetector max pitch: a pitch beyond +/- this for FD_FAIL_P_TTRI is an "
             "attitude failure, as for roll; 0 disables", unit="deg"),
        _float("FD_FAIL_R_TTRI", 0.3, 0.02, 5.0, "s",
               "Roll failure trigger time: roll must exceed FD_FAIL_R this long"),
        _float("FD_FAIL_P_TTRI", 0.3, 0.02, 5.0, "s",
               "Pitch failure trigger time: pitch must exceed FD_FAIL_P this long"),
        _int("CBRK_FLIGHTTERM", 0, 0, 121212,
             "Circuit breaker for flight termination: 121212 turns the failure detector's "
             "termination into a warning (PX4's default; 0 here, so a flip is terminated)"),
        # --- The onboard estimator (PX4's EKF2_* and IMU_* names; autopilot.estimation). Read
        # when the autopilot starts, as PX4's reboot-required EKF2 parameters
        _int("EKF2_EN", 1 if estimator == "eskf" else 0, 0, 1,
             "Fly on the onboard estimator (an error-state Kalman filter on the sensors) or on "
             "the simulator's true state (an idealisation); applies at the next start",
             choices={0: "True state", 1: "ESKF"}),
        _float("EKF2_GPS_DELAY", est.gps_delay_s * 1000.0, 0.0, 300.0, "ms",
               "GPS measurement delay relative to the IMU; applies at the next start"),
        _float("EKF2_GPS_P_GATE", est.gps_pos_gate, 1.0, 10.0, "SD",
               "Gate size for GPS position fusion (innovation standard deviations)"),
        _float("EKF2_GPS_V_GATE", est.gps_vel_gate, 1.0, 10.0, "SD",
               "Gate size for GPS velocity fusion"),
        _float("EKF2_BARO_GATE", est.baro_gate, 1.0, 10.0, "SD",
               "Gate size for barometric height fusion"),
        _float("EKF2_MAG_GATE", est.mag_gate, 1.0, 10.0, "SD",
               "Gate size for magnetometer fusion"),
        _float("EKF2_EV_GATE", est.mocap_gate, 1.0, 1000.0, "SD",
               "Gate size for external vision (motion capture) fusion; large: ungated (a "
               "simulator's own truth as the external pose)"),
        _int("EKF2_NOAID_TOUT", round(est.no_aid_timeout_s * 1e6), 500000, 10000000,
             "Maximum inertial dead-reckoning time: without position aiding this long, the "
             "position estimate is invalid (the vehicle lands)", unit="us"),
        _float("IMU_GYRO_CUTOFF", est.gyro_cutoff_hz, 0.0, 1000.0, "Hz",
               "Low-pass cutoff of the gyro the rate loop flies on (2nd-order Butterworth); "
               "0 disables"),
        # --- Identity (what QGroundControl and MAVSDK read to recognise a PX4 multicopter)
        _int("MAV_SYS_ID", system_id, 1, 255, "MAVLink system id of this vehicle",
             read_only=True),
        _int("MAV_COMP_ID", 1, 1, 255, "MAVLink component id of the autopilot", read_only=True),
        _int("SYS_AUTOSTART", 4001, 0, 9999999,
             "Airframe id: 4001 is PX4's Generic Quadcopter", read_only=True),
        _int("MAV_TYPE", 2, 0, 255, "MAVLink vehicle type: 2 is MAV_TYPE_QUADROTOR",
             read_only=True),
        _int("COM_RC_IN_MODE", 4, 0, 4, "Manual control input source (no RC in this SITL)",
             choices={0: "RC only", 1: "Joystick only", 2: "RC and joystick with fallback",
                      3: "RC or joystick, keep first", 4: "RC and joystick disabled"}),
        _int("SYS_HITL", 0, -1, 2, "Hardware-in-the-loop mode: 0, this is software in the loop",
             choices={-1: "external HITL", 0: "HITL and SIH disabled", 1: "HITL enabled",
                      2: "SIH enabled"}, read_only=True),
    )


# ---------------------------------------------------------------------------------------------
# Wire encoding


def _kind_of(spec_or_kind: ParamSpec | str | int) -> str:
    if isinstance(spec_or_kind, ParamSpec):
        return spec_or_kind.kind
    if spec_or_kind in ("float", MAV_PARAM_TYPE_REAL32):
        return "float"
    if spec_or_kind in ("int", MAV_PARAM_TYPE_INT32):
        return "int"
    raise ValueError(f"unsupported parameter kind {spec_or_kind!r}: 'float'/REAL32 or 'int'/INT32")


def to_wire(spec: ParamSpec | str | int, value: Value) -> float:
    """The float32 ``param_value`` PX4 would send for ``value``.

    REAL32: the value rounded to float32. INT32: the int32's 4 bytes read as a float32
    (bytewise; often a denormal or a NaN, which is fine: the receiver reinterprets the bytes).
    ``spec`` may also be a kind ("float", "int") or a MAV_PARAM_TYPE.
    """
    if _kind_of(spec) == "int":
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return struct.unpack("<f", struct.pack("<f", float(value)))[0]


def from_wire(spec_or_kind: ParamSpec | str | int, wire: float) -> Value:
    """Invert ``to_wire``: the value a float32 ``param_value`` carries.

    INT32: the float32's 4 bytes read as an int32. REAL32: the float32 as a Python float.
    ``spec_or_kind`` is a ParamSpec, "float"/"int", or MAV_PARAM_TYPE_REAL32/INT32 (as a
    PARAM_SET's ``param_type`` gives it). Raises ValueError for a float beyond float32's range.
    """
    try:
        raw = struct.pack("<f", float(wire))
    except OverflowError as exc:
        raise ValueError(f"{wire!r} is not a float32") from exc
    if _kind_of(spec_or_kind) == "int":
        return struct.unpack("<i", raw)[0]
    return struct.unpack("<f", raw)[0]


# ---------------------------------------------------------------------------------------------
# The live store


@dataclass(frozen=True)
class SetResult:
    """What ``Parameters.set`` did.

    ok : the value was accepted. value : the parameter's value now (the unchanged one when
    refused; None for an unknown name). reason : "" when accepted (or a note if the value was
    stored but could not be saved), else a sentence naming the parameter and why.
    """

    ok: bool
    value: Value | None
    reason: str


def _fmt(value: object) -> str:
    if isinstance(value, bool):
        return str(int(value))
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        return f"{float(value):.7g}"
    return repr(value)


class Parameters:
    """The live parameter store: the table's values, validated writes, ``version``, persistence.

    ``version`` starts at 0 and goes up by one on every accepted ``set`` (and on a ``load`` that
    changed anything); the flight process compares it with the version it last applied and
    rebuilds its controller config (``controller_config``) on the next step.
    """

    def __init__(self, table: tuple[ParamSpec, ...] | list[ParamSpec],
                 path: str | os.PathLike | None = None) -> None:
        self._specs: tuple[ParamSpec, ...] = tuple(table)
        self._index: dict[str, int] = {}
        for i, spec in enumerate(self._specs):
            if spec.name in self._index:
                raise ValueError(f"parameter {spec.name} appears twice in the table")
            self._index[spec.name] = i
        self._values: dict[str, Value] = {s.name: s.default for s in self._specs}
        self.path: Path | None = Path(path) if path is not None else None
        self.version = 0

    # --- lookup

    def __len__(self) -> int:
        return len(self._specs)

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def names(self) -> list[str]:
        """Parameter names in table order (the order of MAVLink's param_index)."""
        return [s.name for s in self._specs]

    def index(self, name: str) -> int:
        """The MAVLink param_index of ``name``; KeyError if unknown."""
        try:
            return self._index[name]
        except KeyError:
            raise KeyError(f"no parameter named {name!r}") from None

    def spec(self, name_or_index: str | int) -> ParamSpec:
        """The row for a name (KeyError if unknown) or a param_index (IndexError if outside)."""
        if isinstance(name_or_index, str):
            return self._specs[self.index(name_or_index)]
        if not 0 <= name_or_index < len(self._specs):
            raise IndexError(f"param_index {name_or_index} is outside 0..{len(self._specs) - 1}")
        return self._specs[name_or_index]

    def get(self, name: str) -> Value:
        """The current value of ``name`` (int for int parameters); KeyError if unknown."""
        self.index(name)
        return self._values[name]

    def values(self) -> dict[str, Value]:
        """A copy of every current value, in table order."""
        return {s.name: self._values[s.name] for s in self._specs}

    # --- writes

    def check(self, name: str, value: object) -> tuple[Value | None, str]:
        """Validate ``value`` for ``name`` without storing it (writable parameters only).

        Returns (the value as it would be stored, "") or (None, the reason it is refused).
        """
        if name not in self._index:
            return None, f"{name!r} is not a parameter of this autopilot"
        spec = self.spec(name)
        if spec.read_only:
            return None, f"{name} is read-only"
        return self._validate(spec, value)

    def set(self, name: str, value: object) -> SetResult:
        """Store ``value`` if valid, bump ``version`` and save; else refuse with a reason."""
        stored, reason = self.check(name, value)
        if stored is None:
            return SetResult(False, self._values.get(name), reason)
        self._values[name] = stored
        self.version += 1
        note = ""
        if self.path is not None:
            try:
                self.save()
            except OSError as exc:
                note = f"{name} was set but could not be saved to {self.path}: {exc}"
        return SetResult(True, stored, note)

    @staticmethod
    def _validate(spec: ParamSpec, value: object) -> tuple[Value | None, str]:
        name = spec.name
        if not isinstance(value, numbers.Real):
            return None, f"{name} = {value!r} is not a number"
        number = float(value)
        if not math.isfinite(number):
            return None, f"{name} = {_fmt(value)} is not a finite number"
        unit = f" {spec.unit}" if spec.unit else ""
        if spec.kind == "int":
            if number != math.floor(number):
                return None, f"{name} = {_fmt(value)} is not a whole number ({name} is an integer)"
            stored: Value = int(value) if isinstance(value, numbers.Integral) else int(number)
            if not spec.min <= stored <= spec.max:
                return None, (f"{name} = {stored} is out of range "
                              f"[{spec.min}, {spec.max}]{unit}")
            if spec.choices is not None and stored not in spec.choices:
                listed = ", ".join(f"{k} ({v})" for k, v in spec.choices.items())
                return None, f"{name} = {stored} is not one of {listed}"
            return stored, ""
        lo, hi = spec.min, spec.max
        bound = lo if number < lo else hi if number > hi else None
        if bound is not None:
            if abs(number - bound) > _FLOAT32_REL_TOL * abs(bound):
                return None, (f"{name} = {_fmt(number)} is out of range "
                              f"[{_fmt(lo)}, {_fmt(hi)}]{unit}")
            number = bound   # a bound that float32 rounded just outside it
        return number, ""

    # --- the controller's view

    def controller_config(self, base: ControllerConfig) -> ControllerConfig:
        """``base`` with the SMC_*, MPC_* and MC_AIRMODE values; everything else (model, rates,
        whether there is an envelope at all) from ``base``."""
        v = self._values
        envelope = base.envelope
        if envelope is not None:
            envelope = EnvelopeLimits(
                xy_vel_max_m_s=float(v["MPC_XY_VEL_MAX"]),
                z_vel_max_up_m_s=float(v["MPC_Z_VEL_MAX_UP"]),
                z_vel_max_dn_m_s=float(v["MPC_Z_VEL_MAX_DN"]),
                acc_hor_max_m_s2=float(v["MPC_ACC_HOR_MAX"]),
                acc_up_max_m_s2=float(v["MPC_ACC_UP_MAX"]),
                acc_down_max_m_s2=float(v["MPC_ACC_DOWN_MAX"]),
                jerk_max_m_s3=float(v["MPC_JERK_MAX"]),
                tilt_max_deg=float(v["MPC_TILTMAX_AIR"]),
                thrust_min=float(v["MPC_THR_MIN"]),
                # a maximum set below the minimum flies the minimum plus 1 % of the rotors'
                thrust_max=max(float(v["MPC_THR_MAX"]), float(v["MPC_THR_MIN"]) + 0.01),
                xy_err_max_m=float(v["MPC_XY_ERR_MAX"]),
                z_err_max_m=float(v["MPC_Z_ERR_MAX"]),
                yaw_rate_max_deg_s=float(v["MPC_YAWRAUTO_MAX"]),
                yaw_acc_max_deg_s2=float(v["MPC_YAWRAUTO_ACC"]))
        return dataclasses.replace(
            base, envelope=envelope, airmode=bool(v["MC_AIRMODE"]),
            k1=float(v["SMC_K1"]), k2=float(v["SMC_K2"]),
            rho1=float(v["SMC_RHO1"]), eps1=float(v["SMC_EPS1"]),
            lambda_1_s=(float(v["SMC_LAM_X"]), float(v["SMC_LAM_Y"]), float(v["SMC_LAM_Z"])),
            k_omega_Nms=(float(v["SMC_KOM_X"]), float(v["SMC_KOM_Y"]), float(v["SMC_KOM_Z"])),
            rho2_Nm=float(v["SMC_RHO2"]), eps2_rad_s=float(v["SMC_EPS2"]),
            k_q_Nm=float(v["SMC_KQ"]),
            attitude_law=ATTITUDE_LAW_CODES[int(v["SMC_ATT_LAW"])],
            rate_feedforward=bool(v["SMC_RATE_FF"]),
            rate_ff_cutoff_hz=float(v["SMC_FF_CUTOFF"]),
            rate_ff_source=FF_SOURCE_CODES[int(v["SMC_FF_SRC"])],
            kind=list(CONTROLLER_KINDS)[int(v["CTRL_KIND"])],
        )

    # --- the estimator's view

    def estimator_kind(self) -> str:
        """EKF2_EN: "eskf" (fly on the onboard estimate) or "truth"."""
        return "eskf" if int(self._values["EKF2_EN"]) else "truth"

    def estimator_config(self, base: EstimatorConfig) -> EstimatorConfig:
        """``base`` with the EKF2_* and IMU_GYRO_CUTOFF values."""
        v = self._values
        return dataclasses.replace(
            base, gps_delay_s=float(v["EKF2_GPS_DELAY"]) / 1000.0,
            gps_pos_gate=float(v["EKF2_GPS_P_GATE"]), gps_vel_gate=float(v["EKF2_GPS_V_GATE"]),
            baro_gate=float(v["EKF2_BARO_GATE"]), mag_gate=float(v["EKF2_MAG_GATE"]),
            mocap_gate=float(v["EKF2_EV_GATE"]),
            no_aid_timeout_s=int(v["EKF2_NOAID_TOUT"]) / 1e6,
            gyro_cutoff_hz=float(v["IMU_GYRO_CUTOFF"]))

    # --- persistence

    def load(self) -> list[str]:
        """Reset to defaults, then apply the saved file; return a warning per ignored entry.

        A missing file (or no path) is not an error: defaults, no warnings. A corrupt, empty or
        malformed file gives one warning and leaves the defaults. ``version`` goes up by one if
        the values changed.
        """
        before = dict(self._values)
        self._values = {s.name: s.default for s in self._specs}
        warnings: list[str] = []
        entries = self._read_file(warnings)
        for name, value in entries.items():
            stored, reason = self.check(name, value)
            if stored is None:
                warnings.append(f"{self.path}: ignored {name}: {reason}")
            else:
                self._values[name] = stored
        if self._values != before:
            self.version += 1
        return warnings

    def _read_file(self, warnings: list[str]) -> dict[str, object]:
        if self.path is None or not self.path.exists():
            return {}
        try:
            data = json.loads(self.path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            warnings.append(f"{self.path}: unreadable parameter file, using defaults ({exc})")
            return {}
        if isinstance(data, dict) and "params" in data:
            if data.get("format", FILE_FORMAT) != FILE_FORMAT:
                warnings.append(f"{self.path}: format {data.get('format')!r} is not "
                                f"{FILE_FORMAT!r}, using defaults")
                return {}
            data = data["params"]
        elif isinstance(data, dict):
            data = {k: v for k, v in data.items() if k not in ("format", "format_version")}
        if not isinstance(data, dict):
            warnings.append(f"{self.path}: expected a JSON object of name -> value, using defaults")
            return {}
        return data

    def save(self) -> None:
        """Write the non-default values to ``path`` atomically (no-op without a path).

        Temp file in the same directory, flush, fsync, ``os.replace``, then fsync the directory
        so the rename itself is durable. Raises OSError if the directory cannot be written.
        """
        if self.path is None:
            return
        changed = {s.name: self._values[s.name] for s in self._specs
                   if self._values[s.name] != s.default}
        text = json.dumps({"format": FILE_FORMAT, "format_version": FILE_FORMAT_VERSION,
                           "params": changed}, indent=1, allow_nan=False) + "\n"
        directory = self.path.parent
        directory.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=directory)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as handle:
                handle.write(text)
                handle.flush()
                os.fsync(handle.fileno())
            os.replace(tmp, self.path)
        except BaseException:
            try:
                os.unlink(tmp)
            except FileNotFoundError:
                pass
            raise
        try:
            dir_fd = os.open(directory, os.O_RDONLY)
        except OSError:
            return   # not possible on every platform; the replace itself is done
        try:
            os.fsync(dir_fd)
        except OSError:
            pass
        finally:
            os.close(dir_fd)
