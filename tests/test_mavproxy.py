"""Unmodified MAVProxy (the `mavproxy` package, a test extra) flies the autopilot: it sees the
vehicle, shows its mode by PX4's names and its armed state, arms it and changes its mode.

MAVProxy listens (``--master=udp:127.0.0.1:PORT``, as with PX4 SITL's 14550); the autopilot is
told to send there (``--gcs-remote``). Its own ``mode NAME`` command cannot send PX4 modes (it
passes PX4's mode tuple where a number goes: a MAVProxy bug, whatever the vehicle), so modes
are changed as PX4 users do in MAVProxy: ``long DO_SET_MODE 1 MAIN SUB``.
"""

import os
import shutil
import socket
import subprocess
import sys
import threading
import time

from sitl.supervisor import Pair, die_with_parent
from tests.helpers import missing_dependency

WAIT_S = 30.0


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class Console:
    """MAVProxy as a child process: write commands, wait for text in its output."""

    def __init__(self, argv, cwd):
        self.proc = subprocess.Popen(argv, cwd=cwd, stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     preexec_fn=die_with_parent)  # no orphan if pytest dies
        self.text = ""
        self.lock = threading.Lock()
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self):
        while True:
            chunk = os.read(self.proc.stdout.fileno(), 4096)
            if not chunk:
                return
            with self.lock:
                self.text += chunk.decode("utf-8", "replace")

    def send(self, line):
        self.proc.stdin.write((line + "\n").encode())
        self.proc.stdin.flush()

    def wait_for(self, needle, after=0, timeout_s=WAIT_S):
        """Position after the first ``needle`` found past offset ``after``."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                i = self.text.find(needle, after)
            if i >= 0:
                return i + len(needle)
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)  # polling the reader's buffer, bounded by the deadline
        raise AssertionError(f"MAVProxy never printed {needle!r}; it printed:\n{self.text[-3000:]}")

    def close(self):
        if self.proc.poll() is None:
            try:
                self.send("exit")
                self.proc.wait(timeout=10)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait()
        self.reader.join(timeout=5)


def mavproxy_command():
    exe = shutil.which("mavproxy.py", path=os.path.dirname(sys.executable)) or \
        shutil.which("mavproxy.py")
    if exe is None:
        missing_dependency("MAVProxy is not installed (pip install -e '.[test]')")
    return [sys.executable, exe]


def test_mavproxy_sees_px4_modes_arms_and_changes_mode(tmp_path):
    argv = mavproxy_command()
    port = free_udp_port()
    pair = Pair("ground_truth", speed=2.0, plant_port=0, gcs_port=0, gcs_remote=f"127.0.0.1:{port}",
                data_dir=str(tmp_path / "data"), autopilot_extra=["--no-log"], echo=False)
    console = None
    try:
        console = Console(argv + [f"--master=udp:127.0.0.1:{port}", "--nowait",
                                  f"--state-basedir={tmp_path}"], cwd=tmp_path)
        at = console.wait_for("online system 1")
        at = console.wait_for("Mode POSCTL", at)          # PX4's name, from custom_mode
        console.send("arm throttle")
        at = console.wait_for("ARMED", at)
        console.send("long DO_SET_MODE 1 4 2")           # AUTO.TAKEOFF
        at = console.wait_for("DO_SET_MODE: ACCEPTED", at)
        at = console.wait_for("AP: Mode AUTO.TAKEOFF", at)  # the vehicle's STATUSTEXT
        at = console.wait_for("Mode LOITER", at)         # takeoff done: AUTO.LOITER
        console.send("long DO_SET_MODE 1 4 6")           # AUTO.LAND
        at = console.wait_for("Mode LAND", at)
        console.wait_for("DISARMED", at, timeout_s=60.0)  # landed, then auto-disarmed
    finally:
        if console is not None:
            console.close()
        pair.stop()
