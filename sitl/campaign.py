"""Campaigns: many in-process flights of one base scenario, with what varies drawn or gridded.

A campaign spec is a TOML file (built-ins in ``sitl/campaigns/``, named by their stem)::

    description = "..."
    base = "quad_x"            # the scenario every flight starts from (a name or a path)
    flights = 1000             # default: the size of the grid (1 without one)
    seed = 2026                # the master seed
    duration_s = 20.0          # optional: overrides the base's
    fast = "auto"              # optional: the compiled path where it can fly (default), true
                               # (refuse a flight it cannot), false (the pure-Python reference)

    [set]                      # optional: the same value for every flight
    "controller.eps1" = 0.1

    [grid]                     # optional: flight i takes point i % N of the grid's product
    "controller.eps1" = [0.02, 0.05, 0.1]        #   (the last key varies fastest)
    "controller.eps2_rad_s" = [0.5, 1.0]

    [draw]                     # optional: one draw per flight and key, in the order written
    "vehicle.mass_kg" = { scale_uniform = [0.8, 1.2] }   # the base value times U(lo, hi)
    "disturbance.scale" = { uniform = [0.5, 10.0] }      # U(lo, hi); lo, hi may be lists
    "controller.rho1" = { normal = [5.0, 0.5] }          # N(mu, sigma)
    "plant.actuator" = { choice = ["ideal", "quad_x"] }
    "sensors.seed" = { integers = [0, 1000000] }         # lo <= n < hi

Keys are the dotted keys of ``sitl simulate --set`` (``vehicle.*`` is the scenario's
``[vehicle]`` table: the plant differs from its file, the controller keeps the file's model).
``scale_uniform`` of a list draws one factor per element. Flight i's values come from
``numpy.random.Generator(PCG64(SeedSequence([seed, i])))`` and the grid point ``i % N``: a
flight's overrides depend on (spec, i) alone, so a flight re-flies on its own with the command
its row gives (``sitl simulate --scenario BASE --set k=v ...``, floats written exactly).

Each flight (``fly_one``) is the code of ``sitl simulate``: the overrides are written as
``--set`` texts, parsed by ``parse_override``, loaded with ``load_scenario`` and flown with
``run_inprocess`` (``fast``: its rows are the same bit for bit on either path; the row's
``compiled`` says which flew it); a flight that raises gives a row with its error. The flights are mapped over
a local process pool (``concurrent.futures``) or a Dask cluster (``distributed.Client``), the
same function either way.

Outputs in the campaign's directory:

- ``rows.jsonl``: the journal, one line per finished flight, fsynced as it comes (a kill loses
  no finished flight; ``resume`` reads it and flies only the rest); ``spec.json`` beside it
- ``results.csv``: the table, a row appended (and fsynced) per flight, sorted by flight at the end
- ``results.parquet``: the same table (pyarrow), rewritten atomically every ``PARQUET_EVERY``
  rows and at the end; ``lock``: held (flock) while a campaign writes the directory
- ``summary.md`` and pictures (matplotlib): per seed claim the fraction of flights meeting it,
  distributions of the headline metrics, each varied value against the max error, the worst
  flights with their re-fly commands; with a varied loop gain, SPEC §4's bound (gain × T = 2)
"""

from __future__ import annotations

import csv
import fcntl
import io
import itertools
import json
import math
import os
import shlex
import sys
import time
import tomllib
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Callable, Iterable, Iterator

import numpy as np

CAMPAIGN_DIR = Path(__file__).parent / "campaigns"
DRAW_KINDS = ("uniform", "normal", "choice", "scale_uniform", "integers")
SPEC_KEYS = ("description", "base", "flights", "seed", "duration_s", "set", "grid", "draw",
             "fast")
PARQUET_EVERY = 50
"""Rows between rewrites of results.parquet (the CSV and the journal take every row)."""
HEADLINE_METRICS = ("max_pos_err_after_3s_m", "rms_pos_err_after_5s_m",
                    "tau_step_rms_after_3s_Nm", "tau_max_after_3s_Nm", "tilt_max_deg",
                    "pos_err_below_1mm_from_s")
WORST_BY = "max_pos_err_after_3s_m"
VOLATILE_KEYS = ("wall_time_s",)
"""Row entries that differ between two flights of the same overrides (compare without them)."""


# --- the spec ---------------------------------------------------------------------------------

