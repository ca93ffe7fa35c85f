"""The autopilot's own description of what it flies, read from a TOML file as PX4 reads its
airframe file: the vehicle model, the gains and rates, the envelope, the start, the estimator.

One file describes a run (a *scenario*, ``autopilot/scenarios/``, named by its stem: ``seed``, or
any path to a ``.toml``): the autopilot reads the tables below, and the simulated plant reads
the same file for the world around the vehicle (``sitl_plant.scenario``: the physics rate, the
plant's own vehicle where it differs, the disturbance, the sensors' noise, the ground). So the
autopilot flies a simulator it did not come with from a file alone (``autopilot --scenario
PATH``). A file may start from another with ``base = "NAME"`` (a built-in name or a path
relative to the file) and override any table or key; tables merge key by key.

The tables the autopilot reads:

- ``[plant]``: ``vehicle`` (a file in ``autopilot/vehicles/`` by stem, or a path: the vehicle
  model, ``VehicleParams``, every name with its unit), ``ground_z_m`` (NED z of the ground:
  a vehicle that starts on it aligns its estimator there; above it, the seed's in-air start)
- ``[controller]``: the gains (k1, k2, rho1, eps1, lambda_1_s, k_omega_Nms, rho2_Nm,
  eps2_rad_s, k_q_Nm), ``attitude_law`` (consistent | printed), ``rate_feedforward``,
  ``rate_ff_cutoff_hz`` (the feed-forward's low-pass, 0 = none:
  ``autopilot.control.attitude_reference``), ``rate_ff_source`` (demand | reference:
  ``autopilot.control.cascade.ControllerConfig``), ``kind`` (the controller: ``smc``, the
  default, or another of ``CONTROLLER_KINDS``) with its gains in ``[controller.gains]``,
  ``position_hz``, ``attitude_hz``, ``envelope`` (true, the default: PX4's flight envelope and
  the rotor-range allocation, ``autopilot.control.envelope``; false: the seed's idealized
  world), ``motor_lead_s`` (motor-lag compensation, default the vehicle's motor time
  constant); ``[controller.model]`` may override the mass and inertia the controller assumes
  (a model mismatch), which default to the vehicle file's
- ``[envelope]``: the envelope's limits, ``EnvelopeLimits``' field names (PX4's defaults
  where absent; the MPC_* parameters start from these)
- ``[trajectory]``: see ``autopilot.trajectory.from_config``
- ``[initial]``: ``position_m``, ``velocity_m_s``, ``attitude_rpy_deg`` (roll, pitch, yaw),
  ``body_rate_rad_s`` (the launch pose an in-air start's estimator begins from), ``armed``,
  ``mode`` (PX4's name)
- ``[sensors]``: the sensors' noise figures, which the estimator's model takes
  (``autopilot.estimation.estimator.EstimatorConfig.from_tables``)
- ``[estimator]``: ``kind`` (``truth``, the default: the controller flies on the true state the
  simulator sends, the seed's idealisation; ``eskf``: on the onboard error-state Kalman
  filter's estimate from the sensors, ``autopilot.estimation``), ``seed`` (the in-air start's
  draw, default the sensors' seed) and the filter's settings (``EstimatorConfig``' field names)
- ``[simulator]``: what a simulator speaking PX4's simulator API sends and how to read it
  (``autopilot --simulator``; ``SimulatorConfig``): ``sends`` (the messages, informative),
  ``external_position`` (``hil_state_quaternion``: fuse its pose as the external position
  source, the ``[sensors.mocap]`` figures; ``none``), ``origin`` (``px4_home``: PX4 SITL's
  home; ``first``: the first message's position), ``earth_radius_m`` (its projection's);
  the vehicle file's ``[rotors] thrust_model_factor`` is THR_MDL_FAC's default (PX4's thrust
  model of the rotor commands)
- ``[vehicle]``: read for one figure only, ``thrust_max_N``: the link carries each rotor's
  command as a fraction of the flown vehicle's rotor maximum, so a command means the same
  thrust over the wire as in process (``link_thrust_scale_N``)

The rates are checked when the file is read: attitude_hz must be a whole multiple of
position_hz (the plant checks its physics rate against both).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from autopilot import quaternion as quat
from autopilot import trajectory as trajectories
from autopilot.control.cascade import CONTROLLER_KINDS, ControllerConfig, check_rate_ratio
from autopilot.control.envelope import EnvelopeLimits
from autopilot.control.types import AttitudeLaw
from autopilot.px4_modes import parse_mode_name
from autopilot.quaternion import Quat
from autopilot.vec import Vec3, as_vec3

SCENARIO_DIR = Path(__file__).parent / "scenarios"
VEHICLE_DIR = Path(__file__).parent / "vehicles"
MAX_BASE_DEPTH = 8


@dataclass(frozen=True)
class VehicleParams:
    """Rigid body and rotors. inertia_kg_m2 : (3,) the diagonal of J in FRD."""

    name: str
    mass_kg: float
    gravity_m_s2: float
    inertia_kg_m2: Vec3
    arm_length_m: float
    yaw_moment_coeff_m: float
    thrust_min_N: float
    thrust_max_N: float
    motor_time_constant_s: float
    thrust_model_factor: float = 1.0
    """The rotors' thrust curve in the command u of PX4's simulator API (PX4's THR_MDL_FAC f):
    thrust / thrust_max_N = (1 − f) u + f u². 1: rotor speed linear in u, as Gazebo's and
    rotorpy's motor models (and ``sitl-plant --px4-api``); 0: thrust linear in u."""

    def __post_init__(self) -> None:
        if not self.mass_kg > 0.0:
            raise ValueError(f"vehicle {self.name}: mass_kg must be > 0")
        if not all(j > 0.0 for j in self.inertia_kg_m2):
            raise ValueError(f"vehicle {self.name}: inertia_kg_m2 must be positive")
        if not self.thrust_max_N > self.thrust_min_N:
            raise ValueError(f"vehicle {self.name}: rotors.thrust_max_N must exceed thrust_min_N")
        if not self.motor_time_constant_s >= 0.0:
            raise ValueError(f"vehicle {self.name}: rotors.motor_time_constant_s must be >= 0")
        if not 0.0 <= self.thrust_model_factor <= 1.0:
            raise ValueError(f"vehicle {self.name}: rotors.thrust_model_factor must be in [0, 1]")


def resolve_vehicle_path(name_or_path: str, relative_to: Path | None = None) -> Path:
    """A bare name is looked up in ``autopilot/vehicles``; anything else is a path."""
    candidate = Path(name_or_path)
    if candidate.suffix != ".toml":
        builtin = VEHICLE_DIR / f"{name_or_path}.toml"
        if builtin.is_file():
            return builtin
    if not candidate.is_absolute() and relative_to is not None:
        candidate = relative_to / candidate
    if not candidate.is_file():
        known = sorted(p.stem for p in VEHICLE_DIR.glob("*.toml"))
        raise FileNotFoundError(f"no vehicle file {name_or_path!r} (built-in: {', '.join(known)})")
    return candidate


def load_vehicle(name_or_path: str, relative_to: Path | None = None) -> VehicleParams:
    path = resolve_vehicle_path(name_or_path, relative_to)
    with path.open("rb") as f:
        data = tomllib.load(f)
    rotors = data.get("rotors", {})
    try:
        return VehicleParams(
            name=str(data.get("name", path.stem)),
            mass_kg=float(data["mass_kg"]),
            gravity_m_s2=float(data["gravity_m_s2"]),
            inertia_kg_m2=as_vec3(data["inertia_kg_m2"], "inertia_kg_m2"),
            arm_length_m=float(rotors["arm_length_m"]),
            yaw_moment_coeff_m=float(rotors["yaw_moment_coeff_m"]),
            thrust_min_N=float(rotors["thrust_min_N"]),
            thrust_max_N=float(rotors["thrust_max_N"]),
            motor_time_constant_s=float(rotors["motor_time_constant_s"]),
            thrust_model_factor=float(rotors.get("thrust_model_factor", 1.0)),
        )
    except KeyError as exc:
        raise ValueError(f"vehicle file {path}: missing {exc.args[0]!r}") from None


VEHICLE_KEYS = tuple(f.name for f in dataclasses.fields(VehicleParams) if f.name != "name")


def vehicle_with_overrides(name: str, vehicle: VehicleParams, table: dict) -> VehicleParams:
    """``vehicle`` with the scenario's ``[vehicle]`` keys replaced, checked as a vehicle file's."""
    if not isinstance(table, dict):
        raise ValueError(f"scenario {name}: [vehicle] must be a table")
    unknown = sorted(set(table) - set(VEHICLE_KEYS))
    if unknown:
        raise ValueError(f"scenario {name}: [vehicle] has unknown keys {unknown} "
                         f"(expected some of {list(VEHICLE_KEYS)})")
    if not table:
        return vehicle
    changes = {}
    for key, value in table.items():
        try:
            changes[key] = (as_vec3(value, key) if key == "inertia_kg_m2" else float(value))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"scenario {name}: vehicle.{key}: {exc}") from None
    try:
        return dataclasses.replace(vehicle, **changes)
    except ValueError as exc:
        raise ValueError(f"scenario {name}: [vehicle]: {exc}") from None


