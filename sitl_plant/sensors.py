"""The plant's sensor models: the true state in, ``autopilot.estimation.samples`` out.

Pure: no MAVLink, no sockets, no wall clock. ``SensorSuite.sample(tick, state)`` is called once
per attitude tick (time = tick / attitude_hz) with the TRUE state at that tick and returns the
``SensorFrame`` the sensors deliver at that tick. Frames and units as in
``autopilot.estimation.samples``: positions and velocities NED (m, m/s) relative to the home,
body vectors FRD, quaternions scalar-last body FRD -> NED, times in simulation microseconds
(``tick * 1_000_000 // attitude_hz``, as ``sitl_plant.process`` stamps its messages).

Configuration: the scenario's ``[sensors]`` table, one sub-table per sensor; a sub-table present
is that sensor fitted, unless it says ``enabled = false``. No table (or no sensor fitted): no
sensors, ``SensorSuite.from_config`` returns None (the truth world). Every sub-table also takes
``outages_s = [[t0, t1], ...]``: simulation-time windows (s) in which that sensor delivers
nothing (a sample whose delivery time t satisfies t0 <= t < t1 is dropped; the sensor keeps
measuring and drawing its noise, so the samples after a window are those without it).
Unknown keys are errors.

- ``[sensors]`` ``seed = 0``: the master seed. Each sensor draws from its own
  ``Generator(PCG64(SeedSequence([seed, SensorKind])))``, re-made at every ``reset``, so fitting
  or removing one sensor never changes another's noise, a run is a function of its seed, and
  each sample draws a fixed count of normals whatever its figures (a sigma of 0 still draws).
- ``[sensors.imu]`` (``Imu``): accelerometer + gyroscope, one sample per attitude tick, covering
  the attitude period that ends at the tick. PX4 Gazebo Classic's IMU figures (the iris model's
  ``gazebo_imu_plugin`` settings: gyro 1.8665e-4 rad/s/sqrt(Hz), accelerometer 1.86e-3
  m/s^2/sqrt(Hz); the 8.7266e-4 and 6.37e-3 sometimes quoted as densities are the per-sample
  sigmas of PX4's gz x500 IMU at 250 Hz).
- ``[sensors.mag]`` (``Magnetometer``): the earth field at the home in the body frame.
- ``[sensors.baro]`` (``Barometer``): ISA static pressure at the altitude AMSL, and the pressure
  altitude it implies (``pressure_hPa``, ``pressure_altitude_m``: the autopilot imports these).
- ``[sensors.gps]`` (``Gps``): a fix measured on its rate grid and delivered ``delay_s`` later.
- ``[sensors.mocap]`` (``Mocap``): a pose captured on its rate grid, delivered ``latency_s``
  later and stamped with the capture time.

Every rate must divide attitude_hz, and every delay put its deliveries on whole attitude ticks
(ValueError otherwise), so all measurements and deliveries happen on ticks.

Noise processes. White noise of density N (unit/sqrt(Hz)) sampled at f Hz: sigma = N sqrt(f).
A first-order Gauss-Markov process b' = -b/tau + w, w white of density q (a "random walk"
figure, unit/s/sqrt(Hz)), is discretised exactly over a step T: b <- phi b + sigma_d n with
phi = exp(-T/tau) and sigma_d^2 = q^2 tau/2 (1 - phi^2) [Maybeck 4-114, as Gazebo does];
tau = inf is the plain random walk (sigma_d^2 = q^2 T). A process given by its stationary 1-sigma
s instead (the GPS error, the baro drift) has sigma_d = s sqrt(1 - phi^2) and starts from its
stationary distribution, so its 1-sigma is s at every time.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from autopilot import quaternion as quat
from autopilot.codec import PX4_SITL_HOME, GeoPoint
from autopilot.estimation.samples import (BaroSample, GpsSample, ImuSample, MagSample,
                                          MocapSample, SensorFrame)
from autopilot.vec import Vec3
from sitl_plant.dynamics import PlantState

GRAVITY_M_S2_DEFAULT = 9.81
"""The vehicle gravity the accelerometer model subtracts, unless ``from_config`` is given one."""

IMU_DRAW_BLOCK = 256
"""The IMU draws the normals of this many samples at once: numpy's Generator fills an array in
draw order, so each sample gets the same numbers as from its own ``standard_normal(12)``
(``tests/test_sensors.py``); one call per block instead of one per tick (issue 17)."""

TICK_TOLERANCE = 1e-9
"""How far (in ticks) delay_s * attitude_hz may sit from a whole number (float rounding)."""


class SensorKind(IntEnum):
    """Each sensor kind's fixed index into the seed: SeedSequence([seed, index])."""

    IMU = 0
    MAG = 1
    BARO = 2
    GPS = 3
    MOCAP = 4


# -- ISA troposphere ----------------------------------------------------------------------------

