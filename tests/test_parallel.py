"""--jobs and --ray (gafd.parallel): the same results on either backend, and one-line errors.

The Ray tests start a local Ray once (``ray.init(num_cpus=2)``, ~5-10 s) and skip, with the reason,
where the ``ray`` extra is not installed.
"""

from __future__ import annotations

import importlib.util
import json
import operator
import statistics
from pathlib import Path

import pytest

from gafd.cli import main
from gafd.errors import ConfigError
from gafd.parallel import check_parallel_args, check_ray_address, run_tasks

HAVE_RAY = importlib.util.find_spec("ray") is not None
needs_ray = pytest.mark.skipif(not HAVE_RAY, reason='the ray extra is not installed (pip install -c constraints.txt -e ".[ray]")')

JOBS = """\
- case_study_1
- name: one_ball
  gripper: yumi_smart_gripper
  parts:
    - name: ball
      shape: {kind: ball, params: {diameter: 30.0}}
"""


@pytest.fixture(scope="module")
def local_ray():
    import ray

    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="WARNING")
    yield ray
    ray.shutdown()


def _err_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


@pytest.mark.parametrize("address, hp", [("", None), ("auto", None), ("local", None), ("10.0.0.5:6379", ("10.0.0.5", 6379)),
                                         ("ray://head.lab:10001", ("head.lab", 10001)), ("[::1]:6379", ("::1", 6379))])
def test_ray_addresses_are_parsed(address, hp):
    assert check_ray_address(address) == hp


@pytest.mark.parametrize("address", ["nonsense", "host:", ":6379", "host:0", "host:70000", "http://host:80", "ray://", "host:port"])
def test_malformed_ray_addresses_are_refused(address):
    with pytest.raises(ConfigError, match="not a Ray address"):
        check_ray_address(address)


def test_jobs_and_ray_are_exclusive():
    with pytest.raises(ConfigError, match="not both"):
        check_parallel_args(2, "")
    with pytest.raises(ConfigError, match="--jobs must be >= 1"):
        check_parallel_args(0, None)


def test_pool_results_come_back_at_their_positions():
    args = [(i, 3) for i in range(7)]
    got = dict(run_tasks(operator.mul, args, jobs=2, mp_context="spawn"))
    assert got == {i: 3 * i for i in range(7)}
    assert dict(run_tasks(operator.mul, args)) == got


@pytest.mark.parametrize("cmd", [["compare", "--policies", "baseline", "--episodes", "1"], ["batch", "JOBS"]])
def test_a_malformed_ray_address_is_one_line_exit_2(cmd, tmp_path, capsys):
    (tmp_path / "jobs.yaml").write_text(JOBS)
    argv = [a.replace("JOBS", str(tmp_path / "jobs.yaml")) for a in cmd] + ["--out", str(tmp_path / "o"), "--ray", "no-such-host"]
    assert main(argv) == 2
    assert "not a Ray address" in _err_line(capsys)
    assert not (tmp_path / "o").exists()


@needs_ray
@pytest.mark.parametrize("cmd", [["compare", "--policies", "baseline", "--episodes", "1", "--tasks", "case_studies"], ["batch", "JOBS"]])
def test_an_unreachable_ray_cluster_is_one_line_exit_2(cmd, tmp_path, capsys):
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    (tmp_path / "jobs.yaml").write_text(JOBS)
    argv = [a.replace("JOBS", str(tmp_path / "jobs.yaml")) for a in cmd] + ["--out", str(tmp_path / "o"), "--quiet", "--ray", f"127.0.0.1:{port}"]
    assert main(argv) == 2
    line = _err_line(capsys)
    assert f"no Ray cluster answers at 127.0.0.1:{port}" in line, line


@needs_ray
def test_a_gafd_error_in_a_ray_task_comes_back_as_itself(local_ray):
    with pytest.raises(ConfigError, match="not a Ray address"):
        dict(run_tasks(check_ray_address, [("10.0.0.1:6379",), ("bad",)], ray=""))
    assert dict(run_tasks(statistics.fmean, [([1, 2],), ([3, 4, 8],)], ray="")) == {0: 1.5, 1: 5.0}


