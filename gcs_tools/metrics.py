"""Figures of a run, computed from its samples, and the table of the seed's claims.

Every figure is a float in SI units, or None where a level is never reached. "after X s" means
over the samples with t ≥ X. "below L from" is the earliest sample time after which the signal
stays below L to the end of the run. Step figures are over consecutive attitude steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

METRIC_KEYS = (
    "max_pos_err_after_3s_m", "rms_pos_err_after_5s_m", "pos_err_below_1mm_from_s",
    "eta_err_below_1e-2_from_s", "q_e_final", "u1_min_N", "u1_max_N", "tau_max_after_3s_Nm",
    "tau_step_rms_after_3s_Nm", "u1_step_rms_after_3s_N", "sim_time_s", "wall_time_s",
    "transport", "scenario",
)
ROTOR_METRIC_KEYS = ("rotor_cmd_min_N", "rotor_cmd_max_N", "tilt_max_deg")
"""Added when the samples carry the rotor commands (the in-process runner): the commands sent
to the rotors over the whole run, and the largest tilt of the body z axis from the vertical."""
ESTIMATOR_METRIC_KEYS = ("est_pos_err_rms_m", "est_pos_err_max_m", "est_pos_err_rms_after_5s_m",
                         "est_att_err_rms_deg", "nees_position_mean", "nees_attitude_mean",
                         "gps_err_rms_after_5s_m")
"""Added when the controller flew on the estimate (``eskf``): the estimate against the true
state over the whole run (position RMS and max of |p − p̂|, RMS after 5 s, attitude RMS of
|δθ|), and the normalised estimation error squared averaged over the run (position and
attitude, 3 degrees of freedom each: a consistent filter averages 3). All from the estimator's
start: a ground alignment has no estimate to judge. With a GPS (in-process runs), the receiver's
own position error |e| RMS over the fixes measured after 5 s: what a flight on GPS is judged
against."""


def below_from(time_s: np.ndarray, signal: np.ndarray, level: float) -> float | None:
    """Earliest t after which ``signal`` stays below ``level``; None if it ends above it."""
    above = np.flatnonzero(~(signal < level))
    if above.size == 0:
        return float(time_s[0])
    last = above[-1]
    if last == signal.size - 1:
        return None
    return float(time_s[last + 1])


def fmean(x: np.ndarray) -> float | None:
    return float(np.mean(x)) if x.size else None


def compute_metrics(samples: dict[str, np.ndarray], *, wall_time_s: float, transport: str,
                    scenario: str) -> dict:
    t = samples["time_s"]
    pos_err = np.linalg.norm(samples["position_m"] - samples["target_m"], axis=1)
    eta = np.linalg.norm(samples["eta_e"], axis=1)
    tau = samples["torque_Nm"]
    u1 = samples["thrust_N"]
    after3 = t >= 3.0
    after5 = t >= 5.0
    # step k compares sample k with k-1; keep the steps that end after 3 s
    step_after3 = after3[1:]
    tau_steps = np.linalg.norm(np.diff(tau, axis=0), axis=1)[step_after3]
    u1_steps = np.abs(np.diff(u1))[step_after3]

    def fmax(x):
        return float(np.max(x)) if x.size else None

    def frms(x):
        return float(np.sqrt(np.mean(np.square(x)))) if x.size else None

    extra = {}
    if "rotor_N" in samples:
        x, y = samples["attitude"][:, 0], samples["attitude"][:, 1]
        cos_tilt = np.clip(1.0 - 2.0 * (x * x + y * y), -1.0, 1.0)
        extra = {"rotor_cmd_min_N": float(np.min(samples["rotor_N"])),
                 "rotor_cmd_max_N": float(np.max(samples["rotor_N"])),
                 "tilt_max_deg": float(np.degrees(np.max(np.arccos(cos_tilt))))}
    if "est_error_position_m" in samples:
        # from the estimator's start (NaN before: a ground alignment in progress)
        started = np.isfinite(samples["nees_position"])
        est_err = np.linalg.norm(samples["est_error_position_m"][started], axis=1)
        att_err = np.linalg.norm(samples["est_error_attitude_rad"][started], axis=1)
        if "gps_error_m" in samples:
            e = np.linalg.norm(samples["gps_error_m"], axis=1)
            extra["gps_err_rms_after_5s_m"] = frms(e[samples["gps_error_time_s"] >= 5.0])
        extra.update({"est_pos_err_rms_m": frms(est_err), "est_pos_err_max_m": fmax(est_err),
                      "est_pos_err_rms_after_5s_m": frms(est_err[after5[started]]),
                      "est_att_err_rms_deg": (None if not att_err.size
                                              else float(np.degrees(frms(att_err)))),
                      "nees_position_mean": fmean(samples["nees_position"][started]),
                      "nees_attitude_mean": fmean(samples["nees_attitude"][started])})
    return {
        "max_pos_err_after_3s_m": fmax(pos_err[after3]),
        "rms_pos_err_after_5s_m": frms(pos_err[after5]),
        "pos_err_below_1mm_from_s": below_from(t, pos_err, 1e-3),
        "eta_err_below_1e-2_from_s": below_from(t, eta, 1e-2),
        "q_e_final": float(samples["q_e"][-1]),
        "u1_min_N": float(np.min(u1)),
        "u1_max_N": float(np.max(u1)),
        "tau_max_after_3s_Nm": fmax(np.linalg.norm(tau[after3], axis=1)),
        "tau_step_rms_after_3s_Nm": frms(tau_steps),
        "u1_step_rms_after_3s_N": frms(u1_steps),
        "sim_time_s": float(t[-1] - t[0]),
        "wall_time_s": float(wall_time_s),
        "transport": transport,
        "scenario": scenario,
        **extra,
    }


@dataclass(frozen=True)
class Claim:
    """One of the seed's claims as an acceptance figure: metric <op> limit."""

    key: str
    op: str  # "<=" or ">="
    limit: float
    seed_says: str

    def passed(self, metrics: dict) -> bool:
        value = metrics.get(self.key)
        if value is None:
            return False
        return value <= self.limit if self.op == "<=" else value >= self.limit


