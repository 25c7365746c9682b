"""Internal grasps (issue #13 item 2): a part held from inside its bore by opening jaws."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from pydantic import ValidationError

from gafd import shapes
from gafd.config import load_gripper, load_materials
from gafd.design_config import PartSpec
from gafd.errors import ConfigError
from gafd.grasp import GraspParams, rank_grasps
from gafd.workpiece import make_part

MATS = load_materials()
YUMI = load_gripper("yumi_smart_gripper")


def _part(kind: str, **params):
    return make_part(shapes.make_shape(kind, **params), name=kind, material="aluminium", materials=MATS)


@pytest.fixture(scope="module")
def ring_rank():
    return rank_grasps(_part("ring"), YUMI, MATS)


def test_ring_wider_than_the_stroke_yields_internal_grasp_sets_only(ring_rank) -> None:
    part = _part("ring")
    assert min(part.mesh.extents[:2]) > YUMI.max_opening_mm  # no external grasp can pass it
    res = ring_rank
    assert res.grasps and all(g.internal for g in res.grasps)
    assert res.n_internal_feasible == res.n_feasible > 0
    assert "stroke" in res.reasons  # the external sets were refused for the stroke, and said so
    for g in res.grasps:
        assert g.epsilon > 0
        # the part's outward normals at the inner surface face the grasp centre; the jaws' forces
        # on the part (against the normals) point away from it
        to_c = g.center[None, :2] - g.contacts[:, :2]
        assert np.all(np.einsum("ij,ij->i", g.normals[:, :2], to_c) > 0)
        # the left jaw (-1) sits on the -axis side and pushes along -axis: it opens
        left = g.contacts[g.jaw < 0].mean(axis=0)
        right = g.contacts[g.jaw > 0].mean(axis=0)
        assert np.dot(right - left, g.axis) > 0
        # the jaw opening at the grip: the bore width minus the 10 mm fingers, within the stroke
        bore_w = float(np.dot(right - left, g.axis))
        assert g.opening_mm == pytest.approx(bore_w - 2 * 10.0, abs=1e-6)
        assert YUMI.min_opening_mm <= g.opening_mm <= YUMI.max_opening_mm
        assert g.to_dict()["internal"] is True
        assert np.all(np.linalg.norm(g.contacts[:, :2], axis=1) < 20.5)  # on the bore (r = 20), not outside


def test_part_with_both_offers_both_flagged_and_forcing_a_type() -> None:
    part = _part("flanged_bushing")
    res = rank_grasps(part, YUMI, MATS, top=60)
    kinds = {g.internal for g in res.grasps}
    assert kinds == {True, False}
    eps = [g.epsilon for g in res.grasps]
    assert eps == sorted(eps, reverse=True)  # one list, ranked by epsilon
    assert 0 < res.n_internal_feasible < res.n_feasible
    ext = rank_grasps(part, YUMI, MATS, top=60, params=GraspParams(grasp_type="external"))
    inn = rank_grasps(part, YUMI, MATS, top=60, params=GraspParams(grasp_type="internal"))
    assert ext.grasps and not any(g.internal for g in ext.grasps) and ext.n_internal_feasible == 0
    assert inn.grasps and all(g.internal for g in inn.grasps)
    assert inn.n_feasible == res.n_internal_feasible
    assert ext.n_feasible == res.n_feasible - res.n_internal_feasible
    # the external sets of auto are exactly those of external-only (same candidates, same search)
    assert [round(g.epsilon, 12) for g in res.grasps if not g.internal] == [round(g.epsilon, 12) for g in ext.grasps][
        : sum(not g.internal for g in res.grasps)
    ]
    with pytest.raises(ConfigError, match="grasp_type"):
        GraspParams(grasp_type="inside")


def test_forcing_external_on_the_ring_refuses_it_with_the_stroke_reason() -> None:
    res = rank_grasps(_part("ring"), YUMI, MATS, params=GraspParams(grasp_type="external"))
    assert not res.grasps and "wider than the stroke" in res.reasons["stroke"]


def test_bore_narrower_than_the_closed_fingertips_has_no_internal_grasp() -> None:
    res = rank_grasps(_part("ring", bore=22.0), YUMI, MATS)
    assert not res.grasps and res.n_feasible == 0
    assert "closed fingertips do not fit the bore" in res.reasons["internal_bore"]
    assert "2 x (10 mm finger + 2 mm clearance)" in res.reasons["internal_bore"]
    assert "wider than the stroke" in res.reasons["stroke"]
    # thinner fingers fit the same bore
    thin = rank_grasps(_part("ring", bore=22.0), YUMI, MATS, params=GraspParams(internal_finger_mm=7.0))
    assert thin.grasps and all(g.internal for g in thin.grasps)


def test_a_convex_part_has_no_internal_grasp() -> None:
    res = rank_grasps(_part("ball"), YUMI, MATS)
    assert res.grasps and res.n_internal_feasible == 0 and not any(g.internal for g in res.grasps)


def test_part_spec_grasp_type_is_validated() -> None:
    assert PartSpec(name="r", shape={"kind": "ring"}).grasp_type == "auto"
    assert PartSpec(name="r", shape={"kind": "ring"}, grasp_type="internal").grasp_type == "internal"
    with pytest.raises(ValidationError, match="grasp_type"):
        PartSpec(name="r", shape={"kind": "ring"}, grasp_type="inside")


def test_gripper_opening_force_defaults_to_the_closing_force() -> None:
    assert YUMI.opening_force is not None and YUMI.open_force == YUMI.grip_force
    bare = YUMI.model_copy(update={"opening_force": None})
    assert bare.open_force == YUMI.grip_force


def test_cli_rank_shows_the_internal_flag(tmp_path) -> None:
    stl = tmp_path / "ring.stl"
    shapes.make_shape("ring").export(stl)
    out = subprocess.run([sys.executable, "-m", "gafd.cli", "rank", str(stl), "--top", "3", "--json", str(tmp_path / "r.json")],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    rows = [ln for ln in out.stdout.splitlines() if ln.strip().startswith("#")]
    assert len(rows) == 3 and all(" internal " in r for r in rows)
    data = json.loads((tmp_path / "r.json").read_text())
    assert all(g["internal"] for g in data["grasps"]) and data["n_internal_feasible"] > 0
    ext = subprocess.run([sys.executable, "-m", "gafd.cli", "rank", str(stl), "--grasp-type", "external"],
                         capture_output=True, text=True, timeout=120)
    assert ext.returncode == 0 and "wider than the stroke" in ext.stdout
