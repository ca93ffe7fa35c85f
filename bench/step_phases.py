"""Where the wall time of each lockstep step of ``sitl demo`` goes, phase by phase, from both
processes' ``--timing`` stamps (one CLOCK_MONOTONIC clock for the machine).

    python bench/step_phases.py [--scenario seed] [--fast] [--busy-wait] [--cpu auto|none|N]
                                [--runs 3]

A step (the plant's state sent, to the next state sent) is four phases in turn
(``autopilot.timing.lockstep_phases``):

- state transit: the plant's send to the autopilot's read. The datagram's trip, plus any time
  the autopilot was still busy with the step before (its telemetry) or off its CPU;
- autopilot turn: the read to the answer's send (decode, commander, cascade, encode);
- answer transit: the answer's send to the plant's read of it;
- plant turn: the read to the next state's send (the physics, the state datagram).

``after answer`` is the autopilot's work after its answer (its telemetry, samples row and news),
which overlaps the plant's turn. Each figure is the mean over the steps of each phase of the
fast telemetry's period (``attitude_hz / telemetry_hz`` steps: 10 for the seed's 500 Hz and
50 Hz). The steps that carry the fast telemetry group, and the ones after them (where
``gcs lissajous`` reads it and answers with its target) show what the ground-station link costs
the lockstep; the others show the pair alone (``autopilot.timing.calm_step_us``: the second
half of the period). The first second of each flight is left out (the start-up).

The stamps cost two clock reads a step per process; the flight is the same, bit for bit.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import sitl.demo as demo  # noqa: E402
import sitl.supervisor as supervisor  # noqa: E402
from autopilot import timing  # noqa: E402
from sitl_plant.scenario import load_scenario  # noqa: E402

TELEMETRY_HZ = 50  # the autopilot's default --telemetry-hz (the fast group)


def _host_python_ns() -> float:
    """``bench/run.py``'s ``host_python_ns``: how fast this host runs Python just now."""
    spec = importlib.util.spec_from_file_location("bench_run", Path(__file__).with_name("run.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.host_python_ns()


def fly(args, timing_dir: Path) -> float:
    cpu = (supervisor.busy_cpus(args.cpu) if args.busy_wait else supervisor.pick_cpu(args.cpu))
    metrics, _ = demo.run_demo(args.scenario, echo=False, cpu=cpu, fast=args.fast,
                               busy_wait=args.busy_wait, timing_dir=timing_dir)
    return metrics["speed_factor"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="seed")
    ap.add_argument("--fast", action="store_true", help="sitl demo --fast")
    ap.add_argument("--busy-wait", action="store_true", help="sitl demo --busy-wait")
    ap.add_argument("--cpu", default="auto", help="sitl demo --cpu")
    ap.add_argument("--runs", type=int, default=3, help="flights (default 3)")
    args = ap.parse_args()
    attitude_hz = load_scenario(args.scenario).controller.attitude_hz
    period = attitude_hz // TELEMETRY_HZ
    flags = f"{' --fast' if args.fast else ''}{' --busy-wait' if args.busy_wait else ''}"
    rows = ("state", "turn", "answer", "plant", "step", "after")
    labels = {"state": "state transit", "turn": "autopilot turn", "answer": "answer transit",
              "plant": "plant turn", "step": "step", "after": "after answer"}
    for run in range(args.runs):
        with tempfile.TemporaryDirectory(prefix="step-phases-") as tmp:
            speed = fly(args, Path(tmp))
            p = timing.lockstep_phases(timing.load(str(Path(tmp) / "plant.npz")),
                                       timing.load(str(Path(tmp) / "autopilot.npz")))
        phase = p["tick"] % period
        print(f"\nsitl demo --scenario {args.scenario}{flags}, run {run + 1}: {speed:.2f}x "
              f"(host_python_ns {_host_python_ns():.0f} after it); "
              f"µs, mean by tick mod {period} (the fast telemetry goes out after tick 0's "
              f"answer), then over all steps: mean, p50")
        print(f"  {'':16s}" + "".join(f"{k:>6d}" for k in range(period))
              + f"{'mean':>8s}{'p50':>7s}")
        for name in rows:
            x = p[name]
            by = [x[phase == k].mean() for k in range(period)]
            print(f"  {labels[name]:16s}" + "".join(f"{v:6.0f}" for v in by)
                  + f"{x.mean():8.1f}{np.median(x):7.1f}")
        calm = timing.calm_step_us(p, period)
        print(f"  the steps of ticks {period // 2}..{period - 1} mod {period}: {calm:.1f} µs, "
              f"{1e6 / attitude_hz / calm:.1f}x if every step took that; all steps "
              f"{p['step'].mean():.1f} µs ({1e6 / attitude_hz / p['step'].mean():.1f}x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
