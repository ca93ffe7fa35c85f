"""Where `sitl demo` puts the ground station: off the pair's CPU only when another is idle."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from sitl.supervisor import free_cpu

SPIN = "import time\nend = time.monotonic() + 20\nwhile time.monotonic() < end: pass\n"


def test_no_pair_cpu_or_no_other_cpu_gives_none():
    assert free_cpu(None) is None
    allowed = sorted(os.sched_getaffinity(0))
    if len(allowed) == 1:
        assert free_cpu(allowed[0]) is None


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs")
def test_a_busy_cpu_is_never_chosen():
    allowed = sorted(os.sched_getaffinity(0))
    pair_cpu, others = allowed[0], allowed[1:]
    spinners = [subprocess.Popen([sys.executable, "-c", SPIN], preexec_fn=(
        lambda c=c: os.sched_setaffinity(0, {c}))) for c in others]
    try:
        assert free_cpu(pair_cpu) is None  # every other CPU runs a spinner
    finally:
        for p in spinners:
            p.kill()
            p.wait(timeout=10)


def test_sitl_demo_refuses_a_cpu_it_may_not_use(tmp_path):
    out = subprocess.run([sys.executable, "-m", "sitl.cli", "demo", "--gcs-cpu", "9999",
                          "--quiet", "--out", str(tmp_path / "out")], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 2
    assert "--gcs-cpu 9999: not one of the CPUs" in out.stderr
    out = subprocess.run([sys.executable, "-m", "sitl.cli", "demo", "--gcs-cpu", "x",
                          "--quiet", "--out", str(tmp_path / "out")], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 2 and "expected auto, same or a CPU number" in out.stderr
    assert not (tmp_path / "out").exists()  # refused before anything was written