ISA_SEA_LEVEL_PRESSURE_HPA = 1013.25
ISA_SEA_LEVEL_TEMPERATURE_K = 288.15
ISA_LAPSE_RATE_K_M = 0.0065
ISA_GRAVITY_M_S2 = 9.80665
ISA_GAS_CONSTANT_J_KG_K = 287.05287  # dry air, specific
ISA_EXPONENT = ISA_GRAVITY_M_S2 / (ISA_GAS_CONSTANT_J_KG_K * ISA_LAPSE_RATE_K_M)  # 5.25588


def pressure_hPa(altitude_m: float) -> float:
    """ISA troposphere (valid below 11 km): static pressure (hPa) at ``altitude_m`` AMSL (m, up).

    p = p0 (1 - L h / T0)^(g0 / (R L)), p0 = 1013.25 hPa, T0 = 288.15 K, L = 6.5 K/km.
    """
    return ISA_SEA_LEVEL_PRESSURE_HPA * (
        1.0 - ISA_LAPSE_RATE_K_M * altitude_m / ISA_SEA_LEVEL_TEMPERATURE_K) ** ISA_EXPONENT


def pressure_altitude_m(pressure_hPa: float) -> float:
    """ISA troposphere: the altitude AMSL (m, up) at which the static pressure is
    ``pressure_hPa`` (hPa); the inverse of ``pressure_hPa``."""
    return ISA_SEA_LEVEL_TEMPERATURE_K / ISA_LAPSE_RATE_K_M * (
        1.0 - (pressure_hPa / ISA_SEA_LEVEL_PRESSURE_HPA) ** (1.0 / ISA_EXPONENT))


# -- configuration ------------------------------------------------------------------------------

Outages = tuple[tuple[float, float], ...]


def _sigma(default: float):
    """A noise figure: finite, >= 0."""
    return field(default=default, metadata={"check": "nonnegative"})


def _time_constant(default: float):
    """A correlation time (s): > 0, inf allowed (a random walk / a constant offset)."""
    return field(default=default, metadata={"check": "time_constant"})


def _rate(default: int):
    """A sample rate (whole Hz) that divides attitude_hz."""
    return field(default=default, metadata={"check": "rate"})


def _finite(default: float):
    return field(default=default, metadata={"check": "finite"})


@dataclass(frozen=True)
class ImuConfig:
    """``[sensors.imu]``, PX4 Gazebo Classic's IMU model figures.

    Gyroscope (FRD, rad/s): white noise density (rad/s/sqrt(Hz)); bias a Gauss-Markov process
    with random-walk density (rad/s^2/sqrt(Hz)) and correlation time (s), started from the
    turn-on draw N(0, turn_on_sigma^2) per axis at ``reset``. Accelerometer (FRD, m/s^2): the
    same with m/s^2/sqrt(Hz), m/s^3/sqrt(Hz). White noise per sample sigma =
    density sqrt(attitude_hz).
    """

    gyro_noise_density_rad_s_rthz: float = _sigma(1.8665e-4)
    gyro_bias_random_walk_rad_s2_rthz: float = _sigma(3.8785e-5)
    gyro_bias_correlation_time_s: float = _time_constant(1000.0)
    gyro_turn_on_bias_sigma_rad_s: float = _sigma(0.0087)
    accel_noise_density_m_s2_rthz: float = _sigma(1.86e-3)
    accel_bias_random_walk_m_s3_rthz: float = _sigma(6.0e-3)
    accel_bias_correlation_time_s: float = _time_constant(300.0)
    accel_turn_on_bias_sigma_m_s2: float = _sigma(0.196)
    outages_s: Outages = ()


@dataclass(frozen=True)
class MagConfig:
    """``[sensors.mag]``. The earth field at the home, approximately the WMM's at PX4's SITL home
    (47.40 N, 8.55 E): declination (deg, east of north), inclination (deg, down from
    horizontal), strength (gauss). White noise density (gauss/sqrt(Hz)), per sample sigma =
    density sqrt(rate_hz)."""

    rate_hz: int = _rate(100)
    noise_density_gauss_rthz: float = _sigma(4.0e-4)
    declination_deg: float = _finite(3.0)
    inclination_deg: float = _finite(63.5)
    strength_gauss: float = _sigma(0.482)
    outages_s: Outages = ()

    def field_ned_gauss(self) -> Vec3:
        """The earth field (3,) in NED, gauss: strength (cos I cos D, cos I sin D, sin I)."""
        d, i = math.radians(self.declination_deg), math.radians(self.inclination_deg)
        b = self.strength_gauss
        return (b * math.cos(i) * math.cos(d), b * math.cos(i) * math.sin(d), b * math.sin(i))


