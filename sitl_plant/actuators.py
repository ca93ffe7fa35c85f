"""Actuator models: rotor commands (N, shape (4,)) -> the wrench applied to the body.

One interface: ``reset(rotor_thrust_N)`` and ``step(command_N, dt_s) -> (u1_N, torque_Nm)``,
called once per physics step with the command held over it (zero-order hold). Rotor order and
geometry are ``autopilot.mixer``'s (PX4's quad X).

- ``ideal``: applies the commanded wrench exactly (to rounding), unbounded, no lag: the seed's
  assumption that u1 and τ are the inputs.
- ``quad_x``: per-rotor thrust limits [thrust_min_N, thrust_max_N] and a first-order motor lag
  with time constant motor_time_constant_s, discretised exactly over each physics step.
"""

from __future__ import annotations

import math
from typing import Protocol

from autopilot.mixer import ROTOR_COUNT, allocation_matrix
from autopilot.vec import Vec3
from sitl_plant.vehicle import VehicleParams

Rotors = tuple[float, float, float, float]


class ActuatorModel(Protocol):
    name: str

    def reset(self, rotor_thrust_N: Rotors) -> None: ...

    def step(self, command_N: Rotors, dt_s: float) -> tuple[float, Vec3]: ...

    @property
    def rotor_thrust_N(self) -> Rotors: ...


class _Allocation:
    def __init__(self, vehicle: VehicleParams) -> None:
        m = allocation_matrix(vehicle.arm_length_m, vehicle.yaw_moment_coeff_m)
        self._rows = tuple(tuple(float(x) for x in row) for row in m)
        self._rotors: Rotors = (0.0, 0.0, 0.0, 0.0)

    def wrench(self, f: Rotors) -> tuple[float, Vec3]:
        r = self._rows
        w = [r[i][0] * f[0] + r[i][1] * f[1] + r[i][2] * f[2] + r[i][3] * f[3] for i in range(4)]
        return w[0], (w[1], w[2], w[3])

    @property
    def rotor_thrust_N(self) -> Rotors:
        return self._rotors

    def reset(self, rotor_thrust_N: Rotors) -> None:
        if len(rotor_thrust_N) != ROTOR_COUNT:
            raise ValueError(f"expected {ROTOR_COUNT} rotor thrusts, got {len(rotor_thrust_N)}")
        self._rotors = tuple(float(f) for f in rotor_thrust_N)  # type: ignore[assignment]


class IdealActuators(_Allocation):
    name = "ideal"

    def step(self, command_N: Rotors, dt_s: float) -> tuple[float, Vec3]:
        self._rotors = command_N
        return self.wrench(command_N)


class QuadXActuators(_Allocation):
    name = "quad_x"

    def __init__(self, vehicle: VehicleParams) -> None:
        super().__init__(vehicle)
        self.thrust_min_N = vehicle.thrust_min_N
        self.thrust_max_N = vehicle.thrust_max_N
        self.time_constant_s = vehicle.motor_time_constant_s
        self._alpha_dt = -1.0
        self._alpha = 1.0

    def step(self, command_N: Rotors, dt_s: float) -> tuple[float, Vec3]:
        if dt_s != self._alpha_dt:
            self._alpha_dt = dt_s
            tc = self.time_constant_s
            self._alpha = 1.0 if tc == 0.0 else 1.0 - math.exp(-dt_s / tc)
        lo, hi, a = self.thrust_min_N, self.thrust_max_N, self._alpha
        f = self._rotors
        self._rotors = tuple(f[i] + a * (min(hi, max(lo, command_N[i])) - f[i])
                             for i in range(ROTOR_COUNT))  # type: ignore[assignment]
        return self.wrench(self._rotors)


ACTUATOR_MODELS = {"ideal": IdealActuators, "quad_x": QuadXActuators}


def make_actuators(name: str, vehicle: VehicleParams) -> ActuatorModel:
    try:
        return ACTUATOR_MODELS[name](vehicle)
    except KeyError:
        raise ValueError(f"unknown actuator model {name!r} "
                         f"(expected one of {', '.join(ACTUATOR_MODELS)})") from None
