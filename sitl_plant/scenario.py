"""Scenarios: one TOML file carries every number of a run; the plant reads its world from it.

The file is the autopilot's description too (``autopilot.airframe``: where the built-in files
live, how ``base`` chains merge, and the tables the autopilot reads: the vehicle model, the
controller, the envelope, the trajectory, the start, the estimator). A ``Scenario`` is that
``Airframe`` plus what the simulated world adds:

- ``duration_s``, ``description``
- ``[plant]``: ``vehicle`` (the vehicle file, ``autopilot/vehicles``), ``actuator`` (ideal |
  quad_x), ``physics_hz``, ``ground_z_m`` (NED z of the ground plane; the seed's is out of
  reach), ``tip_over_deg`` (the tilt beyond which a vehicle on the ground topples, default 45;
  ``sitl_plant.dynamics``)
- ``[vehicle]``: the plant's vehicle where it differs from its file: any of ``VehicleParams``'
  fields (``mass_kg``, ``gravity_m_s2``, ``inertia_kg_m2``, ``arm_length_m``,
  ``yaw_moment_coeff_m``, ``thrust_min_N``, ``thrust_max_N``, ``motor_time_constant_s``; flat,
  no ``[rotors]`` level). The controller keeps the file's vehicle as its model (mass, inertia,
  rotor geometry and limits, motor lead): a ``[vehicle]`` change is a model mismatch, the
  vehicle built differs from the one the autopilot was tuned for (``[controller.model]`` is the
  other way round: the controller's assumption changes, the plant stays the file's)
- ``[disturbance]``: see ``sitl_plant.disturbances.from_config``
- ``[initial]``: the true state at start (``position_m``, ``velocity_m_s``,
  ``attitude_rpy_deg``, ``body_rate_rad_s``)
- ``[sensors]``: the plant's sensors (``sitl_plant.sensors``): ``seed`` and one table per
  sensor fitted (``imu``, ``mag``, ``baro``, ``gps``, ``mocap``) with its noise figures; absent,
  the vehicle has none (the truth world)

The rates are checked when the scenario is loaded: physics_hz must be a whole multiple of
attitude_hz and of position_hz, and attitude_hz of position_hz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from autopilot import trajectory as trajectories
from autopilot.airframe import (Airframe, VehicleParams, airframe_from_data,
                                builtin_scenarios, load_scenario_data, merge_tables,
                                parse_override, require, scenario_name, vehicle_with_overrides)
from autopilot.control.cascade import check_rate_ratio
from sitl_plant import disturbances

__all__ = ["Scenario", "load_scenario", "builtin_scenarios", "merge_tables", "parse_override",
           "load_scenario_data"]


@dataclass(frozen=True)
class Scenario:
    """A run: the autopilot's ``airframe`` and the plant's world (module doc)."""

    airframe: Airframe
    duration_s: float
    vehicle: VehicleParams
    """The vehicle the plant builds: the file's, with the ``[vehicle]`` changes."""
    actuator: str
    physics_hz: int
    ground_z_m: float
    disturbance_config: dict = field(repr=False)
    tip_over_deg: float = 45.0  # plant.tip_over_deg (sitl_plant.dynamics.TIP_OVER_DEG_DEFAULT)

    # the airframe's, under the names every runner uses
    name = property(lambda self: self.airframe.name)
    path = property(lambda self: self.airframe.path)
    description = property(lambda self: self.airframe.description)
    data = property(lambda self: self.airframe.data)
    controller = property(lambda self: self.airframe.controller)
    initial = property(lambda self: self.airframe.initial)
    trajectory_config = property(lambda self: self.airframe.trajectory_config)
    sensors_config = property(lambda self: self.airframe.sensors_config)
    estimator_config = property(lambda self: self.airframe.estimator_config)
    estimator = property(lambda self: self.airframe.estimator)
    estimator_seed = property(lambda self: self.airframe.estimator_seed)

    def trajectory(self) -> trajectories.Trajectory:
        return self.airframe.trajectory()

    def disturbance(self) -> disturbances.Disturbance:
        return disturbances.from_config(self.disturbance_config)

    @property
    def physics_steps_per_attitude_step(self) -> int:
        return self.physics_hz // self.controller.attitude_hz


def scenario_from_data(name: str, path: Path, data: dict) -> Scenario:
    """Build and validate a Scenario from merged tables (see the module doc)."""
    airframe = airframe_from_data(name, path, data)
    plant = data.get("plant", {})
    ctrl = airframe.controller
    physics_hz = require(plant, "physics_hz", "plant")
    check_rate_ratio("physics_hz", physics_hz, "attitude_hz", ctrl.attitude_hz)
    check_rate_ratio("physics_hz", physics_hz, "position_hz", ctrl.position_hz)
    duration = float(require(data, "duration_s", "top level"))
    if not duration > 0.0:
        raise ValueError(f"scenario {name}: duration_s must be > 0")
    scenario = Scenario(
        airframe=airframe, duration_s=duration,
        vehicle=vehicle_with_overrides(name, airframe.model_vehicle, data.get("vehicle", {})),
        actuator=str(plant.get("actuator", "ideal")), physics_hz=physics_hz,
        ground_z_m=float(plant.get("ground_z_m", math.inf)),
        disturbance_config=dict(data.get("disturbance", {})),
        tip_over_deg=float(plant.get("tip_over_deg", 45.0)),
    )
    if not 0.0 < scenario.tip_over_deg <= 90.0:
        raise ValueError(f"scenario {name}: plant.tip_over_deg must be in (0, 90], got "
                         f"{scenario.tip_over_deg:g}")
    scenario.disturbance()  # validate now, with a clear error, rather than mid-run
    _check_sensors(scenario)
    return scenario


def _check_sensors(scenario: Scenario) -> None:
    """The sensors parse."""
    from sitl_plant.sensors import SensorSuite
    try:
        SensorSuite.from_config(scenario.sensors_config, scenario.controller.attitude_hz,
                                gravity_m_s2=scenario.vehicle.gravity_m_s2)
    except ValueError as exc:
        raise ValueError(f"scenario {scenario.name}: {exc}") from None


def load_scenario(name_or_path: str | Path, overrides: dict | None = None) -> Scenario:
    """Load a built-in scenario by name, or a scenario file by path; ``overrides`` (nested
    tables, as in the file) are merged on top."""
    path, data = load_scenario_data(name_or_path)
    if overrides:
        data = merge_tables(data, overrides)
    return scenario_from_data(scenario_name(path), path, data)
