"""The paper's design loop (GAFD 2.0, Fig. 2): select, build, check, remove, select again.

Fig. 2 selects "the grasp sets with max epsilon", builds the fingertips, the merge and the finger
bodies, runs the collision check and, on "Unwanted Collision? Yes", "Remove[s] the Grasp Sets
from the List" and selects again. :func:`paper_loop` is that loop; :func:`paper_greedy` is its
first pass alone (the one-shot rule, kept for ablations).

How "the grasp sets" are read (one rule, here):

* Each part has its own list: its ranked grasp sets, best epsilon first (from the configured
  ``grasp_choice`` on, or the candidate ranks a caller hands over, e.g. the environment's top-K
  distinct slots). The first design uses the head of every list (the paper's one-shot choice).
* "Select the grasp sets with max epsilon" (the next epsilon rank): the combinations not yet
  tried and holding no removed set are selected best first, a lazy best-first enumeration, by
  the sum of their list positions (how many ranks down the lists they go), ties to the smaller
  epsilon loss (the sum over the parts of 1 - epsilon / epsilon of the part's list head), then
  to the lower positions of the first parts. A loss-only order was tried and rejected: a part
  with many near-equal sets then takes every step (14 futile steps on a job the rank order
  solves in 3).
* "Remove the grasp sets from the list", after a design that is not feasible:
  - a set that is at fault on its own is removed from its part's list for good
    (:func:`own_offenders`): the part collides with the fingers; the part has no buildable
    fingertips of its own (a failed merge, retried with each part alone); the finger body stage
    blames it on its own (the ``parts`` of its InfeasibleDesign, kept as ``Design.finger_blame``:
    the part whose grip the jaw opening cannot reach, a part that alone needs a longer finger or
    blocks every guideline); in a one-part design, any failure;
  - a failure of the parts together (a body failure blaming every part or none, e.g. the finger
    length; closure lost to another part's fingertip; a merge that only fails with all parts)
    removes only that combination: each of its sets may still work with other partners.
  :func:`offending_parts` names the parts a failure concerns (reported as ``blamed``).
* The subtraction order is re-chosen by the paper's rule (Ap, ties to the smaller As) for each new
  combination, unless the caller fixes the orders.
* The first pass stops at the first feasible design, when no combination is left (``exhausted``:
  a part without a set, or every combination tried or removed), or after ``max_attempts`` designs.
  No combination is built twice in it. The design returned is the feasible one, else the first
  attempt's (the paper's one-shot design), so the loop never reports less than the one-shot rule.
* The second pass (``second_pass``, default on) runs only when the first pass ends with nothing
  feasible and attempts are left, so every job the first pass serves keeps its design and its
  attempts. Fig. 2 fixes neither the subtraction order nor whether a removal is final; the first
  pass reads both narrowly (the paper's order, blame taken at its word), the second questions
  exactly those two choices, within the same ``max_attempts``:
  - it walks the combinations again, best first, skipping only sets removed for a reason no
    partner or order changes (the part's own fingertips cannot be made; a one-part job). A
    combination the first pass skipped (a set removed by a blame that may have been wrong, e.g. a
    finger length set by the parts together, a collision of a finger that another order shapes
    differently) or did not reach is built with the paper's order (``retry="revisit"``);
  - each combination that failed in a way an order can change (anything but a part without
    fingertips of its own) is rebuilt with the other subtraction orders before the walk moves on
    (``retry="order"``): per jaw, cheapest first (fewest jaws changed from the paper's orders,
    then fewest parts swapped), only pairs not built yet, and never with a jaw order whose finger
    already failed on those sets (its body or a collision of that finger: a jaw's finger depends
    only on its own order and the grasp sets).
  Every build counts in ``designs_evaluated`` and is listed in the attempts with its orders.
"""

from __future__ import annotations

import heapq
import itertools
import math
import re
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from gafd.design_config import DEFAULT_MAX_ATTEMPTS, LOOP_POLICIES
from gafd.errors import ConfigError, InfeasibleDesign
from gafd.grasp_set import JAWS
from gafd.multifunction import merge, paper_orders
from gafd.pipeline import Design, Prepared, Progress, build_design, merge_params

__all__ = ["DEFAULT_MAX_ATTEMPTS", "LOOP_POLICIES", "MAX_COMBINATIONS", "Attempt", "LoopResult", "offending_parts", "own_offenders", "paper_greedy",
           "paper_loop", "run_loop"]



