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
from autopilot.airframe import VehicleParams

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
        f0, f1, f2, f3 = f[0], f[1], f[2], f[3]
        r0, r1, r2, r3 = self._rows
        # M f, row by row (written out for speed; same sums in the same order)
        return (r0[0] * f0 + r0[1] * f1 + r0[2] * f2 + r0[3] * f3,
                (r1[0] * f0 + r1[1] * f1 + r1[2] * f2 + r1[3] * f3,
                 r2[0] * f0 + r2[1] * f1 + r2[2] * f2 + r2[3] * f3,
                 r3[0] * f0 + r3[1] * f1 + r3[2] * f2 + r3[3] * f3))

    @property
    def rotor_thrust_N(self) -> Rotors:
        return self._rotors

    def reset(self, rotor_thrust_N: Rotors) -> None:
        if len(rotor_thrust_N) != ROTOR_COUNT:
            raise ValueError(f"expected {ROTOR_COUNT} rotor thrusts, got {len(rotor_thrust_N)}")
        self._rotors = tuple(float(f) for f in rotor_thrust_N)  # type: ignore[assignment]


class IdealActuators(_Allocation):
    name = "ideal"

    def __init__(self, vehicle: VehicleParams) -> None:
        super().__init__(vehicle)
        self._wrench_of: Rotors | None = None  # the command whose wrench is kept, and that
        self._wrench: tuple[float, Vec3] = (0.0, (0.0, 0.0, 0.0))  # wrench (u1, τ)

    def step(self, command_N: Rotors, dt_s: float) -> tuple[float, Vec3]:
        self._rotors = command_N
        # the wrench is a function of the command alone: the physics steps of one attitude
        # step hold the very same tuple, so its wrench is computed once (a tuple only: a list
        # could have changed in place)
        if command_N is not self._wrench_of:
            self._wrench = self.wrench(command_N)
            self._wrench_of = command_N if type(command_N) is tuple else None
        return self._wrench

    def reset(self, rotor_thrust_N: Rotors) -> None:
        super().reset(rotor_thrust_N)
        self._wrench_of = None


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
        f0, f1, f2, f3 = self._rotors
        c0, c1, c2, c3 = command_N[0], command_N[1], command_N[2], command_N[3]
        # per rotor: f + α (clamp(command) − f), written out for speed (same operations)
        self._rotors = (f0 + a * (min(hi, max(lo, c0)) - f0), f1 + a * (min(hi, max(lo, c1)) - f1),
                        f2 + a * (min(hi, max(lo, c2)) - f2), f3 + a * (min(hi, max(lo, c3)) - f3))
        return self.wrench(self._rotors)


ACTUATOR_MODELS = {"ideal": IdealActuators, "quad_x": QuadXActuators}


def make_actuators(name: str, vehicle: VehicleParams) -> ActuatorModel:
    try:
        return ACTUATOR_MODELS[name](vehicle)
    except KeyError:
        raise ValueError(f"unknown actuator model {name!r} "
                         f"(expected one of {', '.join(ACTUATOR_MODELS)})") from None
