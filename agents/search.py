"""Reference policies that stay honest above two parts: an exact oracle and a beam search.

Both play ``gafd/MultiFunctionFinger-v0`` (any version with its decisions: one grasp slot per
part, then the left and the right subtraction order) through the interface of
:mod:`agents.policies` (``reset(env)``, ``predict(obs, action_masks)``, ``designs_evaluated``).

* :class:`ExactOraclePolicy` (``oracle``): the best design of the task under the environment's
  own reward, found without building every design. Each jaw's fingertip depends only on the
  grasp-slot choice and that jaw's order, so for each choice every order is merged once per jaw
  (:func:`gafd.multifunction.merged_jaw`, ``2 x n!`` merges per choice instead of ``(n!)^2``
  full builds) and the (left order, right order) pairs are combined: a part's final epsilon
  from its left contacts under the left order and its right contacts under the right order
  (:func:`gafd.multifunction.contact_epsilon`, memoised on the contacts). The reward is then
  refined best first under upper bounds (parts whose epsilon is not computed yet count 1, the
  collision-free term counts ``collision_free``, the pick term ``success``): a design's
  remaining part epsilons, then its finger bodies (per jaw and order, cached) and clash check,
  then (with the pick in the reward) its MuJoCo pick on the environment itself, only while its
  bound can still beat the best exact reward found. The result is the exact argmax (ties to
  the paper's decisions, then to the enumeration order, as :class:`agents.policies.OraclePolicy`).
  Tasks of more than ``max_parts`` parts (default 3) play the baseline and set ``too_large``.
* :class:`BeamSearchPolicy` (``beam_search``): a beam over the decision sequence; each partial
  sequence is scored by completing it with the paper's rule and building the design (the
  environment's own reward on a second environment). ``width`` prefixes are kept per step.
  With the MuJoCo pick in the reward the beam (and best_known's local search) steers by the
  no-pick reward; the pick then runs only on designs whose bound (no-pick reward + the success
  weight) can still beat the best picked design (``_Evaluator.pick``), so the answer is the best
  of the designs built under the env's whole reward.
* :class:`BestKnownPolicy` (``best_known``): the exact oracle up to ``exact_parts`` parts; above,
  a wide beam search followed by a first-improvement local search (change one part's grasp
  slot, swap two parts in one finger's order) until no neighbour improves or ``budget`` designs
  have been built. It is a large-budget search, not a proof: its ``designs_evaluated`` is
  reported with every result.
"""

from __future__ import annotations

import heapq
import itertools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gafd.errors import ConfigError, GafdError, InfeasibleDesign

from agents.policies import BaselinePolicy, DesignScorer, Policy, n_designs

__all__ = ["BeamSearchPolicy", "BestKnownPolicy", "ExactOraclePolicy", "FactoredTask", "design_sequence"]


def design_sequence(g: tuple[int, ...], lo: tuple[int, ...], ro: tuple[int, ...]) -> list[int]:
    """The env's action sequence of a design: the grasp slots, then each order without its forced last part."""
    return list(g) + list(lo[:-1]) + list(ro[:-1])


@dataclass
class _ChoiceData:
    """One grasp-slot choice: the grasps, the parts in their grippers' frames, the merge floor and,
    per jaw and order (a tuple of part indices), every part's contacts after that jaw's merge
    (None: that jaw cannot be merged in that order)."""

    grasps: dict[str, Any]
    meshes_g: dict[str, Any]
    z_min: float
    contacts: dict[str, dict[tuple[int, ...], list[Any] | None]]


