"""The rotorpy interop flight (tests/test_rotorpy.py), also runnable by hand:

    .venv/bin/python -m tests.rotorpy_flight [--method RK45] [--scenario rotorpy_px4] [--keep DIR]

rotorpy 3.0.0's PX4Multirotor (``sitl.rotorpy_sim``: unmodified, its own integrator, IMU and
drag; lockstep, dt = 4 ms) on an ephemeral TCP port; ``autopilot --simulator
tcp:127.0.0.1:PORT --scenario rotorpy_px4``; then, as a user types them, the ``gcs`` tools: arm
(waiting for the estimator to be ready), take off to 2.5 m, hover 10 s, the seed's Lissajous
(``gcs lissajous --takeover``: the seed's amplitudes (0.5, 2.5) m and rate pi/5 rad/s, held at
2.5 m instead of the seed's 0.5 m/s descent, heading east as rotorpy's vehicle starts), land,
disarm. The figures are measured on rotorpy's own float64 state (its log), not on telemetry.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
PY = sys.executable
ALTITUDE_M = 2.5
HOVER_S = 10.0
LISSAJOUS_S = 20.0
RAMP_S = 2.0
SETTLE_S = 5.0          # the Lissajous RMS is taken after this (the ramp and the join)
YAW_DEG = 90.0          # rotorpy's identity attitude heads east
STEP_TIMEOUT_S = 240.0  # a bound on every wait of the flight (wall seconds)


class Proc:
    """A child process whose stdout lines are collected by a thread (waits poll them)."""

    def __init__(self, args: list[str], name: str, log_dir: Path) -> None:
        self.name = name
        self.lines: list[str] = []
        self.log = (log_dir / f"{name}.log").open("w")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.p = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.PIPE,
                                  stderr=subprocess.STDOUT, text=True, env=env)
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        for line in self.p.stdout:
            self.lines.append(line.rstrip("\n"))
            self.log.write(line)
            self.log.flush()

    def wait_line(self, pattern: str, timeout_s: float) -> re.Match:
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        seen = 0
        while time.monotonic() < deadline:
            while seen < len(self.lines):
                m = rx.search(self.lines[seen])
                seen += 1
                if m:
                    return m
            if self.p.poll() is not None and seen >= len(self.lines):
                break
            time.sleep(0.05)
        raise RuntimeError(f"{self.name}: no line matching {pattern!r} within {timeout_s:g} s; "
                           f"last lines: {self.lines[-8:]}")

    def stop(self, timeout_s: float = 10.0) -> None:
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGTERM)
            try:
                self.p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(5.0)
        self.thread.join(5.0)
        self.log.close()


def gcs(master: str, *args: str, timeout_s: float = STEP_TIMEOUT_S) -> str:
    """Run one ``gcs`` command; its output; RuntimeError on a non-zero exit."""
    cmd = [PY, "-m", "gcs_tools", *args, "--master", master]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout_s)
    if r.returncode != 0:
        raise RuntimeError(f"gcs {' '.join(args)} exited {r.returncode}:\n{r.stdout}\n{r.stderr}")
    return r.stdout


@dataclass
class Figures:
    hover_max_error_m: float
    hover_rms_error_m: float
    lissajous_rms_m: float
    lissajous_max_m: float
    motor_off_steps: int
    landed: bool
    """Landing detected, then disarmed (no failsafe, no flight termination)."""
    sim_time_s: float
    wall_time_s: float
    integrator: str


def target_path():
    from autopilot.trajectory import Lissajous, SmoothStart
    return SmoothStart(Lissajous(z_rate_m_s=0.0, origin_m=(0.0, 0.0, -ALTITUDE_M),
                                 yaw_rad=math.radians(YAW_DEG)), RAMP_S)


def fly(log_dir: Path, method: str = "RK45", scenario: str = "rotorpy_px4") -> Figures:
    wall0 = time.monotonic()
    sim = Proc([PY, "-m", "sitl.rotorpy_sim", "--port", "0", "--method", method,
                "--log", str(log_dir / "rotorpy.npz")], "rotorpy", log_dir)
    ap = None
    try:
        port = int(sim.wait_line(r"ROTORPY_LISTENING \S+ (\d+)", 60.0).group(1))
        ap = Proc([PY, "-m", "autopilot", "--simulator", f"tcp:127.0.0.1:{port}",
                   "--simulator-timeout", "30", "--scenario", scenario, "--gcs-port", "0",
                   "--api-port", "0", "--gcs-remote", "none", "--api-remote", "none",
                   "--data-dir", str(log_dir / "data"), "--no-log"], "autopilot", log_dir)
        gport = ap.wait_line(r"ground-station link udp 127\.0\.0\.1:(\d+)", 30.0).group(1)
        master = f"udpout:127.0.0.1:{gport}"
        ap.wait_line(r"EKF aligned", STEP_TIMEOUT_S)
        gcs(master, "arm", "--wait-ready", "120")
        out = gcs(master, "takeoff", "--alt", str(ALTITUDE_M), "--wait", "--timeout",
                  str(STEP_TIMEOUT_S))
        t_up = float(re.search(r"takeoff: at \S+ m, t = ([\d.]+) s", out).group(1))
        # hover: settle 2 s after reaching the tolerance, then HOVER_S measured
        t_hover0 = t_up + 2.0
        out = gcs(master, "lissajous", "--takeover", "--z-rate", "0", "--origin",
                  f"0,0,{-ALTITUDE_M}", "--yaw", str(YAW_DEG), "--duration", str(LISSAJOUS_S),
                  "--ramp", str(RAMP_S), "--t0", str(t_hover0 + HOVER_S + 0.5),
                  "--timeout", str(STEP_TIMEOUT_S))
        t0 = float(re.search(r"Lissajous on system \d+ from t = ([\d.]+) s", out).group(1))
        gcs(master, "land", "--wait", "--timeout", str(STEP_TIMEOUT_S))
        if "disarmed" not in gcs(master, "watch", "--count", "1"):
            gcs(master, "disarm")
    finally:
        if ap is not None:
            ap.stop()
        sim.stop()
    wall = time.monotonic() - wall0
    text = "\n".join(ap.lines)
    landed = ("Landing detected" in text and "Disarmed by" in text
              and "terminate" not in text and "Failsafe" not in text)
    log = np.load(log_dir / "rotorpy.npz")
    t, p = log["time_s"], log["position_ned_m"]
    home = np.array([0.0, 0.0, -ALTITUDE_M])
    hov = (t >= t_hover0) & (t <= t_hover0 + HOVER_S)
    e_h = np.linalg.norm(p[hov] - home, axis=1)
    path = target_path()
    lis = (t >= t0 + SETTLE_S) & (t <= t0 + LISSAJOUS_S)
    ref = np.array([path.setpoint(float(tt - t0)).position_m for tt in t[lis]])
    e_l = np.linalg.norm(p[lis] - ref, axis=1)
    return Figures(float(e_h.max()), float(np.sqrt(np.mean(e_h ** 2))),
                   float(np.sqrt(np.mean(e_l ** 2))), float(e_l.max()),
                   int(log["motor_off_steps"]), landed, float(t[-1]), wall, method)


def main(argv: list[str] | None = None) -> int:
    a = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    a.add_argument("--method", default="RK45")
    a.add_argument("--scenario", default="rotorpy_px4")
    a.add_argument("--keep", default=None, help="keep the logs in this directory")
    args = a.parse_args(argv)
    if args.keep:
        d = Path(args.keep)
        d.mkdir(parents=True, exist_ok=True)
        figures = fly(d, args.method, args.scenario)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            figures = fly(Path(tmp), args.method, args.scenario)
    for k, v in asdict(figures).items():
        print(f"{k} = {v * 100:.2f} cm" if k.endswith("_m") else f"{k} = {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