#: Most combinations the loop's best-first enumeration visits (built or skipped as removed), a
#: guard for long lists with many removals; the attempts are bounded by ``max_attempts``.
MAX_COMBINATIONS = 100_000


def _quiet(_: str) -> None:
    pass


@dataclass
class Attempt:
    """One design the loop built.

    Attributes:
        index: 0 for the first design (the paper's one-shot choice).
        choices: part -> rank index into its ranked grasp sets.
        order: ``{"left": [...], "right": [...]}``, main part first (empty when the merge failed).
        feasible: the design is feasible.
        reasons: why it is not (empty when feasible).
        blamed: the parts the failure names (:func:`offending_parts`).
        removed: parts whose grasp set was removed from their list after this attempt
            (:func:`own_offenders`; empty: only this combination is removed).
        seconds: wall time of the build, s.
        retry: ``""`` for the first pass; in the second pass ``"order"`` (a combination built
            before, now with other subtraction orders) or ``"revisit"`` (a combination the first
            pass skipped or did not reach).
    """

    index: int
    choices: dict[str, int]
    order: dict[str, list[str]]
    feasible: bool
    reasons: list[str]
    blamed: list[str] = field(default_factory=list)
    removed: list[str] = field(default_factory=list)
    seconds: float = 0.0
    retry: str = ""

    def to_dict(self) -> dict:
        """JSON-ready (the ``attempts`` entries of ``report.json``; ``retry`` only on second-pass
        attempts)."""
        out = {
            "index": self.index, "choices": dict(self.choices), "order": {k: list(v) for k, v in self.order.items()},
            "feasible": self.feasible, "reasons": list(self.reasons), "blamed": list(self.blamed), "removed": list(self.removed),
            "seconds": round(float(self.seconds), 4),
        }
        if self.retry:
            out["retry"] = self.retry
        return out


@dataclass
class LoopResult:
    """What a loop found.

    Attributes:
        design: the feasible design, else the first attempt's design.
        attempts: every design built, in order.
        policy: ``"paper_loop"`` or ``"paper_greedy"``.
        stopped: ``"feasible"``, ``"exhausted"`` (no grasp set left to try), ``"max_attempts"``
            or ``"one_shot"`` (paper_greedy's single design was not feasible).
        max_attempts: the bound in force.
    """

    design: Design
    attempts: list[Attempt]
    policy: str
    stopped: str
    max_attempts: int

    @property
    def feasible(self) -> bool:
        return self.design.feasible

    @property
    def designs_evaluated(self) -> int:
        """Designs built (the number of attempts)."""
        return len(self.attempts)

    @property
    def final(self) -> Attempt:
        """The attempt whose design is :attr:`design`."""
        return next((a for a in self.attempts if a.feasible), self.attempts[0])

    def to_dict(self) -> dict:
        """JSON-ready summary (``report.json``'s ``loop``, ``designs_evaluated``, ``attempts``)."""
        return {
            "policy": self.policy, "stopped": self.stopped, "max_attempts": self.max_attempts,
            "designs_evaluated": self.designs_evaluated, "final_attempt": self.final.index,
            "attempts": [a.to_dict() for a in self.attempts],
        }


def offending_parts(design: Design) -> list[str]:
    """The parts whose current grasp set a design that is not feasible blames (task order).

    Structural throughout, never read from reason texts: a collision, a part the merged
    fingertips do not hold, a part without a grasp set; for a finger body, the parts the body
    stage blamed (``Design.finger_blame``, from its InfeasibleDesign's ``parts``: e.g. the part
    whose grip the jaw opening cannot reach); for a merge that fails, each part whose own
    fingertips cannot be made alone. Every part when nothing names one; empty for a feasible
    design.
    """
    if design.feasible:
        return []
    prepared = design.prepared
    names = prepared.names
    missing = [n for n in names if n not in design.parts]
    if missing:
        return missing
    if design.merged is None:
        return _merge_offenders(design) or list(names)
    if design.finger_errors:
        blamed = {n for jaw in design.finger_errors for n in design.finger_blame.get(jaw, ())}
        return [n for n in names if n in blamed] or list(names)
    out = []
    for n in names:
        pd, pr = design.parts[n], design.merged.parts[n]
        lost = not all(math.isfinite(float(pr.after[jaw].advance_mm)) for jaw in JAWS) or pr.epsilon_final <= 0
        if lost or (pd.clash is not None and not pd.clash.collision_free):
            out.append(n)
    return out or list(names)