@dataclass(frozen=True)
class BaroConfig:
    """``[sensors.baro]``. White pressure noise (Pa, sigma per sample); an altitude drift (m), a
    Gauss-Markov process of stationary sigma ``drift_sigma_m`` and correlation time (s), 0 for
    none (Gazebo Classic's default); the temperature it reports (degC; the pressure is the
    standard ISA's whatever it says)."""

    rate_hz: int = _rate(50)
    noise_pa: float = _sigma(1.0)
    drift_sigma_m: float = _sigma(0.0)
    drift_correlation_time_s: float = _time_constant(300.0)
    temperature_degC: float = _finite(15.0)
    outages_s: Outages = ()


@dataclass(frozen=True)
class GpsConfig:
    """``[sensors.gps]``. Measured every 1/rate_hz s, delivered delay_s later (Gazebo Classic's
    0.12 s). Position error: a Gauss-Markov process per axis of stationary sigma (m; N and E
    each ``horizontal_sigma_m``, D ``vertical_sigma_m``) and correlation time (s), started
    from its stationary distribution. Velocity error: white (m/s; N, E and D). The fix states
    eph_m = horizontal_sigma_m, epv_m = vertical_sigma_m."""

    rate_hz: int = _rate(5)
    delay_s: float = _sigma(0.12)
    horizontal_sigma_m: float = _sigma(0.02)
    vertical_sigma_m: float = _sigma(0.035)
    correlation_time_s: float = _time_constant(60.0)
    velocity_sigma_m_s: float = _sigma(0.05)
    velocity_vertical_sigma_m_s: float = _sigma(0.08)
    outages_s: Outages = ()


@dataclass(frozen=True)
class MocapConfig:
    """``[sensors.mocap]``. Captured every 1/rate_hz s, delivered latency_s later. White noise
    per axis: position (m, NED), attitude (rad, a rotation vector on the body side:
    q_meas = q ⊗ Exp(δθ))."""

    rate_hz: int = _rate(100)
    latency_s: float = _sigma(0.004)
    position_sigma_m: float = _sigma(5.0e-4)
    attitude_sigma_rad: float = _sigma(1.0e-3)
    outages_s: Outages = ()


SENSOR_TABLES = {"imu": ImuConfig, "mag": MagConfig, "baro": BaroConfig, "gps": GpsConfig,
                 "mocap": MocapConfig}


@dataclass(frozen=True)
class SensorsConfig:
    """The parsed ``[sensors]`` table: the master seed, the rates it was checked against, and
    each fitted sensor's figures (None: not fitted, or ``enabled = false``)."""

    seed: int
    attitude_hz: int
    gravity_m_s2: float
    home: GeoPoint
    imu: ImuConfig | None = None
    mag: MagConfig | None = None
    baro: BaroConfig | None = None
    gps: GpsConfig | None = None
    mocap: MocapConfig | None = None

    @property
    def fitted(self) -> tuple[str, ...]:
        return tuple(name for name in SENSOR_TABLES if getattr(self, name) is not None)


def _number(where: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{where} must be a number, got {value!r}")
    return float(value)


def _parse_outages(where: str, value) -> Outages:
    if not isinstance(value, (list, tuple)):
        raise ValueError(f"{where} must be a list of [t0, t1] windows (s), got {value!r}")
    windows = []
    for window in value:
        if not isinstance(window, (list, tuple)) or len(window) != 2:
            raise ValueError(f"{where}: each window must be [t0, t1] (s), got {window!r}")
        t0, t1 = _number(where, window[0]), _number(where, window[1])
        if not math.isfinite(t0) or math.isnan(t1) or not t1 > t0:
            raise ValueError(f"{where}: window {list(window)!r} needs a finite t0 and t1 > t0")
        windows.append((t0, t1))
    return tuple(windows)


def _parse_sensor(name: str, table, attitude_hz: int):
    """One sensor sub-table -> its config (None when ``enabled = false``); every key checked."""
    where = f"[sensors.{name}]"
    if not isinstance(table, dict):
        raise ValueError(f"{where} must be a table, got {table!r}")
    cls = SENSOR_TABLES[name]
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(table) - set(fields) - {"enabled"})
    if unknown:
        raise ValueError(f"{where} has unknown keys {unknown} "
                         f"(expected some of {sorted([*fields, 'enabled'])})")
    enabled = table.get("enabled", True)
    if not isinstance(enabled, bool):
        raise ValueError(f"{where} enabled must be true or false, got {enabled!r}")
    values: dict = {}
    for key, value in table.items():
        if key == "enabled":
            continue
        at = f"{where} {key}"
        if key == "outages_s":
            values[key] = _parse_outages(at, value)
            continue
        check = fields[key].metadata["check"]
        if check == "rate":
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise ValueError(f"{at} must be a positive whole number of hertz, got {value!r}")
            values[key] = value
            continue
        x = _number(at, value)
        if check == "nonnegative" and not (math.isfinite(x) and x >= 0.0):
            raise ValueError(f"{at} must be finite and >= 0, got {value!r}")
        if check == "time_constant" and not x > 0.0:
            raise ValueError(f"{at} must be > 0 (s; inf allowed), got {value!r}")
        if check == "finite" and not math.isfinite(x):
            raise ValueError(f"{at} must be finite, got {value!r}")
        values[key] = x
    config = cls(**values)
    rate_hz = getattr(config, "rate_hz", None)
    if rate_hz is not None and attitude_hz % rate_hz:
        raise ValueError(f"{where} rate_hz={rate_hz} does not divide attitude_hz={attitude_hz}: "
                         "every sample must fall on a whole attitude tick")
    for key in ("delay_s", "latency_s"):
        if hasattr(config, key):
            _whole_ticks(f"{where} {key}", getattr(config, key), attitude_hz)
    return config if enabled else None


