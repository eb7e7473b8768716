"""Stable-Baselines3 ``model.zip`` (PPO/A2C/DQN ``MlpPolicy``) -> Network, without unpickling anything.

The Network is the one whose argmax is ``predict(deterministic=True)``: ``action_net(policy_net(obs))``
(PPO/A2C logits) or ``q_net(obs)`` (DQN). Only the readable copies SB3 writes beside each cloudpickle in
``data`` and ``policy.pth`` (``weights_only=True``) are read, with size limits; what they imply is checked
against the tensors, and every tensor must be accounted for. SB3 itself loads the cloudpickles, not the
readable copies, so the classes each pickle names (read from its opcodes, never run) must be the ones the
readable copy names; and the variables SB3 writes onto the model at load (``pytorch_variables.pth``) must
be none. ``VecNormalize`` is not applied.
"""

from __future__ import annotations

import base64
import binascii
import io
import json
import pickletools
import re
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from colonverify.errors import ModelLoadError, UnsupportedLayerError
from colonverify.loaders.model import Translation
from colonverify.loaders.torch import _torch
from colonverify.network import Affine, Network
from colonverify.rounding import UNIT_ROUNDOFF, RoundingModel

MAX_DATA_BYTES = 32 << 20
"""Largest ``data`` JSON member read (SB3 writes tens of kB)."""
MAX_POLICY_BYTES = 256 << 20
"""Largest ``policy.pth`` member read (a 64-64 MLP policy is about 40 kB)."""

RELU = "torch.nn.modules.activation.ReLU"
FLATTEN = "stable_baselines3.common.torch_layers.FlattenExtractor"
FIX_RELU = "train with policy_kwargs=dict(activation_fn=torch.nn.ReLU)"
_SAVE = "a Stable-Baselines3 model.zip is written by model.save(path)"


@dataclass(frozen=True)
class _Policy:
    """Where the deterministic action's network lives in one SB3 policy class's state dict."""

    algos: str
    """The algorithms that use the class (for messages)."""
    default_activation: str
    """``activation_fn`` when ``policy_kwargs`` does not set it."""
    hidden: str
    """Prefix of the ``Linear, act, Linear, act, ...`` Sequential."""
    head: str | None
    """The output Linear after it (``None``: the Sequential's last Linear is the output, no act after it)."""
    extractors: tuple[str, ...]
    """Prefixes of features extractors (the default flatten has no parameters)."""
    ignored: tuple[str, ...]
    """Prefixes of parts that do not take part in the action (value branch, target network)."""


_POLICIES = {
    ("stable_baselines3.common.policies", "ActorCriticPolicy"): _Policy(
        "PPO/A2C",
        "torch.nn.modules.activation.Tanh",
        "mlp_extractor.policy_net.",
        "action_net",
        ("features_extractor.", "pi_features_extractor.", "vf_features_extractor."),
        ("mlp_extractor.value_net.", "value_net."),
    ),
    ("stable_baselines3.dqn.policies", "DQNPolicy"): _Policy(
        "DQN", RELU, "q_net.q_net.", None, ("q_net.features_extractor.",), ("q_net_target.",)
    ),
}
_REFUSED_POLICIES = {
    "ActorCriticCnnPolicy": "a CnnPolicy (image features extractor NatureCNN)",
    "CnnPolicy": "a CnnPolicy (image features extractor NatureCNN)",
    "MultiInputActorCriticPolicy": "a MultiInputPolicy (dict observations)",
    "MultiInputPolicy": "a MultiInputPolicy (dict observations)",
}
_FIX_POLICY = (
    "colonverify reads PPO, A2C and DQN 'MlpPolicy' models over a flat Box observation (or export the "
    "policy network to ONNX)"
)

_CLASS = re.compile(r"^<class '([\w.]+)'>$")
_INDEX = re.compile(r"0|[1-9][0-9]{0,5}")
_SPACE = re.compile(r"^<class '(?:gymnasium|gym)\.spaces\.\w+\.(\w+)'>$")
_INIT = re.compile(r"^<function ([\w.]+)\.__init__ at ")


def _short(qualified: str) -> str:
    return qualified.rsplit(".", 1)[-1]


def _size(n: int) -> str:
    return f"{n >> 20} MiB" if n >= 1 << 20 else f"{n >> 10} KiB"


