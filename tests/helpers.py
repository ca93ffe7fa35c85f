"""Shared pieces of the tests: the seed's controller configuration and small simulations."""

from __future__ import annotations

from autopilot.control.attitude_smc import AttitudeSMC
from autopilot.control.types import AttitudeLaw
from sitl_plant.scenario import load_scenario


def seed_attitude_smc(law: AttitudeLaw = AttitudeLaw.CONSISTENT) -> AttitudeSMC:
    c = load_scenario("seed").controller
    return AttitudeSMC(c.inertia_kg_m2, c.lambda_1_s, c.k_omega_Nms, c.rho2_Nm, c.eps2_rad_s,
                       c.k_q_Nm, law)