def own_offenders(design: Design) -> list[str]:
    """The parts of a design that is not feasible whose own grasp set is at fault (task order):
    those :func:`paper_loop` removes from their lists.

    A part without a grasp set; a part whose own fingertips cannot be made (a failed merge); a
    part that collides with the fingers; a part the finger body stage blames on its own
    (``Design.finger_blame``). Not a failure of the parts together (a body blaming every part or none, a
    merge that only fails with all the parts, closure lost to another part's fingertip): that
    removes only the combination. In a one-part design every failure is that part's.
    """
    if design.feasible:
        return []
    names = design.prepared.names
    blamed = offending_parts(design)
    if len(names) == 1:
        return blamed
    if any(n not in design.parts for n in names):
        return blamed
    if design.merged is None:
        return _merge_offenders(design)
    if design.finger_errors:
        return [] if set(blamed) == set(names) else blamed
    return [n for n in names if design.parts[n].clash is not None and not design.parts[n].clash.collision_free]


def _merge_offenders(design: Design) -> list[str]:
    """Parts whose own fingertips cannot be made (each part merged alone)."""
    prepared = design.prepared
    out = []
    for n in prepared.names:
        _, per = merge_params(prepared, [n])
        try:
            merge({n: prepared.parts[n].part.mesh}, {n: design.parts[n].grasp}, None, None, per[n], part_params=per)
        except InfeasibleDesign:
            out.append(n)
    return out


def _lists(prepared: Prepared, start: Mapping[str, int] | None, candidates: Mapping[str, Sequence[int]] | None) -> dict[str, list[int]]:
    """Each part's list of rank indices to try, best first."""
    start = dict(start or {})
    out: dict[str, list[int]] = {}
    for n in prepared.names:
        n_ranked = len(prepared.parts[n].ranking.grasps)
        if candidates is not None and n in candidates:
            lst = list(dict.fromkeys(int(i) for i in candidates[n]))  # a rank named twice is tried once
            bad = [i for i in lst if not 0 <= i < n_ranked]
            if bad:
                raise ConfigError(f"loop candidates for {n!r} name rank(s) {bad}, but it has {n_ranked} ranked grasp sets")
        else:
            s = int(start.get(n, 0))
            if n_ranked and not 0 <= s < n_ranked:
                raise ConfigError(f"grasp choice for {n!r} is {s}, but it has {n_ranked} ranked grasp sets (0..{n_ranked - 1})")
            lst = list(range(s, n_ranked))
        out[n] = lst
    return out