def _member(path: Path, archive: zipfile.ZipFile, name: str, limit: int) -> bytes:
    """One archive member's bytes, refusing a missing, oversized or damaged one."""
    try:
        info = archive.getinfo(name)
    except KeyError:
        names = ", ".join(repr(n) for n in archive.namelist()[:8]) or "none"
        raise ModelLoadError(
            path,
            f"the archive has no {name!r} member (it holds {names}): not a Stable-Baselines3 model; {_SAVE}",
        ) from None
    if info.file_size > limit:
        raise ModelLoadError(
            path, f"member {name!r} unpacks to {info.file_size} bytes, over the {_size(limit)} allowed"
        )
    try:
        with archive.open(info) as fh:
            blob = fh.read(limit + 1)  # the declared size may lie: never unpack more than the limit
    except Exception as exc:  # zipfile raises BadZipFile, zlib.error, EOFError, NotImplementedError, ...
        raise ModelLoadError(
            path,
            f"member {name!r} cannot be unpacked ({type(exc).__name__}): the archive is damaged; {_SAVE}",
        ) from None
    if len(blob) > limit:
        raise ModelLoadError(path, f"member {name!r} unpacks to more than the {_size(limit)} allowed")
    return blob


def _read_archive(path: Path, data: bytes) -> tuple[dict[str, Any], dict[str, Any]]:
    """The ``data`` JSON and the ``policy.pth`` state dict of a model.zip."""
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
    except Exception as exc:  # BadZipFile, or a damaged central directory (ValueError, OSError, ...)
        raise ModelLoadError(path, f"not a zip archive ({type(exc).__name__}); {_SAVE}") from None
    with archive:
        raw = _member(path, archive, "data", MAX_DATA_BYTES)
        weights = _member(path, archive, "policy.pth", MAX_POLICY_BYTES)
        names = set(archive.namelist())
        variables = {n: _member(path, archive, n, MAX_POLICY_BYTES) for n in _VARIABLES if n in names}
    try:
        meta = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        where = f" (line {exc.lineno}, column {exc.colno})" if isinstance(exc, json.JSONDecodeError) else ""
        raise ModelLoadError(
            path, f"member 'data' is not valid JSON{where}: the archive is damaged; {_SAVE}"
        ) from None
    if not isinstance(meta, dict):
        kind = type(meta).__name__
        raise ModelLoadError(path, f"member 'data' holds a JSON {kind}, not an object; {_SAVE}")
    torch = _torch()
    try:
        state = torch.load(io.BytesIO(weights), map_location="cpu", weights_only=True)
    except Exception as exc:  # UnpicklingError for anything but tensors, RuntimeError for a damaged file
        raise ModelLoadError(
            path, f"member 'policy.pth' is not a weights-only PyTorch state dict ({type(exc).__name__})"
        ) from None
    if not isinstance(state, dict) or not all(isinstance(k, str) for k in state):
        raise ModelLoadError(path, f"member 'policy.pth' holds a {type(state).__name__}, not a state dict")
    for name, blob in variables.items():  # SB3's load sets each onto the model, after policy.pth
        try:
            held = torch.load(io.BytesIO(blob), map_location="cpu", weights_only=True)
        except Exception as exc:
            raise ModelLoadError(
                path, f"member {name!r} is not a weights-only PyTorch file ({type(exc).__name__})"
            ) from None
        if held != {}:
            what = ", ".join(sorted(map(str, held))[:4]) if isinstance(held, dict) else type(held).__name__
            raise UnsupportedLayerError(
                path,
                f"member {name!r} holds variables SB3 writes onto the model when it loads ({what}); a PPO, "
                "A2C or DQN model saves none, and colonverify would not see them",
            )
    return meta, state


_VARIABLES = ("pytorch_variables.pth", "tensors.pth")
"""Members whose entries SB3's ``load`` sets onto the model after its state dicts (``tensors.pth``: the old
name)."""

_MARK = object()
_STRINGS = {
    "SHORT_BINUNICODE",
    "BINUNICODE",
    "BINUNICODE8",
    "UNICODE",
    "STRING",
    "BINSTRING",
    "SHORT_BINSTRING",
}
"""The pickle opcodes that push a string (where ``STACK_GLOBAL`` takes a module and a name from)."""


