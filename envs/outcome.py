"""The final step's figures: build the design from the decisions, check and pick it, score it."""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from gafd.candidates import epsilon_score
from gafd.errors import GafdError
from gafd.export import write_design
from gafd.grasp_set import JAWS
from gafd.io import json_safe
from gafd.pipeline import Design, build_design
from gafd.report import design_markdown

from envs.cache import EnvCache, LoadedTask, Outcome

__all__ = ["add_timing", "build_outcome", "cached_outcome", "clean_info", "export_design", "sim_split"]

#: what ``simulate`` is handed and returns: (design, [part name]) -> {part name: pick result}
Simulate = Callable[[Design, list[str]], Mapping[str, Any]]

#: wall-clock figures dropped from infos (they differ run to run; infos must be deterministic)
_TIMING_KEYS = frozenset({"timing_s", "time_s", "wall_time_s", "build_time_s", "wall_s"})


def clean_info(x: Any) -> Any:
    """JSON-ready copy (:func:`gafd.io.json_safe`: numpy to Python, non-finite floats to None)
    without wall-clock timings (so that the same decisions give equal infos in every run); any
    other object becomes its ``str``."""
    return _without_timings(json_safe(x))


def _without_timings(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _without_timings(v) for k, v in x.items() if k not in _TIMING_KEYS}
    if isinstance(x, list):
        return [_without_timings(v) for v in x]
    if x is None or isinstance(x, (str, bool, int, float)):
        return x
    return str(x)


def build_outcome(
    t: LoadedTask,
    choice: dict[str, int],
    left: list[str],
    right: list[str],
    *,
    clash: bool,
    simulate: Simulate | None,
) -> Outcome:
    """Build the design of the decisions (grasp rank per part, left and right orders), with the
    clash check when ``clash``, and run ``simulate`` (``gafd.pipeline.simulate_design``) on each
    part when given: the reward's figures (epsilon score: mean over parts of clip(epsilon_final /
    best own-fingertip epsilon, 0, 1); collision-free and pick success rates, per part)."""
    t0 = time.perf_counter()
    design = build_design(t.prepared, choice, left, right, clash=clash)
    build_s = time.perf_counter() - t0
    built = design.merged is not None and all(j in design.fingers for j in JAWS)
    per_part: dict[str, dict] = {}
    eps_scores, cf = [], []
    for i, n in enumerate(t.features.names):
        d: dict[str, Any] = {"grasp_rank": int(choice[n])}
        if design.merged is not None:
            pr = design.merged.parts[n]
            ef = float(pr.epsilon_final) if math.isfinite(pr.epsilon_final) else 0.0
            best = max(t.features.epsilon_best[i], float(pr.epsilon_initial) if math.isfinite(pr.epsilon_initial) else 0.0)
            score = epsilon_score(pr, t.features.epsilon_best[i])
            d.update({"epsilon_final": ef, "epsilon_best": best, "epsilon_score": score})
            eps_scores.append(score)
        pd = design.parts.get(n)
        if pd is not None and pd.clash is not None:
            d["collision_free"] = bool(pd.clash.collision_free)
            cf.append(float(pd.clash.collision_free))
        per_part[n] = d
    n = max(len(t.features.names), 1)
    sim_out, sim_s, success, split = None, 0.0, 0.0, {}
    simulated = False
    if simulate is not None and built:
        ts = time.perf_counter()
        sims = {}
        for name in t.features.names:  # one part at a time: a scene MuJoCo rejects fails that part's pick only
            try:
                sims.update(simulate(design, [name]))
            except GafdError as e:
                warnings.warn(f"{t.cfg.name}: the MuJoCo pick of {name!r} could not be simulated ({e}); counted as not picked", stacklevel=2)
                sims[name] = {"success": False, "error": str(e)}
        sim_s = time.perf_counter() - ts
        split = sim_split(sims)
        design.sim = sims
        sim_out = {}
        for name, res in dict(sims).items():
            ok = bool(res["success"] if isinstance(res, Mapping) else res.success)
            sim_out[name] = clean_info(res.to_dict() if hasattr(res, "to_dict") else res) if not isinstance(res, bool) else {"success": ok}
            if isinstance(sim_out[name], dict):
                sim_out[name]["success"] = ok
            per_part.setdefault(name, {})["pick_success"] = ok
            success += float(ok)
        success /= n
        simulated = True
    report = design.report()
    report.pop("timing_s", None)
    return Outcome(
        design=design, built=built, feasible=bool(design.feasible), reasons=list(design.reasons),
        epsilon_score=float(sum(eps_scores) / n) if built else 0.0,
        collision_free_rate=float(sum(cf) / n) if built else 0.0,
        success_rate=float(success), simulated=simulated, per_part=clean_info(per_part),
        report=clean_info(report), sim=sim_out, build_s=build_s, sim_s=sim_s, sim_split_s=split,
    )


def sim_split(sims: Mapping[str, Any]) -> dict[str, float]:
    """The picks' time split, s, summed over parts (``gafd.sim.pick_report`` dicts): collision
    geometry (``geometry.build_time_s``), MJCF compile (``geometry.compile_time_s``) and the
    simulated trial (``wall_time_s``)."""
    out = {"sim_geometry_s": 0.0, "sim_compile_s": 0.0, "sim_trial_s": 0.0}
    for res in sims.values():
        if not isinstance(res, Mapping):
            continue
        g = res.get("geometry")
        if isinstance(g, Mapping):
            out["sim_geometry_s"] += float(g.get("build_time_s", 0.0))
            out["sim_compile_s"] += float(g.get("compile_time_s", 0.0))
        out["sim_trial_s"] += float(res.get("wall_time_s", 0.0))
    return out


def cached_outcome(
    cache: EnvCache, t: LoadedTask, choice: dict[str, int], left: list[str], right: list[str], *,
    clash: bool, simulate: Simulate | None,
) -> tuple[Outcome, bool]:
    """(:func:`build_outcome` of the decisions through ``cache``, whether it was a cache hit).

    The figures are kept in ``cache.designs`` per (task, ranks, orders, clash, simulated); the
    Design itself only in the small ``cache.full_designs`` (a hit without it has ``design=None``:
    :func:`gafd.pipeline.build_design` of the same decisions rebuilds it)."""
    key = (t.key, tuple(choice[n] for n in t.features.names), tuple(left), tuple(right), clash, simulate is not None)
    out = cache.designs.get(key)
    if out is not None:
        return dataclasses.replace(out, design=cache.full_designs.get(key)), True
    out = build_outcome(t, choice, left, right, clash=clash, simulate=simulate)
    cache.designs.put(key, dataclasses.replace(out, design=None))
    if out.design is not None:
        cache.full_designs.put(key, out.design)
    return out, False


def add_timing(totals: dict[str, float], out: Outcome) -> None:
    """Add a freshly built design's times to an env's ``timing_totals`` (build, pick and its split, one design)."""
    for k, v in {"build_s": out.build_s, "sim_s": out.sim_s, "designs_built": 1.0, **out.sim_split_s}.items():
        totals[k] = totals.get(k, 0.0) + float(v)


def export_design(design: Design, out_dir: Path | str) -> Path:
    """Write the design as ``gafd design`` does (fingers, 3MF, GLB, report.json, report.md); the folder."""
    report = design.report()
    return Path(write_design(out_dir, design=design, report=report, report_md=design_markdown(report), force=True))
