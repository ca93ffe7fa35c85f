"""``sitl compare``: every controller kind on the same flights, side by side; each column is the
flight ``sitl simulate`` makes with that kind, to the bit."""

from __future__ import annotations

import subprocess
import sys

import pytest

from autopilot.control.cascade import CONTROLLER_KINDS
from sitl.compare import compare
from gcs_tools.metrics import compute_metrics
from sitl.runner import run_inprocess
from sitl_plant.scenario import load_scenario

SHORT = "short.toml"


@pytest.fixture
def short_seed(tmp_path):
    path = tmp_path / SHORT
    path.write_text('base = "seed"\nduration_s = 4.0\n')
    return str(path)


def test_each_column_is_the_flight_of_its_kind(short_seed, tmp_path, capsys):
    table = compare([short_seed], None, tmp_path / "out", workers=2)
    assert set(table[short_seed]) == set(CONTROLLER_KINDS)
    for kind, got in table[short_seed].items():
        run = run_inprocess(load_scenario(short_seed, {"controller": {"kind": kind}}))
        want = compute_metrics(run.samples, wall_time_s=0.0, transport="inprocess",
                               scenario=short_seed)
        for key, value in want.items():
            if key != "wall_time_s":
                assert got[key] == value, (kind, key)
    printed = capsys.readouterr().out
    assert "| figure | " + " | ".join(CONTROLLER_KINDS) + " | limit |" in printed


def test_an_unknown_kind_is_refused_before_any_flight(short_seed):
    with pytest.raises(ValueError, match="unknown controller kinds"):
        compare([short_seed], ["smc", "nope"])
    out = subprocess.run([sys.executable, "-m", "sitl.cli", "compare", short_seed,
                          "--controllers", "nope"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "unknown controller kinds" in out.stderr


def test_a_campaign_is_flown_once_per_controller(tmp_path, capsys):
    spec = tmp_path / "tiny.toml"
    spec.write_text('base = "seed"\nflights = 3\nseed = 7\nduration_s = 3.5\n'
                    '[draw]\n"disturbance.scale" = { uniform = [0.5, 2.0] }\n')
    table = compare([str(spec)], ["smc", "geometric"], tmp_path / "out", workers=2,
                    campaign_flights=2)
    by_kind = table[str(spec)]
    assert set(by_kind) == {"smc", "geometric"}
    for kind in by_kind:
        rows = (tmp_path / "out" / f"campaign-tiny-{kind}" / "results.csv").read_text()
        assert len(rows.strip().splitlines()) == 1 + 2  # header and the two flights
        assert f"controller.kind={kind}" in rows or kind in rows
        assert 0.0 <= by_kind[kind]["meets all"] <= 1.0
    assert by_kind["smc"]["median max_pos_err_after_3s_m"] != \
        by_kind["geometric"]["median max_pos_err_after_3s_m"]
    assert "campaign tiny (2 flights per controller, base seed)" in capsys.readouterr().out
