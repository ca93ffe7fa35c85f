"""`sitl campaign`: draws per (seed, index), the pool and Dask give the same rows, a SIGKILLed
campaign resumed gives the table of an uninterrupted one, a row's command re-flies its figures
bit for bit, a flight that raises is a row with its error, the summary's fractions."""

from __future__ import annotations

import csv
import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sitl import campaign
from sitl.campaign import (VOLATILE_KEYS, check_spec, claim_fractions, fly_one,
                                 flight_overrides, run_campaign, summarize, worst_flights)
from sitl.cli import main
from sitl_plant.scenario import load_scenario
from tests.helpers import missing_dependency


def require(module: str):
    """A test dependency of the ``test`` extra: skip without it, fail under CI=true."""
    try:
        return __import__(module)
    except ImportError as exc:
        missing_dependency(f"{module} is not installed (pip install -e '.[test]'): {exc}")

# 12 short flights of quad_x: every third one has eps1 < 0 (the cascade refuses it: it raises)
SPEC_TOML = """\
description = "the suite's small campaign"
base = "quad_x"
flights = 12
seed = 7
duration_s = 4.0

[grid]
"controller.eps1" = [0.05, 0.1, -1.0]

[draw]
"vehicle.mass_kg" = { scale_uniform = [0.8, 1.2] }
"vehicle.inertia_kg_m2" = { scale_uniform = [0.8, 1.2] }
"disturbance.scale" = { uniform = [0.5, 10.0] }
"initial.attitude_rpy_deg" = { uniform = [[-45.0, -45.0, -45.0], [45.0, 45.0, 45.0]] }
"controller.rho1" = { choice = [4.0, 5.0] }
"""


def stable(rows: list[dict]) -> list[dict]:
    """The rows without what differs between two flights of the same values (wall time)."""
    return [{k: v for k, v in r.items() if k not in VOLATILE_KEYS} for r in rows]


def read_csv(path: Path) -> list[dict]:
    with path.open(newline="") as f:
        return [{k: v for k, v in row.items() if k not in VOLATILE_KEYS}
                for row in csv.DictReader(f)]


def read_parquet(path: Path) -> list[dict]:
    require("pyarrow")
    import pyarrow.parquet as pq
    return stable(pq.read_table(path).to_pylist())


@pytest.fixture(scope="module")
def spec_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("spec") / "small.toml"
    path.write_text(SPEC_TOML)
    return path


@pytest.fixture(scope="module")
def pool_run(spec_file, tmp_path_factory) -> tuple[Path, dict]:
    """The small campaign, uninterrupted, on a local pool of 2."""
    out = tmp_path_factory.mktemp("pool") / "out"
    done = run_campaign(campaign.load_spec(spec_file), out, workers=2, progress=False)
    return out, done


def test_draws_depend_on_seed_and_index_alone(spec_file):
    spec = campaign.load_spec(spec_file)
    spec["draw"]["sensors.seed"] = {"integers": [0, 1_000_000]}
    spec["draw"]["controller.k2"] = {"normal": [5.0, 0.1]}
    first = [flight_overrides(spec, i) for i in range(6)]
    assert first == [flight_overrides(spec, i) for i in range(6)]  # repeatable, any order
    assert flight_overrides(spec, 5) == first[5]
    masses = [o["vehicle.mass_kg"] for o in first]
    assert len(set(masses)) == 6 and all(2.4 <= m <= 3.6 for m in masses)  # 3 kg +-20 %
    assert len({o["sensors.seed"] for o in first}) == 6
    assert all(isinstance(o["sensors.seed"], int) for o in first)
    assert all(len(o["initial.attitude_rpy_deg"]) == 3 for o in first)
    assert [o["controller.eps1"] for o in first] == [0.05, 0.1, -1.0] * 2  # the grid cycles
    other = dict(spec, seed=8)
    assert flight_overrides(other, 0)["vehicle.mass_kg"] != masses[0]


def test_spec_errors_are_caught_before_flying():
    with pytest.raises(ValueError, match="draw"):
        check_spec({"base": "quad_x", "draw": {"controller.eps1": {"lognormal": [0, 1]}}})
    with pytest.raises(ValueError, match="both gridded and drawn"):
        check_spec({"base": "quad_x", "grid": {"a.b": [1]}, "draw": {"a.b": {"uniform": [0, 1]}}})
    assert check_spec({"base": "quad_x", "grid": {"a.b": [1, 2], "c.d": [1, 2, 3]}})["flights"] == 6


