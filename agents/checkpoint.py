"""The policy checkpoint format: tensors and JSON only, nothing that runs code on load.

A GAFD policy file (``*.pt``, e.g. ``agents/checkpoints/ppo_gafd.pt``) is written by
``torch.save`` and read by ``torch.load(..., weights_only=True)``, whose unpickler builds only
tensors and plain containers and refuses every other global. It holds one dict::

    {"format": "gafd-policy", "version": 1,
     "spec": "<JSON text>",                 # how to rebuild the policy (below)
     "state_dict": {name: tensor, ...}}     # the policy's weights (float32, CPU)

``spec`` (JSON) names the sb3-contrib policy class, its architecture (``net_arch``, activation,
features extractor and its keyword arguments, ``share_features_extractor``, ``normalize_images``,
``ortho_init``), the observation and action spaces (Box / Discrete / MultiDiscrete / MultiBinary /
Dict, with shapes, dtypes and bounds; Dict keys in order) and the environment settings the policy
was trained with (``env``: ``k``, ``max_parts``...). Classes are looked up by name in fixed tables
(:data:`POLICY_CLASSES`, :data:`ACTIVATIONS`, :data:`FEATURE_EXTRACTORS`; GAFD's own classes, such as
the permutation-invariant :class:`agents.set_policy.SetActorCriticPolicy`, through the fixed
:data:`GAFD_CLASSES`); a name outside them is refused. Loading rebuilds the policy from the spec, checks that every weight's name and shape is
the architecture's, and loads them: it predicts exactly as the policy that was saved.

stable-baselines3's own zip (``MaskablePPO.save``) stores its settings with cloudpickle: loading
one runs whatever code the file carries. :func:`load_policy` refuses such a file (and anything
that is not the format above) with a :class:`~gafd.errors.CheckpointError` unless the caller
passes ``trust_pickle=True`` (``--trust-pickle`` at the command line), for a file whose origin
they trust; :func:`convert_sb3_zip` turns one into the safe format once.
"""

from __future__ import annotations

import io
import json
import math
import os
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gafd.errors import CheckpointError, GafdError

__all__ = [
    "ACTIVATIONS", "FEATURE_EXTRACTORS", "FORMAT", "GAFD_CLASSES", "POLICY_CLASSES", "VERSION", "LoadedPolicy",
    "build_policy", "convert_sb3_zip", "is_sb3_zip", "load_policy", "policy_spec", "save_policy",
    "space_from_json", "space_to_json",
]

#: the ``format`` marker of a GAFD policy file and the version this code writes and reads
FORMAT = "gafd-policy"
VERSION = 1
#: policy classes a spec may name (sb3_contrib.common.maskable.policies, and GAFD's own in :data:`GAFD_CLASSES`)
POLICY_CLASSES = ("MaskableActorCriticPolicy", "MaskableMultiInputActorCriticPolicy", "MaskableActorCriticCnnPolicy", "SetActorCriticPolicy")
#: activation functions a spec may name (torch.nn)
ACTIVATIONS = ("Tanh", "ReLU", "ELU", "LeakyReLU", "GELU", "SiLU", "Sigmoid")
#: features extractors a spec may name (stable_baselines3.common.torch_layers, and GAFD's own in :data:`GAFD_CLASSES`)
FEATURE_EXTRACTORS = ("FlattenExtractor", "CombinedExtractor", "NatureCNN", "SetFeaturesExtractor")
#: names in the tables above that are GAFD classes: name -> the module that defines it (a fixed
#: table, like the others: a spec names a class, it never names a module)
GAFD_CLASSES = {"SetActorCriticPolicy": "agents.set_policy", "SetFeaturesExtractor": "agents.set_policy"}
#: SB3 zip entries that mark stable-baselines3's format (``data`` is JSON with cloudpickled values)
_SB3_ENTRIES = frozenset({"data", "policy.pth"})


def _line(text: object) -> str:
    """``text`` as one line (error messages are printed as one line by the CLI)."""
    return " ".join(str(text).split())


# ----------------------------------------------------------------------------- spaces as JSON