def paper_loop(
    prepared: Prepared,
    *,
    start: Mapping[str, int] | None = None,
    candidates: Mapping[str, Sequence[int]] | None = None,
    order_left: Sequence[str] | None = None,
    order_right: Sequence[str] | None = None,
    max_attempts: int = DEFAULT_MAX_ATTEMPTS,
    clash: bool = True,
    progress: Progress = _quiet,
    second_pass: bool = True,
) -> LoopResult:
    """The paper's loop (Fig. 2) on a prepared job; see the module docstring for the rules.

    Args:
        prepared: output of :func:`gafd.pipeline.prepare`.
        start: part -> first rank index to try (default 0, the best epsilon); its list runs from
            there down the ranking.
        candidates: part -> the rank indices to try, in order (instead of ``start``; e.g. the
            environment's distinct slots). A part not named uses its whole ranking.
        order_left, order_right: fixed subtraction orders (default: the paper's rule, re-chosen
            for every combination).
        max_attempts: most designs built (>= 1).
        clash: run the clash check (without it a collision is never seen).
        progress: called with each stage's name.
        second_pass: when the first pass ends with nothing feasible and attempts are left, retry
            the failed combinations with other subtraction orders and revisit the sets removed
            for a reason that may have been wrong (:func:`_second_pass`); False: the first pass
            alone.

    Returns:
        A :class:`LoopResult` (the design, every attempt, why the loop stopped).

    Raises:
        ConfigError: ``max_attempts`` < 1, a start or candidate rank out of range, a bad order.
    """
    if not isinstance(max_attempts, int) or isinstance(max_attempts, bool) or max_attempts < 1:
        raise ConfigError(f"loop max_attempts must be an integer >= 1, got {max_attempts!r}")
    lists = _lists(prepared, start, candidates)
    names = prepared.names
    attempts: list[Attempt] = []
    designs: list[Design] = []
    if any(not lists[n] for n in names):  # a part without any grasp set: one design says why
        design = build_design(prepared, {n: (lists[n][0] if lists[n] else 0) for n in names}, order_left, order_right,
                              clash=clash, progress=progress)
        attempts.append(Attempt(0, {n: (lists[n][0] if lists[n] else 0) for n in names}, dict(design.order), design.feasible,
                                list(design.reasons), blamed=offending_parts(design)))
        return LoopResult(design, attempts, "paper_loop", "feasible" if design.feasible else "exhausted", max_attempts)
    # epsilon loss of each list position: 1 - epsilon / the list head's epsilon (0 for the head)
    loss = {}
    for n in names:
        eps = [float(prepared.parts[n].ranking.grasps[i].epsilon) for i in lists[n]]
        loss[n] = [1.0 - e / eps[0] if eps[0] > 0 else float(k) for k, e in enumerate(eps)]
    banned: dict[str, set[int]] = {n: set() for n in names}  # list positions removed per part
    certain: dict[str, set[int]] = {n: set() for n in names}  # of those, removed for a reason no partner or order changes
    built: dict[tuple[int, ...], tuple[Design, bool]] = {}  # the first pass's failed builds (design, own merge failure)

    def key(c: tuple[int, ...]) -> tuple[int, float, tuple[int, ...]]:
        return (sum(c), sum(loss[n][i] for n, i in zip(names, c)), c)

    head = tuple(0 for _ in names)
    heap, seen = [key(head)], {head}
    stopped, popped = "exhausted", 0
    while heap and popped < MAX_COMBINATIONS:
        if len(attempts) >= max_attempts:
            stopped = "max_attempts"
            break
        combo = heapq.heappop(heap)[-1]
        popped += 1
        for k in range(len(names)):  # successors: one part one step down its list
            nxt = combo[:k] + (combo[k] + 1,) + combo[k + 1:]
            if nxt[k] < len(lists[names[k]]) and nxt not in seen:
                seen.add(nxt)
                heapq.heappush(heap, key(nxt))
        if any(i in banned[n] for n, i in zip(names, combo)):
            continue  # a removed grasp set: not selected again
        choice = {n: lists[n][i] for n, i in zip(names, combo)}
        t = time.perf_counter()
        design = build_design(prepared, choice, order_left, order_right, clash=clash, progress=progress)
        att = Attempt(len(attempts), choice, dict(design.order), design.feasible, list(design.reasons),
                      seconds=time.perf_counter() - t)
        attempts.append(att)
        designs.append(design)
        if design.feasible:
            stopped = "feasible"
            break
        att.blamed = offending_parts(design)
        att.removed = own_offenders(design)
        for n in att.removed:
            banned[n].add(combo[names.index(n)])
        if design.merged is None or len(names) == 1:  # its own fingertips cannot be made / no partner to blame instead
            for n in att.removed:
                certain[n].add(combo[names.index(n)])
        built[combo] = (design, design.merged is None and bool(att.removed))
        if any(len(banned[n]) == len(lists[n]) for n in names):
            break  # a part has no grasp set left
    if second_pass and stopped != "feasible" and len(attempts) < max_attempts and len(names) > 1:
        stopped = _second_pass(prepared, lists, key, certain, built, max_attempts, order_left, order_right, clash, progress,
                               attempts, designs)
    final = next((d for d in designs if d.feasible), designs[0])
    return LoopResult(final, attempts, "paper_loop", stopped, max_attempts)


#: The finger a clash detail of :func:`gafd.clash.clash_check` is about ("the open left finger ...").
_FINGER_IN_CLASH = re.compile(r"\bthe (?:open )?(left|right) finger\b")


def _inversions(order: Sequence[str], ref: Sequence[str]) -> int:
    """How many pairs of parts ``order`` puts the other way round from ``ref`` (0: the same order)."""
    pos = [ref.index(n) for n in order]
    return sum(pos[i] > pos[j] for i in range(len(pos)) for j in range(i + 1, len(pos)))


