"""The supervisor's wait for a child to come up: a child compiling the fast path's kernels (a
machine's first --fast run, tens of seconds) is given the time, one that says nothing is not."""

import sys

import pytest

from autopilot import jit
from sitl import supervisor
from sitl.supervisor import Child

TIMEOUT_S = 0.5
SILENT_S = 1.5  # the child's "compile": three times the start-up timeout given


def child(first_line: str) -> Child:
    code = (f"import time; print({first_line!r}, flush=True); time.sleep({SILENT_S}); "
            "print('autopilot: up', flush=True)")
    return Child("autopilot", [sys.executable, "-c", code], echo=False)


def test_the_supervisor_knows_the_compile_announcement():
    assert supervisor.COMPILING_LINE == jit.COMPILING_LINE
    assert supervisor.COMPILE_TIMEOUT_S > supervisor.STARTUP_TIMEOUT_S


def test_a_child_announcing_a_compile_gets_the_compile_timeout():
    proc = child(f"autopilot: {jit.COMPILING_LINE} (the first run on this machine)")
    try:
        assert proc.wait_for_line(r"autopilot: (up)", TIMEOUT_S).group(1) == "up"
    finally:
        proc.stop()


def test_a_silent_child_still_times_out():
    proc = child("autopilot: starting")
    try:
        with pytest.raises(TimeoutError, match=r"no line matching .* within 0.5 s"):
            proc.wait_for_line(r"autopilot: (up)", TIMEOUT_S)
    finally:
        proc.stop()
