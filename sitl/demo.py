"""``sitl demo``: the seed flown over UDP by the real processes and the real ground station.

Starts the pair in lockstep at full speed on free ports, holds the clock at t = 0 until the
ground station's stream starts, runs ``gcs lissajous`` as its own process (udpout to the
autopilot), and afterwards merges the plant's true states with the controller's samples into
the same figures as ``sitl simulate`` (``transport = "udp"``), plus the link's counters.
``speed_factor`` is the pair's pace from the first target on; ``held_start_s`` the wall time the
clock stood at t = 0 before it (the ground station's start-up), reported on its own.

``--px4-api``: the pair over PX4's simulator API instead (``sitl-plant --px4-api``, ``autopilot
--simulator``; ``transport = "px4-api"``). There the autopilot holds no clock for a ground
station, so it flies the scenario's trajectory onboard (``--onboard-trajectory``, the same p_d(t))
and no ``gcs lissajous`` runs.
"""

from __future__ import annotations

import json
import queue
import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from autopilot.trajectory import Lissajous
from gcs_tools.progress import PROGRESS_LINE, Progress
from gcs_tools.metrics import compute_metrics
from sitl.runner import ESTIMATE_FIELDS
from sitl_plant.scenario import load_scenario
from sitl.supervisor import Child, Pair, free_cpu, python_module

DEMO_TIMEOUT_S = 600.0
GCS_ANYWHERE = "anywhere"
"""``gcs_cpu`` for ``gcs lissajous`` left unpinned (``--busy-wait``'s auto)."""
GCS_TELEMETRY_HZ = 10.0
"""``gcs lissajous --telemetry-rate``: the offboard-API link's 50 Hz streams asked down to
10 Hz, as a MAVSDK script sets the rates of what it reads. The ground station wakes for a
datagram 10 times a simulated second instead of 50 (each wake-up takes a CPU from the pair for
60-100 us in place, ``bench/step_phases.py``); it reads its clock every 100 ms and sends its
targets 280 ms ahead instead of 200, so the same targets reach the vehicle, queued, as before:
the flight is the golden one, bit for bit. Measured against 2fef8ae (``bench/compare.py``,
alternated flights, medians): ``--fast --busy-wait`` 51.0x -> 53.6x (12 runs, ahead in 10),
the default placement 19.3x -> 20.6x (6 runs)."""


def merge_samples(plant_npz: Path, autopilot_npz: Path, trajectory) -> dict[str, np.ndarray]:
    """Join the two processes' samples on their common stamps into ``SampleLog`` arrays."""
    plant = np.load(plant_npz)
    ap = np.load(autopilot_npz)
    common, ip, ia = np.intersect1d(plant["time_usec"], ap["time_usec"], return_indices=True)
    t = common / 1e6
    target = np.array([trajectory.setpoint(float(x)).position_m for x in t])
    merged = {"time_s": t, "position_m": plant["position_m"][ip], "target_m": target,
              "eta_e": ap["eta_e"][ia], "q_e": ap["q_e"][ia], "thrust_N": ap["thrust_N"][ia],
              "torque_Nm": ap["torque_Nm"][ia], "attitude": plant["attitude"][ip],
              "on_ground": plant["on_ground"][ip]}
    for key in ESTIMATE_FIELDS:  # the controller flew on its estimate: how good it was
        if key in ap:
            merged[key] = ap[key][ia]
    return merged


class _without_progress:
    """Echo a child's output except its progress lines (drawn as a bar instead)."""

    def __init__(self, echo) -> None:
        self.echo = echo

    def __bool__(self) -> bool:
        return bool(self.echo) or self.echo is None

    def write(self, line: str) -> None:
        if not re.match(PROGRESS_LINE, line):
            (self.echo or sys.stdout).write(line)

    def flush(self) -> None:
        (self.echo or sys.stdout).flush()


def _show_progress(gcs: Child, plant: Child, duration_s: float) -> None:
    """Follow the ground station's progress lines until the plant stops (bar on a terminal)."""
    bar = Progress("sitl demo", duration_s, "s")
    deadline = time.monotonic() + DEMO_TIMEOUT_S
    try:
        while plant.alive() and time.monotonic() < deadline:
            try:
                line = gcs.lines.get(timeout=0.2)
            except queue.Empty:
                continue
            m = re.match(PROGRESS_LINE, line)
            if m:
                bar.update_to(float(m.group(2)))
    finally:
        bar.close()


