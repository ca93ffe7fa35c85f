"""The onboard estimator the autopilot calls: the ESKF (``eskf``) wrapped with ground alignment,
sensor timeouts, resets on a sensor's return, the PX4-like preflight checks and an
ESTIMATOR_STATUS-like summary. Pure: sensor samples (``samples``) in, ``VehicleState`` out.

Times are the plant's microseconds. A sample's time is the time it is *of*, except the GPS's,
which is its delivery time: the fix was measured ``gps_delay_s`` earlier (PX4's EKF2_GPS_DELAY);
the filter fuses it at its buffered state of that time. Mocap stamps are capture times.

Sensor presence comes from the scenario's ``[sensors.*]`` tables (``EstimatorConfig.from_tables``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from autopilot import quaternion as qt
from autopilot.control.types import VehicleState
from autopilot.estimation import eskf as E
from autopilot.estimation.filters import LowPassFilter2p
from autopilot.estimation.samples import (BaroSample, GpsSample, ImuSample, MagSample,
                                          MocapSample, SensorFrame)

# MAVLink ESTIMATOR_STATUS_FLAGS
ATTITUDE = 1
VELOCITY_HORIZ = 2
VELOCITY_VERT = 4
POS_HORIZ_REL = 8
POS_HORIZ_ABS = 16
POS_VERT_ABS = 32
POS_VERT_AGL = 64
CONST_POS_MODE = 128
PRED_POS_HORIZ_REL = 256
PRED_POS_HORIZ_ABS = 512
GPS_GLITCH = 1024
ACCEL_ERROR = 2048

# MAV_SEVERITY
WARNING = 4
INFO = 6

# 1 Pa of static pressure in metres of altitude near sea level (ρ = 1.225 kg/m³, g0)
PA_TO_M = 1.0 / (1.225 * 9.80665)


@dataclass(frozen=True)
class EstimatorConfig:
    # -- which sensors the vehicle has
    has_imu: bool = True
    has_mag: bool = True
    has_baro: bool = True
    has_gps: bool = True
    has_mocap: bool = False
    # -- IMU, the filter's process noise (datasheet figures)
    gyro_noise_density_rad_s_rthz: float = 1.8665e-4
    gyro_bias_random_walk_rad_s2_rthz: float = 3.8785e-5
    gyro_bias_correlation_time_s: float = 1000.0    # not modelled: a random walk
    gyro_turn_on_bias_sigma_rad_s: float = 0.0087   # initial σ of b_g (in-air start)
    accel_noise_density_m_s2_rthz: float = 1.86e-3
    accel_bias_random_walk_m_s3_rthz: float = 6.0e-3
    accel_bias_correlation_time_s: float = 300.0    # not modelled (random walk)
    accel_turn_on_bias_sigma_m_s2: float = 0.196    # initial σ of b_a
    gravity_m_s2: float = 9.81
    # -- magnetometer and the earth field
    mag_rate_hz: float = 100.0
    mag_noise_density_gauss_rthz: float = 4.0e-4    # σ per sample = density·√rate
    declination_deg: float = 3.0
    inclination_deg: float = 63.5
    strength_gauss: float = 0.482
    # -- barometer
    baro_rate_hz: float = 50.0
    baro_noise_pa: float = 1.0                      # σ per sample (1 Pa ≈ 0.083 m)
    baro_drift_sigma_m: float = 0.0                 # > 0 with a correlation time: the offset's walk
    baro_drift_correlation_time_s: float = 0.0
    baro_bias_random_walk_m_rthz: float = 0.005     # m/√s, used when no drift figures are given
    baro_bias_init_sigma_m: float = 0.5
    home_alt_m: float = 488.0                       # home AMSL (m): baro = home_alt − p_z + b_baro
    # -- GPS
    gps_rate_hz: float = 5.0
    gps_delay_s: float = 0.12                       # EKF2_GPS_DELAY
    gps_horizontal_sigma_m: float = 0.02            # σ of the receiver's correlated position error
    gps_vertical_sigma_m: float = 0.035
    gps_correlation_time_s: float = 60.0
    gps_position_white_sigma_m: float = 0.005       # a small white part on each fix (m)
    gps_velocity_sigma_m_s: float = 0.05
    gps_velocity_vertical_sigma_m_s: float = 0.08
    # -- motion capture
    mocap_rate_hz: float = 100.0
    mocap_latency_s: float = 0.004                  # informative: mocap stamps are capture times
    mocap_position_sigma_m: float = 5.0e-4
    mocap_attitude_sigma_rad: float = 1.0e-3
    # -- gyro low-pass for the body rate the controller sees
    gyro_cutoff_hz: float = 40.0                    # IMU_GYRO_CUTOFF
    # -- innovation gates (σ): EKF2_GPS_P_GATE, EKF2_GPS_V_GATE, EKF2_BARO_GATE, EKF2_MAG_GATE,
    #    EKF2_EV_POS_GATE / EKF2_EVA_GATE
    gps_pos_gate: float = 5.0
    gps_vel_gate: float = 5.0
    baro_gate: float = 5.0
    mag_gate: float = 3.0
    mocap_gate: float = 5.0
    # -- timeouts (s)
    gps_timeout_s: float = 0.5
    mocap_timeout_s: float = 0.2
    baro_timeout_s: float = 0.5
    mag_timeout_s: float = 0.5
    no_aid_timeout_s: float = 5.0                   # EKF2_NOAID_TOUT
    gps_reset_timeout_s: float = 7.0                # all fixes rejected this long: reset to GPS
    #                                                 (EKF2's reset_timeout_max)
    # -- alignment
    align_s: float = 1.0
    align_gyro_motion_rad_s: float = 0.05           # restart the alignment above |ω| (0.1 s mean)
    align_accel_motion_m_s2: float = 0.5            # ... or |‖f‖ − g| (0.1 s mean)
    align_yaw_sigma_rad: float = 0.05               # yaw σ after a mag alignment
    no_mag_yaw_sigma_rad: float = 1.0               # yaw σ without a mag (yaw 0)
    align_vel_sigma_m_s: float = 0.1                # static on the ground
    no_position_sigma_m: float = 100.0              # horizontal σ with no position sensor
    # -- in-air start from a known pose (start_known): P0 and the draw
    init_pos_sigma_m: float = 0.1
    init_vel_sigma_m_s: float = 0.1
    init_att_sigma_rad: float = 0.02
    # -- preflight checks (converged)
    ready_horiz_accuracy_m: float = 0.5
    ready_vert_accuracy_m: float = 1.0
    ready_vel_accuracy_m_s: float = 0.5
    ready_att_sigma_deg: float = 2.0
    gps_check_s: float = 10.0                       # GPS healthy this long before arming (EKF2's 10 s)
    # -- filter
    buffer_s: float = 0.3                           # delayed-measurement buffer (≥ delays + 0.1 s)

    @property
    def field_ned_gauss(self) -> np.ndarray:
        d, i = math.radians(self.declination_deg), math.radians(self.inclination_deg)
        return self.strength_gauss * np.array([math.cos(i) * math.cos(d),
                                               math.cos(i) * math.sin(d), math.sin(i)])

    @property
    def mag_sigma_gauss(self) -> float:
        return self.mag_noise_density_gauss_rthz * math.sqrt(self.mag_rate_hz)

    @property
    def baro_sigma_m(self) -> float:
        return self.baro_noise_pa * PA_TO_M

    def noise(self) -> E.EskfNoise:
        if self.baro_drift_sigma_m > 0.0 and self.baro_drift_correlation_time_s > 0.0:
            baro_rw = self.baro_drift_sigma_m * math.sqrt(2.0 / self.baro_drift_correlation_time_s)
        else:
            baro_rw = self.baro_bias_random_walk_m_rthz
        return E.EskfNoise(
            gyro_noise_density_rad_s_rthz=self.gyro_noise_density_rad_s_rthz,
            gyro_bias_random_walk_rad_s2_rthz=self.gyro_bias_random_walk_rad_s2_rthz,
            accel_noise_density_m_s2_rthz=self.accel_noise_density_m_s2_rthz,
            accel_bias_random_walk_m_s3_rthz=self.accel_bias_random_walk_m_s3_rthz,
            gps_bias_sigma_m=(self.gps_horizontal_sigma_m, self.gps_horizontal_sigma_m,
                              self.gps_vertical_sigma_m),
            gps_bias_correlation_time_s=self.gps_correlation_time_s,
            baro_bias_random_walk_m_rthz=baro_rw,
            gravity_m_s2=self.gravity_m_s2,
            buffer_s=max(self.buffer_s, self.gps_delay_s + 0.1, self.mocap_latency_s + 0.1))

    @classmethod
    def from_tables(cls, sensors: dict | None, estimator: dict | None = None) -> EstimatorConfig:
        """From a scenario's ``[sensors]`` table (its ``[sensors.imu]``, ``.mag``, ``.baro``,
        ``.gps``, ``.mocap`` sub-tables; a sensor is fitted when its table is present and not
        ``enabled = false``) and its ``[estimator]`` table (keys = this class's field names,
        overriding). Missing keys take the defaults; ``seed``, ``enabled``, ``outages_s`` and
        sensor keys the estimator does not use are ignored; an unknown ``[estimator]`` key is
        an error."""
        names = {f.name for f in fields(cls)}
        values: dict = {}
        sensors = sensors or {}
        earth = {"declination_deg", "inclination_deg", "strength_gauss"}
        for sensor in ("imu", "mag", "baro", "gps", "mocap"):
            table = sensors.get(sensor)
            present = isinstance(table, dict) and table.get("enabled", True) is not False
            values[f"has_{sensor}"] = present
            if not isinstance(table, dict):
                continue
            for key, value in table.items():
                if key in ("seed", "enabled", "outages_s"):
                    continue
                name = key if sensor == "imu" or (sensor == "mag" and key in earth) \
                    else f"{sensor}_{key}"
                if name in names:
                    values[name] = value
        for key, value in (estimator or {}).items():
            if key not in names:
                raise ValueError(f"[estimator] has an unknown key {key!r}")
            values[key] = value
        config = cls()
        typed = {}
        for f in fields(cls):
            if f.name in values:
                default = getattr(config, f.name)
                typed[f.name] = bool(values[f.name]) if isinstance(default, bool) \
                    else float(values[f.name])
        return replace(config, **typed)


@dataclass(frozen=True)
class EstimatorStatus:
    """What ESTIMATOR_STATUS carries (flags: the ESTIMATOR_STATUS_FLAGS bits above), plus the
    sensors' health and the alignment / preflight state."""

    flags: int
    vel_ratio: float            # latest innovation test ratios (≤ 1 passes)
    pos_horiz_ratio: float
    pos_vert_ratio: float
    mag_ratio: float
    pos_horiz_accuracy_m: float  # 1σ from P: sqrt(P_NN + P_EE)
    pos_vert_accuracy_m: float   # sqrt(P_DD)
    gps_ok: bool
    mocap_ok: bool
    baro_ok: bool
    mag_ok: bool
    position_valid: bool
    reset_counter: int
    aligned: bool
    converged: bool