def builtin_campaigns() -> list[str]:
    return sorted(p.stem for p in CAMPAIGN_DIR.glob("*.toml"))


def load_spec(name_or_path: str | Path) -> dict:
    """A campaign spec (a built-in name or a .toml path) as a plain, checked dict."""
    text = str(name_or_path)
    path = CAMPAIGN_DIR / f"{text}.toml"
    if text.endswith(".toml") or not path.is_file():
        path = Path(text)
    if not path.is_file():
        raise FileNotFoundError(f"no campaign {text!r}: not a file, and not one of the built-in "
                                f"campaigns ({', '.join(builtin_campaigns())})")
    with path.open("rb") as f:
        try:
            data = tomllib.load(f)
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"campaign {path}: {exc}") from None
    base = str(data.get("base", ""))
    if base.endswith(".toml") and not Path(base).is_absolute():
        data["base"] = str((path.parent / base).resolve())  # relative to the spec's file
    data.setdefault("name", path.stem)
    return check_spec(data)


def check_spec(spec: dict) -> dict:
    """Fill the defaults and refuse what would fail every flight (unknown keys, bad draws)."""
    spec = dict(spec)
    name = spec.get("name", "campaign")
    unknown = sorted(set(spec) - set(SPEC_KEYS) - {"name"})
    if unknown:
        raise ValueError(f"campaign {name}: unknown keys {unknown} (expected {list(SPEC_KEYS)})")
    if "base" not in spec:
        raise ValueError(f"campaign {name}: 'base' (the scenario) is missing")
    for table in ("set", "grid", "draw"):
        spec[table] = dict(spec.get(table, {}))
    for key, values in spec["grid"].items():
        if not isinstance(values, list) or not values:
            raise ValueError(f"campaign {name}: grid {key!r} must be a non-empty list")
    for key, draw in spec["draw"].items():
        if not isinstance(draw, dict) or len(draw) != 1 or next(iter(draw)) not in DRAW_KINDS:
            raise ValueError(f"campaign {name}: draw {key!r} must be one of "
                             f"{{kind = args}} with kind in {list(DRAW_KINDS)}, got {draw!r}")
        kind, args = next(iter(draw.items()))
        if kind != "choice" and (not isinstance(args, list) or len(args) != 2):
            raise ValueError(f"campaign {name}: draw {key!r}: {kind} takes [a, b], got {args!r}")
        if kind == "choice" and (not isinstance(args, list) or not args):
            raise ValueError(f"campaign {name}: draw {key!r}: choice takes a non-empty list")
    clash = sorted(set(spec["grid"]) & set(spec["draw"]))
    if clash:
        raise ValueError(f"campaign {name}: keys both gridded and drawn: {clash}")
    spec.setdefault("flights", grid_size(spec))
    spec.setdefault("seed", 0)
    spec.setdefault("description", "")
    spec.setdefault("fast", "auto")
    if spec["fast"] not in (True, False, "auto"):
        raise ValueError(f"campaign {name}: fast must be true, false or \"auto\", got "
                         f"{spec['fast']!r}")
    for key in ("flights", "seed"):
        if not isinstance(spec[key], int) or isinstance(spec[key], bool) or spec[key] < 0:
            raise ValueError(f"campaign {name}: {key} must be a whole number >= 0")
    return spec


def grid_size(spec: dict) -> int:
    return math.prod(len(v) for v in spec["grid"].values())


def varied_keys(spec: dict) -> list[str]:
    return [*spec["grid"], *spec["draw"]]


# --- one flight's overrides -------------------------------------------------------------------

def _base_values(spec: dict) -> dict:
    """The base scenario's merged tables, with its vehicle's fields under ``vehicle``."""
    from sitl_plant.scenario import load_scenario, load_scenario_data
    _, data = load_scenario_data(spec["base"])
    vehicle = load_scenario(spec["base"]).vehicle
    tables = dict(data)
    tables["vehicle"] = {**{k: getattr(vehicle, k) for k in vehicle.__dataclass_fields__},
                         **data.get("vehicle", {})}
    return tables


def _lookup(tables: dict, key: str):
    node = tables
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            raise ValueError(f"scale_uniform {key!r}: the base scenario has no value to scale")
        node = node[part]
    return node


def _plain(value):
    """numpy scalars and arrays as Python floats, ints and lists (TOML-writable)."""
    if isinstance(value, np.ndarray):
        return [_plain(v) for v in value.tolist()]
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    return value


