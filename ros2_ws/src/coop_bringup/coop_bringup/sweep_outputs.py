"""What a sweep writes: ``sweep.csv``, the plots and the internal-force slopes of
``summary.json`` (:mod:`coop_bringup.sweep`)."""
from __future__ import annotations

import csv
import math
import os
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from .sweep_point import CSV_FIELDS

__all__ = ["write_csv", "write_plots", "internal_force_slopes", "replace_file", "LOG_FLOOR"]

#: Smallest internal force drawn on the log-scale plot (a perfect model gives ~1e-12 N).
LOG_FLOOR = 1e-5

def replace_file(path: Path, write: Callable[[Path], Any]) -> Path:
    """Write ``path`` whole: ``write`` a hidden file beside it, then rename it into place
    (a link at ``path`` is replaced, never followed)."""
    tmp = path.with_name(f".{path.name}.tmp")
    write(tmp)
    os.replace(tmp, path)
    return path


def write_csv(rows: Iterable[dict[str, Any]], path: Path) -> Path:
    """The rows as CSV with the :data:`CSV_FIELDS` header."""
    def write(tmp: Path) -> None:
        with tmp.open("w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=CSV_FIELDS, extrasaction="ignore")
            writer.writeheader()
            for row in rows:
                writer.writerow(row)
    return replace_file(Path(path), write)


def _number(value) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def _curves(rows, column: str):
    """{(law, scale): (radius errors, values)} of the rows that ran, finite values only."""
    curves: dict[tuple[str, float], list[tuple[float, float]]] = {}
    for row in rows:
        value = _number(row.get(column))
        key = (row["law"], float(row["gain_scale"]))
        curves.setdefault(key, [])
        if row.get("status") in ("ok", "unsettled", "failed") and math.isfinite(value):
            curves[key].append((float(row["radius_error_mm"]), value))
    return {k: tuple(np.array(v).T) if v else (np.array([]), np.array([]))
            for k, v in curves.items()}


def internal_force_slopes(rows: Sequence[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Slope of the steady-state internal normal force (along the grasp axis) with
    respect to the radius error near zero error, N/mm: a least-squares line through
    the stable points with |radius error| <= 2.5 mm (or, on a coarser grid, the two
    stable points nearest zero), per law and gain scale ({law: {scale: slope}}; NaN
    with fewer than two stable points)."""
    out: dict[str, dict[str, float]] = {}
    for (law, scale), (dr, value) in sorted(_curves(rows, "internal_force_normal").items()):
        stable = {(float(r["radius_error_mm"])) for r in rows
                  if r["law"] == law and float(r["gain_scale"]) == scale and r.get("stable")
                  in (True, "True", "true")}
        candidates = sorted(((d, v) for d, v in zip(dr, value) if d in stable),
                            key=lambda pair: abs(pair[0]))
        keep = [(d, v) for d, v in candidates if abs(d) <= 2.5 + 1e-9]
        if len({d for d, _ in keep}) < 2:
            keep = candidates[:2]                 # a coarse grid: the two nearest zero
        slope = math.nan
        if len({d for d, _ in keep}) >= 2:
            x, y = np.array(keep).T
            slope = float(np.polyfit(x, y, 1)[0])
        out.setdefault(law, {})[f"{scale:g}"] = slope
    return out


def write_plots(rows: Sequence[dict[str, Any]], out_dir: Path) -> tuple[Path, ...]:
    """internal_force.png and object_error.png (matplotlib, Agg)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    out_dir = Path(out_dir)
    laws = sorted({row["law"] for row in rows})
    scales = sorted({float(row["gain_scale"]) for row in rows})
    colours = {law: f"C{i % 10}" for i, law in enumerate(laws)}
    styles = ["-", "--", ":", "-.", (0, (5, 1)), (0, (3, 1, 1, 1))]
    style = {s: styles[i % len(styles)] for i, s in enumerate(scales)}
    markers = {s: m for s, m in zip(scales, "os^vD<>")}

    def draw(ax, column, scale_factor=1.0, log=False):
        for (law, s), (dr, value) in sorted(_curves(rows, column).items()):
            if dr.size == 0:
                continue
            order = np.argsort(dr)
            y = np.maximum(np.abs(value[order]), LOG_FLOOR) if log else value[order] * scale_factor
            ax.plot(dr[order], y, color=colours[law], linestyle=style[s],
                    marker=markers.get(s, "o"), markersize=3, label=f"{law} (gains x{s:g})")
        ax.grid(True, alpha=0.3)
        if log:
            ax.set_yscale("log")

    def save(fig, name: str) -> Path:
        path = replace_file(out_dir / name, lambda tmp: fig.savefig(tmp, dpi=120, format="png"))
        plt.close(fig)
        return path

    paths = []
    fig, ax = plt.subplots(figsize=(8, 5))
    draw(ax, "internal_force_norm", log=True)
    ax.set_xlabel("object radius error (true - nominal) [mm]")
    ax.set_ylabel(f"steady-state internal force |h_i,f| [N] (floor {LOG_FLOOR:g})")
    ax.set_title("Internal force against the radius error (mean over the last 0.2 s)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    paths.append(save(fig, "internal_force.png"))

    fig, axes = plt.subplots(3, 1, figsize=(8, 9), sharex=True)
    for ax, column, label in zip(axes, ("object_error_x", "object_error_y", "object_error_yaw"),
                                 ("x [mm]", "y [mm]", "yaw [mrad]")):
        draw(ax, column, scale_factor=1e3)
        ax.set_ylabel(f"object error {label}")
    axes[0].set_title("Steady-state object error x_d - x against the radius error")
    axes[-1].set_xlabel("object radius error (true - nominal) [mm]")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    paths.append(save(fig, "object_error.png"))
    return tuple(paths)


# -- command line --------------------------------------------------------------------------
