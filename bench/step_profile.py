"""Where each process of ``sitl demo`` spends its CPU per lockstep step, function by function,
measured in place (the three processes interleaved on one CPU, as they fly), not in a hot loop.

    python bench/step_profile.py [--scenario seed] [--fast] [--busy-wait] [--cpu auto|none|N]
                                 [--log] [--duration S] [--json PATH]

Every function in ``PROBES`` is wrapped, in the plant's, the autopilot's and ``gcs lissajous``'s
processes, by a ``sitecustomize`` put first on their PYTHONPATH: each call adds the thread CPU
time it took (``time.thread_time_ns``: time the process was descheduled, and so the other
processes' work, is not counted) to its function's total. Times are inclusive (a wrapped callee
is in its caller's figure too) and include the wrapper's own two clock reads, printed first as
``probe cost`` (about 1 µs a call on the machine this was written on): the figures are for
finding where the time goes, not for the speed factor, which the probes slow down.

Why in place: on a machine whose CPU is shared by the three processes every step, each process
finds its code and data evicted by the other two. A function costs several times more in place
than in a hot loop (``bench/cascade_kernels.py``, ``bench/plant_kernel.py`` give the hot-loop
figures): README, "Performance".

``--json PATH`` writes the figures too: ``speed_factor``, ``probe_cost_us``, ``steps`` and, per
process, each probed function's ``[ns, calls]`` over the flight (``bench/profile_compare.py``
reads them). ``--duration S`` flies only the first S seconds of the scenario.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import sitl.demo as demo  # noqa: E402
import sitl.supervisor as supervisor  # noqa: E402

PROBES = {
    "autopilot": [
        "autopilot.process:AutopilotProcess.drain_sim",
        "autopilot.process:AutopilotProcess.on_state",
        "autopilot.process:AutopilotProcess.step",
        "autopilot.process:AutopilotProcess.control",
        "autopilot.process:AutopilotProcess.after_step",
        "autopilot.process:AutopilotProcess.drain_link",
        "autopilot.process:AutopilotProcess.estimate",
        "autopilot.process:AutopilotProcess.record_sample",
        "autopilot.estimation.estimator:Estimator.check_timeouts",
        "autopilot.estimation.estimator:Estimator.on_frame",
        "autopilot.estimation.estimator:Estimator.on_imu",
        "autopilot.estimation.estimator:Estimator.on_gps",
        "autopilot.estimation.estimator:Estimator.on_mag",
        "autopilot.estimation.estimator:Estimator.on_baro",
        "autopilot.estimation.estimator:Estimator.vehicle_state",
        "autopilot.codec:Codec.decode_sensor_frame",
        "autopilot.codec:Codec.decode_state_datagram",
        "autopilot.codec_kernels:StateDecodeKernel.decode",
        "autopilot.codec:Codec.encode_actuators",
        "autopilot.commander:Commander.update",
        "autopilot.control.cascade_kernels:FastCascade.step_lean",
        "autopilot.control.cascade:Cascade.step",
        "autopilot.gcs_server:GroundStationServer.on_step",
        "autopilot.gcs_server:GroundStationServer.handle",
        "autopilot.gcs_server:GroundStationServer._estimator_status",
        "autopilot.gcs_server:GroundStationServer._odometry",
        "autopilot.gcs_server:GroundStationServer._hil_state_quaternion",
        "autopilot.gcs_server:GroundStationServer._smc_vectors",
        "autopilot.estimation.estimator:Estimator.status",
        "autopilot.tlog:TlogWriter.write_frames",
        "autopilot.udp:UdpEndpoint.send",
        "autopilot.udp:UdpEndpoint.recv",
        "autopilot.udp:Readiness.wait",
    ],
    "sitl-plant": [
        "sitl_plant.process:PlantProcess.record",
        "sitl_plant.process:PlantProcess.state_datagram",
        "sitl_plant.process:PlantProcess.send_state",
        "sitl_plant.process:PlantProcess.await_actuators",
        "sitl_plant.dynamics_kernels:FastPlant.advance",
        "sitl_plant.dynamics:Plant.advance",
        "sitl_plant.dynamics:Plant.step",
        "sitl_plant.sensors:SensorSuite.sample",
        "autopilot.codec:Codec.encode_sensor_frame",
        "autopilot.codec_kernels:StateDatagramKernel.encode",
        "autopilot.udp:UdpEndpoint.send",
        "autopilot.udp:UdpEndpoint.recv",
    ],
    "gcs": [
        "gcs_tools.client:Vehicle.pump",
        "gcs_tools.client:Vehicle._track",
        "gcs_tools.client:Vehicle.send",
        "gcs_tools.commands:TargetStream.__call__",
        "autopilot.udp:UdpEndpoint.send",
        "autopilot.udp:UdpEndpoint.recv",
    ],
}

SITECUSTOMIZE = '''
import atexit, importlib, inspect, json, os, sys, time
_OUT = os.environ.get("STEP_PROFILE_OUT")
_PROBES = json.loads(os.environ.get("STEP_PROFILE_PROBES", "{}"))
try:  # sys.argv is not set yet when site runs: the kernel's copy of the command line
    with open("/proc/self/cmdline", "rb") as _fh:
        _argv = _fh.read().replace(b"\\0", b" ").decode(errors="replace")
except OSError:
    _argv = ""
_role = ("autopilot" if "autopilot" in _argv else "sitl-plant" if "sitl_plant" in _argv
         else "gcs" if "gcs_tools" in _argv else None)
if _OUT and _role in _PROBES:
    _clock = time.thread_time_ns
    _stats = {}

    def _wrap(owner, name, label):
        raw = inspect.getattr_static(owner, name)
        static = isinstance(raw, staticmethod)
        f = raw.__func__ if static else raw
        rec = _stats.setdefault(label, [0, 0])

        def probe(*args, **kwargs):
            t = _clock()
            try:
                return f(*args, **kwargs)
            finally:
                rec[0] += _clock() - t
                rec[1] += 1
        setattr(owner, name, staticmethod(probe) if static else probe)

    for spec in _PROBES[_role]:
        module, _, qual = spec.partition(":")
        cls, _, name = qual.partition(".")
        try:
            _wrap(getattr(importlib.import_module(module), cls), name, qual)
        except (ImportError, AttributeError, RuntimeError):
            pass  # not in this build (no numba: no kernels)

    def _dump():
        with open(os.path.join(_OUT, _role + ".json"), "w") as fh:
            json.dump(_stats, fh)
    atexit.register(_dump)
'''


def probe_cost_ns() -> float:
    """ns of one probe's bookkeeping (two thread CPU clock reads and the call), measured here."""
    clock = time.thread_time_ns
    n = 20000
    t = time.perf_counter_ns()
    for _ in range(n):
        a = clock()
        _ = clock() - a
    return (time.perf_counter_ns() - t) / n


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="seed")
    ap.add_argument("--fast", action="store_true", help="sitl demo --fast")
    ap.add_argument("--busy-wait", action="store_true",
                    help="sitl demo --busy-wait (each process on its own CPU, polling: the "
                         "waits' figures are then the CPU spent polling)")
    ap.add_argument("--cpu", default="auto", help="sitl demo --cpu")
    ap.add_argument("--log", action="store_true",
                    help="the autopilot writes the telemetry log, as the sitl demo command has "
                         "it (the bench's flights and the default here: --no-log)")
    ap.add_argument("--duration", type=float, default=None, metavar="S",
                    help="fly only the first S seconds (default: the scenario's duration)")
    ap.add_argument("--json", default=None, metavar="PATH", help="write the figures here too")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="step-profile-") as tmp:
        site = Path(tmp) / "site"
        site.mkdir()
        (site / "sitecustomize.py").write_text(SITECUSTOMIZE)
        env_before = {k: os.environ.get(k) for k in ("PYTHONPATH", "STEP_PROFILE_OUT",
                                                       "STEP_PROFILE_PROBES")}
        os.environ["PYTHONPATH"] = os.pathsep.join(
            [str(site)] + ([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else []))
        os.environ["STEP_PROFILE_OUT"] = tmp
        os.environ["STEP_PROFILE_PROBES"] = json.dumps(PROBES)
        try:
            cpu = (supervisor.busy_cpus(args.cpu) if args.busy_wait
                   else supervisor.pick_cpu(args.cpu))
            metrics, _ = demo.run_demo(args.scenario, echo=False, cpu=cpu, fast=args.fast,
                                       busy_wait=args.busy_wait, duration_s=args.duration,
                                       log_path=Path(tmp) / "flight.tlog" if args.log else None)
        finally:
            for k, v in env_before.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        print(f"sitl demo --scenario {args.scenario}{' --fast' if args.fast else ''}"
              f"{' --busy-wait' if args.busy_wait else ''}{' (logged)' if args.log else ''}: "
              f"{metrics['speed_factor']:.2f}x with the probes; probe cost "
              f"{probe_cost_ns() / 1e3:.2f} µs a call (in a hot loop)")
        found = {role: json.loads((Path(tmp) / f"{role}.json").read_text())
                 for role in PROBES if (Path(tmp) / f"{role}.json").exists()}
    # the plant builds one state datagram per step
    steps = found.get("sitl-plant", {}).get("PlantProcess.state_datagram", [0, 0])[1]
    if not steps:
        print("no figures: the plant did not exit cleanly")
        return 1
    if args.json:
        Path(args.json).write_text(json.dumps({
            "speed_factor": metrics["speed_factor"], "probe_cost_us": probe_cost_ns() / 1e3,
            "steps": steps, "roles": found}))
    for role in PROBES:
        if role not in found:
            print(f"\n{role}: no figures (the process did not exit cleanly)")
            continue
        print(f"\n{role}: CPU µs per step (inclusive), calls per step, µs per call "
              f"({steps} steps)")
        for label, (ns, calls) in sorted(found[role].items(), key=lambda kv: -kv[1][0]):
            if calls:
                print(f"  {label:42s} {ns / 1e3 / steps:8.1f} {calls / steps:6.2f} "
                      f"{ns / 1e3 / calls:9.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