def test_vehicle_table_changes_the_plant_not_the_controller_model():
    plain = load_scenario("quad_x")
    heavy = load_scenario("quad_x", {"vehicle": {"mass_kg": 3.6,
                                                 "inertia_kg_m2": [0.04, 0.041, 0.042],
                                                 "thrust_max_N": 20.0}})
    assert heavy.vehicle.mass_kg == 3.6 and heavy.vehicle.inertia_kg_m2 == (0.04, 0.041, 0.042)
    assert heavy.vehicle.thrust_max_N == 20.0
    assert heavy.controller == plain.controller  # the controller keeps the file's model
    with pytest.raises(ValueError, match="unknown keys"):
        load_scenario("quad_x", {"vehicle": {"mass": 3.0}})
    with pytest.raises(ValueError, match="mass_kg must be > 0"):
        load_scenario("quad_x", {"vehicle": {"mass_kg": -1.0}})
    with pytest.raises(ValueError, match="3 elements"):
        load_scenario("quad_x", {"vehicle": {"inertia_kg_m2": [0.04, 0.04]}})


def test_failed_flights_are_rows_with_their_error(pool_run):
    out, done = pool_run
    rows = done["rows"]
    assert [r["index"] for r in rows] == list(range(12)) and not done["lost"]
    failed = [r for r in rows if r["status"] != "ok"]
    assert [r["index"] for r in failed] == [2, 5, 8, 11]
    assert all("eps1 must be > 0" in r["error"] for r in failed)
    assert all(r["max_pos_err_after_3s_m"] is not None for r in rows if r["status"] == "ok")
    assert done["summary"]["failed"] == 4
    assert (out / "summary.md").is_file() and "re-fly" in (out / "summary.md").read_text()
    assert read_csv(out / "results.csv") and len(read_parquet(out / "results.parquet")) == 12


def test_dask_local_cluster_gives_the_pools_rows(pool_run, spec_file, tmp_path):
    distributed = require("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        done = run_campaign(campaign.load_spec(spec_file), tmp_path / "dask",
                            scheduler=cluster.scheduler_address, progress=False)
    assert stable(done["rows"]) == stable(pool_run[1]["rows"])
    assert read_csv(tmp_path / "dask" / "results.csv") == read_csv(pool_run[0] / "results.csv")


def group_members(pgid: int) -> list[int]:
    """The live (not zombie) processes of process group ``pgid`` (Linux /proc)."""
    members = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:  # gone meanwhile
            continue
        if int(fields[2]) == pgid and fields[0] != "Z":
            members.append(int(stat.parent.name))
    return members