def _pickle_globals(blob: bytes) -> set[tuple[str, str]]:
    """The ``(module, name)`` of every class or function a pickle refers to, read from its opcodes (the
    stack simulated for strings only, nothing constructed). Raises ValueError on a malformed pickle."""
    stack: list[Any] = []
    memo: dict[Any, Any] = {}
    found: set[tuple[str, str]] = set()
    try:
        for op, arg, _ in pickletools.genops(blob):
            name = op.name
            if name == "MARK":
                stack.append(_MARK)
                continue
            if name in ("GLOBAL", "INST"):
                module, _, qualified = str(arg).partition(" ")
                found.add((module, qualified))
            if name == "STACK_GLOBAL":
                qualified, module = stack.pop(), stack.pop()
                if not isinstance(module, str) or not isinstance(qualified, str):
                    raise ValueError("a global named by a value that is not a string")
                found.add((module, qualified))
                stack.append(None)
                continue
            if name == "MEMOIZE":
                memo[len(memo)] = stack[-1]
                continue
            if name in ("PUT", "BINPUT", "LONG_BINPUT"):
                memo[arg] = stack[-1]
                continue
            if name in ("GET", "BINGET", "LONG_BINGET"):
                stack.append(memo[arg])
                continue
            before = op.stack_before
            if pickletools.markobject in before:
                while stack.pop() is not _MARK:
                    pass
                for _ in range(before.index(pickletools.markobject)):
                    stack.pop()
            else:
                for _ in before:
                    stack.pop()
            stack.extend(arg if name in _STRINGS else None for _ in op.stack_after)
    except (IndexError, KeyError, ValueError) as exc:
        raise ValueError(str(exc) or type(exc).__name__) from None
    return found


def _serialized(path: Path, meta: dict[str, Any], key: str) -> set[tuple[str, str]] | None:
    """The globals of ``meta[key]``'s cloudpickle (what SB3 loads), None if it has none."""
    text = _field(meta, key).get(":serialized:")
    if text is None:
        return None
    try:
        return _pickle_globals(base64.b64decode(str(text), validate=True))
    except (binascii.Error, ValueError) as exc:
        raise ModelLoadError(path, f"data[{key!r}] has a damaged ':serialized:' pickle ({exc})") from None


def _check_serialized(path: Path, meta: dict[str, Any], activation: str | None) -> None:
    """Refuse a model whose pickles (what SB3 loads) name other classes than its readable copies do."""

    def refuse(key: str, names: set[tuple[str, str]], readable: str) -> None:
        listed = ", ".join(sorted(f"{m}.{n}" for m, n in names)) or "none"
        raise UnsupportedLayerError(
            path,
            f"data[{key!r}]: its pickle, which SB3 loads, names {listed} where the readable copy says "
            f"{readable}; the file is not what Stable-Baselines3 writes",
        )

    cls = _field(meta, "policy_class")
    match = _INIT.match(str(cls.get("__init__", "")))
    readable = f"{cls.get('__module__')}.{_short(match.group(1)) if match else '?'}"
    found = _serialized(path, meta, "policy_class")
    if found is not None and {f"{m}.{n}" for m, n in found} != {readable}:
        refuse("policy_class", found, readable)
    found = _serialized(path, meta, "policy_kwargs")
    if found is not None:
        acts = {(m, n) for m, n in found if m == "torch.nn.modules.activation"}
        other = {
            (m, n) for m, n in found
            if m != "torch.nn.modules.activation" and not m.startswith("torch.optim.")
            and f"{m}.{n}" != FLATTEN
        }  # fmt: skip
        want = set() if activation is None else {activation}
        if other or {f"{m}.{n}" for m, n in acts} != want:
            refuse("policy_kwargs", found, "activation_fn " + (activation or "not set (the default)"))
    for key in ("observation_space", "action_space"):
        found = _serialized(path, meta, key)
        if found is None:
            continue
        space = _SPACE.match(str(_field(meta, key).get(":type:", "")))
        spaces = {(m, n) for m, n in found if m.startswith(("gymnasium.spaces.", "gym.spaces."))}
        other = {(m, n) for m, n in found - spaces if not m.split(".")[0] == "numpy"}
        if other or space is None or {n for _, n in spaces} != {space.group(1)}:
            refuse(key, found, space.group(1) if space else "no readable space")


def _field(meta: dict[str, Any], key: str) -> dict[str, Any]:
    value = meta.get(key)
    return value if isinstance(value, dict) else {}


