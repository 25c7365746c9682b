"""gafd.io's one JSON path: pydantic_core's conversion, strict JSON, the same bytes as before."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gafd.io import json_safe, json_text, write_json_atomic

REPO = Path(__file__).resolve().parents[1]


def _old_json_safe(x: Any) -> Any:
    """The hand-written conversion gafd.io had before (the reference the new one must match)."""
    if isinstance(x, Mapping):
        return {str(k): _old_json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_old_json_safe(v) for v in x]
    if isinstance(x, np.ndarray):
        return _old_json_safe(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, Path):
        return str(x)
    if hasattr(x, "to_dict"):
        return _old_json_safe(x.to_dict())
    return x


def _old_text(x: Any) -> str:
    return json.dumps(_old_json_safe(x), indent=2, allow_nan=False) + "\n"


_floats = st.floats(allow_nan=True, allow_infinity=True, width=64)
_scalars = st.one_of(
    st.none(), st.booleans(), st.integers(-2**62, 2**62), _floats, st.text(max_size=8),
    _floats.map(np.float64), st.floats(width=32).map(np.float32), st.integers(-2**31, 2**31 - 1).map(np.int64),
    st.booleans().map(np.bool_), st.text(max_size=6).map(lambda s: Path("/x") / s),
    st.lists(_floats, max_size=5).map(np.asarray),
    st.lists(st.integers(-100, 100), max_size=5).map(lambda v: np.asarray(v, dtype=np.int32)),
)
_data = st.recursive(
    _scalars,
    lambda kids: st.one_of(st.lists(kids, max_size=4), st.lists(kids, max_size=3).map(tuple),
                           st.dictionaries(st.one_of(st.text(max_size=5), st.integers(-9, 9)), kids, max_size=4)),
    max_leaves=20,
)


@settings(max_examples=300, deadline=None)
@given(_data)
def test_json_text_is_what_the_hand_written_conversion_wrote(x):
    assert json_text(x) == _old_text(x)


def test_non_finite_and_numpy_values_become_strict_json(tmp_path):
    class Thing:
        def to_dict(self):
            return {"eps": np.float32(0.5), "bad": float("nan")}

    data = {"a": np.array([1.0, np.inf, -np.inf]), "b": np.float64("nan"), 3: (np.int64(4), np.bool_(False)),
            "t": Thing(), "p": Path("/tmp/x")}
    assert json_safe(data) == {"a": [1.0, None, None], "b": None, "3": [4, False], "t": {"eps": 0.5, "bad": None}, "p": "/tmp/x"}
    p = write_json_atomic(tmp_path / "r.json", data)
    text = p.read_text()
    assert "NaN" not in text and "Infinity" not in text and text.endswith("}\n")
    assert json.loads(text)["a"] == [1.0, None, None]


def test_something_without_a_json_form_is_refused_not_guessed(tmp_path):
    with pytest.raises(Exception, match="not JSON serialisable: object"):
        write_json_atomic(tmp_path / "r.json", {"x": object()})
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("rel", ["agents/checkpoints/eval_case_studies/results.json", "agents/checkpoints/ppo_gafd.json"])
def test_shipped_results_files_keep_their_bytes(rel):
    """The shipped files, re-written through the one writer (``gafd compare``, and the
    ``worker_seeds`` fix of ``ppo_gafd.json``): read and written again, they keep every byte,
    the final newline every GAFD JSON file ends with included."""
    text = (REPO / rel).read_text()
    assert json_text(json.loads(text)) == text


def test_case_study_report_json_keeps_its_bytes(tmp_path):
    """A case study's report.json as `gafd design` writes it is what the old conversion wrote,
    byte for byte."""
    from gafd.cli import main

    out = tmp_path / "cs1"
    assert main(["design", "case_study_1", "--out", str(out), "--quiet"]) == 0
    text = (out / "report.json").read_text()
    assert _old_text(json.loads(text)) == text == json_text(json.loads(text))
