"""Wall-clock stamps of the lockstep loops (``--timing PATH.npz`` on ``sitl-plant`` and
``autopilot``), and the figures ``bench/run.py`` takes from them.

The recorder is pure bookkeeping: one ``array('q')`` of ``time.monotonic_ns()`` stamps per
channel, appended once per step, written as an ``.npz`` at exit. The processes hold ``None``
instead of a recorder when ``--timing`` is not given, so the cost when off is one ``is None``
test per step, and a recorder never touches the flight: it reads the clock and nothing else.

Every stamp is CLOCK_MONOTONIC in nanoseconds (``time.monotonic_ns``; on Linux
``time.perf_counter_ns`` reads the same clock), one clock for every process on the machine, so
stamps of the plant and of the autopilot can be compared directly.

Channels (one value per lockstep step, aligned by index):

Send stamps are taken just before the ``sendto``, receive stamps just after the datagram is
read (plant: decoded and matched), so a send stamp always precedes the peer's receive stamp.

- plant: ``tick`` (attitude tick), ``state_sent_ns`` (first send of that tick's state),
  ``actuator_received_ns`` (its matching HIL_ACTUATOR_CONTROLS decoded; one fewer than states
  when the run ends on its duration: the last state gets no answer), ``due_ns`` (when the
  pacing wanted that state sent: ``start_ns + k / (attitude_hz × speed)`` s, moved on by the
  wall time of every pause longer than ``--max-lag``). Scalars: ``start_ns`` (the clock
  origin of the pacing), ``attitude_hz``, ``speed`` (0: as fast as possible).
- autopilot: ``tick``, ``state_received_ns`` (the datagram holding that state read from the
  socket), ``actuator_sent_ns`` (the answer sent), ``step_done_ns`` (the step's telemetry,
  samples row and news done, after the answer). Scalars: ``attitude_hz``, ``position_hz``.
"""

from __future__ import annotations

import time
from array import array

import numpy as np

now_ns = time.monotonic_ns


class TimingRecorder:
    """Per-step stamps in named channels of int64, plus scalar metadata, saved as .npz."""

    def __init__(self, channels: tuple[str, ...], **meta: float) -> None:
        self.channels = {name: array("q") for name in channels}
        self.meta = dict(meta)

    def append(self, name: str):
        """The bound ``append`` of channel ``name`` (call it with an int per step)."""
        return self.channels[name].append

    def save(self, path: str) -> None:
        arrays = {name: np.frombuffer(values, dtype=np.int64) if len(values) else
                  np.zeros(0, dtype=np.int64) for name, values in self.channels.items()}
        np.savez(path, **arrays, **{k: np.asarray(v) for k, v in self.meta.items()})


def load(path: str) -> dict[str, np.ndarray]:
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


# --- figures --------------------------------------------------------------------------------

def period_stats_ms(stamps_ns: np.ndarray) -> dict[str, float]:
    """p50, p99 and max of the differences of consecutive stamps, in ms."""
    d = np.diff(np.asarray(stamps_ns, dtype=np.int64)) / 1e6
    if d.size == 0:
        return {"p50": float("nan"), "p99": float("nan"), "max": float("nan"), "n": 0}
    return {"p50": float(np.percentile(d, 50)), "p99": float(np.percentile(d, 99)),
            "max": float(d.max()), "n": int(d.size)}


def latency_stats_ms(sent_ns: np.ndarray, received_ns: np.ndarray) -> dict[str, float]:
    """p50, p99 and max of received[i] - sent[i] (the pairs present in both), in ms."""
    n = min(len(sent_ns), len(received_ns))
    d = (np.asarray(received_ns[:n], dtype=np.int64) - np.asarray(sent_ns[:n], dtype=np.int64))
    d = d / 1e6
    if d.size == 0:
        return {"p50": float("nan"), "p99": float("nan"), "max": float("nan"), "n": 0}
    return {"p50": float(np.percentile(d, 50)), "p99": float(np.percentile(d, 99)),
            "max": float(d.max()), "n": int(d.size)}


