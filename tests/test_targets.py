"""Position targets: NaN fields, extrapolation, the constant-jerk bridge, stamps."""

import math

import numpy as np
import pytest

from autopilot.control.types import PositionSetpoint
from autopilot.targets import EXTRAPOLATION_MAX_S, TargetTracker
from autopilot.trajectory import Lissajous

NAN3 = (math.nan, math.nan, math.nan)


def test_full_target_is_extrapolated_with_velocity_and_acceleration():
    tr = TargetTracker()
    tr.accept(PositionSetpoint((1.0, 2.0, 3.0), (0.5, 0.0, -1.0), (0.0, 2.0, 0.0), 0.3), 1000, 1.0)
    sp = tr.setpoint(1.1)
    assert np.allclose(sp.position_m, (1.05, 2.01, 2.9))
    assert np.allclose(sp.velocity_m_s, (0.5, 0.2, -1.0))
    assert sp.yaw_rad == 0.3


def test_ignored_fields_follow_nan_is_not_set():
    tr = TargetTracker()
    tr.hold((1.0, 1.0, -2.0), 0.7, 0.0)
    tr.accept(PositionSetpoint((5.0, 0.0, -1.0), NAN3, NAN3, math.nan), 0, 0.0)
    sp = tr.setpoint(0.5)
    assert sp.position_m == (5.0, 0.0, -1.0) and sp.velocity_m_s == (0.0, 0.0, 0.0)
    assert sp.yaw_rad == 0.7  # no yaw: keep the last one
    tr.accept(PositionSetpoint(NAN3, (1.0, 0.0, 0.0), NAN3, math.nan), 500, 0.5)
    assert np.allclose(tr.setpoint(1.0).position_m, (5.5, 0.0, -1.0))  # velocity-only


def test_stale_target_stops_being_extrapolated_and_brakes_without_a_step():
    tr = TargetTracker()
    tr.accept(PositionSetpoint((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, 0.0)), 0, 0.0)
    edge = tr.setpoint(EXTRAPOLATION_MAX_S)
    after = tr.setpoint(EXTRAPOLATION_MAX_S + 1e-6)
    assert edge.position_m[0] == pytest.approx(EXTRAPOLATION_MAX_S)
    assert after.velocity_m_s[0] == pytest.approx(1.0, abs=1e-5)    # no velocity step
    far = tr.setpoint(60.0)
    assert abs(far.velocity_m_s[0]) < 1e-9                            # at rest, and stays
    assert tr.setpoint(70.0).position_m == pytest.approx(far.position_m)
    assert EXTRAPOLATION_MAX_S < far.position_m[0] < EXTRAPOLATION_MAX_S + 2.0


def test_foreign_clock_stamps_count_as_arrival_time():
    tr = TargetTracker()
    tr.accept(PositionSetpoint((0.0, 0.0, 0.0), (1.0, 0.0, 0.0)), 987_654_321, 2.0)
    assert tr.setpoint(2.5).position_m[0] == pytest.approx(0.5)


def test_queued_stream_bridges_with_continuous_acceleration_and_tracks_the_curve():
    curve = Lissajous()
    tr = TargetTracker()
    next_ms = 0
    acc, pos, exact, exact_acc = [], [], [], []
    for t in np.arange(0.0, 1.9, 0.002):
        while next_ms <= t * 1000 + 200:  # the stream runs 200 ms ahead of the clock
            tr.accept(curve.setpoint(next_ms / 1000.0), next_ms, t)
            next_ms += 20
        sp = tr.setpoint(t)
        acc.append(sp.acceleration_m_s2)
        pos.append(sp.position_m)
        exact.append(curve.setpoint(t).position_m)
        exact_acc.append(curve.setpoint(t).acceleration_m_s2)
    acc, pos, exact, exact_acc = map(np.array, (acc, pos, exact, exact_acc))
    assert np.max(np.abs(pos - exact)) < 1e-6
    # p̈_d changes step to step as the curve's own does: no steps at the 50 Hz targets
    assert np.max(np.abs(np.diff(acc, axis=0) - np.diff(exact_acc, axis=0))) < 1e-5