class FactoredTask:
    """Exact no-pick rewards of the designs of one task, factored per jaw (see the module docstring).

    Args:
        u: the unwrapped environment, reset on the task.
        keep: merged fingertips and finger bodies kept (least recently used dropped first; each
            takes up to a few MB).

    The reward figures are the environment's (:func:`envs.outcome.build_outcome` and the env's
    final step): epsilon score = mean over parts of clip(epsilon_final / max(best own-fingertip
    epsilon of the part's slots, epsilon_initial), 0, 1); collision-free rate = share of parts
    whose clash check passes; a design whose merge or finger body cannot be made gets
    ``-infeasible_penalty``. ``jaw_merges`` (one per choice, jaw and order), ``bodies``,
    ``clash_checks`` and ``epsilons`` count the work done.
    """

    def __init__(self, u, *, keep: int = 32) -> None:
        from gafd.body import BodyParams
        from gafd.pipeline import merge_params

        self.u = u
        tf = u.features
        self.names: list[str] = list(tf.names)
        self.n = len(self.names)
        self.prepared = u.prepared
        self.tf = tf
        self.w = u.weights
        self.clash = bool(u.clash)
        self.base, self.per = merge_params(self.prepared, self.names)
        self.meshes = {nm: self.prepared.parts[nm].part.mesh for nm in self.names}
        cfg = self.prepared.config
        self.bp = BodyParams(thickness_mm=cfg.body.thickness_mm, clearance_mm=cfg.body.clearance_mm,
                             open_clearance_mm=cfg.body.open_clearance_mm)
        self.mat = self.prepared.materials.material(cfg.finger_material)
        self.perms: list[tuple[int, ...]] = list(itertools.permutations(range(self.n)))
        self.keep = int(keep)
        self._choices: dict[tuple[int, ...], _ChoiceData] = {}
        self._fingers: dict[tuple, Any] = {}
        self._eps_memo: list[dict[bytes, float]] = [{} for _ in self.names]
        self.jaw_merges = self.bodies = self.clash_checks = self.epsilons = 0

    # ------------------------------------------------------------------ pieces

    def _tip(self, cd: _ChoiceData, jaw: str, p: tuple[int, ...]):
        from gafd.multifunction import merged_jaw

        return merged_jaw(jaw, [self.names[i] for i in p], cd.meshes_g, cd.grasps, self.base, cd.z_min)

    def choice(self, g: tuple[int, ...]) -> _ChoiceData:
        """Choice ``g``'s contacts: each jaw's orders merged once (:func:`gafd.multifunction.merged_jaw`)."""
        hit = self._choices.get(g)
        if hit is not None:
            return hit
        from gafd.fingertip import part_in_gripper_frame
        from gafd.multifunction import jaw_contacts_after, merge_floor_z

        grasps = {nm: self.prepared.parts[nm].ranking.grasps[self.tf.candidates[i][g[i]].rank] for i, nm in enumerate(self.names)}
        meshes_g = {nm: part_in_gripper_frame(self.meshes[nm], grasps[nm]) for nm in self.names}
        fp = self.base.fingertip
        cd = _ChoiceData(grasps, meshes_g, merge_floor_z(grasps, fp), {"left": {}, "right": {}})
        tol, npts = fp.contact_tol_mm, int(self.base.n_contacts_per_jaw)
        for jaw in ("left", "right"):
            for p in self.perms:
                self.jaw_merges += 1
                try:
                    tip, surf = self._tip(cd, jaw, p)
                except InfeasibleDesign:
                    cd.contacts[jaw][p] = None
                    continue
                cd.contacts[jaw][p] = [jaw_contacts_after(tip, surf[nm], grasps[nm], tol=tol, n_points=npts) for nm in self.names]
        self._choices[g] = cd
        return cd

    def feasible_merge(self, g: tuple[int, ...], lo: tuple[int, ...], ro: tuple[int, ...]) -> bool:
        """Whether both jaws of design (g, lo, ro) merge (else the env's merge refuses the design)."""
        cd = self.choice(g)
        return cd.contacts["left"][lo] is not None and cd.contacts["right"][ro] is not None

    def _key(self, g: tuple[int, ...], lo: tuple[int, ...], ro: tuple[int, ...], i: int) -> bytes:
        cd = self.choice(g)
        a, b = cd.contacts["left"][lo][i], cd.contacts["right"][ro][i]
        return a.points.tobytes() + a.normals.tobytes() + b"|" + b.points.tobytes() + b.normals.tobytes()

    def next_part(self, g: tuple[int, ...], lo: tuple[int, ...], ro: tuple[int, ...], done: tuple[int, ...]) -> int:
        """The part to score next in design (g, lo, ro), given the parts ``done``: one whose epsilon
        is memoised already (its contacts occur in a design scored before), else the first left."""
        left = [i for i in range(self.n) if i not in done]
        return next((i for i in left if self._key(g, lo, ro, i) in self._eps_memo[i]), left[0])

    def part_score(self, g: tuple[int, ...], lo: tuple[int, ...], ro: tuple[int, ...], i: int) -> float:
        """Part ``i``'s epsilon score in design (g, lo, ro) (the env's clip(epsilon_final / best, 0, 1))."""
        from gafd.multifunction import contact_epsilon

        cd = self.choice(g)
        nm = self.names[i]
        a, b = cd.contacts["left"][lo][i], cd.contacts["right"][ro][i]
        key = self._key(g, lo, ro, i)
        memo = self._eps_memo[i]
        ef = memo.get(key)
        if ef is None:
            ef = float(contact_epsilon(self.meshes[nm], a, b, self.per[nm]))
            memo[key] = ef
            self.epsilons += 1
        ef = ef if math.isfinite(ef) else 0.0
        ei = float(self.tf.candidates[i][g[i]].epsilon_initial)  # the merge's epsilon_initial (own fingertips)
        best = max(self.tf.epsilon_best[i], ei if math.isfinite(ei) else 0.0)
        return min(max(ef / best, 0.0), 1.0) if best > 0 else 0.0

    def epsilon_score(self, g: tuple[int, ...], lo: tuple[int, ...], ro: tuple[int, ...]) -> float:
        """The epsilon score of design (g, lo, ro): the mean of :meth:`part_score` (summed in part order, as the env)."""
        return float(sum(self.part_score(g, lo, ro, i) for i in range(self.n)) / max(self.n, 1))

    def finger(self, g: tuple[int, ...], jaw: str, order: tuple[int, ...]):
        """The finger body of ``jaw`` for choice ``g`` and that jaw's order (None: cannot be built)."""
        key = (g, jaw, order)
        if key in self._fingers:
            self._fingers[key] = self._fingers.pop(key)  # most recently used last
            return self._fingers[key]
        from gafd.body import build_finger

        cd = self.choice(g)
        tip, _ = self._tip(cd, jaw, order)  # merged again (cheap): the fingertips are not kept with the contacts
        adv = {nm: float(c.advance_mm) for nm, c in zip(self.names, cd.contacts[jaw][order])}
        try:
            f = build_finger(tip, jaw, cd.meshes_g, adv, self.prepared.gripper, self.mat, self.bp)
        except InfeasibleDesign:
            f = None
        self.bodies += 1
        self._fingers[key] = f
        while len(self._fingers) > self.keep:
            self._fingers.pop(next(iter(self._fingers)))
        return f

    def reward_no_pick(self, g: tuple[int, ...], lo: tuple[int, ...], ro: tuple[int, ...], eps_score: float) -> tuple[float, bool]:
        """(the env's reward without the pick term, built) of design (g, lo, ro) of epsilon score ``eps_score``."""
        from gafd.clash import clash_check
        from gafd.fingertip import table_z

        if not self.feasible_merge(g, lo, ro):
            return -float(self.w.infeasible_penalty), False
        fl, fr = self.finger(g, "left", lo), self.finger(g, "right", ro)
        if fl is None or fr is None:
            return -float(self.w.infeasible_penalty), False
        r_eps = self.w.epsilon * eps_score
        r_cf = 0.0
        if self.clash:
            cd = self.choice(g)
            cl, cr = cd.contacts["left"][lo], cd.contacts["right"][ro]
            cf = []
            for i, nm in enumerate(self.names):
                res = clash_check(fl, fr, cd.meshes_g[nm], float(cl[i].advance_mm), float(cr[i].advance_mm),
                                  table_z(cd.grasps[nm]), open_clearance_mm=self.bp.open_clearance_mm)
                self.clash_checks += 1
                cf.append(float(res.collision_free))
            r_cf = self.w.collision_free * (sum(cf) / max(self.n, 1))
        return float(r_eps + 0.0 + r_cf + 0.0), True