_NAMES = {"gps": "GPS", "mocap": "Mocap", "baro": "Baro", "mag": "Mag"}


class Estimator:
    """The estimator of one vehicle. Per attitude tick: ``on_frame`` (or ``on_imu`` then the
    others), ``check_timeouts(now)``, then ``vehicle_state()`` for the controller and
    ``events()`` / ``status()`` for the link. Either ``start_known`` (in-air start) or a ground
    alignment: the first ``align_s`` of static IMU (restarted on motion), the mag for yaw, the
    first position fix for p (and v); then ``aligned``, and ``converged`` once the preflight
    checks pass (``why_not_ready`` says which fails).

    A GPS (or mocap) back after its timeout resets the position (and the velocity, for GPS) to
    the measurement, unless the other position sensor is still healthy; each reset counts in
    ``reset_counter``. ``position_valid`` goes False after ``no_aid_timeout_s`` without a fused
    horizontal position (dead reckoning until then)."""

    def __init__(self, config: EstimatorConfig, attitude_hz: int, fast: bool = False):
        """fast: the filter predicts with the compiled kernel (``eskf_kernels``; the same
        floats as the pure-Python reference)."""
        self.config = config
        self.attitude_hz = int(attitude_hz)
        self.filter = E.Eskf(config.noise(), fast=fast)
        self.gyro_lpf = LowPassFilter2p(attitude_hz, config.gyro_cutoff_hz)
        self._lpf_started = False
        self._body_rate = (0.0, 0.0, 0.0)
        self.aligned = False
        self.position_valid = False
        self.reset_counter = 0
        self.align_restarts = 0
        self._events: list[tuple[int, str]] = []
        self._now: int | None = None
        self._fitted = {"gps": config.has_gps, "mocap": config.has_mocap,
                        "baro": config.has_baro, "mag": config.has_mag}
        self._timeout_s = {"gps": config.gps_timeout_s, "mocap": config.mocap_timeout_s,
                           "baro": config.baro_timeout_s, "mag": config.mag_timeout_s}
        self._last_seen: dict[str, int | None] = {k: None for k in self._fitted}
        self._lost = {k: False for k in self._fitted}
        self._last_aid: int | None = None        # last horizontal position fusion (now-time)
        self._gps_rejected_since: int | None = None
        self._gps_healthy_since: int | None = None  # the first fix since GPS last went missing
        self._gps_glitch = False
        self.ratios = {"vel": 0.0, "pos_horiz": 0.0, "pos_vert": 0.0, "mag": 0.0}
        self._align_reset()
        self._m_w = self._m_f = None
        self._latest: dict[str, object] = {}
        self._field_ned_gauss = config.field_ned_gauss  # (3,) the earth field, every mag sample

    # ---- helpers -----------------------------------------------------------------------------
    def _event(self, severity: int, text: str) -> None:
        self._events.append((severity, text))

    def events(self) -> list[tuple[int, str]]:
        out, self._events = self._events, []
        return out

    def _tick(self, time_usec: int) -> None:
        if self._now is None or time_usec > self._now:
            self._now = int(time_usec)

    def _seen(self, sensor: str, time_usec: int) -> bool:
        """Note a sample; True if it ends a timeout (the sensor is back)."""
        self._tick(time_usec)
        self._last_seen[sensor] = int(time_usec)
        if sensor == "gps" and self._gps_healthy_since is None:
            self._gps_healthy_since = int(time_usec)
        if self._lost[sensor]:
            self._lost[sensor] = False
            self._event(INFO, f"{_NAMES[sensor]} regained")
            return True
        return False

    def _ok(self, sensor: str) -> bool:
        return (self._fitted[sensor] and self._last_seen[sensor] is not None
                and not self._lost[sensor])

    def _aided(self) -> None:
        self._last_aid = self._now
        if self.aligned and not self.position_valid:
            self.position_valid = True
            self._event(INFO, "position estimate valid")

    # ---- start -------------------------------------------------------------------------------
    def start_known(self, time_usec: int, state: VehicleState, seed: int) -> None:
        """In-air start from a known pose: the filter starts at ``state`` perturbed by a draw from
        its P0 (position, velocity, attitude; the biases start at 0 with their turn-on σ)."""
        c = self.config
        rng = np.random.default_rng(seed)
        sig = np.zeros(E.N)
        sig[E.P_] = c.init_pos_sigma_m
        sig[E.V_] = c.init_vel_sigma_m_s
        sig[E.TH] = c.init_att_sigma_rad
        sig[E.BA] = c.accel_turn_on_bias_sigma_m_s2
        sig[E.BG] = c.gyro_turn_on_bias_sigma_rad_s
        sig[E.BGPS] = (c.gps_horizontal_sigma_m, c.gps_horizontal_sigma_m, c.gps_vertical_sigma_m)
        sig[E.BBARO] = c.baro_bias_init_sigma_m
        x = np.zeros(E.NX)
        x[E.X_P] = state.position_m
        x[E.X_V] = state.velocity_m_s
        x[E.X_Q] = state.attitude
        dx = np.zeros(E.N)
        dx[0:9] = rng.standard_normal(9) * sig[0:9]
        x = E.inject(x, dx)
        self.filter.initialise(time_usec, x, np.diag(sig * sig))
        self._tick(time_usec)
        for k in self._last_seen:
            self._last_seen[k] = int(time_usec)
        # the GPS checks passed before launch, as the alignment did
        self._gps_healthy_since = int(time_usec - self.config.gps_check_s * 1e6)
        self._last_aid = int(time_usec)
        self.aligned = True
        self.position_valid = self._fitted["gps"] or self._fitted["mocap"]
        self._event(INFO, "EKF aligned")

    def _align_reset(self) -> None:
        self._a_n = 0
        self._a_f = np.zeros(3)
        self._a_w = np.zeros(3)
        self._a_t = 0.0
        self._a_m = np.zeros(3)
        self._a_mn = 0

    def _align_imu(self, s: ImuSample) -> None:
        c = self.config
        f = np.array(s.specific_force_m_s2)
        w = np.array(s.body_rate_rad_s)
        # motion test on 0.1 s exponential averages (one sample's gyro noise alone can exceed
        # the threshold)
        if self._m_w is None:
            self._m_w, self._m_f = w, f
        k = min(1.0, s.dt_s / 0.1)
        self._m_w = self._m_w + k * (w - self._m_w)
        self._m_f = self._m_f + k * (f - self._m_f)
        if (np.linalg.norm(self._m_w) > c.align_gyro_motion_rad_s
                or abs(np.linalg.norm(self._m_f) - c.gravity_m_s2) > c.align_accel_motion_m_s2):
            if self._a_n:
                self.align_restarts += 1
            self._align_reset()
            return
        self._a_n += 1
        self._a_f += f
        self._a_w += w
        self._a_t += s.dt_s
        if self._a_t + 1e-9 < c.align_s or (self._fitted["mag"] and self._a_mn == 0):
            return
        # a position source: GPS or mocap if fitted, else the baro's height, else none
        gps, mocap, baro = (self._latest.get(k) for k in ("gps", "mocap", "baro"))
        if (self._fitted["gps"] or self._fitted["mocap"]) and gps is None and mocap is None:
            return
        if not (self._fitted["gps"] or self._fitted["mocap"]) and self._fitted["baro"] \
                and baro is None:
            return
        self._align_finish(s.time_usec, gps, mocap, baro)

    def _align_finish(self, time_usec, gps: GpsSample | None, mocap: MocapSample | None,
                      baro: BaroSample | None) -> None:
        c = self.config
        f = self._a_f / self._a_n
        roll = math.atan2(-f[1], -f[2])
        pitch = math.atan2(f[0], math.hypot(f[1], f[2]))
        q_tilt = qt.from_euler_zyx(roll, pitch, 0.0)
        if self._a_mn:
            m = E.rot(q_tilt) @ (self._a_m / self._a_mn)     # the field in the level frame
            yaw = math.radians(c.declination_deg) - math.atan2(m[1], m[0])
            yaw_sigma = c.align_yaw_sigma_rad
        else:
            yaw, yaw_sigma = 0.0, c.no_mag_yaw_sigma_rad
        q = qt.from_euler_zyx(roll, pitch, yaw)
        x = np.zeros(E.NX)
        x[E.X_Q] = q
        x[E.X_BG] = self._a_w / self._a_n
        P = np.zeros((E.N, E.N))
        # tilt from the mean specific force f̄ = −g Rᵀe3 + b_a + n: g[u]× δθ = b_a + n with
        # u = R̂ᵀ e3, so δθ = A (b_a + n), A = pinv(g[u]×); the yaw error is along u.
        u = E.rot(q).T @ E.E3
        A = np.linalg.pinv(c.gravity_m_s2 * E.skew(u))
        var_ba = c.accel_turn_on_bias_sigma_m_s2 ** 2
        var_n = c.accel_noise_density_m_s2_rthz ** 2 / self._a_t
        P[E.TH, E.TH] = (var_ba + var_n) * A @ A.T + yaw_sigma ** 2 * np.outer(u, u)
        P[E.TH, E.BA] = var_ba * A
        P[E.BA, E.TH] = var_ba * A.T
        P[E.BA, E.BA] = var_ba * E.I3
        P[E.BG, E.BG] = (c.gyro_noise_density_rad_s_rthz ** 2 / self._a_t + 1e-8) * E.I3
        sg = np.array([c.gps_horizontal_sigma_m, c.gps_horizontal_sigma_m, c.gps_vertical_sigma_m])
        P[E.BGPS, E.BGPS] = np.diag(sg * sg)
        P[E.V_, E.V_] = c.align_vel_sigma_m_s ** 2 * E.I3
        var_bb = c.baro_bias_init_sigma_m ** 2
        P[E.BBARO, E.BBARO] = var_bb
        if mocap is not None:
            x[E.X_P] = mocap.position_m
            P[E.P_, E.P_] = c.mocap_position_sigma_m ** 2 * E.I3
        elif gps is not None:
            # z = p + b_gps + w: p̂ = z, so e_p = −b_gps − w, correlated with e_bgps
            x[E.X_P] = gps.position_m
            x[E.X_V] = gps.velocity_m_s
            P[E.P_, E.P_] = np.diag(sg * sg) + c.gps_position_white_sigma_m ** 2 * E.I3
            P[E.P_, E.BGPS] = P[E.BGPS, E.P_] = -np.diag(sg * sg)
            sv = np.array([c.gps_velocity_sigma_m_s, c.gps_velocity_sigma_m_s,
                           c.gps_velocity_vertical_sigma_m_s])
            P[E.V_, E.V_] = np.diag(sv * sv)
        else:
            P[0:2, 0:2] = c.no_position_sigma_m ** 2 * np.eye(2)
            if baro is not None:
                # z = home − p_z + b + w: p̂_z = home − z, e_pz = b + w
                x[2] = c.home_alt_m - baro.altitude_m
                P[2, 2] = var_bb + c.baro_sigma_m ** 2
                P[2, E.BBARO] = P[E.BBARO, 2] = var_bb
            else:
                P[2, 2] = c.no_position_sigma_m ** 2
        if baro is not None and (mocap is not None or gps is not None):
            x[E.X_BBARO] = baro.altitude_m - (c.home_alt_m - x[2])
        self.filter.initialise(time_usec, x, P)
        self.aligned = True
        if mocap is not None or gps is not None:
            self._aided()
        self._event(INFO, "EKF aligned")

    # ---- samples -----------------------------------------------------------------------------
    def on_imu(self, s: ImuSample) -> None:
        self._tick(s.time_usec)
        if self.aligned:
            self.filter.predict(s)
            bg = self.filter.x[E.X_BG].tolist()
        else:
            self._align_imu(s)
            bg = (0.0, 0.0, 0.0)
        wm = s.body_rate_rad_s
        w = (wm[0] - bg[0], wm[1] - bg[1], wm[2] - bg[2])
        if not self._lpf_started:
            self._body_rate = self.gyro_lpf.reset(w)
            self._lpf_started = True
        else:
            self._body_rate = self.gyro_lpf.apply(w)

    def on_mag(self, s: MagSample) -> None:
        self._seen("mag", s.time_usec)
        c = self.config
        if not self.aligned:
            self._a_m += np.array(s.field_gauss)
            self._a_mn += 1
            return
        res = self.filter.fuse_one(s.time_usec, E.mag(s.field_gauss, self._field_ned_gauss,
                                                      c.mag_sigma_gauss, c.mag_gate))
        if res is not None:
            self.ratios["mag"] = float(res.test_ratio.max())  # np.max's value, half its call

    def on_baro(self, s: BaroSample) -> None:
        self._seen("baro", s.time_usec)
        self._latest["baro"] = s
        c = self.config
        if not self.aligned:
            return
        res = self.filter.fuse_one(s.time_usec, E.baro(s.altitude_m, c.home_alt_m,
                                                       c.baro_sigma_m, c.baro_gate))
        if res is not None:
            self.ratios["pos_vert"] = float(res.test_ratio[0])

    def _gps_sigmas(self):
        c = self.config
        sg = np.array([c.gps_horizontal_sigma_m, c.gps_horizontal_sigma_m, c.gps_vertical_sigma_m])
        sv = np.array([c.gps_velocity_sigma_m_s, c.gps_velocity_sigma_m_s,
                       c.gps_velocity_vertical_sigma_m_s])
        return sg, sv

    def _reset_to_gps(self, t_m: int, s: GpsSample, why: str) -> None:
        sg, sv = self._gps_sigmas()
        w = self.config.gps_position_white_sigma_m
        values = {"p": np.array(s.position_m), "v": np.array(s.velocity_m_s), "bgps": np.zeros(3)}
        if self.filter.reset_states(t_m, values,
                                    {"p": np.sqrt(sg * sg + w * w), "v": sv, "bgps": sg}):
            self.reset_counter += 1
            self._aided()
            self._event(INFO, f"EKF position and velocity reset to GPS ({why})")

    def on_gps(self, s: GpsSample) -> None:
        if s.fix_type < 3:
            return
        back = self._seen("gps", s.time_usec)
        self._latest["gps"] = s
        if not self.aligned:
            return
        c = self.config
        t_m = s.time_usec - int(round(c.gps_delay_s * 1e6))
        if back and not self._ok("mocap"):
            self._reset_to_gps(t_m, s, "GPS regained")
            return
        sg, sv = self._gps_sigmas()
        w = c.gps_position_white_sigma_m
        res, res_v = self.filter.fuse(t_m, [E.gps_position(s.position_m, w, c.gps_pos_gate),
                                            E.gps_velocity(s.velocity_m_s, sv, c.gps_vel_gate)])
        if res_v is not None:
            self.ratios["vel"] = float(np.max(res_v.test_ratio))
        if res is not None:
            self.ratios["pos_horiz"] = float(np.max(res.test_ratio[0:2]))
            if not self._fitted["baro"]:
                self.ratios["pos_vert"] = float(res.test_ratio[2])
            self._gps_glitch = not res.accepted
            if res.accepted:
                self._gps_rejected_since = None
                self._aided()
            else:
                if self._gps_rejected_since is None:
                    self._gps_rejected_since = s.time_usec
                    self._event(WARNING, "GPS position rejected: innovation test failed")
                elif s.time_usec - self._gps_rejected_since > c.gps_reset_timeout_s * 1e6:
                    self._gps_rejected_since = None
                    self._reset_to_gps(t_m, s, "innovation test failed for too long")

    def on_mocap(self, s: MocapSample) -> None:
        back = self._seen("mocap", s.time_usec)
        self._latest["mocap"] = s
        if not self.aligned:
            return
        c = self.config
        att = E.mocap_attitude(s.attitude, c.mocap_attitude_sigma_rad, c.mocap_gate)
        if back and not self._ok("gps"):
            if self.filter.reset_states(s.time_usec, {"p": np.array(s.position_m)},
                                        {"p": np.full(3, c.mocap_position_sigma_m)}):
                self.reset_counter += 1
                self._aided()
                self._event(INFO, "EKF position reset to mocap (Mocap regained)")
            self.filter.fuse_one(s.time_usec, att)
        else:
            res, _ = self.filter.fuse(s.time_usec, [
                E.mocap_position(s.position_m, c.mocap_position_sigma_m, c.mocap_gate), att])
            if res is not None:
                if not self._fitted["gps"]:
                    self.ratios["pos_horiz"] = float(np.max(res.test_ratio[0:2]))
                if not (self._fitted["gps"] or self._fitted["baro"]):
                    self.ratios["pos_vert"] = float(res.test_ratio[2])
                if res.accepted:
                    self._aided()

    def on_frame(self, frame: SensorFrame) -> None:
        if frame.imu is not None:
            self.on_imu(frame.imu)
        if frame.mag is not None:
            self.on_mag(frame.mag)
        if frame.baro is not None:
            self.on_baro(frame.baro)
        if frame.gps is not None:
            self.on_gps(frame.gps)
        if frame.mocap is not None:
            self.on_mocap(frame.mocap)

    def check_timeouts(self, time_usec: int) -> None:
        self._tick(time_usec)
        now = self._now
        for sensor, fitted in self._fitted.items():
            if not fitted or self._lost[sensor]:
                continue
            last = self._last_seen[sensor]
            if last is None:
                self._last_seen[sensor] = last = now
            if now - last >= self._timeout_s[sensor] * 1e6:
                self._lost[sensor] = True
                if sensor == "gps":
                    self._gps_healthy_since = None
                self._event(WARNING, f"{_NAMES[sensor]} lost")
        if (self.aligned and self.position_valid and self._last_aid is not None
                and now - self._last_aid > self.config.no_aid_timeout_s * 1e6):
            self.position_valid = False
            self._event(WARNING, f"position estimate invalid: no aiding for "
                                 f"{self.config.no_aid_timeout_s:g} s")

    # ---- outputs -----------------------------------------------------------------------------
    def vehicle_state(self) -> VehicleState:
        if not self.filter.initialised:
            return VehicleState(body_rate_rad_s=self._body_rate)
        xs = self.filter.x.tolist()  # the same floats as float() of each entry, in one call
        return VehicleState(tuple(xs[0:3]), tuple(xs[3:6]), tuple(xs[6:10]), self._body_rate)

    def _accuracies(self) -> tuple[float, float, float, float]:
        P = self.filter.P
        return (math.sqrt(P[0, 0] + P[1, 1]), math.sqrt(P[2, 2]),
                math.sqrt(P[3, 3] + P[4, 4]), math.sqrt(float(np.max(np.diag(P)[E.TH]))))

    def why_not_ready(self) -> str | None:
        c = self.config
        if not self.aligned:
            return "Preflight Fail: ekf2 not aligned"
        if self._fitted["gps"]:
            since = self._gps_healthy_since
            healthy_s = 0.0 if since is None or self._now is None else (self._now - since) / 1e6
            if healthy_s < c.gps_check_s:
                return (f"Preflight Fail: GPS checks not passed yet (healthy {healthy_s:.1f} of "
                        f"{c.gps_check_s:g} s)")
        horiz, vert, vel, att = self._accuracies()
        if att > math.radians(c.ready_att_sigma_deg):
            return "Preflight Fail: attitude estimate not converged"
        if (self._fitted["gps"] or self._fitted["mocap"]) and not self.position_valid:
            return "Preflight Fail: position estimate invalid"
        if (self._fitted["gps"] or self._fitted["mocap"]) and horiz > c.ready_horiz_accuracy_m:
            return "Preflight Fail: horizontal position accuracy too low"
        if vert > c.ready_vert_accuracy_m:
            return "Preflight Fail: vertical position accuracy too low"
        if (self._fitted["gps"] or self._fitted["mocap"]) and vel > c.ready_vel_accuracy_m_s:
            return "Preflight Fail: velocity accuracy too low"
        if self._gps_glitch:
            return "Preflight Fail: GPS position innovation test failed"
        return None

    @property
    def converged(self) -> bool:
        return self.why_not_ready() is None

    def status(self) -> EstimatorStatus:
        flags = 0
        horiz = vert = float("inf")
        if self.aligned:
            horiz, vert, _, _ = self._accuracies()
            flags |= ATTITUDE
            vertical = self._ok("baro") or self._ok("gps") or self._ok("mocap")
            if self.position_valid:
                # as EKF2's solution status: the position is "good" while a sensor aids it, and
                # only predicted (dead reckoning) while none does, until no_aid_timeout_s
                flags |= VELOCITY_HORIZ | PRED_POS_HORIZ_REL
                if self._ok("gps") or self._ok("mocap"):
                    flags |= POS_HORIZ_REL
                if self._fitted["gps"]:
                    flags |= PRED_POS_HORIZ_ABS
                    if self._ok("gps"):
                        flags |= POS_HORIZ_ABS
            else:
                flags |= CONST_POS_MODE
            if vertical or self.position_valid:
                flags |= VELOCITY_VERT | POS_VERT_ABS | POS_VERT_AGL
            if self._gps_glitch:
                flags |= GPS_GLITCH
        return EstimatorStatus(
            flags=flags, vel_ratio=self.ratios["vel"], pos_horiz_ratio=self.ratios["pos_horiz"],
            pos_vert_ratio=self.ratios["pos_vert"], mag_ratio=self.ratios["mag"],
            pos_horiz_accuracy_m=horiz, pos_vert_accuracy_m=vert,
            gps_ok=self._ok("gps"), mocap_ok=self._ok("mocap"), baro_ok=self._ok("baro"),
            mag_ok=self._ok("mag"), position_valid=self.position_valid,
            reset_counter=self.reset_counter, aligned=self.aligned, converged=self.converged)