def _check_policy(meta: dict[str, Any]) -> _Policy | str:
    """The saved policy class (from its readable fields), or why it is refused."""
    cls = _field(meta, "policy_class")
    init = cls.get("__init__")
    match = _INIT.match(init) if isinstance(init, str) else None
    name = _short(match.group(1)) if match else "?"
    module = cls["__module__"] if isinstance(cls.get("__module__"), str) else "?"
    policy = _POLICIES.get((module, name))
    if policy is not None:
        return policy
    family = module.split(".")[1] if module.startswith("stable_baselines3.") else ""
    if family and name in _REFUSED_POLICIES:
        what = _REFUSED_POLICIES[name]
    elif family in ("sac", "td3", "ddpg"):
        what = f"a continuous-action {family.upper()} policy (colonverify verifies discrete actions)"
    else:
        what = f"policy class {module}.{name}, which is not a PPO/A2C/DQN MlpPolicy"
    return f"the model is {what}; {_FIX_POLICY}"


def _check_spaces(meta: dict[str, Any]) -> tuple[int | None, int | None, list[str]]:
    """Observation width and number of actions, or what is wrong with the spaces."""
    problems: list[str] = []
    obs, act = _field(meta, "observation_space"), _field(meta, "action_space")
    obs_match = _SPACE.match(str(obs.get(":type:", "")))
    n_in = None
    if obs_match is None:
        problems.append("the observation space is not a Gymnasium space the file describes readably")
    elif obs_match.group(1) != "Box":
        kind = obs_match.group(1)
        how = "MultiInputPolicy" if kind == "Dict" else "one-hot encoded by SB3"
        problems.append(
            f"the observation space is {kind} ({how}); colonverify verifies policies on a flat Box "
            "observation"
        )
    else:
        shape = obs.get("_shape", obs.get("shape"))
        if not isinstance(shape, list) or not all(isinstance(d, int) and d > 0 for d in shape):
            problems.append(f"the Box observation space has no readable shape ({shape!r})")
        elif len(shape) == 3 and obs.get("dtype") == "uint8":
            problems.append(
                f"the observation space is an image Box{tuple(shape)} of uint8 (CnnPolicy); colonverify "
                "verifies MLP policies on flat vector observations"
            )
        elif len(shape) != 1:
            problems.append(
                f"the observation space Box{tuple(shape)} is not flat; wrap the env in "
                "gymnasium.wrappers.FlattenObservation before training"
            )
        else:
            n_in = shape[0]
    act_match = _SPACE.match(str(act.get(":type:", "")))
    n_out = None
    if act_match is None or act_match.group(1) != "Discrete":
        kind = act_match.group(1) if act_match else "not readable"
        problems.append(f"the action space is {kind}; colonverify verifies Discrete-action policies")
    else:
        try:
            n_out = int(str(act.get("n")))
            start = int(str(act.get("start", 0)))
        except ValueError:
            what = "size" if n_out is None else "start"
            value = act.get("n") if n_out is None else act.get("start")
            problems.append(f"the Discrete action space has no readable {what} ({value!r})")
            n_out = None
        else:
            if start != 0:
                problems.append(f"the Discrete action space starts at {start}; SB3 supports start=0 only")
                n_out = None
    return n_in, n_out, problems


def _check_kwargs(policy: _Policy, meta: dict[str, Any]) -> list[str]:
    problems = []
    kwargs = _field(meta, "policy_kwargs")
    act = kwargs.get("activation_fn")
    match = _CLASS.match(act) if isinstance(act, str) else None
    if act is not None and match is None:
        return [f"activation_fn {act!r} is not a torch activation class; {FIX_RELU}"]
    activation = policy.default_activation if match is None else match.group(1)
    if activation != RELU:
        why = f" (SB3's default for {policy.algos} MlpPolicy)" if act is None else ""
        problems.append(
            f"the policy uses {_short(activation)} activations{why}; colonverify verifies ReLU networks: "
            + FIX_RELU
        )
    extractor = kwargs.get("features_extractor_class")
    if extractor is not None:
        match = _CLASS.match(extractor) if isinstance(extractor, str) else None
        if match is None or match.group(1) != FLATTEN:
            name = _short(match.group(1)) if match else repr(extractor)
            problems.append(
                f"the policy uses the features extractor {name}; colonverify reads only the default "
                "FlattenExtractor (an MLP on the flat observation)"
            )
    return problems


