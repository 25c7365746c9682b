"""The designed fingers' collision pieces come from their construction and cover exactly the finger."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="module")
def cs1():
    from gafd.design_config import load_design_config
    from gafd.pipeline import run_design

    return run_design(load_design_config("case_study_1"))


def test_construction_pieces_cover_the_designed_finger(cs1):
    """Every vertex of each finger's mesh lies in the union of its construction pieces, and the
    pieces' box is the mesh's: the boxes of gafd.body.body_boxes and the fingertip's height field
    are the finger (this fails if body_solid and body_boxes drift apart)."""
    from scipy.spatial import ConvexHull

    from gafd.pick_setup import finger_pieces

    for jaw, f in cs1.fingers.items():
        g = finger_pieces(f)
        assert g is not None and g.method == "construction" and g.regions["back"] >= 2
        V = np.asarray(f.mesh.vertices)
        inside = np.zeros(len(V), dtype=bool)
        for p in g.pieces:
            eq = ConvexHull(p).equations
            inside |= np.all(V @ eq[:, :3].T + eq[:, 3] <= 1e-6, axis=1)
        assert inside.all(), (jaw, int((~inside).sum()))
        P = np.concatenate(g.pieces)
        lo, hi = P.min(axis=0), P.max(axis=0)
        np.testing.assert_allclose(lo, f.mesh.bounds[0], atol=2e-3)
        np.testing.assert_allclose(hi, f.mesh.bounds[1], atol=2e-3)


def test_only_a_built_finger_uses_its_construction(cs1):
    """A finger of another kind (a subclass, whose body is not body_boxes) falls back to its mesh."""
    import dataclasses

    from gafd.body import Finger
    from gafd.pick_setup import finger_pieces

    class OtherFinger(Finger):
        pass

    f = cs1.fingers["left"]
    other = OtherFinger(**{fl.name: getattr(f, fl.name) for fl in dataclasses.fields(Finger)})
    assert finger_pieces(other) is None
    assert finger_pieces(dataclasses.replace(f, fingertip=None)) is None
    assert finger_pieces(f) is not None