def wait_group_gone(pgid: int, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while (members := group_members(pgid)):
        assert time.monotonic() < deadline, f"processes {members} of group {pgid} still alive"
        time.sleep(0.02)  # polling /proc, bounded by the deadline


def test_sigkilled_campaign_resumes_to_the_uninterrupted_table(pool_run, spec_file, tmp_path):
    out = tmp_path / "killed"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    proc = subprocess.Popen([sys.executable, "-m", "sitl.cli", "campaign", str(spec_file),
                             "--out", str(out), "--workers", "1", "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env,
                            start_new_session=True)  # its own group: the pool dies with it
    journal = out / "rows.jsonl"
    deadline = time.monotonic() + 60.0
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if journal.is_file() and len(journal.read_text().splitlines()) >= 3:
                break
            time.sleep(0.02)
        assert proc.poll() is None, f"campaign ended before the kill: {proc.stderr.read()}"
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        # the pool's workers hold the directory's lock until they are gone too: a loaded host
        # may not have run their exit yet when the leader has been reaped
        wait_group_gone(proc.pid, timeout_s=10.0)
    finished = len(campaign.read_journal(out))
    assert 3 <= finished < 12, finished
    with pytest.raises(ValueError, match="--resume"):
        run_campaign(campaign.load_spec(spec_file), out, workers=2, progress=False)
    done = run_campaign(campaign.load_spec(spec_file), out, resume=True, workers=2,
                        progress=False)
    assert stable(done["rows"]) == stable(pool_run[1]["rows"])
    assert read_csv(out / "results.csv") == read_csv(pool_run[0] / "results.csv")
    assert read_parquet(out / "results.parquet") == read_parquet(pool_run[0] / "results.parquet")


def test_a_rows_command_reflies_its_figures_bit_for_bit(pool_run, spec_file, tmp_path, capsys):
    row = next(r for r in pool_run[1]["rows"] if r["status"] == "ok" and r["index"] > 0)
    words = shlex.split(row["command"])
    assert words[:2] == ["sitl", "simulate"]
    json_path = tmp_path / "refly.json"
    assert main([*words[1:], "--json", str(json_path)]) == 0
    metrics = json.loads(json_path.read_text())
    for key, value in metrics.items():
        if key not in VOLATILE_KEYS:
            assert row[key] == value, key  # floats compared exactly
    # and the flight alone, in this process, gives the pool worker's row
    assert stable([fly_one(campaign.load_spec(spec_file), row["index"])]) == stable([row])


def test_claim_fractions_and_worst_flights_on_known_rows(tmp_path):
    good = {"max_pos_err_after_3s_m": 5e-4, "pos_err_below_1mm_from_s": 2.5,
            "eta_err_below_1e-2_from_s": 0.9, "q_e_final": 1.0,
            "tau_step_rms_after_3s_Nm": 0.01, "tau_max_after_3s_Nm": 0.4}
    rows = [
        {"index": 0, "status": "ok", "error": "", **good},
        {"index": 1, "status": "ok", "error": "", **good, "max_pos_err_after_3s_m": 2e-3,
         "pos_err_below_1mm_from_s": None},
        {"index": 2, "status": "ok", "error": "", **good, "tau_max_after_3s_Nm": 3.0},
        {"index": 3, "status": "error", "error": "ValueError: boom"},
    ]
    fractions = claim_fractions(rows)
    assert fractions["max_pos_err_after_3s_m"] == 0.5
    assert fractions["pos_err_below_1mm_from_s"] == 0.5
    assert fractions["tau_max_after_3s_Nm"] == 0.5
    assert fractions["q_e_final"] == 0.75
    assert fractions["all"] == 0.25
    assert [r["index"] for r in worst_flights(rows)] == [1, 0, 2]
    spec = check_spec({"base": "quad_x", "flights": 4})
    text = summarize(spec, rows, tmp_path)["text"]
    assert "| 50.0% |" in text and "| all of them | | 25.0% |" in text
    assert "## Failed flights (1" in text and "ValueError: boom" in text


def test_a_resume_may_add_flights_but_not_change_the_spec(pool_run, spec_file, tmp_path):
    spec = campaign.load_spec(spec_file)
    run_campaign(dict(spec, flights=2), tmp_path / "grow", workers=2, progress=False)
    done = run_campaign(dict(spec, flights=4), tmp_path / "grow", resume=True, workers=2,
                        progress=False)
    assert stable(done["rows"]) == stable(pool_run[1]["rows"][:4])
    with pytest.raises(ValueError, match="different campaign"):
        run_campaign(dict(spec, seed=8), tmp_path / "grow", resume=True, progress=False)


def test_one_campaign_at_a_time_writes_a_directory(spec_file, tmp_path):
    spec = check_spec(dict(campaign.load_spec(spec_file), flights=1))
    writing = campaign.Results(tmp_path / "busy", spec, resume=False)  # holds the lock
    with pytest.raises(ValueError, match="another campaign is writing"):
        run_campaign(spec, tmp_path / "busy", resume=True, progress=False)
    writing.finish()
    assert len(run_campaign(spec, tmp_path / "busy", resume=True, progress=False)["rows"]) == 1


def test_without_pyarrow_the_campaign_writes_csv_and_says_so(spec_file, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # import pyarrow raises ImportError
    spec = dict(campaign.load_spec(spec_file), flights=1)
    done = run_campaign(spec, tmp_path / "csv", workers=1, progress=False)
    assert any("pyarrow is not installed" in n for n in done["summary"]["notes"])
    assert not (tmp_path / "csv" / "results.parquet").exists()
    assert len(read_csv(tmp_path / "csv" / "results.csv")) == 1