def flight_overrides(spec: dict, index: int, base_tables: dict | None = None) -> dict:
    """Flight ``index``'s values: dotted key -> value ([set], the grid point, the draws, and
    ``duration_s``), a function of (spec, index) alone."""
    out = dict(spec["set"])
    if "duration_s" in spec:
        out["duration_s"] = float(spec["duration_s"])
    if spec["grid"]:
        points = list(itertools.product(*spec["grid"].values()))
        out.update(zip(spec["grid"], points[index % len(points)]))
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([spec["seed"], index])))
    for key, draw in spec["draw"].items():
        kind, args = next(iter(draw.items()))
        if kind == "uniform":
            value = rng.uniform(np.asarray(args[0], float), np.asarray(args[1], float))
        elif kind == "normal":
            value = rng.normal(np.asarray(args[0], float), np.asarray(args[1], float))
        elif kind == "integers":
            value = rng.integers(int(args[0]), int(args[1]))
        elif kind == "choice":
            value = args[int(rng.integers(len(args)))]
        else:  # scale_uniform
            if base_tables is None:
                base_tables = _base_values(spec)
            base = np.asarray(_lookup(base_tables, key), float)
            value = base * rng.uniform(float(args[0]), float(args[1]), size=base.shape)
        out[key] = _plain(value)
    return out


