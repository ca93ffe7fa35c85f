"""The discrete-time design sweep behind the chosen rates and boundary layers (SPEC §4).

    python bench/design_sweep.py

Flies the seed scenario in-process with each (rates, ε1, ε2) row and prints, beside the
figures, the two loop-gain products (k2 + ρ1/ε1) T_pos and (K_Ω + ρ2/ε2) T_att / J, which must
stay below 2 for a sampled loop to settle instead of chattering.
"""

from __future__ import annotations

import sys

from gcs_tools.metrics import compute_metrics, format_value
from sitl.runner import run_inprocess
from sitl_plant.scenario import load_scenario

ROWS = [
    # position_hz, eps1, attitude_hz, physics_hz, eps2
    (100, 0.05, 1000, 1000, 0.1),
    (100, 0.05, 1000, 1000, 0.3),
    (100, 0.05, 1000, 1000, 0.5),
    (100, 0.05, 500, 1000, 0.5),
    (100, 0.05, 500, 1000, 0.7),
    (100, 0.05, 500, 1000, 1.0),
    (100, 0.05, 500, 1000, 2.0),
    (100, 0.05, 500, 500, 1.0),
    (50, 0.05, 250, 1000, 0.3),
    (100, 0.01, 500, 1000, 1.0),
    (100, 0.02, 500, 1000, 1.0),
    (50, 0.1, 500, 1000, 1.0),
]

KEYS = ("max_pos_err_after_3s_m", "pos_err_below_1mm_from_s", "eta_err_below_1e-2_from_s",
        "tau_step_rms_after_3s_Nm", "tau_max_after_3s_Nm")


def main() -> int:
    print("| pos Hz | eps1 | att Hz | phys Hz | eps2 | pos gain*T | att gain*T/J | "
          + " | ".join(KEYS) + " |")
    print("|" + "---|" * (7 + len(KEYS)))
    for pos_hz, eps1, att_hz, phys_hz, eps2 in ROWS:
        scenario = load_scenario("seed", {
            "plant": {"physics_hz": phys_hz},
            "controller": {"position_hz": pos_hz, "attitude_hz": att_hz,
                           "eps1": eps1, "eps2_rad_s": eps2}})
        c = scenario.controller
        pos_gain = (c.k2 + c.rho1 / c.eps1) / c.position_hz
        att_gain = max((k + c.rho2_Nm / c.eps2_rad_s) / c.attitude_hz / j
                       for k, j in zip(c.k_omega_Nms, c.inertia_kg_m2))
        result = run_inprocess(scenario)
        m = compute_metrics(result.samples, wall_time_s=result.wall_time_s,
                            transport="inprocess", scenario="seed")
        print(f"| {pos_hz} | {eps1} | {att_hz} | {phys_hz} | {eps2} | {pos_gain:.2f} | "
              f"{att_gain:.2f} | " + " | ".join(format_value(m[k]) for k in KEYS) + " |",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