@dataclass
class _Combo:
    """What the loop knows of one combination of grasp sets (second pass).

    Attributes:
        choice: part -> rank index.
        paper: the orders the first build used (the paper's rule or the caller's), per jaw; None
            when they cannot be known (a part's own fingertips cannot be made).
        changeable: another subtraction order may make it feasible (not: a part's own fingertips
            cannot be made, or both orders are fixed by the caller).
        tried: the order pairs built, ``(left, right)``.
        bad: per jaw, the orders whose finger body failed or collided with a part (a jaw's finger
            depends only on its own order and the grasp sets: a candidate with one of them cannot
            be feasible).
    """

    choice: dict[str, int]
    paper: dict[str, tuple[str, ...]] | None
    changeable: bool
    tried: set[tuple[tuple[str, ...], tuple[str, ...]]] = field(default_factory=set)
    bad: dict[str, set[tuple[str, ...]]] = field(default_factory=lambda: {j: set() for j in JAWS})

    @classmethod
    def first(cls, prepared: Prepared, design: Design, choice: dict[str, int], order_left: Sequence[str] | None,
              order_right: Sequence[str] | None, *, own_merge: bool) -> "_Combo":
        """The record of a combination's first build (its orders: the paper's rule unless fixed)."""
        paper: dict[str, tuple[str, ...]] | None
        if design.merged is not None:
            paper = {j: tuple(design.order[j]) for j in JAWS}
        elif own_merge:
            paper = None
        else:  # a merge that fails only with all parts: the orders it was built with, without merging
            base, _ = merge_params(prepared, prepared.names)
            try:
                rule = paper_orders({n: prepared.parts[n].part.mesh for n in prepared.names},
                                    {n: design.parts[n].grasp for n in prepared.names}, base)
            except InfeasibleDesign:
                rule = None
            fixed = {"left": order_left, "right": order_right}
            paper = None if rule is None else {j: tuple(fixed[j] if fixed[j] is not None else rule[j]) for j in JAWS}
        rec = cls(dict(choice), paper, paper is not None and (order_left is None or order_right is None))
        rec.note(design, paper)
        return rec

    def note(self, design: Design, orders: Mapping[str, Sequence[str]] | None) -> None:
        """Record a build with ``orders`` (per jaw)."""
        if orders is None:
            return
        pair = (tuple(orders["left"]), tuple(orders["right"]))
        self.tried.add(pair)
        if design.merged is None:
            return
        jaws = set(design.finger_errors)
        for pd in design.parts.values():  # a collision of one finger: that finger's own geometry
            if pd.clash is not None and not pd.clash.collision_free:
                jaws.update(m.group(1) for d in pd.clash.details for m in [_FINGER_IN_CLASH.search(d)] if m)
        for jaw in jaws:
            self.bad[jaw].add(pair[0] if jaw == "left" else pair[1])

    def next_orders(self, names: Sequence[str], order_left: Sequence[str] | None,
                    order_right: Sequence[str] | None) -> tuple[tuple[str, ...], tuple[str, ...]] | None:
        """The cheapest order pair not built yet that may be feasible: fewest jaws changed from the
        first build's orders, then fewest parts swapped, then the permutations' own order; None
        when none is left."""
        if not self.changeable or self.paper is None:
            return None
        perms = [tuple(p) for p in itertools.permutations(names)]
        lefts = [tuple(order_left)] if order_left is not None else perms
        rights = [tuple(order_right)] if order_right is not None else perms
        pl, pr = self.paper["left"], self.paper["right"]
        best, best_key = None, None
        for il, lo in enumerate(lefts):
            if lo in self.bad["left"]:
                continue
            for ir, ro in enumerate(rights):
                if ro in self.bad["right"] or (lo, ro) in self.tried:
                    continue
                k = ((lo != pl) + (ro != pr), _inversions(lo, pl) + _inversions(ro, pr), il, ir)
                if best_key is None or k < best_key:
                    best, best_key = (lo, ro), k
        return best