def _linear(path: Path, name: str, params: dict[str, Any]) -> tuple[Any, Any]:
    """The (weight, bias) of one Linear layer, refusing anything a float32 ReLU MLP cannot hold."""
    torch = _torch()
    if set(params) != {"weight", "bias"}:
        has = ", ".join(sorted(params))
        raise UnsupportedLayerError(
            path, f"policy.pth: {name!r} has {has}, expected a Linear layer (weight, bias)"
        )
    W, b = params["weight"], params["bias"]
    for leaf, t in (("weight", W), ("bias", b)):
        if not isinstance(t, torch.Tensor) or t.layout != torch.strided or t.is_quantized:
            raise ModelLoadError(path, f"policy.pth: {name}.{leaf} is not a dense tensor")
        if t.device.type != "cpu":  # a meta tensor has no values; map_location leaves it so
            raise ModelLoadError(path, f"policy.pth: {name}.{leaf} has no values (device {t.device.type})")
        if t.dtype != torch.float32:
            raise ModelLoadError(
                path, f"policy.pth: {name}.{leaf} is {str(t.dtype).removeprefix('torch.')}, SB3 saves float32"
            )
        if not bool(torch.isfinite(t).all()):
            raise ModelLoadError(path, f"policy.pth: {name}.{leaf} contains NaN or infinite values")
    if W.ndim != 2 or tuple(b.shape) != (W.shape[0],) or 0 in W.shape:
        shapes = f"weight {tuple(W.shape)} and bias {tuple(b.shape)}"
        raise ModelLoadError(path, f"policy.pth: {name} has {shapes}, not a Linear layer of nonzero width")
    return W.detach().clone().contiguous(), b.detach().clone().contiguous()


def _layers(path: Path, policy: _Policy, state: dict[str, Any]) -> list[tuple[Any, Any]]:
    """The Linear layers of the action network, in order; every other tensor must be known and ignored."""
    hidden: dict[int, dict[str, Any]] = {}
    head: dict[str, Any] = {}
    extractor, shared, unexpected = [], [], []
    for key, value in state.items():
        if key.startswith(policy.extractors):
            extractor.append(key)
        elif key.startswith("mlp_extractor.shared_net."):
            shared.append(key)
        elif key.startswith(policy.ignored):
            continue
        elif key.startswith(policy.hidden):
            index, _, leaf = key[len(policy.hidden) :].partition(".")
            # a Sequential's own key: ASCII digits, no leading zero ("00" or "٢" is not one, SB3 would refuse)
            if not _INDEX.fullmatch(index) or "." in leaf:
                unexpected.append(key)
            else:
                hidden.setdefault(int(index), {})[leaf] = value
        elif policy.head is not None and key.startswith(policy.head + "."):
            head[key[len(policy.head) + 1 :]] = value
        else:
            unexpected.append(key)
    if extractor:
        raise UnsupportedLayerError(
            path,
            f"the policy's features extractor has parameters ({', '.join(extractor[:3])}): a CNN or custom "
            "extractor; colonverify reads only the default FlattenExtractor (an MLP on the flat observation)",
        )
    if shared:
        raise UnsupportedLayerError(
            path,
            "the policy has layers shared by the actor and the critic (mlp_extractor.shared_net, SB3 < 1.8); "
            "re-save it with a current SB3 or export the policy network to ONNX",
        )
    indices = sorted(hidden)
    expected = list(range(0, 2 * len(indices), 2))  # Linear, act, Linear, act: Linears at 0, 2, 4, ...
    unexpected += [f"{policy.hidden}{i}" for i in indices if i not in expected]
    unexpected = [k if len(k) <= 80 else k[:60] + "..." for k in unexpected]  # one line, whatever the keys
    if unexpected:
        raise UnsupportedLayerError(
            path,
            f"policy.pth holds tensors an {policy.algos} MlpPolicy does not have: {', '.join(unexpected[:6])}"
            + (f" and {len(unexpected) - 6} more" if len(unexpected) > 6 else ""),
        )
    layers = [_linear(path, f"{policy.hidden}{i}", hidden[i]) for i in indices]
    if policy.head is not None:
        if not head:
            raise ModelLoadError(path, f"policy.pth has no {policy.head} (the action logits layer)")
        layers.append(_linear(path, policy.head, head))
    if not layers:
        raise ModelLoadError(path, f"policy.pth has no {policy.hidden}* layers (the Q-network)")
    return layers