def _num(x: float) -> float | str:
    x = float(x)
    if math.isnan(x):
        raise CheckpointError("a space bound is NaN: it cannot be described in a policy file")
    return x if math.isfinite(x) else ("inf" if x > 0 else "-inf")


def _bound(a: np.ndarray) -> float | str | list:
    """A Box bound: one number when every entry is the same, else the flat list (row-major)."""
    flat = np.asarray(a, dtype=np.float64).reshape(-1)
    if flat.size and np.all(flat == flat[0]):
        return _num(flat[0])
    return [_num(v) for v in flat]


def _unbound(v: Any, shape: tuple[int, ...], dtype: np.dtype, where: str) -> np.ndarray:
    def one(x: Any) -> float:
        if isinstance(x, str) and x in ("inf", "-inf"):
            return float(x)
        if isinstance(x, (int, float)) and not isinstance(x, bool):
            return float(x)
        raise CheckpointError(f"{where}: a Box bound must be a number, 'inf' or '-inf', got {x!r}")

    n = int(np.prod(shape, dtype=np.int64))
    if isinstance(v, list):
        if len(v) != n:
            raise CheckpointError(f"{where}: a Box bound has {len(v)} entries, its shape {list(shape)} needs {n}")
        arr = np.array([one(x) for x in v], dtype=np.float64).reshape(shape)
    else:
        arr = np.full(shape, one(v), dtype=np.float64)
    return arr.astype(dtype)


def space_to_json(space) -> dict[str, Any]:
    """A JSON description of a gymnasium space (Box, Discrete, MultiDiscrete, MultiBinary, Dict).

    Box bounds are one number or a flat row-major list; infinite bounds are the strings ``"inf"``
    and ``"-inf"`` (JSON has no infinity). Dict sub-spaces are a list of ``[key, space]`` pairs in
    the space's order (the order a features extractor concatenates them in).
    """
    from gymnasium import spaces as S

    if isinstance(space, S.Box):
        return {"type": "Box", "shape": [int(s) for s in space.shape], "dtype": np.dtype(space.dtype).name,
                "low": _bound(space.low), "high": _bound(space.high)}
    if isinstance(space, S.Discrete):
        return {"type": "Discrete", "n": int(space.n), "start": int(space.start)}
    if isinstance(space, S.MultiDiscrete):
        return {"type": "MultiDiscrete", "nvec": np.asarray(space.nvec).tolist(), "start": np.asarray(space.start).tolist(),
                "dtype": np.dtype(space.dtype).name}
    if isinstance(space, S.MultiBinary):
        n = space.n
        return {"type": "MultiBinary", "n": [int(x) for x in n] if isinstance(n, (tuple, list, np.ndarray)) else int(n)}
    if isinstance(space, S.Dict):
        return {"type": "Dict", "spaces": [[str(k), space_to_json(v)] for k, v in space.spaces.items()]}
    raise CheckpointError(f"cannot describe a {type(space).__name__} space in a policy file (only Box, Discrete, MultiDiscrete, MultiBinary, Dict)")