def _whole_ticks(where: str, duration_s: float, attitude_hz: int) -> int:
    """``duration_s`` in attitude ticks, or ValueError when it is not a whole number of them."""
    ticks = duration_s * attitude_hz
    n = round(ticks)
    if abs(ticks - n) > TICK_TOLERANCE:
        raise ValueError(f"{where}={duration_s!r} is not a whole number of attitude ticks "
                         f"(1/{attitude_hz} s): its deliveries would fall between ticks")
    return n


def parse_config(table: dict | None, attitude_hz: int, home: GeoPoint = PX4_SITL_HOME,
                 gravity_m_s2: float = GRAVITY_M_S2_DEFAULT) -> SensorsConfig:
    """Validate a ``[sensors]`` table (None or {}: no sensors). ValueError naming the key."""
    if isinstance(attitude_hz, bool) or not isinstance(attitude_hz, int) or attitude_hz <= 0:
        raise ValueError(f"attitude_hz must be a positive whole number, got {attitude_hz!r}")
    if not (math.isfinite(gravity_m_s2) and gravity_m_s2 >= 0.0):
        raise ValueError(f"gravity_m_s2 must be finite and >= 0, got {gravity_m_s2!r}")
    table = {} if table is None else table
    if not isinstance(table, dict):
        raise ValueError(f"[sensors] must be a table, got {table!r}")
    unknown = sorted(set(table) - set(SENSOR_TABLES) - {"seed"})
    if unknown:
        raise ValueError(f"[sensors] has unknown keys {unknown} "
                         f"(expected some of {sorted(['seed', *SENSOR_TABLES])})")
    seed = table.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"[sensors] seed must be a whole number >= 0, got {seed!r}")
    sensors = {name: _parse_sensor(name, table[name], attitude_hz)
               for name in SENSOR_TABLES if name in table}
    return SensorsConfig(seed=seed, attitude_hz=attitude_hz, gravity_m_s2=float(gravity_m_s2),
                         home=home, **sensors)


# -- helpers ------------------------------------------------------------------------------------

def _generator(seed: int, kind: SensorKind) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, int(kind)])))


def _in_outage(outages: Outages, time_s: float) -> bool:
    for t0, t1 in outages:
        if t0 <= time_s < t1:
            return True
    return False


def _gauss_markov_rw(walk_density: float, tau_s: float, dt_s: float) -> tuple[float, float]:
    """(phi, sigma_d) of b' = -b/tau + w, w of density ``walk_density``, over ``dt_s``."""
    if math.isinf(tau_s):
        return 1.0, walk_density * math.sqrt(dt_s)
    return (math.exp(-dt_s / tau_s),
            walk_density * math.sqrt(-0.5 * tau_s * math.expm1(-2.0 * dt_s / tau_s)))


def _gauss_markov_stationary(sigma: float, tau_s: float, dt_s: float) -> tuple[float, float]:
    """(phi, sigma_d) of a Gauss-Markov process of stationary 1-sigma ``sigma``, over ``dt_s``
    (tau = inf: a constant offset drawn once)."""
    if math.isinf(tau_s):
        return 1.0, 0.0
    return math.exp(-dt_s / tau_s), sigma * math.sqrt(-math.expm1(-2.0 * dt_s / tau_s))


class _Delayed:
    """Samples measured on a grid of ``period_ticks`` ticks and delivered ``delay_ticks``
    later: a FIFO of (delivery tick, sample)."""

    def __init__(self, period_ticks: int, delay_ticks: int) -> None:
        self.period_ticks = period_ticks
        self.delay_ticks = delay_ticks
        self.pending: deque = deque()

    def clear(self) -> None:
        self.pending.clear()

    def due(self, tick: int) -> bool:
        """A measurement falls on this tick."""
        return tick % self.period_ticks == 0

    def push(self, tick: int, sample) -> None:
        self.pending.append((tick + self.delay_ticks, sample))

    def pop(self, tick: int):
        """The sample delivered at this tick, or None."""
        pending = self.pending
        if pending and pending[0][0] == tick:
            return pending.popleft()[1]
        return None


