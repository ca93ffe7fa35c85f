"""The seed's law (``quad_x``) and smc_dob (``quad_x_dob``) side by side on the same drawn flights.

The draws are the ``robustness`` campaign's (``sitl/campaigns/robustness.toml`` where the
campaign runner is merged): the plant's mass and each axis of its inertia ×U(0.8, 1.2), its
rotors' full thrust ×U(0.8, 1.2) and motor time constant ×U(0.5, 2), the seed's disturbance
scaled U(0.5, 10), the start's attitude U(−45°, 45°) per angle. The plant's vehicle is written
to a temporary vehicle file; the controller keeps the file's model (``[controller.model]``:
mass, inertia; ``motor_lead_s``: the file's 5 ms), except the rotors' full thrust, which the
allocation takes from the plant's vehicle here. Flight i draws from
Generator(PCG64(SeedSequence([seed, i]))) in that order, and both laws fly the same flight.

    python bench/dob_robustness.py [--flights 40] [--seed 2026] [--scale-max 10]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from gcs_tools.metrics import compute_metrics
from sitl.runner import run_inprocess
from sitl_plant.scenario import load_scenario
from autopilot.airframe import load_vehicle

KEYS = ("max_pos_err_after_3s_m", "rms_pos_err_after_5s_m", "tau_step_rms_after_3s_Nm",
        "tau_max_after_3s_Nm")


def draw(seed: int, i: int, folder: Path, scale_max: float = 10.0) -> dict:
    """Flight i's overrides; its plant's vehicle file is written into ``folder``."""
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, i])))
    v = load_vehicle("seed_quad")
    mass = v.mass_kg * rng.uniform(0.8, 1.2)
    inertia = [j * f for j, f in zip(v.inertia_kg_m2, rng.uniform(0.8, 1.2, 3))]
    thrust_max = v.thrust_max_N * rng.uniform(0.8, 1.2)
    motor_tau = v.motor_time_constant_s * rng.uniform(0.5, 2.0)
    scale = float(rng.uniform(0.5, scale_max))
    rpy = [float(a) for a in rng.uniform(-45.0, 45.0, 3)]
    path = folder / f"vehicle_{i}.toml"
    path.write_text(
        f"name = \"drawn_{i}\"\nmass_kg = {mass!r}\ngravity_m_s2 = {v.gravity_m_s2!r}\n"
        f"inertia_kg_m2 = {[float(j) for j in inertia]!r}\n[rotors]\n"
        f"arm_length_m = {v.arm_length_m!r}\nyaw_moment_coeff_m = {v.yaw_moment_coeff_m!r}\n"
        f"thrust_min_N = {v.thrust_min_N!r}\nthrust_max_N = {thrust_max!r}\n"
        f"motor_time_constant_s = {motor_tau!r}\n")
    return {"plant": {"vehicle": str(path)},
            "controller": {"model": {"mass_kg": v.mass_kg,
                                     "inertia_kg_m2": list(v.inertia_kg_m2)},
                           "motor_lead_s": v.motor_time_constant_s},
            "disturbance": {"scale": scale}, "initial": {"attitude_rpy_deg": rpy}}


def fly(args) -> dict:
    base, overrides = args
    result = run_inprocess(load_scenario(base, overrides))
    m = compute_metrics(result.samples, wall_time_s=result.wall_time_s, transport="inprocess",
                        scenario=base)
    return {k: m[k] for k in KEYS}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flights", type=int, default=40)
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--scale-max", type=float, default=10.0,
                        help="the disturbance scale is drawn U(0.5, this); the campaign's 10")
    args = parser.parse_args(argv)
    laws = ("quad_x", "quad_x_dob")
    with tempfile.TemporaryDirectory() as folder, ProcessPoolExecutor(args.workers) as pool:
        draws = [draw(args.seed, i, Path(folder), args.scale_max) for i in range(args.flights)]
        rows = {law: list(pool.map(fly, [(law, d) for d in draws])) for law in laws}
    scales = np.array([d["disturbance"]["scale"] for d in draws])
    for title, keep in (("all flights", scales > 0.0),
                        ("disturbance scale <= 1.5 (quad_x's yaw authority, about 0.47 N m, "
                         "covers 1.5 x the seed's 0.3 N m)", scales <= 1.5)):
        n = int(np.sum(keep))
        print(f"\n{title}: {n} of {args.flights} flights (seed {args.seed}), the same draws "
              "for both laws\n")
        if not n:
            continue
        print("| figure | statistic | " + " | ".join(f"`{law}`" for law in laws) + " |")
        print("|---|---|" + "---|" * len(laws))
        for key in KEYS:
            for name, fn in (("median", np.median), ("90th pct", lambda x: np.percentile(x, 90)),
                             ("max", np.max)):
                cells = []
                for law in laws:
                    x = np.array([r[key] if r[key] is not None else np.inf
                                  for r, k in zip(rows[law], keep) if k])
                    cells.append(f"{fn(x):.3g}")
                print(f"| `{key}` | {name} | " + " | ".join(cells) + " |")
        pairs = [(a, b) for a, b, k in zip(rows["quad_x"], rows["quad_x_dob"], keep) if k]
        better = sum(b["rms_pos_err_after_5s_m"] < a["rms_pos_err_after_5s_m"] for a, b in pairs)
        print(f"\nquad_x_dob's RMS after 5 s below quad_x's on {better} of {n} flights")
        for law, i in (("quad_x", 0), ("quad_x_dob", 1)):
            smooth = sum(p[i]["tau_step_rms_after_3s_Nm"] <= 0.1 for p in pairs)
            met = sum(p[i]["rms_pos_err_after_5s_m"] <= 5e-5 and
                      p[i]["tau_step_rms_after_3s_Nm"] <= 0.1 for p in pairs)
            print(f"{law}: tau_step_rms_after_3s_Nm <= 0.1 on {smooth}, and RMS after 5 s "
                  f"<= 5e-5 m with it on {met}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