@dataclass(frozen=True)
class InitialState:
    position_m: Vec3
    velocity_m_s: Vec3
    attitude: Quat
    body_rate_rad_s: Vec3
    attitude_rpy_deg: Vec3
    armed: bool = True
    """The autopilot starts armed (a flight that starts in the air, as the seed's does)."""
    mode: str = "OFFBOARD"
    """The autopilot's flight mode at start (PX4 name; see autopilot.px4_modes)."""


SIMULATOR_KEYS = ("sends", "external_position", "origin", "earth_radius_m")
EXTERNAL_POSITION = ("none", "hil_state_quaternion")
SIMULATOR_ORIGINS = ("px4_home", "first")


@dataclass(frozen=True)
class SimulatorConfig:
    """A PX4-API simulator as the description file declares it (``[simulator]``).

    sends : the messages it sends (informative: HIL_SENSOR, HIL_GPS, HIL_STATE_QUATERNION)
    external_position : ``hil_state_quaternion``: its pose is the external position source
        (fused as motion capture, with ``[sensors.mocap]``'s noise); ``none``: not fused
    origin : the local frame's origin: ``px4_home`` (PX4 SITL's home, ``PX4_SITL_HOME``) or
        ``first`` (the first HIL_STATE_QUATERNION's or HIL_GPS's position)
    earth_radius_m : the radius of its lat/lon projection (PX4's 6371000 m by default)
    """

    sends: tuple[str, ...] = ("HIL_SENSOR", "HIL_GPS", "HIL_STATE_QUATERNION")
    external_position: str = "none"
    origin: str = "px4_home"
    earth_radius_m: float = 6371000.0