def toml_value(value) -> str:
    """A value as TOML text that parses back to the same value (floats by repr: bit exact)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {toml_value(v)}" for k, v in value.items()) + " }"
    raise ValueError(f"cannot write {value!r} as a TOML value")


def set_texts(overrides: dict) -> list[str]:
    """``--set`` texts for the overrides (``sitl simulate --set TEXT``)."""
    return [f"{key}={toml_value(value)}" for key, value in overrides.items()]


def refly_command(base: str, overrides: dict) -> str:
    words = ["sitl", "simulate", "--scenario", str(base), "--no-truth-run"]
    for text in set_texts(overrides):
        words += ["--set", text]
    return shlex.join(words)


# --- one flight -------------------------------------------------------------------------------

def _value_columns(overrides: dict, keys: Iterable[str]) -> dict:
    """The varied values as table cells: scalars as they are, lists one cell per element."""
    cells = {}
    for key in keys:
        value = overrides.get(key)
        if isinstance(value, list):
            cells.update({f"{key}[{j}]": v for j, v in enumerate(value)})
        else:
            cells[key] = value
    return cells


def fly_one(spec: dict, index: int) -> dict:
    """Flight ``index`` of the campaign: its row (index, status, error, the varied values, every
    figure of ``sitl simulate``, the loop gains × period, claims met, the re-fly command).
    Pure: the row depends on (spec, index) alone, but for wall_time_s. Never raises for a bad
    flight: the row carries the error."""
    from autopilot.control.cascade import Cascade
    from gcs_tools.metrics import SEED_CLAIMS, compute_metrics
    from sitl.runner import run_inprocess
    from sitl_plant.scenario import load_scenario, merge_tables, parse_override
    row: dict = {"index": index, "status": "ok", "error": ""}
    try:
        overrides = flight_overrides(spec, index)
    except Exception as exc:  # a bad draw: this flight's row says so
        row.update(status="error", error=f"{type(exc).__name__}: {exc}", command="")
        return row
    row.update(_value_columns(overrides, varied_keys(spec)))
    row["command"] = refly_command(spec["base"], overrides)
    try:
        merged: dict = {}
        for text in set_texts(overrides):  # the CLI's own path: the texts, parsed
            merged = merge_tables(merged, parse_override(text))
        scenario = load_scenario(spec["base"], merged or None)
        cascade = Cascade(scenario.controller)
        result = run_inprocess(scenario, fast=spec.get("fast", "auto"))
        metrics = compute_metrics(result.samples, wall_time_s=result.wall_time_s,
                                  transport=result.transport, scenario=scenario.name)
    except Exception as exc:
        row.update(status="error", error=f"{type(exc).__name__}: {exc}")
        return row
    row.update(metrics)
    row["compiled"] = result.compiled
    row["position_loop_gain_T"] = cascade.position.loop_gain_times_period(
        1.0 / scenario.controller.position_hz)
    row["attitude_loop_gain_T"] = cascade.attitude.loop_gain_times_period(
        1.0 / scenario.controller.attitude_hz)
    for claim in SEED_CLAIMS:
        row[f"meets:{claim.key}"] = claim.passed(metrics)
    row["meets_all"] = all(row[f"meets:{c.key}"] for c in SEED_CLAIMS)
    return row


# --- executors: the same function mapped locally or on Dask -----------------------------------

def _local_rows(spec: dict, indices: list[int], workers: int | None) -> Iterator:
    """(index, row or exception) as the flights finish, on a local process pool."""
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = {pool.submit(fly_one, spec, i): i for i in indices}
        try:
            for future in as_completed(futures):
                try:
                    yield futures[future], future.result()
                except Exception as exc:  # the worker died (BrokenProcessPool)
                    yield futures[future], exc
        finally:
            for future in futures:
                future.cancel()


def _dask_rows(spec: dict, indices: list[int], scheduler: str) -> Iterator:
    try:
        from distributed import Client, as_completed as dask_completed
    except ImportError:
        raise RuntimeError("--scheduler needs Dask: pip install 'smc-quad-sitl[cluster]'") from None
    with Client(scheduler) as client:
        futures = client.map(fly_one, [spec] * len(indices), indices, pure=False)
        index_of = {f.key: i for f, i in zip(futures, indices)}
        try:
            for future in dask_completed(futures):
                try:
                    yield index_of[future.key], future.result()
                except Exception as exc:  # a lost worker (KilledWorker) or a cancelled flight
                    yield index_of[future.key], exc
        finally:
            client.cancel(futures)


# --- results ----------------------------------------------------------------------------------

def read_journal(out: Path) -> list[dict]:
    """The finished rows in ``out/rows.jsonl`` (a torn last line, from a kill, is dropped)."""
    path = out / "rows.jsonl"
    rows = []
    if path.is_file():
        for line in path.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return rows


def columns_of(rows: list[dict]) -> list[str]:
    """Every key any row has, in first-seen order, with the command last."""
    cols: dict[str, None] = {}
    for row in sorted(rows, key=lambda r: r["status"] != "ok"):  # a full row sets the order
        cols.update(dict.fromkeys(row))
    cols.pop("command", None)
    return [*cols, "command"]


def _csv_cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    return str(value)


def write_csv(path: Path, rows: list[dict], columns: list[str]) -> None:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow([_csv_cell(row.get(c)) for c in columns])
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(buf.getvalue())
    os.replace(tmp, path)


def write_parquet(path: Path, rows: list[dict], columns: list[str]) -> bool:
    """The rows as Parquet, atomically (False: pyarrow is not installed)."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return False
    table = {}
    for c in columns:
        values = [row.get(c) for row in rows]
        kinds = {type(v) for v in values if v is not None}
        if kinds and kinds <= {int, float} and kinds != {int}:
            values = [None if v is None else float(v) for v in values]
        elif len(kinds) > 1:
            values = [None if v is None else str(v) for v in values]
        table[c] = values
    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(pa.table(table), tmp)
    os.replace(tmp, path)
    return True


