"""Vehicle parameters, read from a data file (TOML) whose every name carries its unit.

The files live in ``sitl_plant/vehicles/``; a scenario names one (``seed_quad``) or gives a path.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

from autopilot.vec import Vec3, as_vec3

VEHICLE_DIR = Path(__file__).parent / "vehicles"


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

    def __post_init__(self) -> None:
        if not self.mass_kg > 0.0:
            raise ValueError(f"vehicle {self.name}: mass_kg must be > 0")
        if not all(j > 0.0 for j in self.inertia_kg_m2):
            raise ValueError(f"vehicle {self.name}: inertia_kg_m2 must be positive")
        if not self.thrust_max_N > self.thrust_min_N:
            raise ValueError(f"vehicle {self.name}: rotors.thrust_max_N must exceed thrust_min_N")
        if not self.motor_time_constant_s >= 0.0:
            raise ValueError(f"vehicle {self.name}: rotors.motor_time_constant_s must be >= 0")


def resolve_vehicle_path(name_or_path: str, relative_to: Path | None = None) -> Path:
    """A bare name is looked up in ``sitl_plant/vehicles``; anything else is a path."""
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
        )
    except KeyError as exc:
        raise ValueError(f"vehicle file {path}: missing {exc.args[0]!r}") from None
