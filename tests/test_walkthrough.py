"""The README's "Fly it from a ground station, step by step", run as written, its commands read
from README.md: a README edit that breaks a command fails here.

How the section is read: every fenced ``sh`` block is typed into the terminal named by the last
line before it that starts with "Terminal N", each line run by ``sh`` (so ``~`` and ``$(...)``
work as in the user's shell). The commands of a block run one after another, each to exit 0;
the last one of a block keeps running while the walkthrough goes on in another terminal (the
user switches windows), and is waited for (exit 0) when the walkthrough comes back to its
terminal, or at the end. The commands that run until Ctrl-C (``sitl``, ``gcs watch``) get
Ctrl-C (SIGINT) at the end and must exit 0 too. Before moving on from a command left running,
the test waits for the line a user waits for (``READY_LINES``: the pair running, the first
status line, the Lissajous flying).

What the test changes, and nothing else:

- ``.venv`` is, in the fresh working directory the commands run in, a link to the environment
  this interpreter runs from (``report/`` is made there too);
- HOME is a fresh directory, so the README's ``~/.local/state/smc-quad-sitl/instance_0/...``
  paths hold, and nothing of the user's is read or written;
- every ``sitl`` and ``gcs`` command but ``gcs report`` (which reads a file) gets
  ``--instance I``, I chosen so that the five ports of the instance are free and locked for
  this test (``tests.helpers.free_instance``), and ``instance_0`` in a path becomes
  ``instance_I``: the README's ports are instance 0's (the MAVProxy command's 14550 is shifted
  the same way);
- ``sitl`` gets ``--speed 4`` after the README's ``--speed 1`` (argparse takes the last): the
  same flight in a quarter of the wall time.

Checks: every command exits 0; the Terminal 4 commands (the gain tuned in flight) start and end
while ``gcs lissajous`` flies; the watcher, running throughout, sees the whole flight (disarmed
on the ground, takeoff, loiter, OFFBOARD, landing, auto-disarm), its clock never standing still
for long, for longer than the autopilot's PEER_TIMEOUT_S (its heartbeats keep it a peer);
``gcs report`` writes its pictures; ``sitl`` prints the parameters and log line the README
quotes. MAVProxy, started as the README's MAVProxy section says, is attached on 14550 + I for
the whole run and sees the vehicle arm and disarm. One flight, with MAVProxy: the same flight
without it (a second test until 2026-12-21) took another 50 s of the suite's two CPUs and
ran nothing this one does not, ``gcs watch`` keeping the ground-station link alive throughout
either way (MAVProxy on its own: tests/test_mavproxy.py).
"""

from __future__ import annotations

import os
import re
import shlex
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from autopilot.gcs_server import PEER_TIMEOUT_S
from autopilot.udp import GCS_REMOTE_PORT_BASE
from sitl.supervisor import Child
from tests.helpers import free_instance

README = Path(__file__).resolve().parents[1] / "README.md"
WALKTHROUGH = "## Fly it from a ground station, step by step"
MAVPROXY_SECTION = "### MAVProxy"
VENV_BIN = ".venv/bin/"
SPEED_OVERRIDE = ["--speed", "4"]
COMMAND_TIMEOUT_S = 60.0   # bound on one command's run, and on each line waited for
STOP_TIMEOUT_S = 15.0      # bound on a command's exit after Ctrl-C
CLOCK_STILL_MAX_S = 5.0    # wall time the watcher's clock may stand still (a loaded machine)
WATCH_PERIOD_S = 0.5       # gcs watch's default: 2 lines a second
READY_LINES = {
    ("sitl",): r"^sitl: pair running",
    ("gcs", "watch"): r"^t +\d+\.\d+ s ",
    ("gcs", "lissajous"): r"^gcs: flying the Lissajous",
}
"""What a user waits for before going to another terminal, by program (and subcommand)."""
UNTIL_CTRL_C = {("sitl",), ("gcs", "watch")}
"""The commands that run until stopped."""
STATUS_LINE = re.compile(r"^t +(?P<t>\d+\.\d+) s +(?P<mode>\S+) +(?P<armed>armed|disarmed) +"
                         r"(?P<landed>\S+)")
FLIGHT_ANNOUNCEMENTS = ["Armed by external command", "Mode AUTO.TAKEOFF",
                        "Takeoff done: Mode AUTO.LOITER", "Mode OFFBOARD", "Mode AUTO.LAND",
                        "Landing detected", "Disarmed by auto disarm after landing"]
