"""``report.md``: the table comparing the laws, the paper's claims checked, the figures."""
from __future__ import annotations

from typing import Any, Sequence

from .series import RunSeries

__all__ = ["report_markdown"]


def _fmt(value: float) -> str:
    return f"{value:.3e}"


def report_markdown(document: dict[str, Any], runs: Sequence[RunSeries],
                    figures: Sequence[str]) -> str:
    """Markdown text of the report for a metrics document."""
    laws = document["laws"]
    lines = ["# Cooperative manipulation: comparison of the control laws", "",
             "Steady state = mean over the last 0.2 s of each run; object error = desired "
             "(nominal kinematics of the joint reference) minus measured object pose. SI units.", "",
             "| law | e_x [m] | e_y [m] | e_yaw [rad] | h_i f_x [N] | h_i f_y [N] | h_i m_z [N m] "
             "| arm 2 f_x [N] | arm 2 f_y [N] | peak arm 2 abs(f) [N] | samples |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for law, m in laws.items():
        ss = m["steady_state"]
        cells = [*ss["object_error"], *ss["internal_wrench"], *ss["arm2_tip_force"],
                 m["peak"]["arm2_tip_force_norm"]]
        lines.append(f"| {law} | " + " | ".join(_fmt(c) for c in cells) + f" | {m['samples']} |")
    lines.append("")
    if "joint_space" in laws and "object_space" in laws:
        js, os_ = laws["joint_space"]["steady_state"], laws["object_space"]["steady_state"]

        def norm(v: list[float]) -> float:
            return sum(x * x for x in v) ** 0.5

        smaller = all(abs(o) < abs(j) for o, j in zip(os_["object_error"], js["object_error"]))
        f_ratio = norm(js["arm2_tip_force"]) / max(norm(os_["arm2_tip_force"]), 1e-300)
        h_ratio = norm(js["internal_wrench"][:2]) / max(norm(os_["internal_wrench"][:2]), 1e-300)
        lines += ["## The paper's claims", "",
                  f"- object-space error smaller in every component: **{'yes' if smaller else 'no'}**",
                  f"- arm 2 steady tip force, joint-space / object-space: **{f_ratio:.1f}x** "
                  f"(claim: >= 10x)",
                  f"- internal force, joint-space / object-space: **{h_ratio:.1f}x** (claim: >= 10x)", ""]
    lines += ["## Runs", ""] + [f"- `{r.law}`: {r.source}" for r in runs] + [""]
    if figures:
        lines += ["## Figures", ""] + [f"![{name}]({name})" for name in figures] + [""]
    return "\n".join(lines)