def space_from_json(d: Any, where: str = "space"):
    """The gymnasium space that :func:`space_to_json` described (raises CheckpointError if malformed)."""
    from gymnasium import spaces as S

    if not isinstance(d, dict) or "type" not in d:
        raise CheckpointError(f"{where}: a space must be an object with a 'type', got {d!r}"[:300])
    t = d["type"]
    try:
        if t == "Box":
            shape = tuple(int(s) for s in d["shape"])
            dtype = np.dtype(d["dtype"])
            if dtype.kind not in "fiub":
                raise CheckpointError(f"{where}: Box dtype {dtype.name} is not numeric")
            return S.Box(low=_unbound(d["low"], shape, dtype, where), high=_unbound(d["high"], shape, dtype, where),
                         shape=shape, dtype=dtype)
        if t == "Discrete":
            return S.Discrete(int(d["n"]), start=int(d.get("start", 0)))
        if t == "MultiDiscrete":
            return S.MultiDiscrete(np.asarray(d["nvec"], dtype=np.int64), dtype=np.dtype(d.get("dtype", "int64")),
                                   start=np.asarray(d.get("start", 0), dtype=np.int64) if "start" in d else None)
        if t == "MultiBinary":
            n = d["n"]
            return S.MultiBinary([int(x) for x in n] if isinstance(n, list) else int(n))
        if t == "Dict":
            items = d["spaces"]
            if not isinstance(items, list) or not all(isinstance(it, list) and len(it) == 2 and isinstance(it[0], str) for it in items):
                raise CheckpointError(f"{where}: Dict 'spaces' must be a list of [key, space] pairs")
            return S.Dict([(k, space_from_json(v, f"{where}.{k}")) for k, v in items])
    except CheckpointError:
        raise
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{where}: malformed {t} space ({type(e).__name__}: {_line(e)})") from None
    raise CheckpointError(f"{where}: unknown space type {t!r} (Box, Discrete, MultiDiscrete, MultiBinary, Dict)")


# ----------------------------------------------------------------------------- spec <-> policy


def _name_in(obj: Any, table: tuple[str, ...], what: str) -> str:
    name = getattr(obj, "__name__", type(obj).__name__)
    if name not in table:
        raise CheckpointError(f"the policy's {what} {name} cannot be written to a policy file (known: {', '.join(table)})")
    return name


def _jsonable(x: Any, where: str) -> Any:
    """``x`` if it is plain JSON data (numbers, strings, booleans, None, lists, string-keyed dicts)."""
    if x is None or isinstance(x, (bool, int, str)):
        return x
    if isinstance(x, float):
        return _num(x)
    if isinstance(x, (list, tuple)):
        return [_jsonable(v, where) for v in x]
    if isinstance(x, dict) and all(isinstance(k, str) for k in x):
        return {k: _jsonable(v, where) for k, v in x.items()}
    raise CheckpointError(f"{where}: {type(x).__name__} {x!r} is not JSON data"[:300])


def policy_spec(policy, env: dict[str, Any] | None = None) -> dict[str, Any]:
    """The JSON spec that rebuilds ``policy`` (an sb3-contrib maskable actor-critic policy).

    ``env``: the environment settings it was trained with (``k``, ``max_parts``, ...), recorded
    as the spec's ``env``.
    """
    import sb3_contrib
    import stable_baselines3
    import torch

    params = policy._get_constructor_parameters()
    cls = _name_in(type(policy), POLICY_CLASSES, "class")
    fe_kwargs = _jsonable(dict(params.get("features_extractor_kwargs") or {}), "features_extractor_kwargs")
    arch = params.get("net_arch")
    return {
        "algorithm": "MaskablePPO",
        "policy": {
            "class": cls,
            "net_arch": _jsonable(arch, "net_arch"),
            "activation_fn": _name_in(params["activation_fn"], ACTIVATIONS, "activation"),
            "ortho_init": bool(params.get("ortho_init", True)),
            "features_extractor": {"class": _name_in(params["features_extractor_class"], FEATURE_EXTRACTORS, "features extractor"),
                                   "kwargs": fe_kwargs},
            "share_features_extractor": bool(params.get("share_features_extractor", True)),
            "normalize_images": bool(params.get("normalize_images", True)),
        },
        "observation_space": space_to_json(policy.observation_space),
        "action_space": space_to_json(policy.action_space),
        "env": _jsonable(dict(env or {}), "env"),
        "versions": {"torch": torch.__version__, "stable-baselines3": stable_baselines3.__version__, "sb3-contrib": sb3_contrib.__version__},
    }


def _zero_schedule(_: float) -> float:
    return 0.0


def _lookup(name: str, module: Any) -> Any:
    """The class ``name`` of a fixed table: GAFD's own (:data:`GAFD_CLASSES`) or an attribute of ``module``."""
    if name in GAFD_CLASSES:
        import importlib

        return getattr(importlib.import_module(GAFD_CLASSES[name]), name)
    return getattr(module, name)


