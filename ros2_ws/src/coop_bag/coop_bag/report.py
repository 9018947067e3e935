"""``report.md``: the verdict line, the table comparing the runs, the paper's claims
checked, one section per run (verdict, facts, nominal model, notes, switches), the
figures.

The first line says whether every run passed and names each run that failed, is
partial (a recovered bag) or switched laws; the next, when some run's bag carries no
parameters, warns that those runs were analysed with the default model."""
from __future__ import annotations

from typing import Any, Sequence

from .analysis import model_warning
from .outputs import REPORT_TITLE
from .series import RunSeries
from .verdicts import verdict_of

__all__ = ["report_markdown", "headline"]


def _fmt(value: float) -> str:
    return f"{value:.3e}"


def _vector(values: Sequence[float]) -> str:
    return "(" + ", ".join(_fmt(v) for v in values) + ")"


def _switch_text(switch: dict[str, Any]) -> str:
    return f"{switch['from']} -> {switch['to']} at {switch['time_s']:.3f} s"


def headline(document: dict[str, Any]) -> str:
    """The report's first line: ``**2 of 2 runs passed**``, then per run what failed,
    what is partial and what switched."""
    laws = document["laws"]
    passed = sum(verdict_of(m).passed for m in laws.values())
    parts = [f"{passed} of {len(laws)} run{'s' if len(laws) != 1 else ''} passed"]
    for name, m in laws.items():
        flags = []
        verdict = verdict_of(m)
        if not verdict.passed:
            flags.append(verdict.summary())
        if m["recovered"]:
            flags.append("partial (recovered bag, may be incomplete)")
        if m["switches"]:
            flags.append("switched " + ", ".join(_switch_text(s) for s in m["switches"]))
        if flags:
            parts.append(f"{name}: " + "; ".join(flags))
    return "**" + ". ".join(parts) + "**"


def _steady_lines(label: str, steady: dict[str, Any] | None) -> list[str]:
    if steady is None:
        return [f"- {label}: no object pose in that window"]
    return [f"- {label}: object error {_vector(steady['object_error'])}, internal wrench "
            f"{_vector(steady['internal_wrench'])}, arm 2 tip force "
            f"{_vector(steady['arm2_tip_force'])}"]


def _run_section(name: str, m: dict[str, Any], source: str) -> list[str]:
    facts, verdict = m["facts"], verdict_of(m)
    lines = [f"### {name}", "", f"- verdict: **{verdict.summary()}**", f"- bag: {source}",
             f"- simulated {facts['simulated_s']:.3f} s of {facts['requested_duration']:.3f} s "
             f"requested; missed commands {facts['missed_commands']}; saturation steps "
             f"{facts['saturation_steps']}; diverged: {'yes' if facts['diverged'] else 'no'}; "
             f"finite: {'yes' if facts['finite'] else 'no'}",
             f"- nominal model: {m['model']}"]
    lines += [f"- note: {note}" for note in m["notes"]]
    for switch in m["switches"]:
        lines.append(f"- law switch: {_switch_text(switch)}")
        lines += _steady_lines(f"steady state under {switch['from']} (the 0.2 s before "
                               f"{switch['time_s']:.3f} s)", switch["before"])
    if m["switches"]:
        lines += _steady_lines(f"steady state under {m['switches'][-1]['to']} (the last 0.2 s)",
                               m["steady_state"])
    return lines + [""]


def report_markdown(document: dict[str, Any], runs: Sequence[RunSeries],
                    figures: Sequence[str]) -> str:
    """Markdown text of the report for a metrics document."""
    laws = document["laws"]
    warning = model_warning(document)
    # the title within the first four lines: what tells outputs this report is ours
    lines = [headline(document), ""] + ([f"**Warning: {warning}.**"] if warning else [])
    lines += [REPORT_TITLE, "",
              "Steady state = mean over the last 0.2 s of each run; object error = desired "
              "(the run's nominal kinematics of its joint reference) minus measured pose. SI units.", "",
              "| run | e_x [m] | e_y [m] | e_yaw [rad] | h_i f_x [N] | h_i f_y [N] | h_i m_z [N m] "
              "| arm 2 f_x [N] | arm 2 f_y [N] | peak arm 2 abs(f) [N] | samples | verdict |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for law, m in laws.items():
        ss = m["steady_state"]
        cells = [*ss["object_error"], *ss["internal_wrench"], *ss["arm2_tip_force"],
                 m["peak"]["arm2_tip_force_norm"]]
        verdict = verdict_of(m)
        status = "passed" if verdict.passed else f"FAILED: {verdict.status}"
        lines.append(f"| {law} | " + " | ".join(_fmt(c) for c in cells)
                     + f" | {m['samples']} | {status} |")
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
    lines += ["## Runs", ""]
    for run in runs:
        lines += _run_section(run.law, laws[run.law], run.source)
    if figures:
        lines += ["## Figures", ""] + [f"![{name}]({name})" for name in figures] + [""]
    return "\n".join(lines)