class ExactOraclePolicy(Policy):
    """The exact best design of tasks of up to ``max_parts`` parts (see the module docstring).

    Attributes after ``reset``: ``best_reward`` (the env's reward of the design played),
    ``designs_evaluated`` (designs scored: every design of the task, each exactly or by a bound
    that cannot beat the best), ``designs_built`` (designs whose whole reward was computed: bodies
    and clash check), ``designs_simulated`` (MuJoCo picks run), ``merges`` (one-jaw merges),
    ``epsilons``, ``bodies``, ``clash_checks`` (the work done), ``too_large``.
    """

    name = "oracle"

    def __init__(self, max_parts: int = 3, *, max_designs: int | None = None) -> None:
        super().__init__()
        if not (isinstance(max_parts, (int, np.integer)) and max_parts >= 1):
            raise ConfigError(f"oracle max_parts must be an integer >= 1, got {max_parts!r}")
        if max_designs is not None and max_designs < 1:
            raise ConfigError(f"oracle max_designs must be >= 1, got {max_designs}")
        self.max_parts = int(max_parts)
        #: tasks of more parts are still searched when they have at most this many designs
        self.max_designs = max_designs
        self._scorer = DesignScorer()
        self._baseline = BaselinePolicy()
        self._plan: list[int] = []
        self.best_reward: float | None = None
        self.best_decisions: Any = None
        self.designs_built = 0
        self.designs_simulated = 0
        self.merges = self.epsilons = self.bodies = self.clash_checks = 0
        #: the best reward as the search computed it (equal to ``best_reward``, the env's, on every task)
        self.search_reward: float | None = None

    def reset(self, env) -> None:
        super().reset(env)
        u = env.unwrapped
        self._plan, self.best_reward, self.best_decisions, self.search_reward = [], None, None, None
        self.designs_built = self.designs_simulated = 0
        self.merges = self.epsilons = self.bodies = self.clash_checks = 0
        n = u.n_parts
        if n > self.max_parts and (self.max_designs is None or n_designs(env) > self.max_designs):
            self.too_large = True
            self.designs_evaluated = 0
            self._baseline.reset(env)
            return
        seq, r = self.search(u)
        self._plan = seq
        self.best_reward = r

    def search(self, u) -> tuple[list[int], float]:
        """(the best action sequence, its reward) of the task of the unwrapped env ``u``.

        Best first over upper bounds (heap items ``(-bound, enumeration index, state, g, lo, ro,
        what is known)``): state 0, the epsilon scores of some parts known (each other part
        counts 1; parts whose epsilon is memoised are taken first); 1, the epsilon score known (bodies and clash pending; the collision-free
        and pick terms count their weights); 2, the no-pick reward known (the pick pending); 3,
        exact. The first exact item popped is the best design (ties: the lower enumeration index;
        the paper's decisions come first).
        """
        sc = self._scorer
        baseline = tuple(sc.baseline_sequence(u))
        if not all(u.features.candidates):  # a part without a grasp set: every design is infeasible
            r, self.best_decisions = sc.score(u, list(baseline))
            self.designs_evaluated = self.designs_built = 1
            self.search_reward = r
            return list(baseline), r
        ft = FactoredTask(u)
        w = u.weights
        n = ft.n
        sim = bool(u.simulate)
        slack = 1e-9  # bounds are raised by this: float rounding never puts a bound below its value
        ub_rest = (w.collision_free if u.clash else 0.0) + (w.success if sim else 0.0)
        slots = [range(len(c)) for c in u.features.candidates]
        heap: list[tuple] = []
        idx = 0
        for g in itertools.product(*slots):
            for lo in ft.perms:
                for ro in ft.perms:
                    i = -1 if tuple(design_sequence(g, lo, ro)) == baseline else idx
                    idx += 1
                    heap.append((-(w.epsilon + ub_rest + slack), i, 0, g, lo, ro, ()))
        heapq.heapify(heap)
        self.designs_evaluated = idx
        built_n = 0
        while True:
            key, i, state, g, lo, ro, known = heapq.heappop(heap)
            if state == 3:
                self.search_reward = -float(key)
                break
            if state == 0:
                if not ft.feasible_merge(g, lo, ro):
                    heapq.heappush(heap, (float(w.infeasible_penalty), i, 3, g, lo, ro, known))
                    continue
                done, part_sum = known or ((), 0.0)
                j = ft.next_part(g, lo, ro, done)
                done, part_sum = done + (j,), part_sum + ft.part_score(g, lo, ro, j)
                if len(done) < n:
                    ub = w.epsilon * (part_sum + (n - len(done))) / n + ub_rest + slack
                    heapq.heappush(heap, (-ub, i, 0, g, lo, ro, (done, part_sum)))
                else:
                    es = ft.epsilon_score(g, lo, ro)  # memoised: the env's sum, in part order
                    heapq.heappush(heap, (-(w.epsilon * es + ub_rest + slack), i, 1, g, lo, ro, es))
            elif state == 1:
                r0, built = ft.reward_no_pick(g, lo, ro, known)
                built_n += 1
                if sim and built:
                    heapq.heappush(heap, (-(r0 + w.success + slack), i, 2, g, lo, ro, known))
                else:
                    heapq.heappush(heap, (-r0, i, 3, g, lo, ro, known))
            else:
                r, _ = sc.score(u, design_sequence(g, lo, ro))  # the env's own build and pick
                self.designs_simulated += 1
                heapq.heappush(heap, (-r, i, 3, g, lo, ro, known))
        seq = design_sequence(g, lo, ro)
        self.designs_built = built_n
        self.merges = ft.jaw_merges
        self.epsilons = ft.epsilons
        self.bodies = ft.bodies
        self.clash_checks = ft.clash_checks
        r, self.best_decisions = sc.score(u, seq)  # the env's reward of the design played (cached when simulated)
        return seq, r

    def predict(self, obs, action_masks) -> int:
        if self.too_large:
            return self._baseline.predict(obs, action_masks)
        if not self._plan:
            raise GafdError(f"{self.name}: no plan left (call reset(env) after env.reset())")
        return self._check(self._plan.pop(0), action_masks, self.name)


