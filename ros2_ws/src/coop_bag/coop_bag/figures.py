"""The paper's figures, redrawn from arrays (matplotlib, Agg backend).

- Fig. 1: joint reference trajectories of both arms.
- Fig. 2 / Fig. 3: object location errors (x, y, yaw) and arm 2's tip forces under the
  joint-space / object-space law (any other law gets its own figure of the same kind).
- Comparison: the laws side by side (errors, arm 2 force, internal wrench).
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .series import RunSeries  # noqa: E402

__all__ = ["plot_joint_reference", "plot_law", "plot_comparison", "write_figures",
           "figure_name_for_law"]

_FIG_NUMBER = {"joint_space": 2, "object_space": 3}


def figure_name_for_law(law: str) -> str:
    """File name of a run's figure: fig2_joint_space.png, fig3_object_space.png, ...;
    other characters than letters, digits, ``.``, ``_`` and ``-`` become ``_``
    (``joint_space->object_space@1.000s`` -> ``fig_joint_space-_object_space_1.000s.png``)."""
    number = _FIG_NUMBER.get(law)
    return f"fig{number}_{law}.png" if number else f"fig_{re.sub(r'[^A-Za-z0-9._-]', '_', law)}.png"


def plot_joint_reference(time: np.ndarray, q_d: np.ndarray, path: Path,
                         title: str = "Fig. 1: joint reference trajectories") -> Path:
    """Fig. 1: q_d of arm 1 (joints 1-3) and arm 2 (joints 4-6) against time."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
    for arm, ax in enumerate(axes):
        for k in range(3):
            ax.plot(time, q_d[:, 3 * arm + k], label=f"q{k + 1}")
        ax.set_title(f"arm {arm + 1}")
        ax.set_xlabel("t [s]")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best")
    axes[0].set_ylabel("q_d [rad]")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_law(pose_time: np.ndarray, error: np.ndarray, force_time: np.ndarray,
             force: np.ndarray, path: Path, title: str) -> Path:
    """Fig. 2/3: object errors x, y [m], yaw [rad] and arm 2's tip force fx, fy [N]."""
    fig, axes = plt.subplots(3, 1, figsize=(7, 8), sharex=True)
    axes[0].plot(pose_time, error[:, 0], label="e_x")
    axes[0].plot(pose_time, error[:, 1], label="e_y")
    axes[0].set_ylabel("position error [m]")
    axes[1].plot(pose_time, error[:, 2], color="C2", label="e_yaw")
    axes[1].set_ylabel("orientation error [rad]")
    axes[2].plot(force_time, force[:, 0], label="f_x")
    axes[2].plot(force_time, force[:, 1], label="f_y")
    axes[2].set_ylabel("arm 2 tip force [N]")
    axes[2].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_comparison(runs: Sequence[RunSeries], errors: dict[str, np.ndarray], path: Path) -> Path:
    """The laws side by side: one column per law, rows share their y axis."""
    n = len(runs)
    fig, axes = plt.subplots(4, n, figsize=(4.5 * n, 9), sharex=True, sharey="row", squeeze=False)
    rows = ["position error [m]", "orientation error [rad]", "arm 2 tip force [N]",
            "internal wrench h_i"]
    for col, run in enumerate(runs):
        err = errors[run.law]
        ax = axes[:, col]
        ax[0].plot(run.pose_time, err[:, 0], label="e_x")
        ax[0].plot(run.pose_time, err[:, 1], label="e_y")
        ax[1].plot(run.pose_time, err[:, 2], color="C2", label="e_yaw")
        ax[2].plot(run.arm2_time, run.arm2_force[:, 0], label="f_x")
        ax[2].plot(run.arm2_time, run.arm2_force[:, 1], label="f_y")
        for k, label in enumerate(["f_x [N]", "f_y [N]", "m_z [N m]"]):
            ax[3].plot(run.internal_time, run.internal_wrench[:, k], label=label)
        ax[0].set_title(run.law)
        ax[3].set_xlabel("t [s]")
        for a in ax:
            a.grid(True, alpha=0.3)
            a.legend(loc="best", fontsize="small")
    for row, label in enumerate(rows):
        axes[row, 0].set_ylabel(label)
    fig.suptitle("Comparison of the control laws")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_figures(runs: Sequence[RunSeries], errors: dict[str, np.ndarray], out: Path) -> list[str]:
    """Every figure into ``out``; returns the file names."""
    names = ["fig1_joint_reference.png"]
    first = runs[0]
    plot_joint_reference(first.reference_time, first.reference_positions, out / names[0])
    for run in runs:
        name = figure_name_for_law(run.law)
        number = _FIG_NUMBER.get(run.law)
        label = f"Fig. {number}: " if number else ""
        plot_law(run.pose_time, errors[run.law], run.arm2_time, run.arm2_force, out / name,
                 f"{label}{run.law} law: object location errors and arm 2 tip force")
        names.append(name)
    names.append("comparison.png")
    plot_comparison(runs, errors, out / names[-1])
    return names