def simulator_config(name: str, table: dict) -> SimulatorConfig:
    """``[simulator]`` -> SimulatorConfig, checked (unknown keys and values are errors)."""
    if not isinstance(table, dict):
        raise ValueError(f"scenario {name}: [simulator] must be a table")
    unknown = sorted(set(table) - set(SIMULATOR_KEYS))
    if unknown:
        raise ValueError(f"scenario {name}: [simulator] has unknown keys {unknown} "
                         f"(expected some of {list(SIMULATOR_KEYS)})")
    sends = tuple(str(m).upper() for m in table.get("sends", SimulatorConfig.sends))
    config = SimulatorConfig(
        sends=sends,
        external_position=_choice(name, table, "external_position", EXTERNAL_POSITION),
        origin=_choice(name, table, "origin", SIMULATOR_ORIGINS),
        earth_radius_m=float(table.get("earth_radius_m", SimulatorConfig.earth_radius_m)))
    if not config.earth_radius_m > 0.0:
        raise ValueError(f"scenario {name}: simulator.earth_radius_m must be > 0")
    return config


@dataclass(frozen=True)
class Airframe:
    """What the autopilot flies: its vehicle model, controller, start and estimator."""

    name: str
    path: Path
    description: str
    model_vehicle: VehicleParams
    """The vehicle file's: the controller's model (mass, inertia, geometry, rotor limits)."""
    controller: ControllerConfig
    initial: InitialState
    ground_z_m: float
    link_thrust_scale_N: float
    """The rotor maximum the link's commands are fractions of (HIL_ACTUATOR_CONTROLS)."""
    trajectory_config: dict = field(repr=False)
    data: dict = field(repr=False)
    sensors_config: dict = field(default_factory=dict, repr=False)
    """The ``[sensors]`` table (empty: no sensors)."""
    estimator_config: dict = field(default_factory=dict, repr=False)
    """The ``[estimator]`` table less ``kind`` and ``seed``: the filter's settings."""
    estimator: str = "truth"
    """``truth`` (the simulator's true state) or ``eskf`` (the onboard estimate)."""
    estimator_seed: int = 0
    """Seeds the in-air start's draw of the estimator's initial error (``Estimator.start_known``)."""
    thrust_model_factor: float = 1.0
    """THR_MDL_FAC's default (the vehicle file's ``[rotors] thrust_model_factor``): PX4's thrust
    model of the rotor commands sent over PX4's simulator API (``autopilot.px4_simulator``)."""
    simulator: SimulatorConfig = field(default_factory=SimulatorConfig)
    """What a PX4-API simulator sends (``[simulator]``)."""

    def trajectory(self) -> trajectories.Trajectory:
        return trajectories.from_config(self.trajectory_config)