def build_policy(spec: dict[str, Any], where: str = "policy spec"):
    """A fresh (untrained) policy with the architecture and spaces of ``spec``, in eval mode."""
    import torch
    from sb3_contrib.common.maskable import policies as mp
    from stable_baselines3.common import torch_layers as tl

    try:
        p = spec["policy"]
        cls_name, act, fe = p["class"], p["activation_fn"], p["features_extractor"]
        fe_name, fe_kwargs = fe["class"], fe.get("kwargs", {})
        obs_d, act_d = spec["observation_space"], spec["action_space"]
    except (KeyError, TypeError) as e:
        raise CheckpointError(f"{where}: missing or malformed entry {_line(e)}") from None
    for name, table, what in ((cls_name, POLICY_CLASSES, "policy class"), (act, ACTIVATIONS, "activation"),
                              (fe_name, FEATURE_EXTRACTORS, "features extractor")):
        if name not in table:
            raise CheckpointError(f"{where}: unknown {what} {name!r} (known: {', '.join(table)})")
    if not isinstance(fe_kwargs, dict):
        raise CheckpointError(f"{where}: features_extractor kwargs must be an object, got {fe_kwargs!r}"[:300])
    arch = p.get("net_arch")
    ok_list = isinstance(arch, list) and all(isinstance(n, int) and not isinstance(n, bool) and n > 0 for n in arch)
    ok_dict = isinstance(arch, dict) and set(arch) <= {"pi", "vf"} and all(
        isinstance(v, list) and all(isinstance(n, int) and not isinstance(n, bool) and n > 0 for n in v) for v in arch.values())
    if not (ok_list or ok_dict or arch is None):
        raise CheckpointError(f"{where}: net_arch must be a list of positive layer sizes or {{'pi': [...], 'vf': [...]}}, got {arch!r}"[:300])
    obs_space = space_from_json(obs_d, "observation_space")
    act_space = space_from_json(act_d, "action_space")
    try:
        policy = _lookup(cls_name, mp)(
            obs_space, act_space, _zero_schedule, net_arch=arch, activation_fn=getattr(torch.nn, act),
            ortho_init=bool(p.get("ortho_init", True)), features_extractor_class=_lookup(fe_name, tl),
            features_extractor_kwargs=dict(fe_kwargs), share_features_extractor=bool(p.get("share_features_extractor", True)),
            normalize_images=bool(p.get("normalize_images", True)),
        )
    except (TypeError, ValueError, AssertionError, KeyError, GafdError) as e:
        raise CheckpointError(f"{where}: cannot build a {cls_name} from it ({type(e).__name__}: {_line(e)})"[:400]) from None
    policy.set_training_mode(False)
    return policy


# ----------------------------------------------------------------------------- files


@dataclass
class LoadedPolicy:
    """A policy read from a file: the rebuilt sb3-contrib policy (eval mode, CPU) and its spec."""

    policy: Any
    spec: dict[str, Any]
    path: Path
    #: "gafd-policy" (the safe format) or "sb3-zip" (loaded with trust_pickle=True)
    source_format: str = "gafd-policy"

    @property
    def env(self) -> dict[str, Any]:
        """The environment settings recorded with the policy."""
        return dict(self.spec.get("env") or {})


def is_sb3_zip(path: str | Path) -> bool:
    """Whether ``path`` is a stable-baselines3 model zip (read from the zip's directory only; no entry is unpickled)."""
    try:
        with zipfile.ZipFile(path) as z:
            return _SB3_ENTRIES <= set(z.namelist())
    except (zipfile.BadZipFile, OSError):
        return False


def save_policy(policy, path: str | Path, *, env: dict[str, Any] | None = None) -> Path:
    """Write ``policy`` (an sb3-contrib maskable policy) to ``path`` in the safe format, atomically
    (:func:`gafd.io.write_bytes_atomic`). Returns the path."""
    import torch

    from gafd.io import write_bytes_atomic

    path = Path(path)
    spec = policy_spec(policy, env)
    sd = {k: v.detach().to("cpu").clone().contiguous() for k, v in policy.state_dict().items()}
    payload = {"format": FORMAT, "version": VERSION, "spec": json.dumps(spec, indent=1), "state_dict": sd}
    buf = io.BytesIO()
    torch.save(payload, buf)
    return write_bytes_atomic(path, buf.getvalue())


