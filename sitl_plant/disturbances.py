"""External disturbances: plug-ins with one interface.

A disturbance is any object with ``wrench(time_s) -> (force_N, torque_Nm)``: δ_F (3,) in the
inertial NED frame, added to m p̈, and δ_τ (3,) in the body FRD frame, added to J Ω̇, as in the
seed's model. Built-in kinds (the ``[disturbance]`` table of a scenario):

- ``none``: zero.
- ``seed``: the seed's δ_F(t) = (0.1 sin(0.1πt), 0.2 sin(0.1πt), 0.3 sin(0.2πt)) N and
  δ_τ(t) = (0.1 sin(0.1πt), 0.2 cos(0.1πt), 0.3 sin(0.2πt)) N·m, exactly.
- ``sinusoids``: user-defined sums of a sin(ω t + φ) + offset per axis, given as data.
- ``python``: user code, ``callable = "package.module:function"``, a function of t returning
  (force, torque).
- ``impulse`` (for tests: a knock that flips the vehicle): a constant ``torque_Nm`` (3, body
  FRD) and ``force_N`` (3, NED), each default zero, applied for ``start_s`` <= t <
  ``start_s + duration_s`` and zero outside; alone, or added to another disturbance given as a
  table ``plus`` (any kind, ``plus = { kind = "seed" }``), e.g. in a scenario::

      [disturbance]
      kind = "impulse"
      start_s = 8.0
      duration_s = 0.1
      torque_Nm = [20.0, 0.0, 0.0]     # roll
      plus = { kind = "seed" }         # and the seed's disturbance as before

  ``scale`` multiplies the impulse (``plus`` takes its own); pure when ``plus`` is.

A disturbance whose wrench is a function of time alone may say so with ``pure = True``: the
plant then evaluates it once per distinct time (RK4 asks twice at a step's midpoint, and a
step's end is the next step's start) and gets the same floats. Without it (a ``python`` plug-in,
which may keep state or draw noise) it is called at every stage, as written.

Every kind takes ``scale`` (default 1), multiplying both force and torque. Nothing here draws
random numbers; a random disturbance plug-in must take a seeded ``numpy.random.Generator``.
"""

from __future__ import annotations

import importlib
import math
from dataclasses import dataclass
from typing import Callable, Protocol

from autopilot.vec import ZERO, Vec3, as_vec3

Wrench = tuple[Vec3, Vec3]


class Disturbance(Protocol):
    def wrench(self, time_s: float) -> Wrench: ...


class NoDisturbance:
    pure = True  # a function of time alone

    def wrench(self, time_s: float) -> Wrench:
        return ZERO, ZERO


_SEED_RATE_1 = 0.1 * math.pi  # rad/s: the seed's 0.1π t is (0.1 π) t, so this float times t
_SEED_RATE_2 = 0.2 * math.pi


class SeedDisturbance:
    """The seed's δ_F(t), δ_τ(t), times ``scale`` (read-only: the amplitudes are kept)."""

    pure = True  # a function of time alone

    def __init__(self, scale: float = 1.0) -> None:
        self._scale = k = float(scale)
        # k · 0.1 · sin(...) is (k · 0.1) · sin(...): these floats, once (the plant evaluates
        # the wrench twice a physics step)
        self._amplitudes = (k * 0.1, k * 0.2, k * 0.3)

    @property
    def scale(self) -> float:
        return self._scale

    def wrench(self, time_s: float) -> Wrench:
        # the printed products' floats in their order (tests/test_plant.py holds them to it)
        a1 = _SEED_RATE_1 * time_s
        s1 = math.sin(a1)
        c1 = math.cos(a1)
        s2 = math.sin(_SEED_RATE_2 * time_s)
        k1, k2, k3 = self._amplitudes
        f0, f2 = k1 * s1, k3 * s2
        return (f0, k2 * s1, f2), (f0, k2 * c1, f2)


@dataclass(frozen=True)
class SinusoidTerm:
    amplitude: float
    angular_rate_rad_s: float
    phase_rad: float = 0.0


class Sinusoids:
    """Per axis: offset + Σ a sin(ω t + φ). force_terms/torque_terms : 3 lists of SinusoidTerm."""

    pure = True  # a function of time alone

    def __init__(self, force_terms, torque_terms, force_offset_N: Vec3 = ZERO,
                 torque_offset_Nm: Vec3 = ZERO, scale: float = 1.0) -> None:
        self.force_terms = [list(axis) for axis in force_terms]
        self.torque_terms = [list(axis) for axis in torque_terms]
        if len(self.force_terms) != 3 or len(self.torque_terms) != 3:
            raise ValueError("sinusoids: force and torque need one list of terms per axis (3)")
        self.force_offset_N = force_offset_N
        self.torque_offset_Nm = torque_offset_Nm
        self.scale = float(scale)

    @staticmethod
    def _axis(terms, offset: float, t: float) -> float:
        return offset + sum(c.amplitude * math.sin(c.angular_rate_rad_s * t + c.phase_rad)
                            for c in terms)

    def wrench(self, time_s: float) -> Wrench:
        k = self.scale
        force = tuple(k * self._axis(self.force_terms[i], self.force_offset_N[i], time_s)
                      for i in range(3))
        torque = tuple(k * self._axis(self.torque_terms[i], self.torque_offset_Nm[i], time_s)
                       for i in range(3))
        return force, torque  # type: ignore[return-value]