class Results:
    """The campaign's directory: the journal and CSV appended per row (fsynced), the Parquet
    rewritten every ``PARQUET_EVERY`` rows, all three rebuilt sorted at the end."""

    def __init__(self, out: Path, spec: dict, resume: bool) -> None:
        self.out = out
        out.mkdir(parents=True, exist_ok=True)
        self._lock = open(out / "lock", "w")  # one campaign at a time writes here
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._lock.close()
            raise ValueError(f"{out}: another campaign is writing there now") from None
        spec_path = out / "spec.json"
        spec_text = json.dumps(spec, indent=2, sort_keys=True) + "\n"
        self.rows = read_journal(out)
        if self.rows and not resume:
            raise ValueError(f"{out} holds a campaign already: --resume it, or give another --out")
        if resume and spec_path.is_file():
            # a flight depends on (spec, index) alone: a resume may ask for more flights
            before = {k: v for k, v in json.loads(spec_path.read_text()).items() if k != "flights"}
            if before != {k: v for k, v in json.loads(spec_text).items() if k != "flights"}:
                raise ValueError(f"{out} holds a different campaign (spec.json differs beyond "
                                 "the number of flights); give another --out")
        spec_path.write_text(spec_text)
        # drop duplicates (none expected) and keep the journal exactly the rows read
        by_index = {r["index"]: r for r in self.rows}
        self.rows = [by_index[i] for i in sorted(by_index)]
        self.columns = columns_of(self.rows) if self.rows else None
        self._journal = open(out / "rows.jsonl", "w" if not resume else "a")
        if resume:
            self._rewrite_journal()
        self._csv = None
        self._rebuild_csv()
        self.has_parquet = write_parquet(out / "results.parquet", self.rows,
                                         self.columns or ["index"])
        self._since_parquet = 0

    def _rewrite_journal(self) -> None:
        self._journal.close()
        tmp = self.out / "rows.jsonl.tmp"
        tmp.write_text("".join(json.dumps(r) + "\n" for r in self.rows))
        os.replace(tmp, self.out / "rows.jsonl")
        self._journal = open(self.out / "rows.jsonl", "a")

    def _rebuild_csv(self) -> None:
        if self._csv is not None:
            self._csv.close()
        if self.columns:
            write_csv(self.out / "results.csv", self.rows, self.columns)
            self._csv = open(self.out / "results.csv", "a", newline="")
        else:
            self._csv = None

    def done(self) -> set[int]:
        return {r["index"] for r in self.rows}

    def add(self, row: dict) -> None:
        self._journal.write(json.dumps(row) + "\n")
        self._journal.flush()
        os.fsync(self._journal.fileno())
        self.rows.append(row)
        if self.columns is None or (row["status"] == "ok" and not set(row) <= set(self.columns)):
            self.columns = columns_of(self.rows)  # the first full row sets the columns
            self._rebuild_csv()
        else:
            csv.writer(self._csv, lineterminator="\n").writerow(
                [_csv_cell(row.get(c)) for c in self.columns])
            self._csv.flush()
            os.fsync(self._csv.fileno())
        self._since_parquet += 1
        if self.has_parquet and self._since_parquet >= PARQUET_EVERY:
            write_parquet(self.out / "results.parquet", self.rows, self.columns)
            self._since_parquet = 0

    def close(self) -> None:
        """Close the files and release the directory (an interrupted run: the journal stands)."""
        for f in (self._journal, self._csv, self._lock):
            if f is not None:
                f.close()

    def finish(self) -> list[dict]:
        """Sort everything by flight, rewrite the CSV and Parquet; the sorted rows."""
        self.rows.sort(key=lambda r: r["index"])
        self._rewrite_journal()
        self._journal.close()
        self.columns = columns_of(self.rows) if self.rows else ["index"]
        self._rebuild_csv()
        if self._csv is not None:
            self._csv.close()
        write_parquet(self.out / "results.parquet", self.rows, self.columns)
        self._lock.close()  # releases the lock
        return self.rows


# --- progress ---------------------------------------------------------------------------------