def builtin_scenarios() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def resolve_scenario_path(name_or_path: str | Path, relative_to: Path | None = None) -> Path:
    text = str(name_or_path)
    if not text.endswith(".toml"):
        builtin = SCENARIO_DIR / f"{text}.toml"
        if builtin.is_file():
            return builtin
    path = Path(text)
    if not path.is_absolute() and relative_to is not None:
        path = relative_to / path
    if not path.is_file():
        raise FileNotFoundError(f"no scenario {text!r}: not a file, and not one of the "
                                f"built-in scenarios ({', '.join(builtin_scenarios())})")
    return path


def merge_tables(base: dict, override: dict) -> dict:
    out = copy.deepcopy(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge_tables(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def load_scenario_data(name_or_path: str | Path) -> tuple[Path, dict]:
    """The scenario's merged tables (with its ``base`` chain applied) and its path."""
    path = resolve_scenario_path(name_or_path)
    chain = []
    current = path
    for _ in range(MAX_BASE_DEPTH):
        with current.open("rb") as f:
            try:
                data = tomllib.load(f)
            except tomllib.TOMLDecodeError as exc:
                raise ValueError(f"scenario {current}: {exc}") from None
        chain.append(data)
        base = data.pop("base", None)
        if base is None:
            break
        current = resolve_scenario_path(base, current.parent)
    else:
        raise ValueError(f"scenario {path}: more than {MAX_BASE_DEPTH} levels of 'base'")
    merged: dict = {}
    for data in reversed(chain):
        merged = merge_tables(merged, data)
    return path, merged


def _choice(name: str, table: dict, key: str, choices: tuple[str, ...]) -> str:
    """``table[key]`` (default the first choice), one of ``choices``, else ValueError."""
    value = str(table.get(key, choices[0]))
    if value not in choices:
        raise ValueError(f"scenario {name}: {key} must be one of {list(choices)}, got {value!r}")
    return value


def require(table: dict, key: str, where: str):
    """``table[key]``, else a ValueError that names the table."""
    if key not in table:
        raise ValueError(f"scenario: [{where}] is missing {key!r}")
    return table[key]


def airframe_from_data(name: str, path: Path, data: dict) -> Airframe:
    """Build and validate the autopilot's Airframe from a file's merged tables (module doc)."""
    plant = data.get("plant", {})
    ctrl = data.get("controller", {})
    model = ctrl.get("model", {})
    initial = data.get("initial", {})
    model_vehicle = load_vehicle(str(require(plant, "vehicle", "plant")), path.parent)
    flown = vehicle_with_overrides(name, model_vehicle, data.get("vehicle", {}))
    position_hz = require(ctrl, "position_hz", "controller")
    attitude_hz = require(ctrl, "attitude_hz", "controller")
    check_rate_ratio("attitude_hz", attitude_hz, "position_hz", position_hz)
    try:
        law = AttitudeLaw(ctrl.get("attitude_law", "consistent"))
    except ValueError:
        raise ValueError(f"scenario {name}: attitude_law must be one of "
                         f"{[m.value for m in AttitudeLaw]}") from None
    envelope = None
    if bool(ctrl.get("envelope", True)):
        limits = data.get("envelope", {})
        known = {f.name for f in dataclasses.fields(EnvelopeLimits)}
        unknown = sorted(set(limits) - known)
        if unknown:
            raise ValueError(f"scenario {name}: [envelope] has unknown keys {unknown} "
                             f"(expected some of {sorted(known)})")
        envelope = EnvelopeLimits(**{k: float(v) for k, v in limits.items()})
    controller = ControllerConfig(
        mass_kg=float(model.get("mass_kg", model_vehicle.mass_kg)),
        gravity_m_s2=float(model.get("gravity_m_s2", model_vehicle.gravity_m_s2)),
        inertia_kg_m2=as_vec3(model.get("inertia_kg_m2", model_vehicle.inertia_kg_m2), "inertia"),
        arm_length_m=model_vehicle.arm_length_m,
        yaw_moment_coeff_m=model_vehicle.yaw_moment_coeff_m,
        k1=float(require(ctrl, "k1", "controller")),
        k2=float(require(ctrl, "k2", "controller")),
        rho1=float(require(ctrl, "rho1", "controller")),
        eps1=float(require(ctrl, "eps1", "controller")),
        lambda_1_s=as_vec3(require(ctrl, "lambda_1_s", "controller"), "lambda_1_s"),
        k_omega_Nms=as_vec3(require(ctrl, "k_omega_Nms", "controller"), "k_omega_Nms"),
        rho2_Nm=float(require(ctrl, "rho2_Nm", "controller")),
        eps2_rad_s=float(require(ctrl, "eps2_rad_s", "controller")),
        k_q_Nm=float(require(ctrl, "k_q_Nm", "controller")),
        attitude_law=law,
        rate_feedforward=bool(ctrl.get("rate_feedforward", True)),
        rate_ff_cutoff_hz=float(ctrl.get("rate_ff_cutoff_hz", 0.0)),
        rate_ff_source=_choice(name, ctrl, "rate_ff_source", ("demand", "reference")),
        kind=_choice(name, ctrl, "kind", tuple(CONTROLLER_KINDS)),
        gains={str(k): float(v) for k, v in dict(ctrl.get("gains", {})).items()},
        position_hz=position_hz,
        attitude_hz=attitude_hz,
        envelope=envelope,
        rotor_thrust_max_N=model_vehicle.thrust_max_N,
        motor_lead_s=float(ctrl.get("motor_lead_s", model_vehicle.motor_time_constant_s)),
    )
    rpy = as_vec3(initial.get("attitude_rpy_deg", (0.0, 0.0, 0.0)), "attitude_rpy_deg")
    init = InitialState(
        position_m=as_vec3(initial.get("position_m", (0.0, 0.0, 0.0)), "position_m"),
        velocity_m_s=as_vec3(initial.get("velocity_m_s", (0.0, 0.0, 0.0)), "velocity_m_s"),
        attitude=quat.from_euler_zyx(*(math.radians(a) for a in rpy)),
        body_rate_rad_s=as_vec3(initial.get("body_rate_rad_s", (0.0, 0.0, 0.0)), "body_rate"),
        attitude_rpy_deg=rpy,
        armed=bool(initial.get("armed", True)),
        mode=str(initial.get("mode", "OFFBOARD" if initial.get("armed", True) else "POSCTL")),
    )
    try:
        parse_mode_name(init.mode)
    except ValueError as exc:
        raise ValueError(f"scenario {name}: initial.mode: {exc}") from None
    estimator_kind, estimator_seed, estimator_table, sensors = _estimator_tables(name, data)
    airframe = Airframe(
        name=name, path=path, description=str(data.get("description", "")),
        model_vehicle=model_vehicle, controller=controller, initial=init,
        ground_z_m=float(plant.get("ground_z_m", math.inf)),
        link_thrust_scale_N=flown.thrust_max_N,
        trajectory_config=dict(data.get("trajectory", {})), data=data,
        sensors_config=sensors, estimator_config=estimator_table, estimator=estimator_kind,
        estimator_seed=estimator_seed,
        thrust_model_factor=model_vehicle.thrust_model_factor,
        simulator=simulator_config(name, data.get("simulator", {})),
    )
    airframe.trajectory()  # validate now, with a clear error, rather than mid-run
    _check_estimator(airframe)
    return airframe


ESTIMATORS = ("truth", "eskf")


def _estimator_tables(name: str, data: dict) -> tuple[str, int, dict, dict]:
    """(kind, seed, settings, sensors) from the scenario's [estimator] and [sensors] tables."""
    sensors = dict(data.get("sensors", {}))
    table = dict(data.get("estimator", {}))
    kind = str(table.pop("kind", "truth"))
    if kind not in ESTIMATORS:
        raise ValueError(f"scenario {name}: estimator.kind must be one of {list(ESTIMATORS)}, "
                         f"got {kind!r}")
    seed = table.pop("seed", sensors.get("seed", 0))
    if not isinstance(seed, int) or isinstance(seed, bool):
        raise ValueError(f"scenario {name}: estimator.seed must be a whole number")
    return kind, seed, table, sensors


def fitted_sensors(sensors: dict) -> set[str]:
    """The sensors a ``[sensors]`` table fits: its sub-tables not marked ``enabled = false``."""
    return {k for k, v in sensors.items() if isinstance(v, dict) and v.get("enabled", True)}


def _check_estimator(airframe: Airframe) -> None:
    """The estimator's settings parse, and an ``eskf`` has what it needs: an IMU and a position
    source (GPS or motion capture)."""
    from autopilot.estimation.estimator import EstimatorConfig
    if airframe.estimator != "eskf":
        return
    name = airframe.name
    sensors = airframe.sensors_config
    try:
        EstimatorConfig.from_tables(sensors, airframe.estimator_config)
    except ValueError as exc:
        raise ValueError(f"scenario {name}: {exc}") from None
    fitted = fitted_sensors(sensors)
    if "imu" not in fitted or not fitted & {"gps", "mocap"}:
        raise ValueError(f"scenario {name}: estimator.kind = 'eskf' needs [sensors.imu] and "
                         f"a position source ([sensors.gps] or [sensors.mocap]); fitted: "
                         f"{sorted(fitted) or 'none'}")


def scenario_name(path: Path) -> str:
    """A built-in file's stem (``seed``), else the path as given."""
    return path.stem if path.parent == SCENARIO_DIR else str(path)


def load_airframe(name_or_path: str | Path, overrides: dict | None = None) -> Airframe:
    """Read a built-in scenario by name, or a file by path, for the autopilot; ``overrides``
    (nested tables, as in the file) are merged on top."""
    path, data = load_scenario_data(name_or_path)
    if overrides:
        data = merge_tables(data, overrides)
    return airframe_from_data(scenario_name(path), path, data)


def parse_override(text: str) -> dict:
    """``"controller.eps2_rad_s=0.7"`` -> {"controller": {"eps2_rad_s": 0.7}} (TOML value)."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise ValueError(f"override {text!r} must look like table.key=value")
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()  # a bare word: take it as a string
    out: dict = {}
    node = out
    parts = key.strip().split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = parsed
    return out
