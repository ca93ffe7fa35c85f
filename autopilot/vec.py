"""Small 3-vector helpers on plain tuples of floats.

The control loops and the physics step work on 3-vectors thousands of times per simulated
second. numpy's per-call overhead (about 1 µs, 10 µs for ``np.cross``) dominates at that size,
so the hot paths use tuples of Python floats and these functions. Shapes are always (3,);
frames are those of the caller.
"""

from __future__ import annotations

import math

Vec3 = tuple[float, float, float]

ZERO: Vec3 = (0.0, 0.0, 0.0)
E3: Vec3 = (0.0, 0.0, 1.0)  # unit z: down in NED and in FRD


def add(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def sub(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def scale(k: float, a: Vec3) -> Vec3:
    return (k * a[0], k * a[1], k * a[2])


def mul(a: Vec3, b: Vec3) -> Vec3:
    """Element-wise product: a diagonal matrix (given by its diagonal ``a``) times ``b``."""
    return (a[0] * b[0], a[1] * b[1], a[2] * b[2])


def dot(a: Vec3, b: Vec3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def norm(a: Vec3) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def mat_vec(m: tuple[Vec3, Vec3, Vec3], a: Vec3) -> Vec3:
    """Row-major 3x3 matrix ``m`` (a tuple of three rows) times ``a``."""
    return (dot(m[0], a), dot(m[1], a), dot(m[2], a))


def mat_t_vec(m: tuple[Vec3, Vec3, Vec3], a: Vec3) -> Vec3:
    """Transpose of the row-major 3x3 matrix ``m`` times ``a``."""
    return (
        m[0][0] * a[0] + m[1][0] * a[1] + m[2][0] * a[2],
        m[0][1] * a[0] + m[1][1] * a[1] + m[2][1] * a[2],
        m[0][2] * a[0] + m[1][2] * a[1] + m[2][2] * a[2],
    )


def as_vec3(values, name: str = "vector") -> Vec3:
    """Convert a length-3 sequence to a tuple of floats, with a clear error otherwise."""
    items = tuple(float(v) for v in values)
    if len(items) != 3:
        raise ValueError(f"{name} must have 3 elements, got {len(items)}")
    return items  # type: ignore[return-value]
