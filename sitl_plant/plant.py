"""The simulated vehicle a scenario describes, built and placed at its start."""

from __future__ import annotations

from sitl_plant.actuators import make_actuators
from sitl_plant.dynamics import Plant
from sitl_plant.scenario import Scenario


def make_plant(scenario: Scenario, fast: bool = False):
    """The scenario's plant (vehicle, actuators, physics rate, disturbance, ground), reset to
    its ``[initial]`` state.

    fast : the compiled kernel's drop-in (``sitl_plant.dynamics_kernels.FastPlant``, the same
    floats to the last bit) instead of the reference ``Plant``; ValueError with the reason when
    the kernel cannot fly this scenario's plant, RuntimeError without numba.
    """
    if fast:
        from sitl_plant.dynamics_kernels import make_fast_plant
        return make_fast_plant(scenario)
    plant = Plant(scenario.vehicle, make_actuators(scenario.actuator, scenario.vehicle),
                  scenario.physics_hz, scenario.disturbance(), scenario.ground_z_m,
                  scenario.tip_over_deg)
    init = scenario.initial
    plant.reset(init.position_m, init.velocity_m_s, init.attitude, init.body_rate_rad_s)
    return plant
