"""The part library (envs.library), the prepared-part store (gafd.prepared_store) and the batched
pair shares (gafd.pair_shares)."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from envs.library import LibrarySpec, LibraryTaskSet, build_library
from envs.tasks import load_task_set
from gafd.candidates import pair_shares, part_candidates
from gafd.design_config import DesignConfig, PartSpec, ShapeSpec
from gafd.io import json_text as to_json
from gafd.pair_shares import candidate_casts, pair_shares_batched
from gafd.pipeline import Preparer, build_design, merge_params, prepare
from gafd.prepared_store import SCHEMA, PreparedStore, decode, encode

REPO = Path(__file__).resolve().parents[1]


def _job() -> DesignConfig:
    return DesignConfig(name="two", parts=[
        PartSpec(name="ball", shape=ShapeSpec(kind="ball", params={"diameter": 30.0}), material="abs"),
        PartSpec(name="box", shape=ShapeSpec(kind="box", params={"size_x": 24.0, "size_y": 30.0, "size_z": 18.0}), material="abs"),
    ], grasp={"n_points": 150, "top": 6})


@pytest.fixture(scope="module")
def prepared_pair(tmp_path_factory):
    root = tmp_path_factory.mktemp("store")
    first = prepare(_job(), preparer=Preparer(store=PreparedStore(root)))
    return root, first


def test_store_round_trip_gives_the_same_design(prepared_pair):
    root, first = prepared_pair
    store = PreparedStore(root)
    again = prepare(_job(), preparer=Preparer(store=store))
    # per part: its mesh hash (a shape's key needs no mesh) and its (part, ranking)
    assert store.stats()["hits"] == 4 and store.stats()["misses"] == 0
    for n in first.names:
        a, b = first.parts[n], again.parts[n]
        assert np.array_equal(a.part.mesh.vertices, b.part.mesh.vertices) and np.array_equal(a.part.mesh.faces, b.part.mesh.faces)
        assert a.part.mass_kg == b.part.mass_kg and a.ranking.contact == b.ranking.contact
        assert [g.epsilon for g in a.ranking.grasps] == [g.epsilon for g in b.ranking.grasps]
        for g, h in zip(a.ranking.grasps, b.ranking.grasps):
            assert np.array_equal(g.contacts, h.contacts) and np.array_equal(g.jaw, h.jaw)

    def figures(d):
        r = json.loads(to_json(d.report()))
        for p in r["parts"]:
            p.get("clash", {}).get("info", {}).pop("time_s", None)
        r.pop("timing_s", None)
        return r

    assert figures(build_design(first)) == figures(build_design(again))


def test_store_refuses_what_it_did_not_write(prepared_pair, tmp_path):
    root, _ = prepared_pair
    store = PreparedStore(root)
    key = next(p.stem for p in root.glob("*.npz"))
    good = store.path(key).read_bytes()
    # truncated: absent, and the file is removed so it is rewritten
    store.path(key).write_bytes(good[: len(good) // 2])
    assert store.get(key) is None and not store.path(key).exists() and store.damaged == 1
    # a type the store does not hold (a would-be code path) is refused, not imported
    doc = {"schema": SCHEMA, "root": {"__type__": "os.system", "fields": {}}}
    buf = io.BytesIO()
    np.savez(buf, __doc__=np.frombuffer(json.dumps(doc).encode(), dtype=np.uint8))
    store.path(key).write_bytes(buf.getvalue())
    assert store.get(key) is None
    # a pickled object array is not loaded
    buf = io.BytesIO()
    np.savez(buf, __doc__=np.array([{"x": 1}], dtype=object))
    store.path(key).write_bytes(buf.getvalue())
    assert store.get(key) is None
    # another schema reads as absent
    with pytest.raises(ValueError):
        decode(encode([1]).replace(SCHEMA.encode(), b"0" * len(SCHEMA)))


def test_store_that_cannot_be_written_warns_once(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    store = PreparedStore(blocker / "store")
    with pytest.warns(UserWarning, match="cannot be written"):
        assert store.put_value("k", [1, 2]) is False
    assert store.put_value("k2", [1]) is False  # no second warning, no error


def test_library_is_deterministic_and_split_by_part():
    train, test = load_task_set("library:train"), load_task_set("library:test")
    again = load_task_set("library:train")
    assert isinstance(train, LibraryTaskSet) and train.n_entries == 8 * 40
    assert [train.entry(j).spec for j in range(0, 320, 37)] == [again.entry(j).spec for j in range(0, 320, 37)]

    def shape(e):
        return e.spec.shape.kind, repr(sorted(e.spec.shape.params.items()))

    assert not {shape(e) for e in test.entries()} & {shape(train.entry(j)) for j in range(0, 320, 3)}
    assert train.n_distinct_tasks() >= 10_000
    for i in range(20):
        cfg = train.task(i)
        names = [p.name for p in cfg.parts]
        assert 2 <= len(names) <= 6 and len(set(names)) == len(names)
        assert cfg.parts == [train.entry(j).spec for j in train.task_entries(i)]
    # the environment's max_parts caps the draw
    assert max(len(load_task_set("library:train", max_parts=3).task(i).parts) for i in range(30)) == 3


def _tiny(tmp_path) -> Path:
    f = tmp_path / "tiny.yaml"
    f.write_text(
        "kind: library\nname: tiny\nsplit: train\nn_parts: [2, 2]\nshapes_per_family: 1\nkinds: [ball, box]\n"
        f"part_materials: [abs]\nstore: {tmp_path / 'store'}\ngrasp: {{n_points: 120, top: 4}}\n"
    )
    return f


def test_build_library_prepares_once(tmp_path):
    lib = load_task_set(str(_tiny(tmp_path)))
    calls = []
    res = build_library(lib, progress=lambda d, t: calls.append((d, t)))
    assert (res["entries"], res["prepared"], res["already"], res["failed"]) == (2, 2, 0, {})
    assert calls[-1] == (2, 2) and lib.prepared_count() == 2
    assert build_library(lib)["already"] == 2
    # a reset-time prepare now reads the store: no grasp stage
    preparer = lib.preparer()
    prepare(lib.task(0), preparer=preparer)
    assert preparer.store.stats()["hits"] == 4 and preparer.store.stats()["writes"] == 0


def test_library_cli(tmp_path):
    f = _tiny(tmp_path)
    env = {"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    r = subprocess.run([sys.executable, "-m", "gafd.cli", "library", "build", str(f), "--quiet"], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "2 parts, 2 prepared, 0 already stored, 0 failed" in r.stdout
    r = subprocess.run([sys.executable, "-m", "gafd.cli", "library", "info", str(f), "--count"], capture_output=True, text=True, env=env, timeout=300)
    info = json.loads(r.stdout)
    assert info["parts"] == 2 and info["prepared"] == 2 and info["distinct_tasks"] == 1
    r = subprocess.run([sys.executable, "-m", "gafd.cli", "library", "info", "case_studies"], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "not a part library" in r.stderr


def test_library_spec_checks():
    with pytest.raises(ValueError):
        LibrarySpec(shapes_per_family=0)


def test_batched_pair_shares_follow_the_exact_merge(prepared_pair):
    _, prep = prepared_pair
    names = prep.names
    cands = [part_candidates(prep, n, k=3, distinct_mm=6.0) for n in names]
    exact = pair_shares(prep, names, cands, max_parts=3, k=3)
    base, _ = merge_params(prep, names)
    casts = [[candidate_casts(prep.parts[n].part.mesh, prep.parts[n].ranking.grasps[c.rank], base.fingertip, 0.5) if c.fingertip_ok else None
              for c in cands[i]] for i, n in enumerate(names)]
    fast = pair_shares_batched(casts, base.fingertip, base.delta_mm, max_parts=3, k=3)
    assert fast.shape == exact.shape == (2, 3, 3, 3, 3, 2)
    used = (exact > 0) | (fast > 0)
    assert used.sum() > 20
    assert np.abs(fast - exact)[used].mean() < 0.06
    assert np.corrcoef(fast[used], exact[used])[0, 1] > 0.9
    # padding and a part with itself stay 0
    assert not fast[:, 2].any() and not fast[:, :, :, 2].any()
    assert not fast[:, 0, :, 0].any() and not fast[:, 1, :, 1].any()


def test_build_library_with_features_makes_resets_read_only_the_store(tmp_path):
    from envs.cache import EnvCache
    from envs.multifunction_finger import MultiFunctionFingerEnv

    lib = load_task_set(str(_tiny(tmp_path)))
    build_library(lib, features={"k": 4, "distinct_mm": 6.0, "pair_res_mm": 1.0})
    env = MultiFunctionFingerEnv(lib, max_parts=2, k=4, pair_res_mm=1.0, cache=EnvCache())
    env.reset(seed=0)
    st = env.preparer.store.stats()
    assert st["misses"] == 0 and st["writes"] == 0 and st["hits"] == 4 * env.n_parts  # mesh hash, part, slots, casts


def test_a_prepared_shape_is_not_built_again(tmp_path):
    """With a store, a prepared shape's key comes from its stored mesh hash: a reset builds no mesh."""
    root = tmp_path / "s"
    prepare(_job(), preparer=Preparer(store=PreparedStore(root)))
    p = Preparer(store=PreparedStore(root))
    prepare(_job(), preparer=p)
    assert p.stats()["meshes"].misses == 0 and p.stats()["meshes"].size == 0


def test_library_entries_are_drawn_once(tmp_path):
    f = _tiny(tmp_path)
    first = load_task_set(str(f))
    specs = [first.entry(j).spec for j in range(first.n_entries)]
    again = load_task_set(str(f))
    assert again.entry_store is not None
    before = again.entry_store.stats()["hits"]
    assert [again.entry(j).spec for j in range(again.n_entries)] == specs
    assert again.entry_store.stats()["hits"] - before == again.n_entries