# -- the sensors --------------------------------------------------------------------------------

class Imu:
    """Accelerometer + gyroscope (``ImuConfig``). The sample delivered at tick k covers the
    attitude period (t_{k-1}, t_k], dt = 1/attitude_hz, from the true states at both ends:

        Δθ = Log(q_{k-1}^-1 ⊗ q_k)                    body FRD delta angle (rad), exact
        gyro = Δθ/dt + b_g + n_g                       FRD, rad/s
        q_mid = q_{k-1} ⊗ Exp(Δθ/2)
        accel = R(q_mid)^T ((v_k − v_{k-1})/dt − g e3) + b_a + n_a     FRD, m/s^2

    so at rest on level ground it reads (0, 0, −g), in free flight the thrust and the
    disturbance force over m (unlike ``PlantState.specific_force_m_s2``, which leaves the
    disturbance out), and a touchdown's stop as the impact it is. Draws per sample, in order:
    gyro bias walk (3), accel bias walk (3), gyro white (3), accel white (3); at ``reset``: the
    turn-on biases, gyro (3), accel (3).
    """

    kind = SensorKind.IMU

    def __init__(self, config: ImuConfig, attitude_hz: int, gravity_m_s2: float,
                 fast: bool = False) -> None:
        """fast: the sample by the compiled kernel (``sitl_plant.sensor_kernels.imu_sample``,
        numba; the same floats)."""
        self.config = config
        self.attitude_hz = attitude_hz
        self.dt_s = 1.0 / attitude_hz
        self.gravity_m_s2 = gravity_m_s2
        root_hz = math.sqrt(attitude_hz)
        self.gyro_white_sigma_rad_s = config.gyro_noise_density_rad_s_rthz * root_hz
        self.accel_white_sigma_m_s2 = config.accel_noise_density_m_s2_rthz * root_hz
        self.gyro_phi, self.gyro_walk_sigma_rad_s = _gauss_markov_rw(
            config.gyro_bias_random_walk_rad_s2_rthz, config.gyro_bias_correlation_time_s,
            self.dt_s)
        self.accel_phi, self.accel_walk_sigma_m_s2 = _gauss_markov_rw(
            config.accel_bias_random_walk_m_s3_rthz, config.accel_bias_correlation_time_s,
            self.dt_s)
        self.rng: np.random.Generator | None = None
        self.gyro_bias_rad_s: Vec3 = (0.0, 0.0, 0.0)
        self.accel_bias_m_s2: Vec3 = (0.0, 0.0, 0.0)
        self._previous: PlantState | None = None
        self._previous_tick = 0
        self._normals: list[float] = []  # the current block's draws (IMU_DRAW_BLOCK samples)
        self._next = 0  # the next sample's first index into it
        self._kernel = None
        if fast:
            from sitl_plant import sensor_kernels
            self._kernel = sensor_kernels.imu_sample
            self._out = np.empty(sensor_kernels.IMU_OUT)
            self._model = np.empty(sensor_kernels.IMU_MODEL)  # filled in at each reset
            self._block = np.empty(0)  # the block's draws as an array, for the kernel
            # the first call compiles the kernel or loads its machine code: here, not at the
            # flight's first step (a plant waiting on it would stall the lockstep)
            self._kernel(0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                         0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                         np.array([0.002, 9.81, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0]), np.zeros(12),
                         0, self._out)

    def reset(self, rng: np.random.Generator, state: PlantState, tick: int) -> None:
        self.rng = rng
        self._normals, self._next = [], 0  # the blocks start after the turn-on draws
        if self._kernel is not None:
            self._block = np.empty(0)
            self._model[:] = (self.dt_s, self.gravity_m_s2, self.gyro_phi,
                              self.gyro_walk_sigma_rad_s, self.accel_phi,
                              self.accel_walk_sigma_m_s2, self.gyro_white_sigma_rad_s,
                              self.accel_white_sigma_m_s2)
        c = self.config
        n = rng.standard_normal(6).tolist()
        sg, sa = c.gyro_turn_on_bias_sigma_rad_s, c.accel_turn_on_bias_sigma_m_s2
        self.gyro_bias_rad_s = (sg * n[0], sg * n[1], sg * n[2])
        self.accel_bias_m_s2 = (sa * n[3], sa * n[4], sa * n[5])
        self._previous, self._previous_tick = state, tick

    def sample(self, tick: int, state: PlantState) -> ImuSample | None:
        """The sample over the period ending at ``tick`` (None at the reset tick: no period)."""
        previous = self._previous
        self._previous = state
        if tick == self._previous_tick:
            return None
        self._previous_tick = tick
        if self._kernel is not None:
            return self._sample_fast(tick, previous, state)
        dt = self.dt_s
        q0 = previous.attitude
        dtheta = quat.to_rotation_vector(quat.multiply(quat.conjugate(q0), state.attitude))
        q_mid = quat.multiply(q0, quat.from_rotation_vector(
            (0.5 * dtheta[0], 0.5 * dtheta[1], 0.5 * dtheta[2])))
        v0, v1 = previous.velocity_m_s, state.velocity_m_s
        accel_ned = ((v1[0] - v0[0]) / dt, (v1[1] - v0[1]) / dt,
                     (v1[2] - v0[2]) / dt - self.gravity_m_s2)
        accel = quat.rotate_inverse(q_mid, accel_ned)
        i = self._next
        if i == len(self._normals):  # the next block: the same numbers, in the same order
            self._normals = self.rng.standard_normal(12 * IMU_DRAW_BLOCK).tolist()
            i = 0
        self._next = i + 12
        n = self._normals[i:i + 12]
        pg, sg = self.gyro_phi, self.gyro_walk_sigma_rad_s
        pa, sa = self.accel_phi, self.accel_walk_sigma_m_s2
        bg, ba = self.gyro_bias_rad_s, self.accel_bias_m_s2
        bg = (pg * bg[0] + sg * n[0], pg * bg[1] + sg * n[1], pg * bg[2] + sg * n[2])
        ba = (pa * ba[0] + sa * n[3], pa * ba[1] + sa * n[4], pa * ba[2] + sa * n[5])
        self.gyro_bias_rad_s, self.accel_bias_m_s2 = bg, ba
        wg, wa = self.gyro_white_sigma_rad_s, self.accel_white_sigma_m_s2
        gyro = (dtheta[0] / dt + bg[0] + wg * n[6], dtheta[1] / dt + bg[1] + wg * n[7],
                dtheta[2] / dt + bg[2] + wg * n[8])
        specific = (accel[0] + ba[0] + wa * n[9], accel[1] + ba[1] + wa * n[10],
                    accel[2] + ba[2] + wa * n[11])
        return ImuSample(_usec(tick, self.attitude_hz), specific, gyro, dt)

    def _sample_fast(self, tick: int, previous: PlantState, state: PlantState) -> ImuSample:
        """``sample``'s arithmetic by the kernel, the same draws from the same blocks."""
        i = self._next
        if i == len(self._block):  # the next block: the same numbers, in the same order
            self._block = self.rng.standard_normal(12 * IMU_DRAW_BLOCK)
            i = 0
        self._next = i + 12
        q0, q1 = previous.attitude, state.attitude
        v0, v1 = previous.velocity_m_s, state.velocity_m_s
        bg, ba = self.gyro_bias_rad_s, self.accel_bias_m_s2
        out = self._out
        self._kernel(q0[0], q0[1], q0[2], q0[3], q1[0], q1[1], q1[2], q1[3], v0[0], v0[1], v0[2],
                     v1[0], v1[1], v1[2], bg[0], bg[1], bg[2], ba[0], ba[1], ba[2],
                     self._model, self._block, i, out)
        o = out.tolist()
        self.gyro_bias_rad_s = (o[6], o[7], o[8])
        self.accel_bias_m_s2 = (o[9], o[10], o[11])
        return ImuSample(_usec(tick, self.attitude_hz), (o[3], o[4], o[5]), (o[0], o[1], o[2]),
                         self.dt_s)


