"""Shared pieces of the tests: the seed's controller configuration and small simulations, and
the rule for a missing test dependency; SITL instances on free ports (``free_instance``)."""

from __future__ import annotations

import contextlib
import fcntl
import os
import random
import socket
import tempfile
from pathlib import Path
from typing import NoReturn

import pytest

from autopilot.control.attitude_smc import AttitudeSMC
from autopilot.control.types import AttitudeLaw
from autopilot.udp import (API_LOCAL_PORT_BASE, API_REMOTE_PORT_BASE, GCS_LOCAL_PORT_BASE,
                           GCS_REMOTE_PORT_BASE, SIM_PORT_BASE)
from sitl_plant.scenario import load_scenario

IN_CI = os.environ.get("CI") == "true"
"""CI sets CI=true (``.ci/run``): there every test dependency must be present."""


def missing_dependency(reason: str, allow_module_level: bool = False) -> NoReturn:
    """A test dependency (MAVSDK, MAVProxy: the ``test`` extra) is missing or broken: skip on a
    developer's machine, fail under CI=true, so that a broken wheel cannot turn CI green with
    those flights untested. At module level (``allow_module_level``) the failure is a
    collection error, which fails the whole run."""
    if IN_CI:
        pytest.fail(f"CI=true and a test dependency is missing: {reason}", pytrace=False)
    pytest.skip(reason, allow_module_level=allow_module_level)


def seed_attitude_smc(law: AttitudeLaw = AttitudeLaw.CONSISTENT) -> AttitudeSMC:
    c = load_scenario("seed").controller
    return AttitudeSMC(c.inertia_kg_m2, c.lambda_1_s, c.k_omega_Nms, c.rho2_Nm, c.eps2_rad_s,
                       c.k_q_Nm, law)


# --- fixed-port instances, for tests that run the commands as a user types them ----------------

INSTANCE_PORT_BASES = (SIM_PORT_BASE, GCS_LOCAL_PORT_BASE, GCS_REMOTE_PORT_BASE,
                       API_LOCAL_PORT_BASE, API_REMOTE_PORT_BASE)
MAX_INSTANCE = 254
"""System id I + 1 is one byte; instance 0 is left to the user's own pair."""


def instance_ports(instance: int) -> list[int]:
    """The UDP ports instance I binds or sends to unasked: 4560, 18570, 14550, 14580, 14540 + I."""
    return [base + instance for base in INSTANCE_PORT_BASES]


def _port_free(port: int) -> bool:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        sock.close()


@contextlib.contextmanager
def free_instance(how_many: int = 1):
    """Reserve ``how_many`` consecutive SITL instances whose every port is free; yields the
    first instance number.

    Each port is claimed by an exclusive lock on a file of its own in the temporary directory
    for as long as the context lasts, so two tests (or two workers, or two checkouts) that use
    this never pick a port of each other's, and each is bound once to check that nothing else
    (a pair or a ground station) holds it. Instances are tried in random order."""
    rng = random.Random()
    candidates = list(range(1, MAX_INSTANCE - how_many + 2))
    rng.shuffle(candidates)
    for first in candidates:
        ports = sorted({p for i in range(first, first + how_many) for p in instance_ports(i)})
        locks: list = []
        try:
            for port in ports:
                f = open(Path(tempfile.gettempdir()) / f"smc-quad-sitl-udp-{port}.lock", "a")
                locks.append(f)
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            for f in locks:
                f.close()
            continue
        try:
            if all(_port_free(port) for port in ports):
                yield first
                return
        finally:
            for f in locks:
                f.close()  # closing the file releases its lock
    raise RuntimeError(f"no {how_many} consecutive SITL instances with free ports")