class _Evaluator:
    """Complete designs scored on the env without the MuJoCo pick (memoised per sequence), prefixes
    completed by the paper's rule; :meth:`pick` then adds the pick where its bound can still win.

    ``memo``: sequence -> no-pick reward, in the order first built; ``built``: sequence -> whether
    its fingers could be built. With the pick in the env's reward the search steers by the no-pick
    reward (the pick term is ``success x pick rate`` in ``[0, success]`` and the other terms do not
    depend on it) and :meth:`pick` simulates only designs whose bound can beat the best picked.
    """

    def __init__(self, scorer: DesignScorer, u) -> None:
        self.sc, self.u = scorer, u
        self.memo: dict[tuple[int, ...], float] = {}
        self.built: dict[tuple[int, ...], bool] = {}
        #: MuJoCo picks run by :meth:`pick`
        self.simulated = 0

    def _env(self):
        return self.sc.env_for(self.u, simulate=False)

    def mask_after(self, prefix: list[int]) -> np.ndarray | None:
        """The action mask after ``prefix`` (None once it has ended the episode)."""
        ev = self._env()
        ev.reset(options={"task": self.u.task})
        for a in prefix:
            _, _, done, _, _ = ev.step(int(a))
            if done:
                return None
        return np.asarray(ev.action_masks(), bool)

    def complete(self, prefix: list[int]) -> tuple[tuple[int, ...], float]:
        """(the full sequence: ``prefix`` then the paper's decisions, its no-pick reward)."""
        ev = self._env()
        ev.reset(options={"task": self.u.task})
        seq = list(prefix)
        done = False
        r, info = 0.0, {}
        for a in prefix:
            _, r, done, _, info = ev.step(int(a))
        while not done:
            a = int(ev.baseline_action())
            seq.append(a)
            _, r, done, _, info = ev.step(a)
        t = tuple(seq)
        if t not in self.memo:
            self.memo[t], self.built[t] = float(r), bool(info.get("built", False))
        return t, self.memo[t]

    def score(self, seq: tuple[int, ...]) -> float:
        """The no-pick reward of a complete sequence (built once)."""
        if seq not in self.memo:
            self.memo[seq], _ = self.sc.score(self.u, list(seq), simulate=False)
            self.built[seq] = self.sc.last_built
        return self.memo[seq]

    def pick(self) -> tuple[tuple[int, ...], float]:
        """(the best design built so far under the env's own reward, that reward).

        Without the pick in the env's reward: the best no-pick reward (ties: the first built).
        With it: designs in descending no-pick reward are simulated (the env's own build and pick)
        until the next one's bound, no-pick reward + the success weight, cannot beat the best
        picked reward; designs whose fingers cannot be built keep their penalty unsimulated.
        Ties go to the design built first (the paper's completion is built first)."""
        order = {t: i for i, t in enumerate(self.memo)}
        if not self.u.simulate:
            best = max(self.memo, key=lambda t: (self.memo[t], -order[t]))
            return best, self.memo[best]
        bonus = float(self.u.weights.success)
        best_seq, best_r, best_i = None, -math.inf, -1
        for t in sorted(self.memo, key=lambda t: (-self.memo[t], order[t])):
            r0, i = self.memo[t], order[t]
            if best_seq is not None and (r0 + bonus < best_r - 1e-12 or (r0 + bonus <= best_r + 1e-12 and i > best_i)):
                break
            if self.built[t]:
                r, _ = self.sc.score(self.u, list(t))
                self.simulated += 1
            else:
                r = r0
            if r > best_r + 1e-12 or (abs(r - best_r) <= 1e-12 and i < best_i):
                best_seq, best_r, best_i = t, float(r), i
        return best_seq, best_r