class PythonDisturbance:
    """Wraps a user function ``f(time_s) -> (force (3,), torque (3,))``."""

    def __init__(self, function: Callable[[float], tuple], scale: float = 1.0) -> None:
        self.function = function
        self.scale = float(scale)

    def wrench(self, time_s: float) -> Wrench:
        force, torque = self.function(time_s)
        k = self.scale
        f = as_vec3(force, "disturbance force")
        t = as_vec3(torque, "disturbance torque")
        return (k * f[0], k * f[1], k * f[2]), (k * t[0], k * t[1], k * t[2])


class Impulse:
    """``torque_Nm`` (FRD) and ``force_N`` (NED) while start_s <= t < start_s + duration_s,
    plus the wrench of ``plus`` (another disturbance, or none), times ``scale``."""

    def __init__(self, start_s: float, duration_s: float, torque_Nm: Vec3 = ZERO,
                 force_N: Vec3 = ZERO, plus: Disturbance | None = None,
                 scale: float = 1.0) -> None:
        if not (math.isfinite(start_s) and math.isfinite(duration_s) and duration_s >= 0.0):
            raise ValueError(f"impulse: start_s {start_s!r} and duration_s {duration_s!r} must "
                             "be finite, duration_s >= 0")
        self.start_s, self.end_s = float(start_s), float(start_s) + float(duration_s)
        k = float(scale)
        self.torque_Nm = tuple(k * v for v in torque_Nm)
        self.force_N = tuple(k * v for v in force_N)
        self.plus = plus
        # a function of time alone when what it adds to is
        self.pure = plus is None or bool(getattr(plus, "pure", False))

    def wrench(self, time_s: float) -> Wrench:
        on = self.start_s <= time_s < self.end_s
        if self.plus is None:
            return (self.force_N, self.torque_Nm) if on else (ZERO, ZERO)
        force, torque = self.plus.wrench(time_s)
        if not on:
            return force, torque
        f, t = self.force_N, self.torque_Nm
        return ((force[0] + f[0], force[1] + f[1], force[2] + f[2]),
                (torque[0] + t[0], torque[1] + t[1], torque[2] + t[2]))


def _terms(config: dict, key: str) -> list[list[SinusoidTerm]]:
    axes = config.get(key, [[], [], []])
    return [[SinusoidTerm(float(t["amplitude"]), float(t["angular_rate_rad_s"]),
                          float(t.get("phase_rad", 0.0))) for t in axis] for axis in axes]


def from_config(config: dict) -> Disturbance:
    """Build a disturbance from a scenario's ``[disturbance]`` table."""
    kind = config.get("kind", "none")
    scale = float(config.get("scale", 1.0))
    if kind == "none":
        return NoDisturbance()
    if kind == "seed":
        return SeedDisturbance(scale)
    if kind == "sinusoids":
        return Sinusoids(_terms(config, "force_N"), _terms(config, "torque_Nm"),
                         as_vec3(config.get("force_offset_N", ZERO), "force_offset_N"),
                         as_vec3(config.get("torque_offset_Nm", ZERO), "torque_offset_Nm"), scale)
    if kind == "python":
        target = str(config.get("callable", ""))
        module_name, _, attr = target.partition(":")
        if not module_name or not attr:
            raise ValueError(f"disturbance callable must be 'module:function', got {target!r}")
        function = getattr(importlib.import_module(module_name), attr)
        return PythonDisturbance(function, scale)
    if kind == "impulse":
        plus = config.get("plus")
        if plus is not None and not isinstance(plus, dict):
            raise ValueError("impulse: plus must be a disturbance table, e.g. { kind = \"seed\" }")
        try:
            start, duration = float(config["start_s"]), float(config["duration_s"])
        except KeyError as exc:
            raise ValueError(f"impulse: missing {exc.args[0]!r}") from None
        return Impulse(start, duration, as_vec3(config.get("torque_Nm", ZERO), "torque_Nm"),
                       as_vec3(config.get("force_N", ZERO), "force_N"),
                       from_config(plus) if plus is not None else None, scale)
    raise ValueError(f"unknown disturbance kind {kind!r} "
                     "(expected 'none', 'seed', 'sinusoids', 'python' or 'impulse')")