def test_a_reordered_or_duplicated_target_takes_its_place_in_the_queue():
    """A link that reorders: the late datagram is slotted in by its stamp, a copy changes
    nothing, and the targets queued after it are kept (they used to be wiped, leaving the
    setpoint to extrapolate across the gap)."""
    from autopilot.targets import TargetTracker
    from autopilot.trajectory import Lissajous

    trajectory = Lissajous()
    in_order, reordered = TargetTracker(), TargetTracker()
    stamps = list(range(20, 420, 20))                       # ms, sent 0.4 s ahead at t = 0
    swapped = stamps[:]
    swapped[3], swapped[4] = swapped[4], swapped[3]          # one pair arrives swapped
    for tracker, order in ((in_order, stamps), (reordered, swapped + [stamps[6]])):
        tracker.hold((0.0, 0.0, 0.0), 0.0, 0.0)
        for ms in order:
            tracker.accept(trajectory.setpoint(ms / 1000.0), ms, 0.0)
    for k in range(1, 400):
        t = k / 1000.0
        assert reordered.setpoint(t) == in_order.setpoint(t), t


def _fly_stream(deliveries, until_s=1.9):
    """Setpoints of a tracker at every 2 ms step while ``deliveries`` (a list of (arrival
    time, stamp ms, setpoint)) arrive: what the autopilot does with a stream as it comes."""
    tr, out, pending = TargetTracker(), [], sorted(deliveries, key=lambda d: d[0])
    for t in np.arange(0.0, until_s, 0.002):
        while pending and pending[0][0] <= t:
            _, ms, sp = pending.pop(0)
            tr.accept(sp, ms, t)
        out.append(tr.setpoint(t))
    return out


def _lissajous_stream(lead_s=0.2):
    """The Lissajous at 50 Hz, each target sent ``lead_s`` before it is due (``gcs
    lissajous``): (arrival time, stamp ms, setpoint)."""
    curve = Lissajous()
    return [(ms / 1000.0 - lead_s, ms, curve.setpoint(ms / 1000.0)) for ms in range(0, 2200, 20)]


def test_a_reordered_and_duplicated_stream_flies_as_the_stream_in_order():
    """docs/RELIABILITY.md: "a duplicated or late one changes nothing". Every fourth pair of
    targets swapped on the way, every fifth target twice and once more 30 ms late: the same
    setpoints as the stream in order, to the last bit (before, an out-of-order target emptied
    the queue: the targets behind it were dropped and the setpoint extrapolated, 1-3 mm off the
    curve on a loaded host over the lossy link of test_faults.py)."""
    stream = _lissajous_stream()
    mixed = []
    for i, (at, ms, sp) in enumerate(stream):
        if i % 8 == 1:
            at += 0.025                          # arrives after the next one
        mixed.append((at, ms, sp))
        if i % 5 == 0:
            mixed += [(at + 0.001, ms, sp), (at + 0.03, ms, sp)]   # duplicated, and late
    assert _fly_stream(mixed) == _fly_stream(stream)


def test_a_target_older_than_the_one_flown_changes_nothing():
    curve = Lissajous()
    tr = TargetTracker()
    for ms in (0, 20, 40):
        tr.accept(curve.setpoint(ms / 1000.0), ms, 0.04)   # the first two due at once
    before = [tr.setpoint(t) for t in (0.04, 0.05)]
    tr.accept(PositionSetpoint(position_m=(9.0, 9.0, 9.0)), 20, 0.05)   # late, and wrong
    assert [tr.setpoint(t) for t in (0.04, 0.05)] == before


def test_a_new_stream_over_a_queued_one_replaces_its_targets_time_for_time():
    """A second stream on the same 20 ms grid of the vehicle's clock, starting inside what
    the first had queued ahead: its targets replace the first one's of the same times."""
    tr = TargetTracker()
    old = PositionSetpoint(position_m=(1.0, 0.0, -1.0))
    new = PositionSetpoint(position_m=(0.0, 2.0, -1.0))
    for ms in range(0, 220, 20):
        tr.accept(old, ms, 0.0)
    for ms in range(100, 320, 20):
        tr.accept(new, ms, 0.01)
    assert tr.setpoint(0.08).position_m == pytest.approx((1.0, 0.0, -1.0))
    for t in (0.1, 0.15, 0.2, 0.3):
        assert tr.setpoint(t).position_m == pytest.approx((0.0, 2.0, -1.0)), t