class Progress:
    """tqdm's bar (flights done, failures, ETA) when installed, else a line every 10 s."""

    def __init__(self, total: int, done: int, stream=sys.stderr) -> None:
        self.total, self.done, self.failed, self.stream = total, done, 0, stream
        self.start, self.last = time.monotonic(), 0.0
        self.first = done
        try:
            from tqdm import tqdm
            self.bar = tqdm(total=total, initial=done, unit="flight", file=stream,
                            dynamic_ncols=True)
        except ImportError:
            self.bar = None

    def update(self, failed: bool) -> None:
        self.done += 1
        self.failed += failed
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix(failed=self.failed, refresh=False)
            return
        now = time.monotonic()
        if now - self.last >= 10.0 or self.done == self.total:
            self.last = now
            rate = (self.done - self.first) / max(now - self.start, 1e-9)
            eta = (self.total - self.done) / rate if rate > 0 else float("inf")
            print(f"campaign: {self.done}/{self.total} flights, {self.failed} failed, "
                  f"ETA {eta:.0f} s", file=self.stream, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


# --- the run ----------------------------------------------------------------------------------

def run_campaign(spec: dict, out: str | Path, *, resume: bool = False, scheduler: str | None = None,
                 workers: int | None = None, progress: bool = True,
                 on_row: Callable[[dict], None] | None = None) -> dict:
    """Fly the campaign's flights not yet in ``out`` and write the results and the summary.

    scheduler : a Dask scheduler address (``tcp://HOST:PORT``); None: a local process pool of
        ``workers`` processes (default every CPU this process may use).
    Returns {"rows": sorted rows, "lost": flights whose worker died (fly them with resume),
    "wall_time_s", "summary": summarize()'s dict}.
    """
    spec = check_spec(spec)
    out = Path(out)
    results = Results(out, spec, resume)
    todo = [i for i in range(spec["flights"]) if i not in results.done()]
    if workers is None and scheduler is None:
        workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    bar = Progress(spec["flights"], spec["flights"] - len(todo)) if progress else None
    lost: list[int] = []
    start = time.perf_counter()
    source = (_dask_rows(spec, todo, scheduler) if scheduler
              else _local_rows(spec, todo, workers))
    try:
        for index, row in (source if todo else ()):
            if isinstance(row, BaseException):
                lost.append(index)
                continue
            results.add(row)
            if on_row is not None:
                on_row(row)
            if bar is not None:
                bar.update(row["status"] != "ok")
    except BaseException:
        results.close()
        raise
    finally:
        source.close()  # cancels the flights not started (Ctrl-C)
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - start
    rows = results.finish()
    summary = summarize(spec, rows, out)
    if not results.has_parquet:
        summary["notes"].append("pyarrow is not installed: results.csv only "
                                "(pip install 'smc-quad-sitl[campaign]')")
    return {"rows": rows, "lost": sorted(lost), "wall_time_s": wall, "summary": summary}


# --- the summary ------------------------------------------------------------------------------

def claim_fractions(rows: list[dict]) -> dict[str, float]:
    """Per seed claim, the fraction of all flights (failed ones count as not meeting) that
    meet it; ``all`` for every claim at once."""
    from gcs_tools.metrics import SEED_CLAIMS
    n = len(rows)
    out = {c.key: sum(1 for r in rows if r["status"] == "ok" and c.passed(r)) / n if n else 0.0
           for c in SEED_CLAIMS}
    out["all"] = (sum(1 for r in rows if r["status"] == "ok"
                      and all(c.passed(r) for c in SEED_CLAIMS)) / n if n else 0.0)
    return out


def worst_flights(rows: list[dict], count: int = 10) -> list[dict]:
    """The flights that flew, by ``WORST_BY``, largest first (None, never measured, first)."""
    ok = sorted((r for r in rows if r["status"] == "ok"),
                key=lambda r: -math.inf if r.get(WORST_BY) is None else -r[WORST_BY])
    return ok[:count]


def _numeric_columns(rows: list[dict], spec: dict) -> list[str]:
    """The varied values' columns that hold numbers."""
    cols = []
    for col in columns_of(rows) if rows else []:
        if col.split("[")[0] in varied_keys(spec):
            values = [r.get(col) for r in rows if r["status"] == "ok"]
            if values and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                              for v in values):
                cols.append(col)
    return cols


def summarize(spec: dict, rows: list[dict], out: Path) -> dict:
    """Write ``summary.md`` (and the pictures, with matplotlib); the figures as a dict."""
    from gcs_tools.metrics import SEED_CLAIMS, format_value
    fractions = claim_fractions(rows)
    failed = [r for r in rows if r["status"] != "ok"]
    lines = [f"# Campaign {spec.get('name', '')}: {spec.get('description', '')}".rstrip(": "), "",
             f"{len(rows)} flights of `{spec['base']}` (master seed {spec['seed']}), "
             f"{len(failed)} failed (raised).", "",
             "| seed claim | limit | flights meeting it |", "|---|---|---|"]
    for c in SEED_CLAIMS:
        lines.append(f"| `{c.key}` ({c.seed_says}) | {c.op} {c.limit:g} | "
                     f"{fractions[c.key]:.1%} |")
    lines.append(f"| all of them | | {fractions['all']:.1%} |")
    lines += ["", f"## The worst flights (by `{WORST_BY}`)", "",
              f"| flight | `{WORST_BY}` | seed claims | re-fly |", "|---|---|---|---|"]
    for r in worst_flights(rows):
        lines.append(f"| {r['index']} | {format_value(r.get(WORST_BY))} | "
                     f"{'all met' if r.get('meets_all') else 'not all met'} | "
                     f"`{r.get('command', '')}` |")
    if failed:
        lines += ["", f"## Failed flights ({len(failed)}; the first 10)", "",
                  "| flight | error | re-fly |", "|---|---|---|"]
        for r in failed[:10]:
            lines.append(f"| {r['index']} | {r['error']} | `{r.get('command', '')}` |")
    notes: list[str] = []
    pictures = _pictures(spec, rows, out, notes)
    if pictures:
        lines += ["", "## Pictures", ""] + [f"![{p.stem}]({p.name})" for p in pictures]
    if notes:
        lines += ["", *notes]
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    return {"fractions": fractions, "failed": len(failed), "pictures": pictures, "notes": notes,
            "text": "\n".join(lines)}


