"""What a robustness study (``coop_study``) concludes from its rows, per law:

- **quantiles** (5, 25, 50, 75, 95, 99 %, mean, largest) of the three metrics of
  :data:`METRICS`: the steady internal force |h_i,f| [N], the steady object position
  error |(e_x, e_y)| [m] and the peak wrist force over the run [N];
- **the probability of exceeding each limit** (``--limit``), k / n over the cases
  that ran (status ``ok``, ``unsettled`` or ``failed``; a run that diverged or went
  non-finite has no value and counts as exceeding; ``rejected`` and ``error`` cases
  are left out and counted apart), with a 95 % Clopper-Pearson interval.  The
  interval treats the cases as independent draws: for Sobol' points, whose averages
  converge faster than independent ones, it is conservative;
- **the influence of each uncertain parameter**, two estimates from the same rows
  (no extra runs), both on the *ranks* of the metric over the cases that ran, a case
  without a value (diverged) ranking above every other: a divergence counts as the
  worst outcome, and a few enormous values do not swamp the rest.  The
  *first-order Sobol' index* S_i = Var(E[R | X_i]) / Var(R) of the ranks R,
  estimated from the given data by binning X_i into about sqrt(n) equal-count bins
  (one bin per value for a quantity with few values) and correcting the between-bin
  variance for its sampling bias (omega squared:
  (SS_between - (bins - 1) MS_within) / (SS_total + MS_within)); and the
  *standardised rank regression coefficients* (SRRC) of a linear fit of R on every
  dimension, with the fit's R^2, which give the direction of an effect but miss
  one that is not monotonic (|h_i| of the joint-space law is V-shaped in the radius
  error).  Parameters are ranked by S summed over their components (per link, joint
  or axis: a parameter with several dimensions gets the sum of their first-order
  indices, a lower bound of its total effect);
- plots: ``ecdf.png`` (the empirical distribution of each metric, one line per law,
  the limits dashed) and ``tornado.png`` (per law, the most influential dimensions
  on the internal force: the probability of exceeding its limit among the cases in
  the lowest and in the highest fifth of each dimension's range, against the
  probability over all cases).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from .study_file import Dimension
from .sweep_outputs import replace_file

__all__ = ["Metric", "METRICS", "DEFAULT_LIMITS", "QUANTILES", "RAN", "summarize",
           "first_order_index", "standardized_regression", "exceedance", "write_summary",
           "write_plots", "headline_lines"]


@dataclass(frozen=True)
class Metric:
    column: str
    unit: str
    label: str


METRICS = {
    "internal_force": Metric("internal_force_norm", "N", "steady internal force |h_i,f|"),
    "object_error": Metric("object_error_norm", "m", "steady object position error"),
    "peak_tip_force": Metric("peak_tip_force", "N", "peak wrist force"),
}
#: the limits of ``--limit`` when none is given (the internal force's is the issue's)
DEFAULT_LIMITS = {"internal_force": 10.0, "object_error": 0.005, "peak_tip_force": 500.0}
QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95, 0.99)
#: the statuses of cases that ran (a value, or a divergence, to count)
RAN = ("ok", "unsettled", "failed")
#: fewest rows an influence estimate is made from
MIN_INFLUENCE_ROWS = 8


def _value(row: Mapping[str, Any], column: str) -> float:
    value = row.get(column)
    return math.nan if value is None else float(value)


def exceedance(values: Sequence[float], limit: float) -> dict[str, Any]:
    """k / n of ``values`` above ``limit`` (a NaN counts as above), with the 95 %
    Clopper-Pearson interval."""
    from scipy.stats import binomtest
    values = np.asarray(values, dtype=float)
    n = int(values.size)
    k = int(np.sum(~(values <= limit)))
    if n == 0:
        return {"limit": limit, "exceeded": 0, "cases": 0, "probability": None, "ci95": None}
    ci = binomtest(k, n).proportion_ci(0.95, method="exact")
    return {"limit": limit, "exceeded": k, "cases": n, "probability": k / n,
            "ci95": [float(ci.low), float(ci.high)]}


def _quantiles(values: np.ndarray) -> dict[str, Any]:
    finite = values[np.isfinite(values)]
    out: dict[str, Any] = {"n": int(finite.size), "non_finite": int(values.size - finite.size)}
    if finite.size:
        out.update({f"q{round(100 * q):02d}": float(np.quantile(finite, q)) for q in QUANTILES})
        out.update(mean=float(np.mean(finite)), max=float(np.max(finite)))
    return out


def first_order_index(x: np.ndarray, y: np.ndarray, bins: int | None = None) -> float:
    """The first-order Sobol' index of y on x from given data (module docstring)."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    n = y.size
    total = float(np.sum((y - y.mean()) ** 2))
    if n < 4 or total == 0.0:
        return 0.0
    levels = np.unique(x)
    bins = bins or max(2, int(round(math.sqrt(n))))
    if levels.size <= bins:
        labels = np.searchsorted(levels, x)
        count = levels.size
    else:
        order = np.argsort(x, kind="stable")
        labels = np.empty(n, dtype=np.int64)
        labels[order] = (np.arange(n) * bins) // n
        count = bins
    if count < 2:
        return 0.0
    sizes = np.bincount(labels, minlength=count)
    sums = np.bincount(labels, weights=y, minlength=count)
    used = sizes > 0
    means = sums[used] / sizes[used]
    between = float(np.sum(sizes[used] * (means - y.mean()) ** 2))
    groups = int(np.sum(used))
    within = max(total - between, 0.0) / max(n - groups, 1)
    return (between - (groups - 1) * within) / (total + within)