def _second_pass(
    prepared: Prepared, lists: Mapping[str, list[int]], key, certain: Mapping[str, set[int]],
    built: Mapping[tuple[int, ...], tuple[Design, bool]],
    max_attempts: int, order_left: Sequence[str] | None, order_right: Sequence[str] | None, clash: bool, progress: Progress,
    attempts: list[Attempt], designs: list[Design],
) -> str:
    """The loop's second pass, after a first pass without a feasible design; appends to
    ``attempts`` and ``designs``, returns why it stopped (``feasible``, ``max_attempts``,
    ``exhausted``).

    The combinations are walked again, best first as in the first pass, skipping only those that
    hold a set removed for a reason no partner or order changes (``certain``: the part's own
    fingertips cannot be made, or the job has one part). A combination the first pass did not
    build (its set removed by a blame that may have been wrong, e.g. a finger length set by the
    parts together, or not reached) is built with the first pass's orders (``retry="revisit"``);
    then every combination that failed in a way an order can change is rebuilt with the other
    subtraction orders, cheapest first (:meth:`_Combo.next_orders`, ``retry="order"``), before
    the walk moves on. Nothing is built twice; every build counts against ``max_attempts``.
    """
    names = prepared.names
    head = tuple(0 for _ in names)
    heap, seen, popped = [key(head)], {head}, 0
    banned = {n: set(v) for n, v in certain.items()}

    def build(choice: dict[str, int], ol, or_, retry: str) -> Design:
        t = time.perf_counter()
        design = build_design(prepared, choice, ol, or_, clash=clash, progress=progress)
        order = dict(design.order) if design.merged is not None else (
            {"left": list(ol), "right": list(or_)} if ol is not None and or_ is not None else {})
        att = Attempt(len(attempts), dict(choice), order, design.feasible, list(design.reasons),
                      seconds=time.perf_counter() - t, retry=retry)
        if not design.feasible:
            att.blamed = offending_parts(design)
        attempts.append(att)
        designs.append(design)
        return design

    while heap and popped < MAX_COMBINATIONS:
        combo = heapq.heappop(heap)[-1]
        popped += 1
        for k in range(len(names)):
            nxt = combo[:k] + (combo[k] + 1,) + combo[k + 1:]
            if nxt[k] < len(lists[names[k]]) and nxt not in seen:
                seen.add(nxt)
                heapq.heappush(heap, key(nxt))
        if any(i in banned[n] for n, i in zip(names, combo)):
            continue
        choice = {n: lists[n][i] for n, i in zip(names, combo)}
        if combo in built:
            first, own_merge = built[combo]
            rec = _Combo.first(prepared, first, choice, order_left, order_right, own_merge=own_merge)
        else:  # the revisit: first with the orders the first pass would have used
            if len(attempts) >= max_attempts:
                return "max_attempts"
            design = build(choice, order_left, order_right, "revisit")
            if design.feasible:
                return "feasible"
            own = _merge_offenders(design) if design.merged is None else []
            attempts[-1].removed = own
            for n in own:  # its own fingertips cannot be made: no partner or order helps
                banned[n].add(combo[names.index(n)])
            rec = _Combo.first(prepared, design, choice, order_left, order_right, own_merge=bool(own))
        while (pair := rec.next_orders(names, order_left, order_right)) is not None:
            if len(attempts) >= max_attempts:
                return "max_attempts"
            design = build(choice, list(pair[0]), list(pair[1]), "order")
            if design.feasible:
                return "feasible"
            rec.note(design, {"left": pair[0], "right": pair[1]})
        if any(len(banned[n]) == len(lists[n]) for n in names):
            break
    return "exhausted"


def paper_greedy(
    prepared: Prepared,
    *,
    start: Mapping[str, int] | None = None,
    candidates: Mapping[str, Sequence[int]] | None = None,
    order_left: Sequence[str] | None = None,
    order_right: Sequence[str] | None = None,
    clash: bool = True,
    progress: Progress = _quiet,
) -> LoopResult:
    """The paper's one-shot rule: the first pass of :func:`paper_loop` (one design, no retry)."""
    res = paper_loop(prepared, start=start, candidates=candidates, order_left=order_left, order_right=order_right,
                     max_attempts=1, clash=clash, progress=progress)
    return LoopResult(res.design, res.attempts, "paper_greedy", "feasible" if res.feasible else "one_shot", 1)


def run_loop(prepared: Prepared, policy: str = "paper_loop", *, max_attempts: int = DEFAULT_MAX_ATTEMPTS, **kw) -> LoopResult:
    """:func:`paper_loop` or :func:`paper_greedy` by name (``loop.policy`` of a design config).

    Raises:
        ConfigError: an unknown policy name.
    """
    if policy == "paper_loop":
        return paper_loop(prepared, max_attempts=max_attempts, **kw)
    if policy == "paper_greedy":
        return paper_greedy(prepared, **kw)
    raise ConfigError(f"unknown design policy {policy!r}: use one of {', '.join(LOOP_POLICIES)}")