"""The vehicle's STATUSTEXTs of the flight, in order, as the watcher prints them
("vehicle: ..."): every change, however short (its status lines sample twice a second)."""


# --- reading the README -------------------------------------------------------------------------

@dataclass(frozen=True)
class Command:
    """One line of a fenced ``sh`` block, its comment dropped, and its words (``shlex``)."""

    line: str
    argv: list[str]


@dataclass
class Block:
    """One fenced ``sh`` block: the terminal it is typed into and its commands."""

    terminal: int
    commands: list[Command]


def section(text: str, heading: str) -> str:
    """The README's text from ``heading`` to the next heading (of any level)."""
    start = text.index(heading + "\n") + len(heading)
    end = re.search(r"^#+ ", text[start:], re.M)
    return heading + (text[start:start + end.start()] if end else text[start:])


def sh_blocks(text: str) -> list[tuple[str, list[Command]]]:
    """(the text before it, its commands) for every fenced ``sh`` block."""
    out = []
    for m in re.finditer(r"^```sh\n(.*?)^```$", text, re.M | re.S):
        commands = []
        for line in m.group(1).splitlines():
            line = re.sub(r"(^|\s+)#.*$", "", line).strip()  # the README quotes no '#'
            if line:
                commands.append(Command(line, shlex.split(line)))
        out.append((text[:m.start()], commands))
    return out


def walkthrough(text: str) -> list[Block]:
    blocks = []
    for before, commands in sh_blocks(section(text, WALKTHROUGH)):
        labels = re.findall(r"^Terminal (\d+)\b", before, re.M)
        assert labels, f"no 'Terminal N' line before the block {commands}"
        blocks.append(Block(int(labels[-1]), commands))
    return blocks


def test_the_walkthrough_reads_as_the_test_expects():
    """The shape the test relies on: the pair first, then the watcher, a fourth terminal for
    the tuning in flight, every command a venv program; a command that runs until Ctrl-C ends
    its block."""
    blocks = walkthrough(README.read_text(encoding="utf-8"))
    assert [b.terminal for b in blocks[:2]] == [1, 2] and 4 in {b.terminal for b in blocks}
    assert [key(c.argv) for c in blocks[0].commands + blocks[1].commands] == [
        ("sitl",), ("gcs", "watch")]
    for block in blocks:
        for i, command in enumerate(block.commands):
            assert command.argv[0].startswith(VENV_BIN), command
            assert key(command.argv) not in UNTIL_CTRL_C or i == len(block.commands) - 1, command
    flown = [key(c.argv) for b in blocks for c in b.commands]
    for needed in (("gcs", "arm"), ("gcs", "takeoff"), ("gcs", "lissajous"), ("gcs", "param"),
                   ("gcs", "land"), ("gcs", "report")):
        assert needed in flown


def key(argv: list[str]) -> tuple[str, ...]:
    """("sitl",) or ("gcs", SUBCOMMAND): what a command is, for READY_LINES and UNTIL_CTRL_C."""
    program = Path(argv[0]).name
    return (program, argv[1]) if program == "gcs" else (program,)


# --- running it ---------------------------------------------------------------------------------