def beam_search(ev: _Evaluator, n_steps: int, width: int, budget: int | None = None) -> tuple[tuple[int, ...], float]:
    """Beam search over the decision sequence; each prefix is scored by its paper-rule completion.

    Returns the best complete sequence seen and its reward (ties: the one seen first; the paper's
    decisions are seen first). Stops early when ``budget`` distinct designs have been built.
    """
    best_seq, best_r = ev.complete([])
    beam: list[list[int]] = [[]]
    for _ in range(n_steps):
        cand: list[tuple[float, int, list[int]]] = []
        for prefix in beam:
            mask = ev.mask_after(prefix)
            if mask is None:
                continue
            for a in np.flatnonzero(mask):
                if budget is not None and len(ev.memo) >= budget:
                    break
                p = prefix + [int(a)]
                seq, r = ev.complete(p)
                cand.append((r, len(cand), p))
                if r > best_r:
                    best_seq, best_r = seq, r
        if not cand:
            break
        cand.sort(key=lambda x: (-x[0], x[1]))
        beam = [p for _, _, p in cand[:width]]
    return best_seq, best_r


def _decode(seq: tuple[int, ...], n: int) -> tuple[list[int], list[int], list[int]]:
    g = list(seq[:n])
    lo = list(seq[n:2 * n - 1])
    ro = list(seq[2 * n - 1:3 * n - 2])
    lo.append(next(i for i in range(n) if i not in lo))
    ro.append(next(i for i in range(n) if i not in ro))
    return g, lo, ro