class Magnetometer:
    """The earth field at the home (``MagConfig``) in the body frame: R(q)^T h_NED + white
    noise (FRD, gauss), sampled at the tick from the true attitude. Draws per sample: 3."""

    kind = SensorKind.MAG

    def __init__(self, config: MagConfig, attitude_hz: int) -> None:
        self.config = config
        self.attitude_hz = attitude_hz
        self.period_ticks = attitude_hz // config.rate_hz
        self.field_ned_gauss = config.field_ned_gauss()
        self.sigma_gauss = config.noise_density_gauss_rthz * math.sqrt(config.rate_hz)
        self.rng: np.random.Generator | None = None

    def reset(self, rng: np.random.Generator, state: PlantState, tick: int) -> None:
        self.rng = rng

    def sample(self, tick: int, state: PlantState) -> MagSample | None:
        if tick % self.period_ticks:
            return None
        h = quat.rotate_inverse(state.attitude, self.field_ned_gauss)
        n = self.rng.standard_normal(3).tolist()
        s = self.sigma_gauss
        return MagSample(_usec(tick, self.attitude_hz),
                         (h[0] + s * n[0], h[1] + s * n[1], h[2] + s * n[2]))


class Barometer:
    """Static pressure (``BaroConfig``) at the altitude AMSL home.alt − z_NED + drift (ISA),
    plus white noise (Pa); ``altitude_m`` the pressure altitude of the noisy pressure. Draws
    per sample, in order: drift (1), pressure noise (1)."""

    kind = SensorKind.BARO

    def __init__(self, config: BaroConfig, attitude_hz: int, home: GeoPoint) -> None:
        self.config = config
        self.attitude_hz = attitude_hz
        self.period_ticks = attitude_hz // config.rate_hz
        self.home_alt_m = float(home.alt_m)
        self.drift_phi, self.drift_step_sigma_m = _gauss_markov_stationary(
            config.drift_sigma_m, config.drift_correlation_time_s, 1.0 / config.rate_hz)
        self.rng: np.random.Generator | None = None
        self.drift_m: float | None = None

    def reset(self, rng: np.random.Generator, state: PlantState, tick: int) -> None:
        self.rng = rng
        self.drift_m = None  # drawn from its stationary distribution at the first sample

    def sample(self, tick: int, state: PlantState) -> BaroSample | None:
        if tick % self.period_ticks:
            return None
        n_drift, n_pa = self.rng.standard_normal(2).tolist()
        if self.drift_m is None:
            self.drift_m = self.config.drift_sigma_m * n_drift
        else:
            self.drift_m = self.drift_phi * self.drift_m + self.drift_step_sigma_m * n_drift
        altitude = self.home_alt_m - state.position_m[2] + self.drift_m
        p_hpa = pressure_hPa(altitude) + 0.01 * self.config.noise_pa * n_pa
        return BaroSample(_usec(tick, self.attitude_hz), p_hpa, pressure_altitude_m(p_hpa),
                          self.config.temperature_degC)


