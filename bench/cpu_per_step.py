"""CPU time per 2 ms step of each process of ``sitl demo`` (plant, autopilot, ``gcs lissajous``).

    python bench/cpu_per_step.py [--scenario seed] [--runs 3] [--cpu auto|none|N] [--gcs-cpu N]
                                 [--fast] [--log]

Each process's CPU time (the kernel's ``/proc/PID/task/*/schedstat``, nanoseconds, all
threads) is read whenever ``gcs lissajous`` prints a progress line (one per simulated second);
the figure is the slope of CPU time against simulated time between the second and the last
line but one, so start-up and shut-down stay out of it. On a shared machine this is the
steadier figure: the speed factor also counts the time other work held the CPU.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

import sitl.demo as demo  # noqa: E402
import sitl.supervisor as supervisor  # noqa: E402
from gcs_tools.progress import PROGRESS_LINE  # noqa: E402

STEP_S = 0.002


def cpu_ns(pid: int) -> int:
    """CPU time of all threads of ``pid`` so far (ns; 0 once it is gone)."""
    total = 0
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            try:
                with open(f"/proc/{pid}/task/{tid}/schedstat") as f:
                    total += int(f.read().split()[0])
            except (FileNotFoundError, ProcessLookupError):
                pass
    except FileNotFoundError:
        return 0
    return total


def one_run(scenario: str, cpu: int | None, gcs_cpu: int | None = None, fast: bool = False,
            log: bool = False) -> dict:
    children: list[supervisor.Child] = []
    original_init = supervisor.Child.__init__

    def init(self, *args, **kwargs):
        original_init(self, *args, **kwargs)
        children.append(self)

    samples: list[tuple[float, dict[str, int]]] = []

    def show_progress(gcs, plant, duration_s):
        deadline = time.monotonic() + demo.DEMO_TIMEOUT_S
        while plant.alive() and time.monotonic() < deadline:
            try:
                line = gcs.lines.get(timeout=0.2)
            except Exception:
                continue
            m = re.match(PROGRESS_LINE, line)
            if m:
                samples.append((float(m.group(2)),
                                {c.name: cpu_ns(c.proc.pid) for c in children}))

    supervisor.Child.__init__ = init
    demo._show_progress = show_progress
    try:
        with tempfile.TemporaryDirectory(prefix="cpu-per-step-") as tmp:
            metrics, _ = demo.run_demo(scenario, echo=False, cpu=cpu, gcs_cpu=gcs_cpu, fast=fast,
                                       log_path=Path(tmp) / "flight.tlog" if log else None)
    finally:
        supervisor.Child.__init__ = original_init
    usable = samples[1:-1]
    t = np.array([s for s, _ in usable])
    out = {"speed_factor": metrics["speed_factor"]}
    for name in usable[0][1]:
        cpu_s = np.array([c[name] for _, c in usable]) / 1e9
        slope = np.polyfit(t, cpu_s, 1)[0]  # CPU s per simulated s
        out[name] = slope * STEP_S * 1e6  # µs per step
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="seed")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--cpu", default="auto", help="the three processes' CPU (sitl demo --cpu)")
    ap.add_argument("--gcs-cpu", type=int, default=None,
                    help="gcs lissajous on this CPU instead (the pair stays on --cpu)")
    ap.add_argument("--fast", action="store_true",
                    help="the pair on its compiled kernels (sitl demo --fast)")
    ap.add_argument("--log", action="store_true",
                    help="the autopilot writes the telemetry log, as the sitl demo command has "
                         "it (default: --no-log, as the bench flies)")
    args = ap.parse_args()
    cpu = supervisor.pick_cpu(args.cpu)
    runs = []
    for i in range(args.runs):
        r = one_run(args.scenario, cpu, args.gcs_cpu, fast=args.fast, log=args.log)
        runs.append(r)
        print(f"run {i + 1}: " + ", ".join(f"{k} {v:.2f}" for k, v in r.items()), flush=True)
    print("median: " + ", ".join(f"{k} {statistics.median(r[k] for r in runs):.2f}"
                                 for k in runs[0]))


if __name__ == "__main__":
    main()