@needs_ray
@pytest.mark.slow
def test_compare_on_ray_gives_the_same_results_as_two_jobs(local_ray, tmp_path):
    from agents.compare import compare

    kw = dict(episodes=2, seed=1, max_designs=64, k=4, max_parts=3, progress=False, simulate=False, n_samples=2)
    pols = ["baseline", "random", "random_search"]
    two = compare(pols, "case_studies", out=tmp_path / "two", jobs=2, **kw)
    on_ray = compare(pols, "case_studies", out=tmp_path / "ray", ray="", **kw)
    assert on_ray["tasks"] == two["tasks"]
    for n in pols:
        a, b = two["policies"][n], on_ray["policies"][n]
        figures = [k for k in a if not k.startswith(("seconds", "cpu_seconds"))]  # wall and CPU times differ, every figure does not
        assert len(figures) >= 8 and {k: a[k] for k in figures} == {k: b[k] for k in figures}
    assert json.loads((tmp_path / "ray" / "results.json").read_text())["gap"] == json.loads((tmp_path / "two" / "results.json").read_text())["gap"]


@needs_ray
@pytest.mark.slow
def test_batch_on_ray_gives_the_same_results_as_two_jobs(local_ray, tmp_path, capsys):
    from gafd.batch import BATCH_FIGURES

    jobs = tmp_path / "jobs.yaml"
    jobs.write_text(JOBS)
    common = [str(jobs), "--no-step", "--no-pictures", "--quiet"]
    assert main(["batch", *common, "--out", str(tmp_path / "two"), "--jobs", "2"]) == 0
    assert main(["batch", *common, "--out", str(tmp_path / "ray"), "--ray"]) == 0
    rows = {d: json.loads((tmp_path / d / "batch.json").read_text())["jobs"] for d in ("two", "ray")}
    assert [r["name"] for r in rows["ray"]] == ["case_study_1", "one_ball"]
    assert all(r["feasible"] and r["parts"] and r["parts"][0]["epsilon_final"] > 0 and r["designs_evaluated"] >= 1 for r in rows["ray"])
    assert [{k: r[k] for k in BATCH_FIGURES} for r in rows["ray"]] == [{k: r[k] for k in BATCH_FIGURES} for r in rows["two"]]
    for d in ("two", "ray"):
        rep = json.loads((tmp_path / d / "one_ball" / "report.json").read_text())
        assert rep["parts"][0]["name"] == "ball"
    capsys.readouterr()
    assert main(["batch", *common, "--out", str(tmp_path / "ray"), "--ray"]) == 2  # nothing overwritten without --force
    assert "pass --force" in _err_line(capsys)
    md = Path(tmp_path / "ray" / "batch.md").read_text()
    assert "| case_study_1 | True | 2 |" in md and "| one_ball | True | 1 |" in md


def _tiny_library(folder: Path) -> Path:
    folder.mkdir()
    f = folder / "tiny.yaml"
    f.write_text("kind: library\nname: tiny\nsplit: train\nn_parts: [2, 2]\nshapes_per_family: 1\nkinds: [ball, box]\n"
                 f"part_materials: [abs]\nstore: {folder / 'store'}\ngrasp: {{n_points: 120, top: 4}}\n")
    return f


def _untimed(x):
    """A stored JSON document without its wall times (``timing_s``)."""
    if isinstance(x, dict):
        return {k: _untimed(v) for k, v in x.items() if k != "timing_s"}
    return [_untimed(v) for v in x] if isinstance(x, list) else x


def _store_arrays(store: Path) -> dict[str, dict]:
    """Every stored part's arrays (its JSON document ``__doc__`` decoded, without wall times)."""
    import numpy as np

    out = {}
    for p in sorted(store.glob("*.npz")):
        with np.load(p, allow_pickle=False) as z:
            out[p.name] = {k: z[k] for k in z.files}
        doc = out[p.name].pop("__doc__")
        out[p.name]["doc"] = np.array(json.dumps(_untimed(json.loads(bytes(doc).decode())), sort_keys=True))
    return out


@needs_ray
@pytest.mark.slow
def test_library_build_on_ray_stores_the_same_parts_as_two_jobs(local_ray, tmp_path, capsys):
    import numpy as np

    a, b = _tiny_library(tmp_path / "a"), _tiny_library(tmp_path / "b")
    assert main(["library", "build", str(a), "--jobs", "2", "--quiet", "--no-features"]) == 0
    assert main(["library", "build", str(b), "--ray", "--quiet", "--no-features"]) == 0
    assert "2 parts, 2 prepared, 0 already stored, 0 failed" in capsys.readouterr().out
    sa, sb = _store_arrays(tmp_path / "a" / "store"), _store_arrays(tmp_path / "b" / "store")
    assert len(sa) >= 2 and sa.keys() == sb.keys()  # the two parts (and what the store keeps beside them)
    for name in sa:
        assert sa[name].keys() == sb[name].keys()
        for k in sa[name]:
            np.testing.assert_array_equal(sa[name][k], sb[name][k])