def local_search(ev: _Evaluator, seq: tuple[int, ...], r: float, n: int, slots: list[int], budget: int) -> tuple[tuple[int, ...], float]:
    """First-improvement local search from ``seq``: one part's grasp slot changed, or two parts
    swapped in one finger's order; until no neighbour improves or ``budget`` designs are built."""
    improved = True
    while improved and len(ev.memo) < budget:
        improved = False
        g, lo, ro = _decode(seq, n)
        nbrs: list[tuple[int, ...]] = []
        for i in range(n):
            for s in range(slots[i]):
                if s != g[i]:
                    g2 = list(g)
                    g2[i] = s
                    nbrs.append(tuple(design_sequence(tuple(g2), tuple(lo), tuple(ro))))
        for which in (0, 1):
            for a, b in itertools.combinations(range(n), 2):
                o = list(lo if which == 0 else ro)
                o[a], o[b] = o[b], o[a]
                nbrs.append(tuple(design_sequence(tuple(g), tuple(o), tuple(ro)) if which == 0 else design_sequence(tuple(g), tuple(lo), tuple(o))))
        for nb in nbrs:
            if len(ev.memo) >= budget:
                break
            rn = ev.score(nb)
            if rn > r:
                seq, r, improved = nb, rn, True
                break
    return seq, r


