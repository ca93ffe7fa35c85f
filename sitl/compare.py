"""``sitl compare``: the same flights under each controller, side by side.

For every scenario named and every controller kind (``autopilot.control.cascade.CONTROLLER_KINDS``,
each with its own default gains unless the scenario gives ``[controller.gains]``), one in-process
flight (``sitl simulate``'s: the same plant, trajectory, disturbances and metrics); the flights run
on a local process pool. Prints per scenario the seed's claims row by row with one column per
controller (``gcs_tools.metrics.comparison_table``), and with matplotlib draws each scenario's
tracking errors together (``compare_SCENARIO.png``: ‖p − p_d‖ against time, log scale).

A name that is a campaign (a built-in of ``sitl.campaigns`` or a campaign spec) is flown
as that campaign once per controller kind (``controller.kind`` set for every flight, each kind on
the base's other settings and its own default gains; ``campaign_flights`` flights each, in
``OUT/campaign-NAME-KIND/``), and its table gives per kind the fraction of flights meeting each
of the seed's claims and the medians of the headline figures.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from autopilot.control.cascade import CONTROLLER_KINDS
from gcs_tools.metrics import comparison_table, compute_metrics
from sitl.runner import run_inprocess
from sitl_plant.scenario import load_scenario


def fly(job: tuple[str, str]) -> tuple[str, str, dict, np.ndarray, np.ndarray]:
    """(scenario, kind) -> (scenario, kind, figures, time_s, tracking error m)."""
    name, kind = job
    scenario = load_scenario(name, {"controller": {"kind": kind}})
    run = run_inprocess(scenario)
    s = run.samples
    metrics = compute_metrics(s, wall_time_s=run.wall_time_s, transport="inprocess",
                              scenario=name)
    error = np.linalg.norm(s["position_m"] - s["target_m"], axis=1)
    return name, kind, metrics, s["time_s"], error


def compare(scenarios: list[str], kinds: list[str] | None = None, out_dir: Path | None = None,
            workers: int | None = None, campaign_flights: int = 40) -> dict[str, dict[str, dict]]:
    """Fly every (scenario, kind); return {scenario: {kind: figures}} and print the tables."""
    kinds = list(CONTROLLER_KINDS) if not kinds else kinds
    unknown = [k for k in kinds if k not in CONTROLLER_KINDS]
    if unknown:
        raise ValueError(f"unknown controller kinds {unknown}: known {list(CONTROLLER_KINDS)}")
    from sitl.campaign import builtin_campaigns, load_spec
    campaigns = [n for n in scenarios if n in builtin_campaigns()
                 or (n.endswith(".toml") and _is_campaign(Path(n)))]
    scenarios = [n for n in scenarios if n not in campaigns]
    for name in scenarios:
        load_scenario(name)  # a bad name fails here, before any flight
    specs = {name: load_spec(name) for name in campaigns}
    jobs = [(name, kind) for name in scenarios for kind in kinds]
    with ProcessPoolExecutor(max_workers=workers or os.cpu_count() or 1) as pool:
        results = list(pool.map(fly, jobs))
    table: dict[str, dict[str, dict]] = {name: {} for name in scenarios}
    curves: dict[str, dict[str, tuple]] = {name: {} for name in scenarios}
    for name, kind, metrics, t, error in results:
        table[name][kind] = metrics
        curves[name][kind] = (t, error)
    for name in scenarios:
        print(f"\nscenario {name}: {load_scenario(name).description}\n")
        print(comparison_table(table[name]))
    if out_dir is not None:
        draw(curves, Path(out_dir))
    for name, spec in specs.items():
        table[name] = compare_campaign(spec, kinds, Path(out_dir or "."), campaign_flights,
                                       workers)
    return table


CAMPAIGN_MEDIANS = ("max_pos_err_after_3s_m", "rms_pos_err_after_5s_m",
                    "tau_step_rms_after_3s_Nm", "tau_max_after_3s_Nm")


def _is_campaign(path: Path) -> bool:
    import tomllib
    with path.open("rb") as f:
        data = tomllib.load(f)
    return "flights" in data or "draw" in data or "grid" in data


def compare_campaign(spec: dict, kinds: list[str], out_dir: Path, flights: int,
                     workers: int | None) -> dict[str, dict]:
    """The campaign once per controller kind; prints and returns {kind: {claim fraction or
    median figure}}."""
    from sitl.campaign import claim_fractions, run_campaign
    from gcs_tools.metrics import SEED_CLAIMS, format_value
    by_kind: dict[str, dict] = {}
    for kind in kinds:
        flown = dict(spec, flights=flights, set={**spec["set"], "controller.kind": kind})
        done = run_campaign(flown, out_dir / f"campaign-{spec['name']}-{kind}", workers=workers,
                            progress=False)
        rows = done["rows"]
        figures = {f"meets {key}": value for key, value in claim_fractions(rows).items()}
        for key in CAMPAIGN_MEDIANS:
            values = [r[key] for r in rows if r["status"] == "ok" and r.get(key) is not None]
            figures[f"median {key}"] = float(np.median(values)) if values else None
        by_kind[kind] = figures
    print(f"\ncampaign {spec['name']} ({flights} flights per controller, base {spec['base']}):\n")
    print("| figure | " + " | ".join(kinds) + " |")
    print("|---|" + "---|" * len(kinds))
    for key in by_kind[kinds[0]]:
        cells = []
        for kind in kinds:
            value = by_kind[kind][key]
            cells.append(f"{100 * value:.0f} %" if key.startswith("meets") else
                         format_value(value))
        claim = next((c for c in SEED_CLAIMS if f"meets {c.key}" == key), None)
        label = f"`{key}` ({claim.op} {claim.limit:g})" if claim else f"`{key}`"
        print(f"| {label} | " + " | ".join(cells) + " |")
    return by_kind


def draw(curves: dict[str, dict[str, tuple]], out_dir: Path) -> list[Path]:
    """compare_SCENARIO.png per scenario (matplotlib; nothing when it is missing)."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("sitl compare: matplotlib missing (the report extra): no pictures")
        return []
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, by_kind in curves.items():
        fig, ax = plt.subplots(figsize=(9, 4.5))
        for kind, (t, error) in by_kind.items():
            ax.semilogy(t, np.maximum(error, 1e-7), label=kind, lw=1.0)
        ax.axhline(1e-3, color="k", ls=":", lw=0.8, label="the seed's 1 mm")
        ax.set_xlabel("t (s)")
        ax.set_ylabel("‖p − p_d‖ (m)")
        ax.set_title(f"tracking error, scenario {name}")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
        path = out_dir / f"compare_{Path(name).stem}.png"
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
        print(f"wrote {path}")
    return paths