def standardized_regression(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, float]:
    """SRC of a least-squares fit of y on the columns of x (standardised), and R^2."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    sx = x.std(axis=0)
    sy = y.std()
    src = np.zeros(x.shape[1])
    if y.size <= x.shape[1] + 1 or sy == 0.0:
        return src, math.nan
    keep = sx > 0.0
    z = (x[:, keep] - x[:, keep].mean(axis=0)) / sx[keep]
    w = (y - y.mean()) / sy
    coef, *_ = np.linalg.lstsq(z, w, rcond=None)
    src[keep] = coef
    residual = w - z @ coef
    return src, float(1.0 - residual @ residual / (w @ w))


def _ranks(values: np.ndarray) -> np.ndarray:
    """Ranks 1..n (ties averaged), a NaN (no value: diverged, non-finite) above all."""
    from scipy.stats import rankdata
    return rankdata(np.where(np.isnan(values), np.inf, values), method="average")


def _influence(rows: Sequence[Mapping[str, Any]], dims: Sequence[Dimension],
               column: str) -> dict[str, Any]:
    y = np.array([_value(r, column) for r in rows], dtype=float)
    if not dims or y.size < MIN_INFLUENCE_ROWS:
        return {"rows": int(y.size), "ranking": [], "dimensions": [],
                "note": "no uncertain parameter" if not dims else
                f"fewer than {MIN_INFLUENCE_ROWS} cases ran"}
    x = np.array([[float(r[d.column]) for d in dims] for r in rows], dtype=float)
    ranks = _ranks(y)
    first = [first_order_index(x[:, j], ranks) for j in range(len(dims))]
    src, r2 = standardized_regression(x, ranks)
    per_dim = [{"dimension": d.column, "parameter": d.group, "first_order": float(s),
                "src": float(c)} for d, s, c in zip(dims, first, src)]
    groups: dict[str, dict[str, Any]] = {}
    for item in per_dim:
        group = groups.setdefault(item["parameter"], {"parameter": item["parameter"],
                                                      "first_order": 0.0, "src_squared": 0.0,
                                                      "dimensions": 0})
        group["first_order"] += item["first_order"]
        group["src_squared"] += item["src"] ** 2
        group["dimensions"] += 1
    ranking = sorted(groups.values(), key=lambda g: -g["first_order"])
    for group in ranking:
        group["first_order"] = max(group["first_order"], 0.0)
    return {"rows": int(y.size), "without_value": int(np.sum(np.isnan(y))), "r2_rank_linear": r2,
            "ranking": ranking, "dimensions": sorted(per_dim, key=lambda d: -d["first_order"])}


def summarize(rows: Sequence[Mapping[str, Any]], dims: Sequence[Dimension],
              laws: Sequence[str], limits: Mapping[str, float],
              header: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The summary (module docstring) as a JSON-ready dict."""
    out: dict[str, Any] = dict(header or {})
    out["dimensions"] = [{"dimension": d.column, "parameter": d.group,
                          "distribution": d.distribution.describe()} for d in dims]
    out["limits"] = {name: {"limit": value, "unit": METRICS[name].unit,
                            "metric": METRICS[name].column} for name, value in limits.items()}
    per_law: dict[str, Any] = {}
    for law in laws:
        mine = [r for r in rows if r["law"] == law]
        ran = [r for r in mine if r["status"] in RAN]
        counts = {status: sum(r["status"] == status for r in mine)
                  for status in ("ok", "unsettled", "failed", "rejected", "error")}
        entry: dict[str, Any] = {"cases": len(mine), "ran": len(ran), "status_counts": counts,
                                 "quantiles": {}, "exceedance": {}, "influence": {}}
        for name, metric in METRICS.items():
            values = np.array([_value(r, metric.column) for r in ran], dtype=float)
            entry["quantiles"][name] = _quantiles(values)
            if name in limits:
                entry["exceedance"][name] = exceedance(values, limits[name])
            entry["influence"][name] = _influence(ran, dims, metric.column)
        per_law[law] = entry
    out["laws"] = per_law
    return out