class BeamSearchPolicy(Policy):
    """Beam search of width ``width`` over the decisions (see :func:`beam_search`).

    ``designs_evaluated``: distinct complete designs built; ``budget`` (None: no limit) caps it.
    """

    name = "beam_search"

    def __init__(self, width: int = 4, *, budget: int | None = None) -> None:
        super().__init__()
        if not (isinstance(width, (int, np.integer)) and width >= 1):
            raise ConfigError(f"beam width must be an integer >= 1, got {width!r}")
        if budget is not None and not (isinstance(budget, (int, np.integer)) and budget >= 1):
            raise ConfigError(f"beam budget must be an integer >= 1 or None, got {budget!r}")
        self.width = int(width)
        self.budget = None if budget is None else int(budget)
        self._scorer = DesignScorer()
        self._plan: list[int] = []
        self.best_reward: float | None = None
        #: MuJoCo picks run on the last task (only designs whose bound could still win)
        self.designs_simulated = 0

    def _search(self, u) -> tuple[tuple[int, ...], float, _Evaluator]:
        ev = _Evaluator(self._scorer, u)
        seq, r = beam_search(ev, 3 * u.n_parts - 2, self.width, self.budget)
        return seq, r, ev

    def reset(self, env) -> None:
        super().reset(env)
        u = env.unwrapped
        _, _, ev = self._search(u)
        seq, r = ev.pick()
        self.designs_evaluated = len(ev.memo)
        self.designs_simulated = ev.simulated
        self.best_reward = r
        self._plan = list(seq)

    def predict(self, obs, action_masks) -> int:
        if not self._plan:
            raise GafdError(f"{self.name}: no plan left (call reset(env) after env.reset())")
        return self._check(self._plan.pop(0), action_masks, self.name)


class BestKnownPolicy(BeamSearchPolicy):
    """The exact oracle up to ``exact_parts`` parts; above, a beam search of width ``width`` then a
    local search, at most ``budget`` designs built. ``exact`` says which one answered."""

    name = "best_known"

    def __init__(self, width: int = 8, *, budget: int = 2000, exact_parts: int = 3) -> None:
        super().__init__(width, budget=budget)
        self._oracle = ExactOraclePolicy(max_parts=exact_parts)
        self.exact = False

    def reset(self, env) -> None:
        Policy.reset(self, env)
        u = env.unwrapped
        if u.n_parts <= self._oracle.max_parts:
            self._oracle.reset(env)
            self.exact = True
            self.designs_evaluated = self._oracle.designs_evaluated
            self.designs_simulated = self._oracle.designs_simulated
            self.best_reward = self._oracle.best_reward
            self._plan = list(self._oracle._plan)
            return
        self.exact = False
        seq, r, ev = self._search(u)
        slots = [len(c) for c in u.features.candidates]
        local_search(ev, seq, r, u.n_parts, slots, self.budget or 2000)
        seq, r = ev.pick()
        self.designs_evaluated = len(ev.memo)
        self.designs_simulated = ev.simulated
        self.best_reward = r
        self._plan = list(seq)