@dataclass
class Run:
    """One command of the walkthrough, as a child process, with its wall-clock times."""

    terminal: int
    command: Command
    shell_line: str
    child: Child
    started_s: float = field(default_factory=time.monotonic)
    ready_s: float | None = None
    ended_s: float | None = None   # when it exited (monotonic s), stamped as it happens

    def __post_init__(self) -> None:
        def stamp_exit() -> None:
            self.child.proc.wait()
            self.ended_s = time.monotonic()
        threading.Thread(target=stamp_exit, daemon=True).start()

    @property
    def key(self) -> tuple[str, ...]:
        return key(self.command.argv)

    @property
    def text(self) -> str:
        return "".join(self.child.output)

    def explain(self) -> str:
        return f"{self.shell_line}: status {self.child.proc.returncode}\n{self.text}"

    def finish(self, timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        """Wait for the command; it must exit 0."""
        code = self.child.wait(timeout_s)
        assert code == 0, self.explain()

    def ctrl_c(self) -> None:
        """Stop it as a user does; it must exit 0."""
        self.child.proc.send_signal(signal.SIGINT)
        self.finish(STOP_TIMEOUT_S)


class Walkthrough:
    """Runs the README's blocks on instance ``instance``, HOME ``home``, in ``workdir`` (where
    ``.venv`` is made a link to this interpreter's environment)."""

    def __init__(self, instance: int, home: Path, workdir: Path) -> None:
        self.instance = instance
        self.home = home
        self.workdir = workdir
        (workdir / ".venv").symlink_to(Path(sys.prefix), target_is_directory=True)
        self.env = {k: v for k, v in os.environ.items() if k != "XDG_STATE_HOME"}
        self.env["HOME"] = str(home)
        self.runs: list[Run] = []

    def shell_line(self, command: Command) -> str:
        """The README's line with the test's changes (module docstring)."""
        what = key(command.argv)
        extra = []
        if what == ("sitl",):
            extra += SPEED_OVERRIDE
        if what != ("gcs", "report"):
            extra += ["--instance", str(self.instance)]
        line = command.line.replace("/instance_0/", f"/instance_{self.instance}/")
        return " ".join(["exec", line, *extra])  # exec: the signals reach the command itself

    def start(self, terminal: int, command: Command) -> Run:
        line = self.shell_line(command)
        run = Run(terminal, command, line, Child(line, ["sh", "-c", line], echo=False,
                                                 env=self.env, cwd=self.workdir))
        self.runs.append(run)
        return run

    def wait_ready(self, run: Run) -> None:
        pattern = READY_LINES.get(run.key)
        if pattern is not None:
            run.child.wait_for_line(pattern, COMMAND_TIMEOUT_S)
        run.ready_s = time.monotonic()

    def fly(self, blocks: list[Block]) -> None:
        left_running: dict[int, Run] = {}
        try:
            for block in blocks:
                if block.terminal in left_running:  # back to a terminal: its command ends
                    left_running.pop(block.terminal).finish()
                for i, command in enumerate(block.commands):
                    run = self.start(block.terminal, command)
                    if i < len(block.commands) - 1:
                        run.finish()
                    else:
                        self.wait_ready(run)
                        left_running[block.terminal] = run
            for run in sorted(left_running.values(), key=lambda r: -r.terminal):
                if run.key in UNTIL_CTRL_C:
                    run.ctrl_c()           # the watcher first, then the pair
                else:
                    run.finish()
        finally:
            for run in reversed(self.runs):
                run.child.stop()

    def run_of(self, *what: str) -> list[Run]:
        return [r for r in self.runs if r.key == what]


def mavproxy_argv(text: str, instance: int, state_dir: Path) -> list[str]:
    """The README's MAVProxy command for instance ``instance``: its 14550 shifted, plus no
    console (``--non-interactive``) and its logs in ``state_dir``."""
    blocks = sh_blocks(section(text, MAVPROXY_SECTION))
    (command,) = blocks[0][1]
    readme_argv = command.argv
    assert readme_argv[0] == "mavproxy.py", readme_argv
    port = str(GCS_REMOTE_PORT_BASE)
    args = [re.sub(rf":{port}\b", f":{GCS_REMOTE_PORT_BASE + instance}", a)
            for a in readme_argv[1:]]
    assert any(f":{GCS_REMOTE_PORT_BASE + instance}" in a for a in args), readme_argv
    exe = Path(sys.executable).parent / "mavproxy.py"
    return [sys.executable, str(exe), *args, "--non-interactive",
            f"--state-basedir={state_dir}"]


# --- the checks ---------------------------------------------------------------------------------

def check_watcher_saw_the_flight(watch: Run) -> None:
    """From before the arming to after the auto-disarm: every announcement of the flight in
    order, status lines on the ground disarmed first and last and in OFFBOARD in the air, and
    the vehicle's clock moving throughout."""
    lines = watch.text.splitlines()
    announced = [line.removeprefix("vehicle: ") for line in lines if line.startswith("vehicle: ")]
    it = iter(announced)
    assert all(any(text in a for a in it) for text in FLIGHT_ANNOUNCEMENTS), (
        f"the watcher heard {announced}, not {FLIGHT_ANNOUNCEMENTS} in this order")
    status = [m for m in map(STATUS_LINE.match, lines) if m]
    states = [(m["mode"], m["armed"], m["landed"]) for m in status]
    assert states[0] == ("POSCTL", "disarmed", "ON_GROUND"), states[0]
    assert ("OFFBOARD", "armed", "IN_AIR") in states, states
    assert states[-1][1:] == ("disarmed", "ON_GROUND"), states[-1]
    stamps = [float(m["t"]) for m in status]
    assert stamps == sorted(stamps), "the watcher's clock went back"
    # A line every WATCH_PERIOD_S of wall time: the clock standing still for longer than
    # CLOCK_STILL_MAX_S would mean the telemetry stopped (a forgotten peer). The flight lasts
    # longer than the autopilot's peer timeout: the heartbeats kept the watcher a peer.
    still_lines = longest = 0
    for a, b in zip(stamps, stamps[1:]):
        still_lines = still_lines + 1 if a == b else 0
        longest = max(longest, still_lines)
    assert longest * WATCH_PERIOD_S <= CLOCK_STILL_MAX_S, f"clock still for {longest} lines"
    assert watch.ended_s - watch.ready_s > PEER_TIMEOUT_S


def check_the_flight(w: Walkthrough) -> None:
    (lissajous,) = w.run_of("gcs", "lissajous")
    tuning = [r for r in w.runs if r.terminal == 4]
    assert tuning, "no Terminal 4 command ran"
    for run in tuning:  # the gain tuned in flight: while the Lissajous flies
        assert lissajous.ready_s <= run.started_s and run.ended_s <= lissajous.ended_s, (
            f"{run.shell_line} ran from {run.started_s:.2f} to {run.ended_s:.2f} s, the "
            f"Lissajous flew from {lissajous.ready_s:.2f} to {lissajous.ended_s:.2f} s")
    assert "largest tracking error after the first 3 s" in lissajous.text, lissajous.explain()
    for run in w.run_of("gcs", "param"):
        assert re.search(r"^SMC_RHO1 = 0\.0$", run.text, re.M), run.explain()
    (watch,) = w.run_of("gcs", "watch")
    check_watcher_saw_the_flight(watch)
    pictures = sorted(p.name for p in (w.workdir / "report").iterdir())
    assert {"path_3d.png", "tracking_error.png", "attitude_error.png", "inputs.png",
            "claims.md"} <= set(pictures), pictures


def check_the_sitl_line(text: str, w: Walkthrough) -> None:
    """What the README says `sitl` prints about its parameters and log."""
    quoted = re.search(r"\(`(autopilot: parameters [^`]*)`\)", section(text, WALKTHROUGH))
    assert quoted, "the README no longer quotes the autopilot's parameters line"
    readme_line = " ".join(quoted.group(1).split())
    readme_line = readme_line.replace("~", str(w.home)).replace("instance_0",
                                                               f"instance_{w.instance}")
    pattern = re.escape(readme_line).replace(re.escape("<UTC time>"), r"[^/]+")
    (sitl,) = w.run_of("sitl")
    assert re.search(pattern, sitl.text), (readme_line, sitl.text)


WALKTHROUGH_GUARD_S = 300.0
"""The hang guard of one walkthrough (pytest-timeout; the suite's is 120 s). The walkthrough is
a paced flight (``--speed 4``) with up to five processes beside it on two CPUs: 73 s alone and
112 s beside MAVProxy in a suite run on the 2-vCPU EPYC host of 2026-12-21, where a clean-clone
CI run went past 120 s. Each of its waits keeps its own bound (COMMAND_TIMEOUT_S)."""


@pytest.mark.timeout(WALKTHROUGH_GUARD_S)
def test_readme_walkthrough_flies_as_written_beside_mavproxy(tmp_path):
    text = README.read_text(encoding="utf-8")
    blocks = walkthrough(text)
    home, workdir = tmp_path / "home", tmp_path / "work"
    home.mkdir()
    workdir.mkdir()
    started = time.monotonic()
    with free_instance() as instance:
        w = Walkthrough(instance, home, workdir)
        argv = mavproxy_argv(text, instance, tmp_path / "mavproxy")
        mavproxy = Child("mavproxy", argv, echo=False, cwd=tmp_path)
        try:
            mavproxy.wait_for_line(r"Waiting for heartbeat|Detected vehicle", COMMAND_TIMEOUT_S)
            w.fly(blocks)
        finally:
            mavproxy.stop()
    print(f"walkthrough beside MAVProxy on instance {instance}: "
          f"{time.monotonic() - started:.1f} s")
    for run in w.runs:  # the timeline, in wall seconds from the start
        print(f"  terminal {run.terminal}: {run.started_s - started:6.2f} to "
              f"{run.ended_s - started:6.2f} s  {run.shell_line}")
    check_the_sitl_line(text, w)
    check_the_flight(w)
    seen = "".join(mavproxy.output)
    for needle in (f"online system {instance + 1}", "Mode POSCTL", "ARMED", "DISARMED"):
        assert needle in seen, f"MAVProxy never printed {needle!r}:\n{seen[-3000:]}"
