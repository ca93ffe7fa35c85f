"""Flying on the estimate, measured: what the README's "Flying on sensors" quotes.

    python bench/estimator_sweep.py                 # every table (a few minutes on 2 cores)
    python bench/estimator_sweep.py --only cutoff   # one of: cutoff, noise, seeds

In-process flights (``sitl simulate``: the same sensors, codec precision, estimator and cascade
as over UDP), each figure against the true state:

1. ``cutoff``: the gyro low-pass (IMU_GYRO_CUTOFF, ``estimator.gyro_cutoff_hz``) on
   ``seed_mocap`` and ``seed_gps``: a lower cutoff smooths the torque (sensor noise does not
   become torque chatter) and lags the attitude loop (which then tracks worse, and below some
   cutoff limit-cycles). 0 = no filter.
2. ``noise``: the gyro and accelerometer noise densities scaled (× 0.25 … × 4) on ``seed_mocap``
   at the chosen cutoff: how the tracking error and the torque activity follow the noise.
3. ``seeds``: ``seed_mocap`` and ``seed_gps`` over several sensor seeds: the spread of every
   figure, and the mean NEES beside its 95 % chi-square bounds.
"""

from __future__ import annotations

import argparse
import os
from concurrent.futures import ProcessPoolExecutor

import numpy as np
from scipy import stats

from gcs_tools.metrics import compute_metrics
from sitl.runner import run_inprocess
from sitl_plant.scenario import load_scenario, merge_tables, parse_override

KEYS = ("max_pos_err_after_3s_m", "rms_pos_err_after_5s_m", "tau_step_rms_after_3s_Nm",
        "tau_max_after_3s_Nm", "est_pos_err_rms_m", "est_att_err_rms_deg",
        "nees_position_mean", "nees_attitude_mean", "gps_err_rms_after_5s_m")
CUTOFFS_HZ = (0.0, 20.0, 30.0, 40.0, 60.0, 80.0, 120.0)
NOISE_SCALES = (0.25, 0.5, 1.0, 2.0, 4.0)
SEEDS = (1, 2, 3, 4, 5, 6)
IMU_NOISE = ("gyro_noise_density_rad_s_rthz", "accel_noise_density_m_s2_rthz")


def fly(job: tuple[str, tuple[str, ...]]) -> dict:
    """One in-process flight of scenario ``job[0]`` with the ``--set`` overrides ``job[1]``."""
    name, sets = job
    overrides: dict = {}
    for text in sets:
        overrides = merge_tables(overrides, parse_override(text))
    scenario = load_scenario(name, overrides or None)
    run = run_inprocess(scenario)
    return compute_metrics(run.samples, wall_time_s=run.wall_time_s, transport="inprocess",
                           scenario=name)


def table(title: str, rows: list[tuple[str, str, tuple[str, ...]]], pool) -> list[dict]:
    """Fly every (label, scenario, overrides) row and print the figures as a Markdown table."""
    print(f"\n{title}\n")
    print("| scenario | change | " + " | ".join(f"`{k}`" for k in KEYS) + " |")
    print("|---|---|" + "---|" * len(KEYS))
    results = list(pool.map(fly, [(name, sets) for _, name, sets in rows]))
    for (label, name, _), m in zip(rows, results):
        cells = ["—" if m.get(k) is None else f"{m[k]:.4g}" for k in KEYS]
        print(f"| {name} | {label} | " + " | ".join(cells) + " |", flush=True)
    return results


def cutoff_rows() -> list:
    return [(f"IMU_GYRO_CUTOFF {c:g} Hz", name, (f"estimator.gyro_cutoff_hz={c}",))
            for name in ("seed_mocap", "seed_gps") for c in CUTOFFS_HZ]


def noise_rows() -> list:
    base = load_scenario("seed_mocap").sensors_config["imu"]
    return [(f"IMU noise x {k:g}", "seed_mocap",
             tuple(f"sensors.imu.{key}={base[key] * k!r}" for key in IMU_NOISE))
            for k in NOISE_SCALES]


def seed_rows() -> list:
    return [(f"sensors.seed {s}", name, (f"sensors.seed={s}",))
            for name in ("seed_mocap", "seed_gps") for s in SEEDS]


def nees_summary(rows: list, results: list[dict]) -> None:
    """The mean over seeds of each flight's time-averaged NEES, beside the 95 % bounds of a
    chi-square mean of 3 N degrees of freedom over N flights (a consistent filter's)."""
    print()
    for name in ("seed_mocap", "seed_gps"):
        got = [m for (_, n, _), m in zip(rows, results) if n == name]
        n = len(got)
        lo, hi = stats.chi2.ppf([0.025, 0.975], 3 * n) / n
        for key in ("nees_position_mean", "nees_attitude_mean"):
            mean = float(np.mean([m[key] for m in got]))
            print(f"{name}: {key} over {n} seeds = {mean:.3f}; 95 % bounds [{lo:.3f}, {hi:.3f}]"
                  f" -> {'consistent' if lo <= mean <= hi else 'NOT consistent'}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--only", choices=("cutoff", "noise", "seeds"))
    args = p.parse_args(argv)
    with ProcessPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        if args.only in (None, "cutoff"):
            table("Gyro low-pass cutoff (IMU_GYRO_CUTOFF)", cutoff_rows(), pool)
        if args.only in (None, "noise"):
            table("IMU noise densities scaled (seed_mocap)", noise_rows(), pool)
        if args.only in (None, "seeds"):
            rows = seed_rows()
            nees_summary(rows, table("Sensor seeds", rows, pool))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