class Gps:
    """A fix (``GpsConfig``) measured at the grid ticks from the true state there: position +
    a Gauss-Markov error (NED, m), velocity + white noise (NED, m/s); delivered delay_s later,
    stamped with the delivery time. Draws per measurement, in order: position error N, E, D
    (3; the first measurement draws the stationary start), velocity noise N, E, D (3)."""

    kind = SensorKind.GPS

    def __init__(self, config: GpsConfig, attitude_hz: int) -> None:
        self.config = config
        self.attitude_hz = attitude_hz
        period = attitude_hz // config.rate_hz
        self.queue = _Delayed(period, _whole_ticks("delay_s", config.delay_s, attitude_hz))
        self.sigma_m = (config.horizontal_sigma_m, config.horizontal_sigma_m,
                        config.vertical_sigma_m)
        self.velocity_sigma_m_s = (config.velocity_sigma_m_s, config.velocity_sigma_m_s,
                                   config.velocity_vertical_sigma_m_s)
        steps = [_gauss_markov_stationary(s, config.correlation_time_s, 1.0 / config.rate_hz)
                 for s in self.sigma_m]
        self.phi = steps[0][0]
        self.step_sigma_m = tuple(s for _, s in steps)
        self.rng: np.random.Generator | None = None
        self.error_m: Vec3 | None = None

    def reset(self, rng: np.random.Generator, state: PlantState, tick: int) -> None:
        self.rng = rng
        self.error_m = None
        self.queue.clear()

    def sample(self, tick: int, state: PlantState) -> GpsSample | None:
        if self.queue.due(tick):
            n = self.rng.standard_normal(6).tolist()
            e = self.error_m
            if e is None:
                s = self.sigma_m
                e = (s[0] * n[0], s[1] * n[1], s[2] * n[2])
            else:
                phi, s = self.phi, self.step_sigma_m
                e = (phi * e[0] + s[0] * n[0], phi * e[1] + s[1] * n[1],
                     phi * e[2] + s[2] * n[2])
            self.error_m = e
            p, v, sv = state.position_m, state.velocity_m_s, self.velocity_sigma_m_s
            self.queue.push(tick, ((p[0] + e[0], p[1] + e[1], p[2] + e[2]),
                                   (v[0] + sv[0] * n[3], v[1] + sv[1] * n[4],
                                    v[2] + sv[2] * n[5])))
        fix = self.queue.pop(tick)
        if fix is None:
            return None
        c = self.config
        return GpsSample(_usec(tick, self.attitude_hz), fix[0], fix[1], c.horizontal_sigma_m,
                         c.vertical_sigma_m, 3, 10)


class Mocap:
    """A pose (``MocapConfig``) captured at the grid ticks from the true state there, with
    white noise: position (NED, m), attitude q ⊗ Exp(δθ) (δθ body FRD, rad); delivered
    latency_s later, stamped with the capture time. Draws per capture: position (3),
    attitude (3)."""

    kind = SensorKind.MOCAP

    def __init__(self, config: MocapConfig, attitude_hz: int) -> None:
        self.config = config
        self.attitude_hz = attitude_hz
        period = attitude_hz // config.rate_hz
        self.queue = _Delayed(period, _whole_ticks("latency_s", config.latency_s, attitude_hz))
        self.rng: np.random.Generator | None = None

    def reset(self, rng: np.random.Generator, state: PlantState, tick: int) -> None:
        self.rng = rng
        self.queue.clear()

    def sample(self, tick: int, state: PlantState) -> MocapSample | None:
        c = self.config
        if self.queue.due(tick):
            n = self.rng.standard_normal(6).tolist()
            sp, sa = c.position_sigma_m, c.attitude_sigma_rad
            p = state.position_m
            attitude = quat.normalize(quat.multiply(
                state.attitude, quat.from_rotation_vector((sa * n[3], sa * n[4], sa * n[5]))))
            self.queue.push(tick, MocapSample(
                _usec(tick, self.attitude_hz),
                (p[0] + sp * n[0], p[1] + sp * n[1], p[2] + sp * n[2]), attitude, sp, sa))
        return self.queue.pop(tick)


