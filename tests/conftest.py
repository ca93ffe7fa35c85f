"""The suite's collection order, for pytest-xdist's ``load`` scheduling (``pytest -n 3``).

xdist hands the workers the tests in collection order, a chunk at a time, the chunks shrinking
as the run ends. A long test collected last keeps one worker busy while the other has nothing
left to take (the walkthrough, the last file alphabetically, flies two ~30 s cases). So the
files of the longest tests are collected first, each file's tests kept together and in their own
order (module fixtures are set up once per worker, as before), and the run ends on short tests that fill in around them. The order changes no test: each
starts what it needs and leaves nothing behind.
"""

from __future__ import annotations

LONG_FIRST = (
    "test_walkthrough.py",       # its two cases, ~30 s each
    "test_faults.py",            # the lossy plant-link flights, the real-time faults
    "test_mavsdk.py",
    "test_gcs_tools.py",
    "test_estimation_flight.py",
    "test_sitl_pair.py",
    "test_mavproxy.py",
    "test_signing.py",
    "test_envelope_udp.py",
    "test_flip_termination.py",
    "test_gcs_link.py",
    "test_campaign.py",
    "test_eskf.py",
    "test_bad_input.py",
)
"""Test files by the wall time their tests take (``pytest --durations=0``), longest first."""


def pytest_collection_modifyitems(session, config, items) -> None:
    rank = {name: i for i, name in enumerate(LONG_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(LONG_FIRST)))  # stable


SINGLE_THREADED_BLAS = {"OPENBLAS_NUM_THREADS": "1"}
"""Set in the suite's environment (whatever it was), so every process it starts has it.

numpy's OpenBLAS starts a worker thread per CPU the process may run on when numpy is imported,
and each spins for a while before it sleeps: 0.11-0.15 s of CPU an unpinned process start on
the 2-vCPU host of 2026-12-25 (``import numpy`` 0.26 s of CPU against 0.12 s with one thread,
``import autopilot.process`` 0.45 s against 0.34; a pinned process gets no worker either way),
taken from the other tests' CPU. The suite starts hundreds of plants, autopilots and
ground-station tools, and none of them does linear algebra large enough for BLAS to thread
(the filter and the cascades call no BLAS, ``autopilot/estimation/eskf.py``; the estimator's
alignment a 3x3 pseudo-inverse). A full run there: 290 s against 312-317 s in three runs
without it."""


def pytest_configure(config) -> None:
    """In the controller and every worker: ``SINGLE_THREADED_BLAS`` (so the workers' children
    inherit it). Once, in the controller, before xdist starts its workers: write the project's
    bytecode, and compile the fast path's kernels.

    The bytecode: the suite starts some hundreds of plants, autopilots and ground-station
    tools, each importing the project's modules. Where PYTHONDONTWRITEBYTECODE is set (as on
    the machines CI runs on) no import writes a ``.pyc``, so each process would compile every
    module it imports from source again: about 0.15 s of CPU a process start there (``import
    autopilot.process`` 0.48-0.66 s against 0.35-0.42 s with the bytecode written). Imports
    read a ``.pyc`` whatever that variable says, and one that is older than its source is not
    used. The kernels: each worker then loads the cached machine code (a second) instead of
    compiling it (10 s of CPU each on a clean clone, three at once on two cores)."""
    import os
    os.environ.update(SINGLE_THREADED_BLAS)
    if hasattr(config, "workerinput"):  # an xdist worker: the controller has done both
        return
    import compileall
    from pathlib import Path
    root = Path(__file__).resolve().parent.parent
    for package in ("autopilot", "sitl_plant", "gcs_tools", "sitl"):
        compileall.compile_dir(str(root / package), quiet=1)
    from sitl.fast_runner import warm_up
    warm_up()