SEED_CLAIMS = (
    Claim("max_pos_err_after_3s_m", "<=", 1.0e-3, "position error ~1e-3 m ..."),
    Claim("pos_err_below_1mm_from_s", "<=", 3.0, "... within about 2-3 s"),
    Claim("eta_err_below_1e-2_from_s", "<=", 1.2, "eta_e near zero within about 1 s"),
    Claim("q_e_final", ">=", 0.9999, "q_e converges to 1"),
    Claim("tau_step_rms_after_3s_Nm", "<=", 0.1, "smooth torques (no chattering)"),
    Claim("tau_max_after_3s_Nm", "<=", 1.0, "bounded torques"),
)


def claims_passed(metrics: dict) -> bool:
    return all(c.passed(metrics) for c in SEED_CLAIMS)


def format_value(value) -> str:
    if value is None:
        return "never"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def claims_table(metrics: dict) -> str:
    """The seed's claims beside the run's figures, with pass or fail, as a Markdown table."""
    lines = ["| figure | this run | seed's claim | limit | result |",
             "|---|---|---|---|---|"]
    for c in SEED_CLAIMS:
        lines.append(f"| `{c.key}` | {format_value(metrics.get(c.key))} | {c.seed_says} | "
                     f"{c.op} {c.limit:g} | {'pass' if c.passed(metrics) else 'FAIL'} |")
    others = [k for k in (*METRIC_KEYS, *ROTOR_METRIC_KEYS, *ESTIMATOR_METRIC_KEYS)
              if k not in {c.key for c in SEED_CLAIMS} and k in metrics]
    lines.append("")
    lines.append("| other figure | value |")
    lines.append("|---|---|")
    for k in others:
        lines.append(f"| `{k}` | {format_value(metrics.get(k))} |")
    return "\n".join(lines)


def comparison_table(runs: dict[str, dict]) -> str:
    """Runs side by side (column name -> figures) as a Markdown table: the seed's claims (with
    each run's pass or fail), then every other figure any run has."""
    names = list(runs)
    lines = ["| figure | " + " | ".join(names) + " | limit |",
             "|---|" + "---|" * len(names) + "---|"]
    for c in SEED_CLAIMS:
        cells = [f"{format_value(runs[n].get(c.key))} "
                 f"({'pass' if c.passed(runs[n]) else 'FAIL'})" for n in names]
        lines.append(f"| `{c.key}` | " + " | ".join(cells) + f" | {c.op} {c.limit:g} |")
    claimed = {c.key for c in SEED_CLAIMS}
    for k in (*METRIC_KEYS, *ROTOR_METRIC_KEYS, *ESTIMATOR_METRIC_KEYS):
        if k in claimed or k in ("transport", "scenario") or not any(k in r for r in runs.values()):
            continue
        lines.append(f"| `{k}` | " + " | ".join(format_value(runs[n].get(k)) for n in names)
                     + " | |")
    return "\n".join(lines)