def run_demo(scenario_name: str = "seed", gcs_rate_hz: float = 50.0, echo=None,
             workdir: Path | None = None, log_path: Path | None = None,
             cpu: int | None = None,
             signing_passphrase_file: str | None = None,
             px4_api: bool = False,
             gcs_cpu: int | str | None = None,
             fast: bool = False, busy_wait: bool = False,
             duration_s: float | None = None,
             timing_dir: Path | None = None) -> tuple[dict, dict[str, np.ndarray]]:
    """Fly the demo; return (figures, merged samples). ``log_path``: the autopilot's telemetry
    log (None: none). The autopilot's parameters start from the scenario's (a fresh data
    directory), so a gain tuned in an earlier session never changes the demo. ``cpu``: run the
    three processes on this one CPU (``sitl demo --cpu``; None: unpinned).
    ``signing_passphrase_file``: MAVLink 2 signing between the autopilot and ``gcs lissajous``
    (both given the file; the flight is the same, bit for bit). ``px4_api``: the pair over
    PX4's simulator API (``sitl demo --px4-api``; the figures' ``transport`` is "px4-api").
    ``gcs_cpu``: ``gcs lissajous`` on this CPU instead of ``cpu`` (the pair stays on ``cpu``);
    "auto" (``sitl demo``'s default): on another CPU when one is free
    (``sitl.supervisor.free_cpu``, sampled before the pair starts), else with the pair; None:
    with the pair. The ground station is off the lockstep's path, so where it runs changes no
    bit of the flight, only the pair's speed. ``fast``: the
    plant's physics and the autopilot's cascade compiled (``sitl demo --fast``; the same flight
    bit for bit). ``busy_wait``: the plant and the autopilot wait for each other without
    sleeping (``sitl demo --busy-wait``; the same flight bit for bit): ``cpu`` is then (the
    plant's CPU, the autopilot's; ``sitl.supervisor.busy_cpus``) or None, and "auto" leaves
    ``gcs lissajous`` to the scheduler (None: on the plant's CPU). ``duration_s``: fly only
    this long (default: the scenario's duration): the same flight, cut short. ``timing_dir``:
    both processes stamp every step (``--timing``: ``plant.npz`` and ``autopilot.npz`` there;
    ``autopilot.timing``, ``bench/step_phases.py``); the flight is the same."""
    scenario = load_scenario(scenario_name)
    duration = scenario.duration_s if duration_s is None else duration_s
    pair_cpu = cpu[0] if isinstance(cpu, tuple) else cpu  # the ground station's "same"
    if gcs_cpu == "auto":
        # beside a busy-waiting pair every CPU is taken: the scheduler places the ground
        # station's short bursts best (measured: bench/README.md, "Busy-waiting")
        gcs_cpu = GCS_ANYWHERE if busy_wait else free_cpu(pair_cpu)
    tmp = tempfile.TemporaryDirectory(prefix="sitl-demo-") if workdir is None else None
    work = Path(tmp.name) if tmp is not None else Path(workdir)
    plant_npz, ap_npz, summary = work / "plant.npz", work / "autopilot.npz", work / "plant.json"
    wall_start = time.monotonic()
    log_args = ["--no-log"] if log_path is None else ["--log", str(log_path)]
    # over PX4's simulator API the autopilot does not hold the clock for a ground station (PX4's
    # simulator_mavlink answers every HIL_SENSOR at once): it flies the scenario's trajectory
    # onboard, the same p_d(t), inside the lockstep
    source = ["--onboard-trajectory"] if px4_api else ["--hold-for-target"]
    plant_timing, ap_timing = (([], []) if timing_dir is None else
                               (["--timing", str(Path(timing_dir) / "plant.npz")],
                                ["--timing", str(Path(timing_dir) / "autopilot.npz")]))
    pair = Pair(scenario_name, plant_port=0, gcs_port=0, gcs_remote="none", duration_s=duration,
                plant_extra=["--samples", str(plant_npz), "--summary", str(summary),
                             *plant_timing],
                autopilot_extra=[*source, "--samples", str(ap_npz), *log_args, *ap_timing],
                echo=echo, api_port=0, api_remote="none", data_dir=str(work / "data"), cpu=cpu,
                signing_passphrase_file=signing_passphrase_file, px4_api=px4_api, fast=fast,
                busy_wait=busy_wait)
    signing = ([] if signing_passphrase_file is None
               else ["--signing-passphrase-file", str(signing_passphrase_file)])
    gcs = None
    try:
        if not px4_api:
            # on the offboard-API link, as PX4's offboard scripts (MAVSDK) fly: its streams
            # are the few a script reads, and the ground-station link's (the SMC internals
            # among them) are then encoded only for the telemetry log, when there is one
            host, port = pair.api_address
            gcs = Child("gcs", python_module(
                "gcs_tools", "lissajous", "--master", f"udpout:{host}:{port}", "--t0", "0",
                "--duration", repr(duration), "--rate", repr(gcs_rate_hz),
                "--telemetry-rate", repr(GCS_TELEMETRY_HZ), "--progress",
                *signing), _without_progress(echo),
                pair_cpu if gcs_cpu is None else None if gcs_cpu is GCS_ANYWHERE else gcs_cpu)
            _show_progress(gcs, pair.plant, duration)
        status = pair.plant.wait(timeout_s=DEMO_TIMEOUT_S)
        if status != 0:
            raise RuntimeError(f"sitl-plant exited with status {status}")
        if gcs is not None:
            gcs_status = gcs.wait(timeout_s=30.0)
            if gcs_status != 0:
                raise RuntimeError(f"gcs lissajous exited with status {gcs_status}")
    finally:
        if gcs is not None:
            gcs.stop()
        pair.stop()
    counters = json.loads(summary.read_text())
    trajectory = Lissajous()  # what `gcs lissajous` flies with its defaults: the seed's p_d(t)
    samples = merge_samples(plant_npz, ap_npz, trajectory)
    metrics = compute_metrics(samples, wall_time_s=time.monotonic() - wall_start,
                              transport="px4-api" if px4_api else "udp",
                              scenario=scenario.name)
    metrics["lost_datagrams"] = counters["lost_datagrams"]
    metrics["speed_factor"] = counters["speed_factor"]  # from the first target on
    metrics["held_start_s"] = counters["held_start_s"]  # t = 0 held until then (gcs start-up)
    if tmp is not None:
        tmp.cleanup()
    return metrics, samples
