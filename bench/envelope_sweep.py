"""The rotor vehicle's tuning, measured: what the README's "The flight envelope" quotes.

    python bench/envelope_sweep.py            # both tables (about a minute)
    python bench/envelope_sweep.py --claims   # only the quad_x sweep

1. The seed's claims on `quad_x` with one value changed at a time (`sitl simulate --set`).
2. Takeoffs of the `ground` vehicle from the ground through the autopilot's own step
   (``AutopilotProcess.step``: commander, envelope, cascade, allocation; the states through the
   codec, float32 as on the link) at several start times, i.e. several phases of the seed's
   disturbance, for several position boundary layers ε1: the RMS step change and the largest
   |τ| over the 8 s after the takeoff command. A sustained limit cycle shows as an RMS of N·m.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import tempfile
from pathlib import Path

import numpy as np

from autopilot.codec import Codec
from autopilot.process import AutopilotProcess
from gcs_tools.metrics import compute_metrics
from sitl.runner import run_inprocess
from sitl_plant.plant import make_plant
from sitl_plant.scenario import load_scenario, merge_tables, parse_override

CLAIM_ROWS = ["", "envelope.jerk_max_m_s3=8", "envelope.jerk_max_m_s3=12",
              "envelope.jerk_max_m_s3=16", "envelope.jerk_max_m_s3=40",
              "controller.eps1=0.08", "controller.eps1=0.1", "controller.eps1=0.2",
              "controller.motor_lead_s=0",
              "controller.k_omega_Nms=[6,6,6] controller.rho2_Nm=6"]
CLAIM_KEYS = ("max_pos_err_after_3s_m", "pos_err_below_1mm_from_s",
              "eta_err_below_1e-2_from_s", "tau_step_rms_after_3s_Nm", "tau_max_after_3s_Nm",
              "rms_pos_err_after_5s_m")
TAKEOFF_EPS1 = (0.05, 0.1, 0.2)
TAKEOFF_AT_S = (0.2, 6.0, 14.0, 18.0)
FLIGHT_S = 8.0


def overrides(text: str) -> dict:
    out: dict = {}
    for item in text.split():
        out = merge_tables(out, parse_override(item))
    return out


def claims_sweep() -> None:
    print("| change from quad_x | " + " | ".join(CLAIM_KEYS) + " |")
    print("|---" * (len(CLAIM_KEYS) + 1) + "|")
    for row in CLAIM_ROWS:
        run = run_inprocess(load_scenario("quad_x", overrides(row)))
        m = compute_metrics(run.samples, wall_time_s=run.wall_time_s, transport="inprocess",
                            scenario="quad_x")
        cells = ["never" if m[k] is None else f"{m[k]:.4g}" for k in CLAIM_KEYS]
        print(f"| {row or '(quad_x)'} | " + " | ".join(cells) + " |", flush=True)


def takeoff(eps1: float, takeoff_at_s: float) -> tuple[float, float]:
    """(RMS step change of τ, largest |τ|) in N·m over FLIGHT_S after a takeoff command."""
    scenario = load_scenario("ground_truth", {"controller": {"eps1": eps1}})
    with tempfile.TemporaryDirectory() as tmp, contextlib.redirect_stdout(io.StringIO()):
        ap = AutopilotProcess(scenario.airframe, 0, ("127.0.0.1", 9), ("127.0.0.1", 0), None,
                              ("127.0.0.1", 0), None, 50, False, False, Path(tmp), None,
                              keep_samples=True)
        plant = make_plant(scenario)
        codec = Codec(1, 1)
        hz = scenario.controller.attitude_hz
        substeps = scenario.physics_steps_per_attitude_step
        start = round(takeoff_at_s * hz)
        for tick in range(start + round(FLIGHT_S * hz)):
            stamp = tick * 1_000_000 // hz
            st = plant.state
            _, state = Codec.decode_state_datagram(
                codec.encode_odometry(stamp, st)
                + codec.encode_hil_sensor(stamp, st.specific_force_m_s2, st.body_rate_rad_s))
            ap.last_state_wall = 0.0   # the plant link is alive
            if tick == start - 10:
                ap.commander.arm(True)
            if tick == start:
                ap.commander.takeoff()
            ap.step(stamp, state)
            controls = Codec.decode_actuators_datagram(ap.last_reply)[1]
            rotors = tuple(c * scenario.vehicle.thrust_max_N for c in controls[:4])
            for _ in range(substeps):
                plant.step(rotors)
        for link in ap.links:
            link.endpoint.close()
        ap.sim.close()
    torque = np.array(ap.samples)[:, 6:9]
    steps = np.linalg.norm(np.diff(torque, axis=0), axis=1)
    return float(np.sqrt(np.mean(steps ** 2))), float(np.abs(torque).max())


def takeoff_sweep() -> None:
    print("\n| eps1 (m/s) | " + " | ".join(f"takeoff at {t:g} s" for t in TAKEOFF_AT_S) + " |")
    print("|---" * (len(TAKEOFF_AT_S) + 1) + "|")
    for eps1 in TAKEOFF_EPS1:
        cells = []
        for at in TAKEOFF_AT_S:
            rms, peak = takeoff(eps1, at)
            cells.append(f"{rms:.3g} / {peak:.3g}")
        print(f"| {eps1:g} | " + " | ".join(cells) + " |", flush=True)
    print("(each cell: RMS step change of tau / largest |tau|, N.m, over the 8 s after the "
          "takeoff command)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--claims", action="store_true", help="only the quad_x sweep")
    args = parser.parse_args()
    claims_sweep()
    if not args.claims:
        takeoff_sweep()


if __name__ == "__main__":
    main()
