"""Tests of gafd.config (grippers, materials, friction) and gafd.contact (contact model from mu)."""

from __future__ import annotations

import math

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gafd.config import (
    CONFIG_DIR,
    DEFAULT_FINGER_MATERIAL,
    DEFAULT_GRIPPER,
    DEFAULT_PART_MATERIAL,
    Gripper,
    MaterialTable,
    available_grippers,
    load_gripper,
    load_materials,
    read_yaml,
)
from gafd.contact import FRICTIONLESS_BELOW, SOFT_FROM, contact_model
from gafd.errors import ConfigError, GafdError

FAST = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
SHIPPED = ["robotiq_2f_85", "schunk_pgn_plus_64_1", "yumi_smart_gripper"]


def _gripper_data(name: str = DEFAULT_GRIPPER) -> dict:
    return yaml.safe_load((CONFIG_DIR / "grippers" / f"{name}.yaml").read_text())


def _write(tmp_path, data, name="g.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data) if not isinstance(data, str) else data)
    return path


# --------------------------------------------------------------------------------------------
# grippers


def test_shipped_grippers_listed():
    names = available_grippers()
    assert set(SHIPPED) <= set(names)
    assert names == sorted(names)
    assert DEFAULT_GRIPPER in names


@pytest.mark.parametrize("name", available_grippers())
def test_every_shipped_gripper_loads(name):
    g = load_gripper(name)
    assert isinstance(g, Gripper)
    assert g.name == name, "the file name and the gripper's name field must agree"
    assert g.stroke_mm > 0 and g.payload_kg > 0 and g.max_finger_length_mm > 0
    assert g.max_opening_mm == pytest.approx(g.min_opening_mm + g.stroke_mm)
    assert g.grip_force.min_N <= g.grip_force.default_N <= g.grip_force.max_N
    assert g.jaw.holes
    for hole in g.jaw.holes:  # the bolt pattern lies on the jaw face
        assert abs(hole.y_mm) + hole.diameter_mm / 2 <= g.jaw.face_width_mm / 2
        assert abs(hole.z_mm) + hole.diameter_mm / 2 <= g.jaw.face_height_mm / 2
    # by path, too
    assert load_gripper(CONFIG_DIR / "grippers" / f"{name}.yaml") == g


def test_yumi_figures():
    g = load_gripper("yumi_smart_gripper")
    assert g.stroke_mm == 50.0 and g.payload_kg == 0.5 and g.grip_force.max_N == 20.0


def test_gripper_from_file(tmp_path):
    data = _gripper_data()
    data["name"] = "my_gripper"
    g = load_gripper(_write(tmp_path, data))
    assert g.name == "my_gripper"


def test_gripper_is_frozen():
    g = load_gripper(DEFAULT_GRIPPER)
    with pytest.raises(Exception):
        g.stroke_mm = 1.0  # type: ignore[misc]


@pytest.mark.parametrize(
    ("edit", "key"),
    [
        (lambda d: d.update(strok_mm=50.0), "strok_mm"),
        (lambda d: d["jaw"].update(bolts=2), "jaw.bolts"),
        (lambda d: d["grip_force"].update(peak_N=30.0), "grip_force.peak_N"),
        (lambda d: d["jaw"]["holes"][0].update(thread="M2.5"), "jaw.holes.0.thread"),
    ],
    ids=["top", "jaw", "grip_force", "hole"],
)
def test_unknown_key_names_file_and_key(tmp_path, edit, key):
    data = _gripper_data()
    edit(data)
    path = _write(tmp_path, data, "typo.yaml")
    with pytest.raises(ConfigError) as e:
        load_gripper(path)
    msg = str(e.value)
    assert str(path.resolve()) in msg
    assert f"{key}: unknown key" in msg


@pytest.mark.parametrize(
    ("key", "value", "why"),
    [
        ("stroke_mm", -5.0, "greater than 0"),
        ("stroke_mm", 0.0, "greater than 0"),
        ("stroke_mm", "wide", "valid number"),
        ("payload_kg", -1.0, "greater than 0"),
        ("synchronous", "sometimes", "valid boolean"),
        ("min_opening_mm", -1.0, "greater than or equal to 0"),
        ("jaw", "big", "valid dictionary"),
    ],
)
def test_bad_value_names_key(tmp_path, key, value, why):
    data = _gripper_data()
    data[key] = value
    path = _write(tmp_path, data, "bad.yaml")
    with pytest.raises(ConfigError) as e:
        load_gripper(path)
    msg = str(e.value)
    assert "bad.yaml" in msg
    assert f"{key}: " in msg and why in msg


def test_missing_key_names_key(tmp_path):
    data = _gripper_data()
    del data["payload_kg"]
    with pytest.raises(ConfigError, match="payload_kg: Field required"):
        load_gripper(_write(tmp_path, data))


def test_grip_force_order(tmp_path):
    data = _gripper_data()
    data["grip_force"] = {"min_N": 10.0, "max_N": 20.0, "default_N": 30.0}
    with pytest.raises(ConfigError, match=r"grip_force.*min_N <= default_N <= max_N"):
        load_gripper(_write(tmp_path, data))


def test_malformed_yaml_names_file(tmp_path):
    path = _write(tmp_path, "name: yumi\nstroke_mm: [50.0\njaw: {face_width_mm: 20\n", "broken.yaml")
    with pytest.raises(ConfigError, match="not valid YAML") as e:
        load_gripper(path)
    assert str(path.resolve()) in str(e.value)
    with pytest.raises(ConfigError, match=r"broken\.yaml: not valid YAML"):
        read_yaml(path)


@pytest.mark.parametrize("text", ["- a\n- b\n", "just a string\n", ""])
def test_top_level_not_a_mapping(tmp_path, text):
    path = _write(tmp_path, text, "list.yaml")
    with pytest.raises(ConfigError, match=r"list\.yaml: expected a mapping"):
        load_gripper(path)


def test_missing_gripper_file(tmp_path):
    with pytest.raises(ConfigError, match="no such config file"):
        load_gripper(tmp_path / "nowhere.yaml")


def test_unknown_gripper_lists_shipped():
    with pytest.raises(ConfigError, match="unknown gripper 'robotiq_3f'") as e:
        load_gripper("robotiq_3f")
    for name in available_grippers():
        assert name in str(e.value)


def test_config_error_is_a_gafd_error():
    assert issubclass(ConfigError, GafdError)


# --------------------------------------------------------------------------------------------
# materials and friction


def test_materials_table_loads():
    m = load_materials()
    assert isinstance(m, MaterialTable)
    for name in (DEFAULT_FINGER_MATERIAL, DEFAULT_PART_MATERIAL, "pla", "ptfe", "steel"):
        assert m.material(name).density_kg_m3 > 0
    assert m.material("aluminium").density_kg_mm3 == pytest.approx(2.7e-6)
    assert m.mu("tpu_95a", "aluminium") == 0.60
    assert m.mu(DEFAULT_FINGER_MATERIAL, DEFAULT_PART_MATERIAL) > 0


def test_unknown_material_lists_known():
    m = load_materials()
    with pytest.raises(ConfigError, match="unknown material 'unobtainium'") as e:
        m.material("unobtainium")
    for name in m.materials:
        assert name in str(e.value)
    with pytest.raises(ConfigError, match="unknown material 'kevlar'"):
        m.mu("kevlar", "steel")
    with pytest.raises(ConfigError, match="unknown material 'kevlar'"):
        m.mu("pla", "kevlar")


def test_missing_friction_pair():
    m = load_materials()
    with pytest.raises(ConfigError, match="no friction coefficient for finger material 'ptfe' on part material 'rubber'") as e:
        m.mu("ptfe", "rubber")
    for part in ("steel", "aluminium", "abs"):  # the parts ptfe has values for
        assert part in str(e.value)


def _materials_data() -> dict:
    return yaml.safe_load((CONFIG_DIR / "materials.yaml").read_text())


def test_friction_entry_with_unknown_material(tmp_path):
    data = _materials_data()
    data["friction"].append({"finger": "pla", "part": "kevlar", "mu": 0.3})
    path = _write(tmp_path, data, "materials.yaml")
    with pytest.raises(ConfigError) as e:
        load_materials(path)
    msg = str(e.value)
    assert str(path.resolve()) in msg and "kevlar" in msg and "unknown material" in msg
    assert f"friction[{len(data['friction']) - 1}].part" in msg


def test_friction_entry_with_unknown_finger_material(tmp_path):
    data = _materials_data()
    data["friction"].insert(0, {"finger": "nylon", "part": "steel", "mu": 0.3})
    with pytest.raises(ConfigError, match=r"friction\[0\]\.finger: unknown material 'nylon'"):
        load_materials(_write(tmp_path, data, "materials.yaml"))


@pytest.mark.parametrize(("mu", "why"), [(0.0, "greater than 0"), (-0.2, "greater than 0"), (5.0, "less than 3"), ("high", "valid number")])
def test_friction_mu_validated(tmp_path, mu, why):
    data = _materials_data()
    data["friction"][2]["mu"] = mu
    with pytest.raises(ConfigError, match=rf"friction\.2\.mu: .*{why}"):
        load_materials(_write(tmp_path, data, "materials.yaml"))


def test_material_unknown_key_and_bad_kind(tmp_path):
    data = _materials_data()
    data["materials"]["pla"]["colour"] = "red"
    with pytest.raises(ConfigError, match=r"materials\.pla\.colour: unknown key"):
        load_materials(_write(tmp_path, data, "m1.yaml"))
    data = _materials_data()
    data["materials"]["pla"]["kind"] = "jaw"
    with pytest.raises(ConfigError, match=r"materials\.pla\.kind"):
        load_materials(_write(tmp_path, data, "m2.yaml"))


def test_shipped_friction_pairs_match_their_comment_sections():
    """The materials file groups pairs by contact model: ptfe frictionless, pla/petg hard, tpu soft."""
    m = load_materials()
    expected = {"ptfe": "frictionless", "pla": "hard", "petg": "hard", "tpu_95a": "soft"}
    for pair in m.friction:
        if pair.finger in expected and pair.part != "rubber":
            assert contact_model(pair.mu).model == expected[pair.finger], pair


# --------------------------------------------------------------------------------------------
# contact model (paper Fig. 1): frictionless 7, hard 3, soft 2


@pytest.mark.parametrize(
    ("mu", "model", "k"),
    [
        (0.01, "frictionless", 7),
        (0.05, "frictionless", 7),
        (math.nextafter(0.1, 0.0), "frictionless", 7),
        (0.1, "hard", 3),
        (0.3, "hard", 3),
        (math.nextafter(0.5, 0.0), "hard", 3),
        (0.5, "soft", 2),
        (0.8, "soft", 2),
        (2.5, "soft", 2),
    ],
)
def test_contact_model_table(mu, model, k):
    spec = contact_model(mu)
    assert (spec.model, spec.k, spec.mu) == (model, k, mu)
    assert spec.closure == ("form" if model == "frictionless" else "force")
    if model == "soft":
        assert spec.torsion_mm > 0
    else:
        assert spec.torsion_mm == 0.0


def test_contact_model_boundaries_are_the_documented_ones():
    assert FRICTIONLESS_BELOW == 0.1 and SOFT_FROM == 0.5


@pytest.mark.parametrize("mu", [0.0, -0.1, -5.0, float("nan")])
def test_contact_model_rejects_nonpositive_mu(mu):
    with pytest.raises(ValueError, match="must be > 0"):
        contact_model(mu)


def test_soft_torsion_grows_with_patch():
    assert contact_model(0.6, patch_radius_mm=6.0).torsion_mm > contact_model(0.6, patch_radius_mm=3.0).torsion_mm


@FAST
@given(
    a=st.floats(min_value=1e-6, max_value=2.99, allow_nan=False),
    b=st.floats(min_value=1e-6, max_value=2.99, allow_nan=False),
)
def test_contact_count_monotone_in_mu(a, b):
    lo, hi = sorted((a, b))
    k_lo, k_hi = contact_model(lo).k, contact_model(hi).k
    assert k_lo >= k_hi
    assert contact_model(lo).k in (7, 3, 2)


@FAST
@given(mu=st.floats(min_value=1e-6, max_value=2.99, allow_nan=False))
def test_contact_model_matches_table(mu):
    spec = contact_model(mu)
    expected = "frictionless" if mu < 0.1 else "hard" if mu < 0.5 else "soft"
    assert spec.model == expected
    assert spec.k == {"frictionless": 7, "hard": 3, "soft": 2}[expected]


# --------------------------------------------------------------------------------------------
# the YAML reader: syntax errors, repeated keys, nothing but plain data


def test_duplicate_key_names_file_key_and_both_lines(tmp_path):
    path = _write(tmp_path, "name: a\nstroke_mm: 50\nname: b\n", "dup.yaml")
    with pytest.raises(ConfigError, match=r"dup\.yaml: .*duplicate key 'name' at line 3 \(first at line 1\)"):
        read_yaml(path)
    nested = _write(tmp_path, "materials:\n  pla: {density_kg_m3: 1}\n  steel: {}\n  pla: {density_kg_m3: 2}\nfriction: []\n", "m.yaml")
    with pytest.raises(ConfigError, match=r"m\.yaml: .*duplicate key 'pla' at line 4 \(first at line 2\)"):
        load_materials(nested)
    flow = _write(tmp_path, "jaw: {face_width_mm: 20, face_width_mm: 30}\n", "f.yaml")
    with pytest.raises(ConfigError, match="duplicate key 'face_width_mm' at line 1"):
        read_yaml(flow)


def test_merge_keys_may_override_what_they_bring(tmp_path):
    path = _write(tmp_path, "base: &b {x: 1, y: 2}\nmine:\n  <<: *b\n  y: 3\n", "merge.yaml")
    assert read_yaml(path) == {"base": {"x": 1, "y": 2}, "mine": {"x": 1, "y": 3}}


@pytest.mark.parametrize("text, where, what", [
    ("a: 1\n b: 2\n", "line 2, column 3", "mapping values are not allowed here"),
    ("a: [1, 2\nb: 3\n", "line 2, column 2", "expected ',' or ']'"),
    ("a: 'open\n", "line 2, column 1", "found unexpected end of stream"),
    ("\tkey: 1\n", "line 1, column 1", "cannot start any token"),
    ("a: *nowhere\n", "line 1, column 4", "undefined alias 'nowhere'"),
])
def test_syntax_error_is_one_line_with_file_line_and_column(tmp_path, text, where, what):
    path = _write(tmp_path, text, "syntax.yaml")
    with pytest.raises(ConfigError) as e:
        read_yaml(path)
    msg = str(e.value)
    assert "\n" not in msg
    assert msg.startswith(f"{path}: not valid YAML at {where}: ") and what in msg, msg


def test_yaml_builds_plain_data_only(tmp_path):
    path = _write(tmp_path, "a: !!python/object/apply:os.system ['echo hacked > /tmp/gafd_hacked']\n", "evil.yaml")
    with pytest.raises(ConfigError, match="could not determine a constructor"):
        read_yaml(path)


def test_yaml_that_is_not_text_or_too_deep(tmp_path):
    path = tmp_path / "bin.yaml"
    path.write_bytes(b"name: \xff\xfe\x00junk\n")
    with pytest.raises(ConfigError, match=r"bin\.yaml: not a text \(UTF-8\) file"):
        read_yaml(path)
    with pytest.raises(ConfigError, match="nested too deeply"):
        read_yaml(_write(tmp_path, "[" * 3000, "deep.yaml"))


def test_every_shipped_yaml_file_reads_without_repeated_keys():
    files = sorted(CONFIG_DIR.rglob("*.yaml"))
    assert len(files) >= 10
    for f in files:
        read_yaml(f)  # ConfigError on a repeated key


def test_pla_tpu_pad_is_a_pla_body_with_tpu_friction():
    m = load_materials()
    pad, pla, tpu = m.material("pla_tpu_pad"), m.material("pla"), m.material("tpu_95a")
    assert (pad.density_kg_m3, pad.youngs_modulus_GPa) == (pla.density_kg_m3, pla.youngs_modulus_GPa)
    assert pad.kind == "finger" and pad.printable
    for part in ("steel", "aluminium", "abs"):
        assert m.mu("pla_tpu_pad", part) == m.mu("tpu_95a", part)
    assert tpu.density_kg_m3 != pad.density_kg_m3


_scalar = st.one_of(st.integers(-10**6, 10**6), st.floats(allow_nan=False, allow_infinity=False, width=32),
                    st.text(st.characters(codec="utf-8", exclude_categories=["Cs", "Cc"]), max_size=8), st.booleans(), st.none())
_key = st.text(st.characters(min_codepoint=97, max_codepoint=122), min_size=1, max_size=6)
_tree = st.recursive(_scalar, lambda c: st.lists(c, max_size=3) | st.dictionaries(_key, c, max_size=4), max_leaves=12)


YAML_CASES = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@YAML_CASES
@given(data=st.dictionaries(_key, _tree, min_size=1, max_size=5), flow=st.booleans())
def test_reader_agrees_with_safe_load_on_valid_yaml(data, flow):
    from gafd.config import parse_yaml

    text = yaml.safe_dump(data, default_flow_style=flow, allow_unicode=True)
    assert parse_yaml(text, "x.yaml") == yaml.safe_load(text) == data


@YAML_CASES
@given(data=st.dictionaries(_key, _scalar, min_size=1, max_size=6), pick=st.integers(0, 100), value=_scalar)
def test_reader_refuses_any_repeated_key(data, pick, value):
    from gafd.config import parse_yaml

    lines = yaml.safe_dump(data, default_flow_style=False).splitlines()
    key = sorted(data)[pick % len(data)]
    first = next(i for i, line in enumerate(lines) if line.startswith(f"{key}:") or line.startswith(f"'{key}':"))
    text = "\n".join(lines + [yaml.safe_dump({key: value}, default_flow_style=False).strip()]) + "\n"
    with pytest.raises(ConfigError, match=rf"duplicate key {key!r} at line {len(lines) + 1} \(first at line {first + 1}\)"):
        parse_yaml(text, "x.yaml")
