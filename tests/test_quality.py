"""Ferrari-Canny epsilon: invariances, monotonicity, closure facts, bounds."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

from gafd.contact import contact_model
from gafd.quality import (
    contact_wrenches,
    epsilon_from_wrenches,
    ferrari_canny,
    full_rank,
    gaussian_directions,
    hull_epsilon,
    support_bound,
)

R = 20.0


def sphere_grasps(rng: np.random.Generator, B: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    v = rng.standard_normal((B, k, 3))
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    return R * v, v


def test_antipodal_soft_on_sphere_is_closure_and_hard_pair_is_not() -> None:
    p = np.array([[-R, 0, 0], [R, 0, 0]], float)
    n = np.array([[-1, 0, 0], [1, 0, 0]], float)
    assert ferrari_canny(p, n, 0.6, model="soft", torque_scale=1 / R) > 0.01
    assert ferrari_canny(p, n, 0.6, model="hard", torque_scale=1 / R) == 0.0


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), model=st.sampled_from(["hard", "soft"]))
def test_epsilon_invariant_under_rigid_motion(seed: int, model: str) -> None:
    rng = np.random.default_rng(seed)
    k = 3 if model == "hard" else 2
    p, n = sphere_grasps(rng, 1, k)
    if model == "soft":  # keep the pair near-antipodal so that it is closure
        p[0, 1], n[0, 1] = -p[0, 0] + rng.normal(0, 0.5, 3), -n[0, 0]
    c = rng.normal(0, 2, 3)
    e0 = ferrari_canny(p, n, 0.5, model=model, torque_scale=1 / R, center=c)
    rot = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    t = rng.normal(0, 50, 3)
    e1 = ferrari_canny(p @ rot.T + t, n @ rot.T, 0.5, model=model, torque_scale=1 / R, center=rot @ c + t)
    assert e1 == pytest.approx(e0, rel=1e-7, abs=1e-12)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), mu=st.floats(0.1, 0.9), dmu=st.floats(0.01, 0.5))
def test_epsilon_not_smaller_with_more_friction(seed: int, mu: float, dmu: float) -> None:
    rng = np.random.default_rng(seed)
    p, n = sphere_grasps(rng, 20, 3)
    for model in ("hard", "soft"):
        e_lo = ferrari_canny(p, n, mu, model=model, torque_scale=1 / R)
        e_hi = ferrari_canny(p, n, mu + dmu, model=model, torque_scale=1 / R)
        assert np.all(e_hi >= e_lo - 1e-12)


def test_two_hard_contacts_are_never_closure() -> None:
    rng = np.random.default_rng(1)
    p, n = sphere_grasps(rng, 500, 2)
    w = contact_wrenches(p, n, 0.9, model="hard", torque_scale=1 / R)
    assert not full_rank(w).any()  # no torque about the line through the contacts
    assert np.all(ferrari_canny(p, n, 0.9, model="hard", torque_scale=1 / R) == 0)


def test_fewer_than_seven_frictionless_contacts_are_never_closure() -> None:
    rng = np.random.default_rng(2)
    for k in range(2, 7):
        p, n = sphere_grasps(rng, 200, k)
        assert np.all(ferrari_canny(p, n, 0.05, model="frictionless", torque_scale=1 / R) == 0)


def test_seven_frictionless_contacts_can_be_form_closure_on_a_cube() -> None:
    # 7 frictionless contacts on the cube [-1, 1]^3 (found by a seeded search, checked by LP below)
    p = np.array([[-0.31, -0.4, -1.0], [1.0, 0.41, -0.42], [-0.75, 0.64, 1.0], [-0.84, -1.0, 0.19],
                  [-0.36, 1.0, 0.78], [-1.0, -0.32, 0.8], [-0.89, -0.57, 1.0]])
    n = np.array([[0, 0, -1], [1, 0, 0], [0, 0, 1], [0, -1, 0], [0, 1, 0], [-1, 0, 0], [0, 0, 1]], float)
    eps = ferrari_canny(p, n, 0.05, model="frictionless", torque_scale=1.0)
    assert eps > 0.05
    w = contact_wrenches(p[None], n[None], 0.05, model="frictionless")[0]
    assert _in_hull(w, np.zeros(6)) and not _in_hull(w[1:], np.zeros(6))  # 6 never suffice


def test_degenerate_sets_are_zero_not_errors() -> None:
    p = np.zeros((1, 3, 3))
    n = np.tile(np.array([0.0, 0.0, 1.0]), (1, 3, 1))
    assert ferrari_canny(p, n, 0.5, model="hard")[0] == 0.0
    # coplanar contacts with coplanar normals: rank deficient
    p = np.array([[[1, 0, 0], [0, 1, 0], [-1, 0, 0]]], float)
    n = np.array([[[1, 0, 0], [0, 1, 0], [-1, 0, 0]]], float)
    assert ferrari_canny(p, n, 0.05, model="frictionless")[0] == 0.0


def test_epsilon_matches_plain_qhull_and_is_below_support_bound() -> None:
    rng = np.random.default_rng(3)
    p, n = sphere_grasps(rng, 300, 3)
    w = contact_wrenches(p, n, 0.5, model="hard", torque_scale=1 / R)
    eps = epsilon_from_wrenches(w)
    assert (eps > 0).sum() > 50
    ref = np.zeros(len(w))
    for b in range(len(w)):
        try:
            d = -ConvexHull(w[b]).equations[:, -1]
            ref[b] = max(d.min(), 0.0)
        except Exception:
            ref[b] = 0.0
    np.testing.assert_allclose(eps, ref, rtol=1e-9, atol=1e-12)
    # an independent upper bound: the support function over many directions
    closure = np.flatnonzero(eps > 0)[:30]
    U = gaussian_directions(100_000, seed=7)
    ub, _ = support_bound(w[closure], U)
    assert np.all(eps[closure] <= ub + 1e-12)
    # ... and close to it: an LP says the ball of radius epsilon just fits. The point at
    # (1 - 1e-4) eps along the nearest facet's normal is inside the hull, at (1 + 1e-3) eps outside.
    for b in closure[:10]:
        e, nrm = hull_epsilon(w[b])
        u = nrm[0] / np.linalg.norm(nrm[0])
        assert _in_hull(w[b], (1 - 1e-4) * e * u)
        assert not _in_hull(w[b], (1 + 1e-3) * e * u)
        ub_near, _ = support_bound(w[b : b + 1], u[None] + 1e-4 * gaussian_directions(50, seed=int(b)))
        assert e <= ub_near[0] <= e + 3e-4 * np.linalg.norm(w[b], axis=1).max()


def _in_hull(points: np.ndarray, x: np.ndarray) -> bool:
    """LP: is x a convex combination of the rows of points?"""
    m = len(points)
    res = linprog(np.zeros(m), A_eq=np.vstack([points.T, np.ones(m)]), b_eq=np.append(x, 1.0), bounds=(0, None), method="highs")
    return res.status == 0


def test_cone_edges_and_contact_models_shape() -> None:
    p = np.zeros((4, 2, 3))
    n = np.tile(np.array([1.0, 0.0, 0.0]), (4, 2, 1))
    assert contact_wrenches(p, n, 0.5, model="hard", cone_edges=6).shape == (4, 12, 6)
    assert contact_wrenches(p, n, 0.5, model="soft", cone_edges=6).shape == (4, 16, 6)
    assert contact_wrenches(p, n, 0.5, model="frictionless").shape == (4, 2, 6)
    w = contact_wrenches(p, n, 0.5, model="hard", cone_edges=8)
    # inscribed pyramid: normal component 1 (force along the inward normal -x), tangential mu
    np.testing.assert_allclose(w[..., 0], -1.0)
    np.testing.assert_allclose(np.linalg.norm(w[..., 1:3], axis=-1), 0.5)
    with pytest.raises(ValueError, match="unknown contact model"):
        contact_wrenches(p, n, 0.5, model="sticky")  # type: ignore[arg-type]


def test_contact_model_thresholds() -> None:
    assert contact_model(0.05).k == 7 and contact_model(0.05).model == "frictionless"
    assert contact_model(0.1).model == "hard" and contact_model(0.49).k == 3
    assert contact_model(0.5).model == "soft" and contact_model(0.5).k == 2
