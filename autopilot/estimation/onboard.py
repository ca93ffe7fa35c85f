"""The estimator an airframe (``autopilot.airframe``) fits, and the figures that judge it
against the truth.

``make_estimator(airframe)`` is the one place that turns a description's ``[sensors]`` and
``[estimator]`` tables into the onboard ``Estimator`` (None for ``kind = "truth"``): the in-process
runner and the autopilot process both call it, so both fly the same filter.

A flight that starts on the ground aligns there from its sensors (``Estimator``); a flight that
starts in the air (the seed's) cannot, so the filter starts from the file's launch pose
(``[initial]``, which the autopilot reads from the same file as the plant) with an error drawn
from its initial covariance (``Estimator.start_known``, seeded by ``estimator.seed``): the state a
completed ground alignment before launch would leave. The truth on the link is never read.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from autopilot import quaternion as quat
from autopilot.control.types import VehicleState
from autopilot.estimation import eskf as E
from autopilot.estimation.estimator import Estimator, EstimatorConfig


def starts_on_ground(airframe) -> bool:
    """The airframe's vehicle starts resting on its ground plane (NED z at or below it)."""
    return airframe.initial.position_m[2] >= airframe.ground_z_m


def estimator_config(airframe) -> EstimatorConfig:
    """The filter's settings an airframe gives (its ``[sensors]`` and ``[estimator]`` tables)."""
    return EstimatorConfig.from_tables(airframe.sensors_config, airframe.estimator_config)


def make_estimator(airframe, params=None, fast: bool = False) -> Estimator | None:
    """The airframe's onboard estimator, started (None when it flies on the true state).

    params : the autopilot's live ``Parameters``: EKF2_EN chooses the kind, and the EKF2_* and
    IMU_GYRO_CUTOFF values override the file's settings; None: the file's own.
    fast : predict with the compiled kernel (``eskf_kernels``): the same floats, faster.
    """
    kind = airframe.estimator if params is None else params.estimator_kind()
    if kind != "eskf":
        return None
    config = estimator_config(airframe)
    if params is not None:
        config = params.estimator_config(config)
    estimator = Estimator(config, airframe.controller.attitude_hz, fast=fast)
    if not starts_on_ground(airframe):
        init = airframe.initial
        estimator.start_known(0, VehicleState(init.position_m, init.velocity_m_s, init.attitude,
                                              init.body_rate_rad_s), airframe.estimator_seed)
    return estimator


def _nees(error: tuple, cov) -> float:
    """eᵀ P⁻¹ e for a 3-vector and a 3×3 symmetric positive definite P (by its Cholesky factor:
    a tenth of numpy.linalg.solve's cost at this size)."""
    return _nees_lower(error, float(cov[0][0]), float(cov[1][0]), float(cov[2][0]),
                       float(cov[1][1]), float(cov[2][1]), float(cov[2][2]))


def _nees_lower(error: tuple, a: float, b: float, c: float, d: float, e: float, f: float
                ) -> float:
    """``_nees`` with P's lower triangle given: a = P00, b = P10, c = P20, d = P11, e = P21,
    f = P22."""
    l11 = math.sqrt(a)
    l21, l31 = b / l11, c / l11
    l22 = math.sqrt(d - l21 * l21)
    l32 = (e - l31 * l21) / l22
    l33 = math.sqrt(f - l31 * l31 - l32 * l32)
    y1 = error[0] / l11
    y2 = (error[1] - l21 * y1) / l22
    y3 = (error[2] - l31 * y1 - l32 * y2) / l33
    return y1 * y1 + y2 * y2 + y3 * y3


def estimation_error(estimator: Estimator, truth, estimate=None) -> tuple[tuple, tuple, float,
                                                                           float]:
    """The estimate (``estimate``, default the estimator's latest) against the true state
    ``truth`` (a PlantState/VehicleState).

    Returns (position error (3,) m NED, attitude error (3,) rad, position NEES, attitude NEES):
    errors true − estimate, the attitude one the rotation vector δθ = Log(q̂⁻¹ ⊗ q) on the body
    side, as the filter's error state defines it; NEES = eᵀ P⁻¹ e with the filter's 3×3 blocks.
    """
    if not estimator.filter.initialised:  # still aligning on the ground: no estimate yet
        nan = math.nan
        return (nan, nan, nan), (nan, nan, nan), nan, nan
    est = estimator.vehicle_state() if estimate is None else estimate
    dp = tuple(t - e for t, e in zip(truth.position_m, est.position_m))
    dq = quat.multiply(quat.conjugate(est.attitude), truth.attitude)
    dtheta = quat.to_rotation_vector(quat.positive_scalar(dq))
    nees_p = _nees(dp, estimator.filter.position_covariance())
    nees_a = _nees(dtheta, estimator.filter.attitude_covariance())
    return dp, dtheta, nees_p, nees_a


# P's entries ``estimation_error`` reads, flat indices into the N × N P: the lower triangles
# (00, 10, 20, 11, 21, 22) of the δp block, then of the δθ block
_ERROR_ENTRIES = np.array([(o + i) * E.N + o + j for o in (E.P_.start, E.TH.start)
                           for i, j in ((0, 0), (1, 0), (2, 0), (1, 1), (2, 1), (2, 2))])
ERROR_RECORD_LENGTH = 20
"""Floats per ``error_record``."""


def error_record(estimator: Estimator, truth) -> list[float]:
    """What ``estimation_error`` needs of this step beyond the estimate, as 20 floats, for
    computing it later with ``error_from_record`` (a step's cost moved off the flight): 1.0
    (0.0 while aligning: no estimate), the true position (3) and attitude (4), and P's 12
    entries (``_ERROR_ENTRIES``)."""
    if not estimator.filter.initialised:
        return [0.0] * ERROR_RECORD_LENGTH
    return [1.0, *truth.position_m, *truth.attitude,
            *estimator.filter.P.take(_ERROR_ENTRIES).tolist()]


def error_from_record(record, position_m, attitude) -> tuple[tuple, tuple, float, float]:
    """``estimation_error`` of the estimate (``position_m`` (3,), ``attitude`` (4,)) from the
    step's ``error_record``: the same floats."""
    if record[0] == 0.0:
        nan = math.nan
        return (nan, nan, nan), (nan, nan, nan), nan, nan
    truth_p, truth_q, cov = record[1:4], record[4:8], record[8:20]
    dp = tuple(t - e for t, e in zip(truth_p, position_m))
    dq = quat.multiply(quat.conjugate(tuple(attitude)), tuple(truth_q))
    dtheta = quat.to_rotation_vector(quat.positive_scalar(dq))
    return (dp, dtheta, _nees_lower(dp, *cov[0:6]), _nees_lower(dtheta, *cov[6:12]))


def errors_from_records(records, estimates) -> Iterator[tuple[tuple, tuple, float, float]]:
    """``error_from_record`` of each step of a flight: ``records`` its ``error_record``s end to
    end (ERROR_RECORD_LENGTH floats each), ``estimates`` its (position_m, attitude) flown."""
    n = ERROR_RECORD_LENGTH
    for i, (position_m, attitude) in enumerate(estimates):
        yield error_from_record(records[i * n:(i + 1) * n], position_m, attitude)


def sigma3(cov) -> tuple[float, float, float]:
    """The 1σ per axis of a 3×3 covariance."""
    return tuple(math.sqrt(max(0.0, float(cov[i][i]))) for i in range(3))