def _check_weights(policy, sd: dict[str, Any], where: str) -> None:
    """The names, shapes and dtypes of ``sd`` are exactly the architecture's."""
    import torch

    want = policy.state_dict()
    missing = sorted(set(want) - set(sd))
    extra = sorted(set(sd) - set(want))
    if missing or extra:
        raise CheckpointError(f"{where}: the weights do not match the architecture in its spec (missing {missing[:4]}, unexpected {extra[:4]})")
    for k, v in sd.items():
        if not isinstance(v, torch.Tensor):
            raise CheckpointError(f"{where}: weight {k!r} is a {type(v).__name__}, not a tensor")
        if tuple(v.shape) != tuple(want[k].shape) or v.dtype != want[k].dtype:
            raise CheckpointError(f"{where}: weight {k!r} is {v.dtype} {list(v.shape)}, the spec's architecture needs {want[k].dtype} {list(want[k].shape)}")
        if not torch.isfinite(v).all():
            raise CheckpointError(f"{where}: weight {k!r} holds NaN or infinite values")


def _load_safe(path: Path) -> LoadedPolicy:
    import pickle

    import torch

    try:
        with open(path, "rb") as fh:
            raw = fh.read()
    except OSError as e:
        raise CheckpointError(f"policy file {path}: cannot read it ({_line(e.strerror or e)})") from None
    if not zipfile.is_zipfile(io.BytesIO(raw)):
        raise CheckpointError(f"policy file {path} is not a GAFD policy file (a torch.save zip archive of tensors and JSON): it is not a zip archive")
    try:
        obj = torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        m = re.search(r"Unsupported (global|operand|class)[^.]*?(?= was not|\.|$)", str(e), re.M)
        why = m.group(0) if m else (str(e).splitlines() or [""])[0]
        raise CheckpointError(f"policy file {path} is not a GAFD policy file: torch's weights-only loader refused it, "
                              f"it holds more than tensors and plain data ({_line(why)[:160]})") from None
    except Exception as e:  # a truncated or damaged archive...: torch raises many kinds
        raise CheckpointError(f"policy file {path} is not a GAFD policy file (a torch.save zip archive of tensors and JSON): "
                              f"torch cannot read it ({type(e).__name__}: {_line(e)[:160]})") from None
    if not (isinstance(obj, dict) and obj.get("format") == FORMAT):
        raise CheckpointError(f"policy file {path} is a torch file but not a GAFD policy file (no 'format': '{FORMAT}')")
    if obj.get("version") != VERSION:
        raise CheckpointError(f"policy file {path} has format version {obj.get('version')!r}; this GAFD reads version {VERSION}")
    if not isinstance(obj.get("spec"), str) or not isinstance(obj.get("state_dict"), dict):
        raise CheckpointError(f"policy file {path}: 'spec' must be JSON text and 'state_dict' a dict of tensors")
    try:
        spec = json.loads(obj["spec"])
    except json.JSONDecodeError as e:
        raise CheckpointError(f"policy file {path}: its spec is not valid JSON ({_line(e)})") from None
    if not isinstance(spec, dict):
        raise CheckpointError(f"policy file {path}: its spec must be a JSON object")
    where = f"policy file {path}"
    policy = build_policy(spec, where)
    _check_weights(policy, obj["state_dict"], where)
    policy.load_state_dict(obj["state_dict"], strict=True)
    policy.set_training_mode(False)
    return LoadedPolicy(policy, spec, path, FORMAT)