def headline_lines(summary: Mapping[str, Any], metric: str = "internal_force",
                   top: int = 3) -> list[str]:
    """Per law: the probability of exceeding the metric's limit and the most
    influential parameters (what ``coop_study`` prints at the end)."""
    lines = []
    limit = summary.get("limits", {}).get(metric)
    for law, entry in summary["laws"].items():
        parts = [f"{law}:"]
        ex = entry["exceedance"].get(metric)
        if ex and ex["probability"] is not None:
            parts.append(f"P({metric} > {limit['limit']:g} {limit['unit']}) = "
                         f"{ex['probability']:.3f} [{ex['ci95'][0]:.3f}, {ex['ci95'][1]:.3f}] "
                         f"({ex['exceeded']}/{ex['cases']})")
        ranking = entry["influence"][metric]["ranking"][:top]
        if ranking:
            parts.append("most influential: " + ", ".join(
                f"{g['parameter']} (S={g['first_order']:.2f})" for g in ranking))
        lines.append(" ".join(parts) if len(parts) > 1 else f"{law}: no case ran")
    return lines


def _markdown(summary: Mapping[str, Any]) -> str:
    lines = ["# Robustness study", ""]
    lines.append(f"{summary.get('cases', '?')} cases ({summary.get('sampler', '?')}, seed "
                 f"{summary.get('seed', '?')}), laws {', '.join(summary['laws'])}, "
                 f"{summary.get('duration', '?')} s each; study file "
                 f"`{summary.get('study_file', '?')}`; key `{str(summary.get('key', ''))[:16]}`.")
    if summary.get("loops"):
        lines.append("Loops: " + ", ".join(f"`{law}` {loop}" for law, loop in summary["loops"].items())
                     + " (compiled: the fused kernel of `coop_bringup.fused_loop`; python: the "
                     "Python loop, for plug-in laws).")
    lines += ["", "## Headline", ""] + [f"- {line}" for line in headline_lines(summary)]
    lines += ["", "## Quantiles", "",
              "| law | metric | n | 5 % | 25 % | 50 % | 75 % | 95 % | 99 % | max |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for law, entry in summary["laws"].items():
        for name, q in entry["quantiles"].items():
            unit = METRICS[name].unit
            if not q.get("n"):
                lines.append(f"| {law} | {name} [{unit}] | 0 | | | | | | | |")
                continue
            cells = " | ".join(f"{q[k]:.4g}" for k in ("q05", "q25", "q50", "q75", "q95", "q99", "max"))
            lines.append(f"| {law} | {name} [{unit}] | {q['n']} | {cells} |")
    lines += ["", "## Probability of exceeding the limits (95 % Clopper-Pearson)", "",
              "| law | metric | limit | exceeded | probability | 95 % interval |",
              "|---|---|---|---|---|---|"]
    for law, entry in summary["laws"].items():
        for name, ex in entry["exceedance"].items():
            unit = METRICS[name].unit
            if ex["probability"] is None:
                lines.append(f"| {law} | {name} | {ex['limit']:g} {unit} | 0/0 | | |")
                continue
            lines.append(f"| {law} | {name} | {ex['limit']:g} {unit} | {ex['exceeded']}/"
                         f"{ex['cases']} | {ex['probability']:.4f} | [{ex['ci95'][0]:.4f}, "
                         f"{ex['ci95'][1]:.4f}] |")
    lines += ["", "## Influence on the steady internal force", "",
              "First-order Sobol' index S of the ranks (given-data estimate; a diverged case "
              "ranks highest), summed over a parameter's components; SRRC^2 summed likewise, "
              "with the rank regression's R^2.", ""]
    for law, entry in summary["laws"].items():
        info = entry["influence"]["internal_force"]
        lines.append(f"### {law}")
        lines.append("")
        if not info["ranking"]:
            lines += [f"({info.get('note', 'no estimate')})", ""]
            continue
        lines += [f"{info['rows']} cases ({info['without_value']} without a value); R^2 of the "
                  f"rank regression: {info['r2_rank_linear']:.3f}", "",
                  "| parameter | S | SRRC^2 |", "|---|---|---|"]
        lines += [f"| {g['parameter']} | {g['first_order']:.3f} | {g['src_squared']:.3f} |"
                  for g in info["ranking"][:10]]
        lines.append("")
    counts = ["", "## Status counts", "", "| law | ok | unsettled | failed | rejected | error |",
              "|---|---|---|---|---|---|"]
    for law, entry in summary["laws"].items():
        c = entry["status_counts"]
        counts.append(f"| {law} | {c['ok']} | {c['unsettled']} | {c['failed']} | "
                      f"{c['rejected']} | {c['error']} |")
    return "\n".join(lines + counts) + "\n"


def _json_safe(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def write_summary(summary: Mapping[str, Any], out_dir: Path) -> tuple[Path, Path]:
    """summary.json and summary.md, each replaced as a whole."""
    out_dir = Path(out_dir)
    text = json.dumps(_json_safe(dict(summary)), indent=2) + "\n"
    return (replace_file(out_dir / "summary.json", lambda tmp: tmp.write_text(text)),
            replace_file(out_dir / "summary.md", lambda tmp: tmp.write_text(_markdown(summary))))


def _ends(x: np.ndarray, event: np.ndarray) -> tuple[float, float]:
    """The frequency of ``event`` over the lowest and the highest fifth of x (its
    extreme values when it takes few)."""
    levels = np.unique(x)
    if levels.size <= 10:
        return float(np.mean(event[x == levels[0]])), float(np.mean(event[x == levels[-1]]))
    order = np.argsort(x, kind="stable")
    fifth = max(1, x.size // 5)
    return float(np.mean(event[order[:fifth]])), float(np.mean(event[order[-fifth:]]))


def write_plots(rows: Sequence[Mapping[str, Any]], dims: Sequence[Dimension],
                summary: Mapping[str, Any], out_dir: Path, top: int = 8) -> tuple[Path, Path]:
    """ecdf.png and tornado.png (module docstring; matplotlib, Agg)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    out_dir = Path(out_dir)
    laws = list(summary["laws"])
    colours = {law: f"C{i % 10}" for i, law in enumerate(laws)}

    def save(fig, name: str) -> Path:
        path = replace_file(out_dir / name, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
        plt.close(fig)
        return path

    fig, axes = plt.subplots(1, len(METRICS), figsize=(5 * len(METRICS), 4.2))
    for ax, (name, metric) in zip(np.atleast_1d(axes), METRICS.items()):
        drawn = False
        for law in laws:
            values = np.array([_value(r, metric.column) for r in rows
                               if r["law"] == law and r["status"] in RAN], dtype=float)
            if values.size == 0:
                continue
            finite = np.sort(values[np.isfinite(values)])
            if finite.size == 0:
                continue
            shown = np.maximum(finite, 1e-9)
            ax.step(shown, np.arange(1, finite.size + 1) / values.size, where="post",
                    color=colours[law], label=law)
            drawn = True
        limit = summary.get("limits", {}).get(name)
        if limit:
            ax.axvline(limit["limit"], color="k", linestyle="--", linewidth=1,
                       label=f"limit {limit['limit']:g} {metric.unit}")
        if drawn:
            ax.set_xscale("log")
        ax.set_xlabel(f"{metric.label} [{metric.unit}]")
        ax.set_ylabel("fraction of cases")
        ax.set_ylim(0.0, 1.02)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("Empirical distributions over the study's cases (a diverged case never "
                 "reaches its curve's top)", fontsize=9)
    fig.tight_layout()
    paths = [save(fig, "ecdf.png")]

    column = METRICS["internal_force"].column
    limit = summary.get("limits", {}).get("internal_force", {}).get("limit", DEFAULT_LIMITS["internal_force"])
    fig, axes = plt.subplots(len(laws), 1, figsize=(9, max(2.5, 0.45 * top + 1.2) * len(laws)),
                             squeeze=False)
    by_name = {d.column: d for d in dims}
    for ax, law in zip(axes[:, 0], laws):
        ran = [r for r in rows if r["law"] == law and r["status"] in RAN]
        info = summary["laws"][law]["influence"]["internal_force"]
        ax.set_title(f"{law}: P(internal force > {limit:g} N), lowest vs highest fifth of "
                     f"each dimension", fontsize=9)
        if not info["dimensions"]:
            ax.text(0.5, 0.5, info.get("note", "no estimate"), ha="center", va="center",
                    transform=ax.transAxes)
            ax.set_axis_off()
            continue
        y = np.array([_value(r, column) for r in ran], dtype=float)
        event = ~(y <= limit)
        overall = float(np.mean(event))
        chosen = info["dimensions"][:top][::-1]
        for i, item in enumerate(chosen):
            x = np.array([float(r[by_name[item["dimension"]].column]) for r in ran])
            low, high = _ends(x, event)
            ax.barh(i, low - overall, left=overall, color="C0", alpha=0.8,
                    label="lowest fifth" if i == 0 else None)
            ax.barh(i, high - overall, left=overall, color="C3", alpha=0.8,
                    label="highest fifth" if i == 0 else None)
        ax.set_yticks(range(len(chosen)))
        ax.set_yticklabels([f"{c['dimension']} (S={max(c['first_order'], 0):.2f})" for c in chosen],
                           fontsize=7)
        ax.axvline(overall, color="k", linewidth=0.8)
        ax.set_xlim(-0.02, 1.02)
        ax.set_xlabel(f"probability of a steady internal force above {limit:g} N (a diverged "
                      f"case counts as above)")
        ax.legend(fontsize=7, loc="lower right")
        ax.grid(True, axis="x", alpha=0.3)
    fig.tight_layout()
    paths.append(save(fig, "tornado.png"))
    return tuple(paths)