def _usec(tick: int, attitude_hz: int) -> int:
    """Simulation time of ``tick`` in microseconds (as ``sitl_plant.process`` stamps it)."""
    return tick * 1_000_000 // attitude_hz


# -- the suite ----------------------------------------------------------------------------------

class SensorSuite:
    """The fitted sensors of a scenario. ``reset(state, tick)`` with the true state at the start,
    then ``sample(tick, state)`` once per attitude tick, ticks increasing by one from the reset
    tick (or from the one after it); each returns the ``SensorFrame`` delivered at that tick.
    ``config`` : the parsed ``SensorsConfig``."""

    def __init__(self, config: SensorsConfig, fast: bool = False) -> None:
        self.config = config
        hz = config.attitude_hz
        self.sensors: dict[str, object] = {}
        if config.imu is not None:
            self.sensors["imu"] = Imu(config.imu, hz, config.gravity_m_s2, fast=fast)
        if config.mag is not None:
            self.sensors["mag"] = Magnetometer(config.mag, hz)
        if config.baro is not None:
            self.sensors["baro"] = Barometer(config.baro, hz, config.home)
        if config.gps is not None:
            self.sensors["gps"] = Gps(config.gps, hz)
        if config.mocap is not None:
            self.sensors["mocap"] = Mocap(config.mocap, hz)
        self._outages = {name: getattr(config, name).outages_s for name in self.sensors}
        # what sample() walks each tick: each sensor's sample, its outages (None: never out)
        # and its place among SensorFrame's fields
        slots = [f.name for f in dataclasses.fields(SensorFrame)]
        self._plan = tuple((sensor.sample, self._outages[name] or None, slots.index(name))
                           for name, sensor in self.sensors.items())
        self._frame_fields = len(slots)
        self._reset_tick: int | None = None
        self._last_tick: int | None = None

    @classmethod
    def from_config(cls, table: dict | None, attitude_hz: int, home: GeoPoint = PX4_SITL_HOME,
                    *, gravity_m_s2: float = GRAVITY_M_S2_DEFAULT, fast: bool = False
                    ) -> "SensorSuite | None":
        """The suite of a scenario's ``[sensors]`` table, or None when it fits no sensor (no
        table, an empty one, or every sensor ``enabled = false``): the truth world.
        attitude_hz : the tick rate (whole Hz); home : the NED origin (its alt_m is the
        baro's reference, m AMSL); gravity_m_s2 : the vehicle's gravity (the accelerometer);
        fast : the IMU's sample by its compiled kernel (the same floats)."""
        config = parse_config(table, attitude_hz, home, gravity_m_s2)
        if not config.fitted:
            return None
        return cls(config, fast=fast)

    def reset(self, state: PlantState, tick: int = 0) -> None:
        """Start (again) from the true ``state`` at ``tick``: every generator re-seeded, every
        bias and queue restarted, so a run is a function of the seed alone."""
        seed = self.config.seed
        for sensor in self.sensors.values():
            sensor.reset(_generator(seed, sensor.kind), state, tick)
        self._reset_tick = tick
        self._last_tick = None

    def sample(self, tick: int, state: PlantState) -> SensorFrame:
        """What the sensors deliver at ``tick`` (time tick / attitude_hz), given the TRUE
        ``state`` at that tick. Ticks must increase by one; the first is the reset tick (its
        frame has no IMU sample) or the one after."""
        if self._reset_tick is None:
            raise RuntimeError("SensorSuite.sample before reset")
        last = self._last_tick
        if last is None:
            if tick not in (self._reset_tick, self._reset_tick + 1):
                raise ValueError(f"SensorSuite.sample: first tick {tick} after a reset at "
                                 f"tick {self._reset_tick}")
        elif tick != last + 1:
            raise ValueError(f"SensorSuite.sample: tick {tick} after tick {last} (ticks must "
                             "increase by one)")
        self._last_tick = tick
        time_s = tick / self.config.attitude_hz
        out = [None] * self._frame_fields
        for sample_of, outages, slot in self._plan:
            sample = sample_of(tick, state)
            if sample is not None and not (outages and _in_outage(outages, time_s)):
                out[slot] = sample
        return SensorFrame(*out)