def missed_deadlines(plant: dict[str, np.ndarray]) -> tuple[int, int]:
    """(missed, steps) for a paced plant run: a step misses its deadline when its state is sent
    more than one attitude period after the wall-clock time it is due: the plant's recorded
    ``due_ns`` (its schedule, taken up anew after a pause longer than ``--max-lag``), else
    ``start_ns + tick / (attitude_hz × speed)``. (0, steps) for an unpaced run."""
    ticks = np.asarray(plant["tick"], dtype=np.int64)
    sent = np.asarray(plant["state_sent_ns"], dtype=np.int64)
    speed = float(plant["speed"])
    if speed <= 0 or ticks.size == 0:
        return 0, int(ticks.size)
    period_ns = 1e9 / (float(plant["attitude_hz"]) * speed)
    if "due_ns" in plant:  # the plant's own schedule (it re-anchors after a pause)
        due = np.asarray(plant["due_ns"], dtype=np.int64)[:ticks.size]
    else:
        due = int(plant["start_ns"]) + ticks * period_ns
    late = sent - due
    return int(np.count_nonzero(late > period_ns)), int(ticks.size)


def position_stamps(autopilot: dict[str, np.ndarray], name: str = "actuator_sent_ns"):
    """The stamps of the steps that ran the position loop (every attitude_hz/position_hz-th
    tick)."""
    divider = int(autopilot["attitude_hz"]) // int(autopilot["position_hz"])
    ticks = np.asarray(autopilot["tick"], dtype=np.int64)
    return np.asarray(autopilot[name])[ticks % divider == 0]


def lockstep_phases(plant: dict[str, np.ndarray], autopilot: dict[str, np.ndarray],
                    skip_s: float = 1.0) -> dict[str, np.ndarray]:
    """Each lockstep step's wall time in its four phases, µs, from both processes' stamps of one
    flight, aligned by step, the first ``skip_s`` of simulated time (the start-up) left out:

    - 'state': the plant's send of the state to the autopilot's read of it (the trip, plus any
      time the autopilot was still busy with the step before, or off its CPU);
    - 'turn': that read to the answer's send;
    - 'answer': the answer's send to the plant's read of it;
    - 'plant': that read to the next state's send;
    - 'step' (their sum: send to next send), 'after' (the autopilot's work after its answer:
      telemetry, samples row, news), and 'tick' (each step's attitude tick).

    ValueError when the two processes' steps do not line up."""
    n = min(plant["actuator_received_ns"].size, autopilot["actuator_sent_ns"].size,
            plant["state_sent_ns"].size - 1)
    if not np.array_equal(plant["tick"][:n], autopilot["tick"][:n]):
        raise ValueError("the plant's and the autopilot's steps do not line up")
    sent = np.asarray(plant["state_sent_ns"], dtype=np.int64)
    got = np.asarray(plant["actuator_received_ns"][:n], dtype=np.int64)
    read = np.asarray(autopilot["state_received_ns"][:n], dtype=np.int64)
    answered = np.asarray(autopilot["actuator_sent_ns"][:n], dtype=np.int64)
    done = np.asarray(autopilot["step_done_ns"][:n], dtype=np.int64)
    keep = slice(round(skip_s * float(plant["attitude_hz"])), n)

    def us(x):
        return x[keep] / 1e3

    return {"tick": np.asarray(plant["tick"][:n])[keep], "state": us(read - sent[:n]),
            "turn": us(answered - read), "answer": us(got - answered),
            "plant": us(sent[1:n + 1] - got), "step": us(sent[1:n + 1] - sent[:n]),
            "after": us(done - answered)}


def calm_step_us(phases: dict[str, np.ndarray], period: int) -> float:
    """The mean step (µs) of the ticks ``period // 2 .. period - 1`` mod ``period`` (the fast
    telemetry's period in ticks): the steps away from the telemetry burst (after tick 0 mod
    ``period``) and from the ground station's read of it and its answer (the ticks after)."""
    phase = np.asarray(phases["tick"]) % period
    return float(phases["step"][phase >= period // 2].mean())