def _net_arch(policy: _Policy, meta: dict[str, Any]) -> list[int] | None:
    """The hidden widths ``policy_kwargs["net_arch"]`` asks for (``None``: not stated readably)."""
    arch = _field(meta, "policy_kwargs").get("net_arch")
    if isinstance(arch, dict) and policy.head is not None:
        arch = arch.get("pi")
    if isinstance(arch, list) and all(isinstance(w, int) for w in arch):
        return arch
    return None


def read_sb3(path: str | Path, data: bytes | None = None) -> tuple[Translation, list[tuple[Any, Any]]]:
    """Translate an SB3 ``model.zip`` into a Network; also returns the float32 (weight, bias) for replay."""
    path = Path(path)
    if data is None:
        data = path.read_bytes()
    meta, state = _read_archive(path, data)
    policy = _check_policy(meta)
    if isinstance(policy, str):  # a refused class says why; its spaces would only repeat it
        raise UnsupportedLayerError(path, policy)
    n_in, n_out, problems = _check_spaces(meta)
    problems += _check_kwargs(policy, meta)
    if problems:
        raise UnsupportedLayerError(path, "; ".join(problems))
    act = _field(meta, "policy_kwargs").get("activation_fn")
    named = _CLASS.match(act) if isinstance(act, str) else None
    _check_serialized(path, meta, named.group(1) if named else None)
    assert n_in is not None and n_out is not None
    layers = _layers(path, policy, state)
    widths = [int(W.shape[0]) for W, _ in layers]
    inputs = [int(W.shape[1]) for W, _ in layers]
    if inputs != [n_in, *widths[:-1]] or widths[-1] != n_out:
        chain = "-".join(str(d) for d in (inputs[0], *widths))
        raise ModelLoadError(
            path,
            f"policy.pth's layers ({chain}) do not map the {n_in} observations to the {n_out} actions the "
            "file's spaces declare",
        )
    arch = _net_arch(policy, meta)
    if arch is not None and arch != widths[:-1]:
        raise ModelLoadError(
            path, f"policy.pth's hidden layers {widths[:-1]} are not the net_arch {arch} of policy_kwargs"
        )
    net = Network(tuple(Affine(W.double().numpy(), b.double().numpy()) for W, b in layers))
    rounding = RoundingModel.plain(net, "float32")  # one float32 addmm per layer, as nn.Linear runs it
    if policy.head is not None:
        rounding = _with_softmax(rounding)
    return Translation(net, rounding, [None, n_in], np.dtype(np.float32)), layers


def _with_softmax(rounding: RoundingModel) -> RoundingModel:
    """``rounding`` with the deterministic action of a PPO/A2C policy: SB3 takes the argmax of
    ``Categorical(logits).probs`` in float32, not of the logits, so logits closer than the probabilities'
    rounding may pick another action. In log space each probability is off by at most
    ``u (|y_i - lse| + n + 4)`` (normalising by logsumexp, the max subtracted, exp, the sum of n terms, the
    division), ``|y_i - lse| <= 2 max |y| + log n``: the last layer's error grows by ``3 u`` times a bound
    of ``max |y|`` (every row of ``abs_W`` and ``abs_b`` raised to their column maxima, still ``>= |W|``)
    and ``(2 n + 8) u`` absolutely."""
    last = rounding.layers[-1]
    u = UNIT_ROUNDOFF["float32"]
    n = last.abs_W.shape[0]
    abs_W = np.broadcast_to(last.abs_W.max(axis=0), last.abs_W.shape).copy()
    abs_b = np.full_like(last.abs_b, last.abs_b.max(initial=0.0))
    tiny = np.asarray(last.tiny) + (2 * n + 8) * u
    softmax = replace(last, abs_W=abs_W, abs_b=abs_b, gamma=last.gamma + 3 * u, tiny=tiny)
    return replace(rounding, layers=(*rounding.layers[:-1], softmax))


def sb3_runtime(layers: list[tuple[Any, Any]]) -> Callable[[np.ndarray], np.ndarray]:
    """``x (N, n_in) -> action scores (N, n_actions)``: the policy's Linear/ReLU chain in float32 torch."""
    torch = _torch()
    linear, relu = torch.nn.functional.linear, torch.relu

    def run(x: np.ndarray) -> np.ndarray:
        h = torch.as_tensor(np.atleast_2d(np.asarray(x, dtype=np.float64)), dtype=torch.float32)
        with torch.no_grad():
            for i, (W, b) in enumerate(layers):
                h = linear(h, W, b)
                if i < len(layers) - 1:
                    h = relu(h)
        return h.double().numpy()

    return run
