"""Start, watch and stop the processes of a SITL pair (and its ground-station client).

Every child is started with PR_SET_PDEATHSIG, so it gets SIGTERM if the supervisor itself dies,
even by SIGKILL: no orphan outlives ``sitl``. Each child's output is copied line by line to ours
(prefixed lines already name the process), and the line that announces an endpoint is waited
for with a timeout.
"""

from __future__ import annotations

import ctypes
import os
import queue
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time

PR_SET_PDEATHSIG = 1
STOP_GRACE_S = 5.0
STARTUP_TIMEOUT_S = 30.0
COMPILE_TIMEOUT_S = 600.0
"""How long a child that announces a compile of the fast path's kernels
(``autopilot.jit.COMPILING_LINE``: a machine's first ``--fast`` run) may take from then to come
up, instead of ``STARTUP_TIMEOUT_S``, which on a slow 2-vCPU host the autopilot's compile
beside the plant's on the same CPU came close to (README, "The compiled fast path")."""
COMPILING_LINE = "--fast: compiling the kernels"
"""``autopilot.jit.COMPILING_LINE`` (tests/test_supervisor.py holds them equal), not imported
from there: importing ``autopilot.jit`` imports numba, a second's work this process needs not."""


def die_with_parent() -> None:
    """SIGTERM to this process when its parent dies (PR_SET_PDEATHSIG); for ``preexec_fn``:
    runs in the child between fork and exec."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


def pick_cpu(cpu: str | int | None, instance: int = 0) -> int | None:
    """``--cpu``: "auto" -> the CPU instance % (CPUs this process may use), "none"/None -> no
    pinning, a number -> that CPU (ValueError when it is not available)."""
    if cpu is None or cpu == "none":
        return None
    allowed = sorted(os.sched_getaffinity(0))
    if cpu == "auto":
        return allowed[instance % len(allowed)]
    value = int(cpu)
    if value not in allowed:
        raise ValueError(f"--cpu {value}: not one of the CPUs available here {allowed}")
    return value


def busy_cpus(cpu: str | int | None, instance: int = 0) -> tuple[int | None, int | None]:
    """``--cpu`` with ``--busy-wait``: (the plant's CPU, the autopilot's CPU), two different
    ones, since a busy-waiting process keeps its CPU and must not share it with its peer.
    "auto" -> two CPUs this process may use (the instance's pair of them, wrapping round),
    "none"/None -> (None, None), the scheduler's placement, "A,B" -> those two. ValueError for
    one CPU, a CPU not available, or a machine that gives this process fewer than two."""
    if cpu is None or cpu == "none":
        return (None, None)
    allowed = sorted(os.sched_getaffinity(0))
    if cpu == "auto":
        if len(allowed) < 2:
            raise ValueError(f"--busy-wait needs two CPUs, one for the plant and one for the "
                             f"autopilot; this process may use {allowed}")
        first = (2 * instance) % len(allowed)
        return (allowed[first], allowed[(first + 1) % len(allowed)])
    text = str(cpu)
    parts = text.split(",")
    if len(parts) != 2:
        raise ValueError(f"--cpu {text} with --busy-wait: give two CPUs, PLANT,AUTOPILOT (or "
                         "auto, none): a busy-waiting process must not share its CPU with its "
                         "peer")
    try:
        pair = (int(parts[0]), int(parts[1]))
    except ValueError:
        raise ValueError(f"--cpu {text}: expected PLANT,AUTOPILOT CPU numbers") from None
    if pair[0] == pair[1]:
        raise ValueError(f"--cpu {text} with --busy-wait: two different CPUs")
    for value in pair:
        if value not in allowed:
            raise ValueError(f"--cpu {value}: not one of the CPUs available here {allowed}")
    return pair


IDLE_SAMPLE_S = 0.2
"""How long ``free_cpu`` watches the CPUs' idle time."""
FREE_IDLE_FRACTION = 0.8
"""A CPU idle this much of ``IDLE_SAMPLE_S`` counts as free."""


def _idle_ticks() -> dict[int, int]:
    """CPU -> idle + iowait jiffies so far (/proc/stat); {} where it cannot be read."""
    out = {}
    try:
        with open("/proc/stat") as f:
            for line in f:
                name, *fields = line.split()
                if name.startswith("cpu") and name != "cpu":
                    out[int(name[3:])] = int(fields[3]) + int(fields[4])
    except (OSError, ValueError, IndexError):
        return {}
    return out


def free_cpu(busy: int | None) -> int | None:
    """A CPU other than ``busy`` that this process may use and that was idle at least
    ``FREE_IDLE_FRACTION`` of the last ``IDLE_SAMPLE_S`` (the idlest), or None: where the ground
    station's work can run beside a lockstep pair without taking the pair's CPU (``sitl demo
    --gcs-cpu auto``). On a loaded machine (the test suite's workers) there is none, and the
    ground station stays with the pair."""
    others = [c for c in sorted(os.sched_getaffinity(0)) if c != busy]
    if busy is None or not others:
        return None
    before = _idle_ticks()
    time.sleep(IDLE_SAMPLE_S)
    after = _idle_ticks()
    hz = os.sysconf("SC_CLK_TCK")
    best, best_idle = None, FREE_IDLE_FRACTION
    for c in others:
        if c in before and c in after:
            idle = (after[c] - before[c]) / hz / IDLE_SAMPLE_S
            if idle >= best_idle:
                best, best_idle = c, idle
    return best


class Child:
    """A child process whose output lines are echoed and searchable.

    cpu : pin the process to this CPU (None: wherever the scheduler puts it). A lockstep pair
    on one CPU hands each step over without waking an idle CPU, which on this class of machine
    costs tens of microseconds per exchange (bench/README.md).
    env, cwd : the child's environment and working directory (None: ours, as ``Popen``).
    """

    def __init__(self, name: str, argv: list[str], echo=None, cpu: int | None = None,
                 env: dict[str, str] | None = None, cwd: str | os.PathLike | None = None
                 ) -> None:
        self.name = name
        self.argv = argv

        def prepare() -> None:  # in the child, between fork and exec
            die_with_parent()
            # Ctrl-C (SIGINT) as a program started from a terminal gets it, even when we run
            # in the background with it ignored (which a child would inherit).
            signal.signal(signal.SIGINT, signal.SIG_DFL)
            if cpu is not None:
                os.sched_setaffinity(0, {cpu})
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, text=True, bufsize=1,
                                     preexec_fn=prepare, env=env, cwd=cwd)
        self.lines: queue.Queue[str] = queue.Queue()
        self.output: list[str] = []
        self._echo = echo if echo is not None else sys.stdout
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.output.append(line)
            self.lines.put(line)
            if self._echo:
                self._echo.write(line)
                self._echo.flush()

    def wait_for_line(self, pattern: str, timeout_s: float = STARTUP_TIMEOUT_S) -> re.Match:
        """The match of the first line of output matching ``pattern`` within ``timeout_s``
        (TimeoutError after; RuntimeError when the child exits first). A child that announces
        a compile of its kernels (``COMPILING_LINE``) gets ``COMPILE_TIMEOUT_S`` from that line
        on, if that is longer."""
        regex = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError(f"{self.name}: no line matching {pattern!r} "
                                   f"within {timeout_s:g} s")
            try:
                line = self.lines.get(timeout=min(remaining, 0.2))
            except queue.Empty:
                if self.proc.poll() is not None and self.lines.empty():
                    raise RuntimeError(f"{self.name} exited with status "
                                       f"{self.proc.returncode} before announcing itself")
                continue
            match = regex.search(line)
            if match:
                return match
            if COMPILING_LINE in line:
                timeout_s = max(timeout_s, COMPILE_TIMEOUT_S)
                deadline = max(deadline, time.monotonic() + COMPILE_TIMEOUT_S)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, grace_s: float = STOP_GRACE_S) -> int:
        """SIGTERM, then SIGKILL after ``grace_s``; returns the exit status."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._reader.join(timeout=2.0)
        return self.proc.returncode

    def wait(self, timeout_s: float | None = None) -> int:
        code = self.proc.wait(timeout=timeout_s)
        self._reader.join(timeout=2.0)
        return code


ENDPOINT = r"udp (\d+\.\d+\.\d+\.\d+):(\d+)"
PX4_API_ENDPOINT = r"\(PX4's simulator API\) on tcp (\d+\.\d+\.\d+\.\d+):(\d+)"
"""The end of the line ``sitl-plant --px4-api`` announces its TCP port with
(``sitl_plant.px4_api.TCP_ENDPOINT_LINE``)."""


def python_module(module: str, *args: str) -> list[str]:
    return [sys.executable, "-u", "-m", module, *args]


class Pair:
    """A plant and an autopilot, wired together. ``gcs_address`` and ``api_address`` are the
    autopilot's ground-station and offboard-API ports (host, port); ``sim_address`` the plant's.
    ``data_dir``: the autopilot's parameters and logs (None: its per-instance default; with
    ``gcs_port=0`` a fresh temporary directory, and the offboard-API link on a free port too).
    ``cpu``: pin both processes to this CPU (see ``Child``), or (the plant's, the autopilot's).
    ``busy_wait``: both wait for each other without sleeping (``--busy-wait``; give each its
    own CPU: ``busy_cpus``). ``signing_passphrase_file``: the
    autopilot's ``--signing-passphrase-file`` (MAVLink 2 signing on its ground-station links).
    ``px4_api``: the pair talks PX4's simulator API (TCP; ``sitl-plant --px4-api`` and
    ``autopilot --simulator tcp:HOST:PORT``) instead of this project's UDP link."""

    def __init__(self, scenario: str, instance: int = 0, speed: float = 0.0,
                 plant_port: int | None = None, gcs_port: int | None = None,
                 gcs_remote: str | None = None, duration_s: float | None = None,
                 plant_extra: list[str] | None = None, autopilot_extra: list[str] | None = None,
                 echo=None, api_port: int | None = None, api_remote: str | None = None,
                 data_dir: str | None = None, cpu: int | None = None,
                 signing_passphrase_file: str | None = None, px4_api: bool = False,
                 fast: bool = False, busy_wait: bool = False) -> None:
        if px4_api and busy_wait:
            raise ValueError("--busy-wait works on this project's own UDP link, not --px4-api")
        if px4_api:  # the plant would refuse it: say why here, before any process starts
            from sitl_plant.px4_api import check_scenario
            from sitl_plant.scenario import load_scenario
            check_scenario(load_scenario(scenario))
        self.cpu = cpu
        plant_cpu, autopilot_cpu = cpu if isinstance(cpu, tuple) else (cpu, cpu)
        self.px4_api = px4_api
        self._scratch = None
        if gcs_port == 0:  # free ports (tests, demos): nothing fixed, nothing shared
            api_port = 0 if api_port is None else api_port
            api_remote = "none" if api_remote is None else api_remote
            if data_dir is None:
                self._scratch = tempfile.TemporaryDirectory(prefix="sitl-pair-")
                data_dir = self._scratch.name
        plant_args = ["--scenario", scenario, "--instance", str(instance), "--speed", str(speed)]
        if plant_port is not None:
            plant_args += ["--port", str(plant_port)]
        if duration_s is not None:
            plant_args += ["--duration", repr(duration_s)]
        if px4_api:
            plant_args += ["--px4-api"]
        if fast:  # the compiled physics and cascade: the same flight, bit for bit
            plant_args += ["--fast"]
        if busy_wait:  # polling, not sleeping: the same flight, bit for bit
            plant_args += ["--busy-wait"]
        self.plant = Child("sitl-plant", python_module("sitl_plant", *plant_args,
                                                       *(plant_extra or [])), echo, plant_cpu)
        self.autopilot: Child | None = None
        try:
            m = self.plant.wait_for_line(r"waiting for the flight controller "
                                         + (PX4_API_ENDPOINT if px4_api else "on " + ENDPOINT))
            self.sim_address = (m.group(1), int(m.group(2)))
            host, port = self.sim_address
            ap_args = ["--scenario", scenario, "--instance", str(instance),
                       *(["--simulator", f"tcp:{host}:{port}"] if px4_api
                         else ["--sim", f"{host}:{port}"])]
            if gcs_port is not None:
                ap_args += ["--gcs-port", str(gcs_port)]
            if gcs_remote is not None:
                ap_args += ["--gcs-remote", gcs_remote]
            if api_port is not None:
                ap_args += ["--api-port", str(api_port)]
            if api_remote is not None:
                ap_args += ["--api-remote", api_remote]
            if data_dir is not None:
                ap_args += ["--data-dir", str(data_dir)]
            if signing_passphrase_file is not None:
                ap_args += ["--signing-passphrase-file", str(signing_passphrase_file)]
            if fast:
                ap_args += ["--fast"]
            if busy_wait:
                ap_args += ["--busy-wait"]
            self.autopilot = Child("autopilot", python_module("autopilot", *ap_args,
                                                              *(autopilot_extra or [])), echo,
                                   autopilot_cpu)
            m = self.autopilot.wait_for_line(r"offboard-API link " + ENDPOINT
                                             + r"; ground-station link " + ENDPOINT)
            self.api_address = (m.group(1), int(m.group(2)))
            self.gcs_address = (m.group(3), int(m.group(4)))
        except BaseException:
            self.stop()
            raise

    def children(self) -> list[Child]:
        return [c for c in (self.plant, self.autopilot) if c is not None]

    def watch(self, stop_event: threading.Event | None = None) -> tuple[str, int]:
        """Block until one process exits (or ``stop_event``); stop the other. Returns the name
        and status of the first to exit ("sitl" and 0 when asked to stop)."""
        while True:
            for child in self.children():
                code = child.proc.poll()
                if code is not None:
                    self.stop()
                    return child.name, code
            if stop_event is not None and stop_event.is_set():
                self.stop()
                return "sitl", 0
            # not stop_event.wait(0.1): the stop handlers set the event from a signal handler,
            # which runs in this thread, and Event.wait holds the event's (non-reentrant) lock
            # at moments: a signal then would deadlock the supervisor. is_set takes no lock.
            time.sleep(0.1)

    def stop(self) -> None:
        for child in reversed(self.children()):
            child.stop()
        if self._scratch is not None:
            self._scratch.cleanup()
            self._scratch = None


def install_stop_handlers(event: threading.Event) -> None:
    """SIGTERM and SIGINT set ``event`` (``Pair.watch`` polls it with ``is_set``: never wait on
    it in the main thread, where the handler runs)."""
    def handler(_signum, _frame):
        event.set()
    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True
