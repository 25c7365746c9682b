"""The human-readable design report (``report.md``), made from the ``report.json`` content."""

from __future__ import annotations

from collections.abc import Mapping


def _f(x: object, fmt: str = ".3f") -> str:
    try:
        return format(float(x), fmt)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return "-"


def _attempts_markdown(report: Mapping) -> list[str]:
    """The decision loop's attempts (one line each: the grasp sets chosen, why it failed); none
    for a report without a loop (a design built directly)."""
    attempts = report.get("attempts")
    if not attempts:
        return []
    loop = report.get("loop") or {}
    policy = {"paper_loop": "the paper's loop (Fig. 2)", "paper_greedy": "the paper's one-shot rule"}.get(loop.get("policy"), loop.get("policy", "-"))
    stopped = {"feasible": "a feasible design found", "exhausted": "no grasp set left to try",
               "max_attempts": f"the bound of {loop.get('max_attempts')} attempts reached",
               "one_shot": "one design only"}.get(loop.get("stopped"), loop.get("stopped", "-"))
    lines = [f"Designs evaluated: **{report.get('designs_evaluated', len(attempts))}** by {policy}; stopped: {stopped}.", ""]
    lines += ["| attempt | grasp sets (rank per part) | orders L / R | outcome |", "|---|---|---|---|"]
    for a in attempts:
        choice = ", ".join(f"{n} #{int(i) + 1}" for n, i in (a.get("choices") or {}).items())
        order = a.get("order") or {}
        orders = f"{' > '.join(order.get('left', []))} / {' > '.join(order.get('right', []))}" if order else "-"
        outcome = "feasible" if a.get("feasible") else "; ".join(a.get("reasons", [])).replace("|", "/")
        if a.get("removed"):
            outcome += f" (removed the grasp set of {', '.join(a['removed'])})"
        if a.get("retry"):  # gafd.loop's second pass
            outcome += {"order": " (second pass: another order)", "revisit": " (second pass: a set the first pass removed or did not reach)"}.get(
                a["retry"], f" (second pass: {a['retry']})")
        lines.append(f"| {int(a.get('index', 0)) + 1} | {choice} | {orders} | {outcome} |")
    return lines + [""]


def design_markdown(report: Mapping) -> str:
    """Markdown summary of a design: verdict, per-part figures, fingers, timing.

    Args:
        report: the dict of :meth:`gafd.pipeline.Design.report`.

    Returns:
        Markdown text (the exporter appends the pictures and the file list).
    """
    lines = [f"# GAFD design: {report.get('name', '')}", ""]
    if report.get("description"):
        lines += [str(report["description"]), ""]
    lines += [f"Gripper **{report.get('gripper')}**, finger material **{report.get('finger_material')}**.", ""]
    if report.get("feasible"):
        lines += ["**Feasible**: both fingers are watertight and every part is held without unwanted collision.", ""]
    else:
        lines += ["**Not feasible.** Reasons:", ""] + [f"- {r}" for r in report.get("reasons", [])] + [""]
    lines += _attempts_markdown(report)
    order = report.get("order") or {}
    if order:
        lines += [f"Subtraction order (main fingertip first): left {' > '.join(order.get('left', []))}; "
                  f"right {' > '.join(order.get('right', []))}.", ""]
    lines += [
        "| part | mass kg | contact | epsilon (grasp) | epsilon own tip | epsilon final | Ap L/R mm^2 | As L/R mm^2 | collision-free | pick |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for p in report.get("parts", []):
        c = p.get("contact", {})
        left, right = c.get("left", {}), c.get("right", {})
        sim = p.get("sim")
        pick = "-" if not sim else ("ok" if sim.get("success") else "failed") + f" (hold {_f(sim.get('holding_force_N'), '.1f')} N)"
        lines.append(
            f"| {p['name']} | {_f(p.get('mass_kg'))} | {p.get('contact_model')} (mu {p.get('mu')}) | {_f(p['grasp']['epsilon'], '.4f')} "
            f"| {_f(p.get('epsilon_initial'), '.4f')} | {_f(p.get('epsilon_final'), '.4f')} "
            f"| {_f(left.get('Ap_mm2'), '.0f')}/{_f(right.get('Ap_mm2'), '.0f')} | {_f(left.get('As_mm2'), '.0f')}/{_f(right.get('As_mm2'), '.0f')} "
            f"| {p.get('collision_free', '-')} | {pick} |"
        )
    lines += ["", "Ap: contact area projected on the jaw face; As: true contact area; both after the merge "
              "(each part's own-fingertip values are in report.json as Ap_own_mm2 / As_own_mm2). "
              "epsilon: Ferrari-Canny (L1), grasp = the point-contact grasp set, own tip / final = the "
              "area contact on the part's own fingertip / on the merged fingers.", ""]
    fingers = report.get("fingers", {})
    if fingers:
        lines += ["| finger | volume mm^3 | mass g | length mm | tip deflection mm | watertight |", "|---|---|---|---|---|---|"]
        for jaw, f in fingers.items():
            lines.append(f"| {jaw} | {_f(f.get('volume_mm3'), '.0f')} | {_f(f.get('mass_g'), '.1f')} | {_f(f.get('finger_length_mm'), '.1f')} "
                         f"| {_f(f.get('tip_deflection_mm'), '.3f')} | {f.get('watertight')} |")
        lines += ["", "Tip deflection: cantilever estimate F L^3 / (3 E I) at the gripper's default grip force.", ""]
    if report.get("print_check"):
        from gafd.printcheck import print_check_markdown

        lines += [print_check_markdown(report["print_check"])]
    t = report.get("timing_s", {})
    if t:
        lines += ["Timing: " + ", ".join(f"{k} {_f(v, '.2f')} s" for k, v in t.items()), ""]
    return "\n".join(lines) + "\n"