def _pictures(spec: dict, rows: list[dict], out: Path, notes: list[str]) -> list[Path]:
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        notes.append("matplotlib is not installed: no pictures")
        return []
    ok = [r for r in rows if r["status"] == "ok"]
    if not ok:
        return []
    paths = []
    metrics = [m for m in HEADLINE_METRICS if any(r.get(m) is not None for r in ok)]
    fig, axes = plt.subplots(1, len(metrics), figsize=(3.2 * len(metrics), 3.0), squeeze=False)
    for ax, m in zip(axes[0], metrics):
        values = np.array([r[m] for r in ok if r.get(m) is not None], float)
        positive = values[values > 0]
        if positive.size and positive.max() / max(positive.min(), 1e-300) > 100:
            ax.hist(np.log10(positive), bins=30)
            ax.set_xlabel(f"log10 {m}", fontsize=7)
        else:
            ax.hist(values, bins=30)
            ax.set_xlabel(m, fontsize=7)
        ax.set_title(f"{values.size} of {len(ok)}", fontsize=7)
    fig.tight_layout()
    paths.append(out / "metrics_hist.png")
    fig.savefig(paths[-1], dpi=90)
    plt.close(fig)
    cols = _numeric_columns(rows, spec)
    if cols:
        ncols = min(len(cols), 4)
        nrows = -(-len(cols) // ncols)
        fig, axes = plt.subplots(nrows, ncols, figsize=(3.2 * ncols, 3.0 * nrows),
                                 squeeze=False)
        for ax in axes.flat[len(cols):]:
            ax.set_visible(False)
        for ax, col in zip(axes.flat, cols):
            pts = [(r[col], r[WORST_BY]) for r in ok if r.get(WORST_BY) is not None]
            if pts:
                x, y = np.array(pts, float).T
                ax.scatter(x, y, s=6)
                if (y > 0).all():
                    ax.set_yscale("log")
            ax.set_xlabel(col, fontsize=7)
            ax.set_ylabel(WORST_BY, fontsize=7)
        fig.tight_layout()
        paths.append(out / "varied_vs_max_error.png")
        fig.savefig(paths[-1], dpi=90)
        plt.close(fig)
    gains = [("position_loop_gain_T", "u1_step_rms_after_3s_N", "(k2 + ρ1/ε1) T_pos"),
             ("attitude_loop_gain_T", "tau_step_rms_after_3s_Nm", "max (K_Ω + ρ2/ε2) T_att / J")]
    varying = [g for g in gains if len({r.get(g[0]) for r in ok}) > 1]
    if varying:  # SPEC §4: above 2 the sampled boundary layer chatters
        fig, axes = plt.subplots(1, len(varying), figsize=(4.5 * len(varying), 3.5),
                                 squeeze=False)
        for ax, (gain, chatter, label) in zip(axes[0], varying):
            other = next(g[0] for g in gains if g[0] != gain)
            for calm, style in ((True, dict(color="C0", label=f"{other} < 2")),
                                (False, dict(color="0.6", label=f"{other} >= 2"))):
                pts = np.array([(r[gain], r[chatter]) for r in ok
                                if r.get(gain) is not None and r.get(chatter) is not None
                                and (r.get(other, 0.0) < 2.0) == calm], float).reshape(-1, 2)
                if pts.size:
                    ax.scatter(pts[:, 0], pts[:, 1], s=10, **style)
            if all(r.get(chatter, 1.0) is None or r.get(chatter, 1.0) > 0 for r in ok):
                ax.set_yscale("log")
            ax.axvline(2.0, color="red", linestyle="--", label="SPEC §4 bound: gain × T = 2")
            ax.set_xlabel(label, fontsize=8)
            ax.set_ylabel(chatter, fontsize=8)
            ax.legend(fontsize=7)
        fig.tight_layout()
        paths.append(out / "loop_gain_bound.png")
        fig.savefig(paths[-1], dpi=90)
        plt.close(fig)
    return paths
