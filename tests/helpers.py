"""Shared pieces of the tests: the seed's controller configuration and small simulations, and
the rule for a missing test dependency."""

from __future__ import annotations

import os
from typing import NoReturn

import pytest

from autopilot.control.attitude_smc import AttitudeSMC
from autopilot.control.types import AttitudeLaw
from sitl_plant.scenario import load_scenario

IN_CI = os.environ.get("CI") == "true"
"""CI sets CI=true (``.ci/run``): there every test dependency must be present."""


def missing_dependency(reason: str, allow_module_level: bool = False) -> NoReturn:
    """A test dependency (MAVSDK, MAVProxy: the ``test`` extra) is missing or broken: skip on a
    developer's machine, fail under CI=true, so that a broken wheel cannot turn CI green with
    those flights untested. At module level (``allow_module_level``) the failure is a
    collection error, which fails the whole run."""
    if IN_CI:
        pytest.fail(f"CI=true and a test dependency is missing: {reason}", pytrace=False)
    pytest.skip(reason, allow_module_level=allow_module_level)


def seed_attitude_smc(law: AttitudeLaw = AttitudeLaw.CONSISTENT) -> AttitudeSMC:
    c = load_scenario("seed").controller
    return AttitudeSMC(c.inertia_kg_m2, c.lambda_1_s, c.k_omega_Nms, c.rho2_Nm, c.eps2_rad_s,
                       c.k_q_Nm, law)