def _load_sb3_zip(path: Path, env: dict[str, Any] | None) -> LoadedPolicy:
    """A stable-baselines3 MaskablePPO zip, through ``MaskablePPO.load`` (unpickles the file: trusted files only)."""
    from sb3_contrib import MaskablePPO

    try:
        model = MaskablePPO.load(str(path), device="cpu")
    except Exception as e:
        raise CheckpointError(f"{path}: stable-baselines3 could not load it as a MaskablePPO zip ({type(e).__name__}: {_line(e)[:200]})") from None
    policy = model.policy
    policy.set_training_mode(False)
    return LoadedPolicy(policy, policy_spec(policy, env), path, "sb3-zip")


def load_policy(path: str | Path, *, trust_pickle: bool = False, env: dict[str, Any] | None = None) -> LoadedPolicy:
    """Read a policy file.

    A GAFD policy file (the safe format of this module) is always read. A stable-baselines3 zip
    is read only with ``trust_pickle=True`` (it is unpickled, which runs any code the file
    carries); ``env`` is then the environment settings recorded in the returned spec (an SB3 zip
    does not hold them). Anything else raises :class:`~gafd.errors.CheckpointError` with one line
    saying why.
    """
    p = Path(path)
    if not p.is_file():
        raise CheckpointError(f"policy file {p} not found")
    if is_sb3_zip(p):
        if not trust_pickle:
            raise CheckpointError(
                f"{p} is a stable-baselines3 zip, whose settings are pickled and can run code when loaded: refused. "
                f"If you trust its origin, pass --trust-pickle (in Python: trust_pickle=True), or convert it once to the safe format "
                f"with `gafd convert-checkpoint {p} --trust-pickle`")
        return _load_sb3_zip(p, env)
    return _load_safe(p)


def convert_sb3_zip(src: str | Path, dst: str | Path | None = None, *, trust_pickle: bool = False,
                    env: dict[str, Any] | None = None, force: bool = False) -> Path:
    """Convert a stable-baselines3 MaskablePPO zip into a GAFD policy file (one-off, for trusted files).

    ``dst`` defaults to ``src`` with the suffix ``.pt``. ``env``: the environment settings to
    record; by default the ``env`` of the JSON file beside ``src`` with its stem (``ppo_gafd.json``
    for ``ppo_gafd.zip``, as runs of ``gafd train`` before the safe format wrote them), if there is one. Needs ``trust_pickle=True``
    (loading the zip runs its pickles). An existing ``dst`` is replaced only with ``force``. The
    written file is read back and must predict like the zip's policy (checked on random
    observations of its space).
    """
    import torch

    src = Path(src)
    dst = Path(dst) if dst is not None else src.with_suffix(".pt")
    if not trust_pickle:
        raise CheckpointError(f"converting {src} unpickles it, which can run code: pass --trust-pickle (trust_pickle=True) if you trust its origin")
    if not is_sb3_zip(src):
        raise CheckpointError(f"{src} is not a stable-baselines3 zip (no 'data' and 'policy.pth' entries)")
    if dst.exists() and not force:
        raise CheckpointError(f"{dst} exists: pass --force (force=True) to replace it")
    if env is None:
        side = src.with_suffix(".json")
        if side.is_file():
            try:
                env = json.loads(side.read_text()).get("env")
            except (json.JSONDecodeError, AttributeError, OSError) as e:
                raise CheckpointError(f"{side}: cannot read its 'env' ({_line(e)})") from None
    old = _load_sb3_zip(src, env)
    tmp = dst.with_name(f".{dst.name}.{os.getpid()}.convert.tmp")
    try:
        save_policy(old.policy, tmp, env=env)
        new = _load_safe(tmp)
        obs_space = space_from_json(new.spec["observation_space"])
        obs_space.seed(0)
        for _ in range(16):
            o = obs_space.sample()
            with torch.no_grad():
                lo = old.policy.get_distribution(old.policy.obs_to_tensor(o)[0]).distribution.logits
                ln = new.policy.get_distribution(new.policy.obs_to_tensor(o)[0]).distribution.logits
            if not torch.equal(lo, ln):  # pragma: no cover (a bug, not a user mistake)
                raise CheckpointError(f"converting {src}: the written policy does not predict like the zip's; nothing written")
        os.replace(tmp, dst)
    finally:
        if tmp.exists():
            tmp.unlink()
    return dst
