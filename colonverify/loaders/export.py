"""``colonverify export``: a pickled ``nn.Module`` or a ``state_dict`` -> ONNX, a closed artifact.

Neither file fixes what it computes by its bytes alone (a module's forward is Python code, a state_dict
does not state its activation), so neither is verified directly. The module is traced as deployment runs
it (eval mode, ``torch.no_grad()``), refused on any sign that the trace may record another function, and
the written bytes must agree with ``module(x)`` under onnxruntime. What is refused: docs/formats.md.
"""

from __future__ import annotations

import contextlib
import functools
import io
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from colonverify.errors import ModelLoadError, UnsupportedLayerError, UsageError
from colonverify.loaders.model import first_line
from colonverify.loaders.onnx import ort_session
from colonverify.loaders.torch import (
    _check_dtypes,
    _check_hooks,
    _input_width,
    _random_op,
    _torch,
    quiet_load,
    script_module,
    state_dict_of,
)

ACTIVATIONS = ("relu",)
"""Activations accepted for a state_dict (colonverify verifies ReLU networks)."""
POINTS = 256
"""Inputs per box ([0, 1]^n and [-10, 10]^n) on which the ONNX file must agree with the model."""
SINGLE_ROWS = 8
"""Of those, rows also run one at a time (a batch of one, as deployment often runs it)."""
RTOL = ATOL = 1e-5
"""Agreement tolerance (``np.allclose``); ``ATOL`` is scaled by the largest output magnitude."""
OPSET = 17
"""The ONNX opset written."""


class ActivationError(UsageError):
    """An ``activation`` argument that cannot be used; the message starts with the parameter's name."""


def export_onnx(path: str | Path, out: str | Path, activation: str | None = None) -> Path:
    """Export the pickled module or state_dict in ``path`` to the ONNX file ``out``; return ``out``.

    Raises:
        UsageError: a bad ``activation`` (ActivationError) or ``out``.
        ModelLoadError: ``path`` is already a closed artifact, unreadable, or refused (the message says
            why, naming the file).
    """
    from colonverify.atomic import write_atomic
    from colonverify.loaders import read_model_bytes

    path, out = Path(path), Path(out)
    activation = check_activation(activation)
    if out.suffix.lower() != ".onnx":
        raise UsageError(f"{out} must end in .onnx (the model is written as ONNX)")
    module = _module_of(path, read_model_bytes(path), activation)
    write_atomic(out, export_module(path, module))
    return out


def check_activation(activation: str | None) -> str | None:
    """``activation`` checked against ``ACTIVATIONS`` (``None`` stays ``None``); ActivationError if not."""
    if activation is None:
        return None
    name = activation.strip().lower()
    if name in ACTIVATIONS:
        return name
    if name == "tanh":
        raise ActivationError(
            "activation tanh is not supported: colonverify verifies ReLU networks, so a Tanh network "
            "cannot be verified (train it with ReLU activations)"
        )
    raise ActivationError(f"activation must be one of {', '.join(ACTIVATIONS)}, got {activation!r}")


def _closed(path: Path, what: str) -> ModelLoadError:
    return ModelLoadError(
        path,
        f"is already a closed artifact ({what}): its bytes fix what it computes, so there is nothing to "
        f"export; check it directly (colonverify check {path})",
    )


def _module_of(path: Path, data: bytes, activation: str | None) -> Any:
    """The torch module a file holds: a pickled module, or the MLP a state_dict and ``activation`` state."""
    torch = _torch()
    if path.suffix.lower() == ".onnx":
        raise _closed(path, "ONNX")
    if path.suffix.lower() == ".zip":
        raise _closed(path, "a Stable-Baselines3 model.zip, read without unpickling")
    if script_module(data) is not None:
        raise _closed(path, "TorchScript")
    try:
        obj = quiet_load(torch.load, data, weights_only=False)
    except Exception as exc:
        first = first_line(exc)
        detail = f"{type(exc).__name__}: {first}" if first else type(exc).__name__
        raise ModelLoadError(path, f"not a readable PyTorch file ({detail})") from None
    if isinstance(obj, torch.nn.Module):
        if activation is not None:
            raise ActivationError(
                f"activation is for a state_dict; {path} is a pickled module, whose forward() states its "
                "own activations"
            )
        return obj
    sd = state_dict_of(obj)
    if sd is not None:
        if activation is None:
            raise ModelLoadError(
                path,
                "is a state_dict, which does not state the activation between its layers: give the one the "
                "network uses, --activation relu",
            )
        return state_dict_module(path, sd)
    raise ModelLoadError(path, f"contains a {type(obj).__name__}, expected an nn.Module or a state_dict")


def state_dict_module(path: Path, sd: dict[str, Any]) -> Any:
    """Linear layers in the dict's key order, ReLU (the one ``ACTIVATIONS``) between consecutive ones."""
    torch = _torch()
    groups: dict[str, dict[str, Any]] = {}
    for key, value in sd.items():
        if not isinstance(value, torch.Tensor):
            raise ModelLoadError(path, f"state_dict entry {key!r} is not a tensor")
        if value.layout != torch.strided:
            raise UnsupportedLayerError(path, f"state_dict entry {key!r} is {value.layout}: save it dense")
        if value.numel() == 0:
            raise ModelLoadError(path, f"state_dict entry {key!r} is empty (shape {tuple(value.shape)})")
        if value.dtype not in (torch.float32, torch.float64):  # as ``_check_dtypes`` says of a module's
            raise UnsupportedLayerError(
                path,
                f"parameter {key!r} is {str(value.dtype).removeprefix('torch.')}: only float32 and float64 "
                "models can be verified in their own arithmetic (convert with model.float() before saving)",
            )
        prefix, _, leaf = key.rpartition(".")
        groups.setdefault(prefix, {})[leaf] = value
    layers: list[tuple[str, Any, Any]] = []
    for prefix, params in groups.items():
        W, b = params.get("weight"), params.get("bias")
        if set(params) - {"weight", "bias"} or W is None or W.ndim != 2:
            raise UnsupportedLayerError(
                path,
                f"state_dict group {prefix!r} ({', '.join(params)}) is not a Linear layer (weight, bias)",
            )
        if b is not None and tuple(b.shape) != (W.shape[0],):
            raise ModelLoadError(
                path, f"layer {prefix!r}: bias of shape {tuple(b.shape)} does not fit weight {tuple(W.shape)}"
            )
        if layers and layers[-1][1].shape[0] != W.shape[1]:
            raise ModelLoadError(
                path,
                f"layer {prefix!r} takes {W.shape[1]} inputs but layer {layers[-1][0]!r} gives "
                f"{layers[-1][1].shape[0]} outputs (layers are taken in key order)",
            )
        layers.append((prefix, W, b))
    if not layers:
        raise ModelLoadError(path, "empty state_dict")
    if len({t.dtype for _, W, b in layers for t in (W, b) if t is not None}) > 1:
        raise UnsupportedLayerError(  # a Linear would silently cast its bias to the weight's dtype
            path, "the model mixes float32 and float64 parameters; convert it to one dtype"
        )
    mods = []
    for i, (_, W, b) in enumerate(layers):
        lin = torch.nn.Linear(W.shape[1], W.shape[0], bias=b is not None, dtype=W.dtype)
        with torch.no_grad():
            lin.weight.copy_(W)
            if b is not None:
                lin.bias.copy_(b)
        mods += [lin, torch.nn.ReLU()] if i < len(layers) - 1 else [lin]
    return torch.nn.Sequential(*mods).eval()


def export_module(path: Path, module: Any) -> bytes:
    """The ONNX bytes of what ``module(x)`` computes in eval mode, checked against the module itself.

    ``path`` only names the model in messages; the caller's random state is left as it was.
    """
    torch = _torch()
    with torch.random.fork_rng():
        module.eval()
        _check_hooks(path, module)
        dtype = _check_dtypes(path, module)
        _check_batch_statistics(path, module)
        width = _input_width(path, module, dtype)
        tdtype = getattr(torch, dtype.name)
        rng = np.random.default_rng(0)
        x = np.concatenate([rng.uniform(0, 1, (POINTS, width)), rng.uniform(-10, 10, (POINTS, width))])
        before = _state(module)
        ref = _deployed(path, module, x, tdtype)
        _check_unchanged(path, before, _state(module))
        with torch.random.fork_rng():
            torch.manual_seed(1)  # not the seed _deployed ran with: a random forward answers differently
            again = _run(path, module, x, tdtype)
        if not np.array_equal(again, ref, equal_nan=True):
            raise UnsupportedLayerError(
                path,
                "forward() gives different outputs for the same inputs (it is random, e.g. Dropout with "
                "training=True): it cannot be verified",
            )
        onnx_bytes = _trace(path, module, width, tdtype)
        _agree(path, module, onnx_bytes, x, ref, tdtype)
        return onnx_bytes


def _state(module: Any) -> dict[str, Any]:
    """What a call of ``module`` could change: every submodule's tensors (copied) and, pickled, its other
    attributes (an attribute pickle cannot hold is left out)."""
    import pickle

    state: dict[str, Any] = {}
    for name, m in module.named_modules():
        for key, value in vars(m).items():
            if key in ("_parameters", "_buffers", "_modules") or key.endswith("_hooks"):
                continue
            try:
                state[f"{name}.{key}"] = pickle.dumps(value)
            except Exception:  # noqa: BLE001, S110 -- not comparable by its bytes: not checked
                pass
        for key, t in [*m._parameters.items(), *m._buffers.items()]:
            state[f"{name}.{key}"] = None if t is None else t.detach().clone()
        state.update(_outside_state(type(m)))
    return state


def _outside_state(cls: type) -> dict[str, Any]:
    """Pickled, what a forward can keep outside its module: its class's plain attributes, the globals its
    code names (and the closure cells of the functions among them), its own closure cells."""
    import inspect
    import pickle
    import types

    torch = _torch()
    found: dict[str, Any] = {}

    def keep(key: str, value: Any) -> None:
        if isinstance(value, types.ModuleType | type) or callable(value):
            return
        try:
            found[key] = pickle.dumps(value)
        except Exception:  # noqa: BLE001, S110 -- not comparable by its bytes: not checked
            pass

    for klass in inspect.getmro(cls):
        if klass is torch.nn.Module or klass is object:
            break
        for key, value in vars(klass).items():
            if not key.startswith("__") and not isinstance(value, property | staticmethod | classmethod):
                keep(f"{klass.__name__}.{key}", value)
    forward: Any = getattr(cls, "forward", None)
    code = getattr(forward, "__code__", None)
    if code is None:
        return found
    names = set(code.co_names)
    names.update(n for c in code.co_consts if isinstance(c, types.CodeType) for n in c.co_names)
    for fn in [forward, *(forward.__globals__.get(n) for n in names)]:
        for i, cell in enumerate(getattr(fn, "__closure__", None) or ()):
            with contextlib.suppress(ValueError):  # an empty cell
                keep(f"{getattr(fn, '__name__', '?')} closure {i}", cell.cell_contents)
    for n in sorted(names):
        if n in forward.__globals__:
            keep(f"global {n}", forward.__globals__[n])
    return found


def _check_unchanged(path: Path, before: dict[str, Any], after: dict[str, Any]) -> None:
    """Refuse a forward that changed the module (a call counter, a cache, a buffer written in place): the
    trace would record one call's function, deployment runs others."""
    torch = _torch()
    for key in sorted(set(before) | set(after)):
        a, b = before.get(key), after.get(key)
        if isinstance(a, torch.Tensor) or isinstance(b, torch.Tensor):
            same = isinstance(a, torch.Tensor) and isinstance(b, torch.Tensor) and a.shape == b.shape
            same = same and torch.equal(a, b)
        else:
            same = a == b
        if not same:
            raise UnsupportedLayerError(
                path,
                f"forward() changes the module's state ({key.lstrip('.') or key}), so each call may compute "
                "another function: make forward() free of side effects",
            )


def _check_batch_statistics(path: Path, module: Any) -> None:
    """Refuse BatchNorm without running statistics: it normalises with the batch's even in eval mode."""
    torch = _torch()
    for name, m in module.named_modules():
        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm) and m.running_mean is None:
            raise UnsupportedLayerError(
                path,
                f"{type(m).__name__} {name!r} has no running statistics (track_running_stats=False): it "
                "normalises with the statistics of each batch even in eval mode, so one input's action "
                "depends on the others",
            )


def _run(path: Path, module: Any, x: np.ndarray, tdtype: Any) -> np.ndarray:
    """``module(x)`` under no_grad, checked to be one tensor with a row per input (float64)."""
    torch = _torch()
    try:
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            y = module(torch.tensor(x, dtype=tdtype))
    except Exception as exc:  # the file's own code failing on a batch is the file's problem
        raise ModelLoadError(
            path, f"forward() fails on a batch of {len(x)} inputs ({type(exc).__name__}: {first_line(exc)})"
        ) from None
    if not isinstance(y, torch.Tensor):
        raise ModelLoadError(path, f"forward() returns a {type(y).__name__}; expected one tensor")
    if y.ndim == 0 or y.shape[0] != len(x):
        raise ModelLoadError(
            path, f"forward() maps a batch of {len(x)} inputs to shape {tuple(y.shape)}, not {len(x)} rows"
        )
    return y.detach().cpu().double().numpy()


_PROBES = ("torch.jit.is_tracing", "torch.onnx.is_in_onnx_export")
"""Python functions a forward could ask to tell a trace from deployment."""
_C_PROBES = ("_is_tracing", "_get_tracing_state")
"""Their builtins in ``torch._C``."""


def _deployed(path: Path, module: Any, x: np.ndarray, tdtype: Any) -> np.ndarray:
    """``module(x)`` run once as deployed, watching what it calls (the caller's random state is kept).

    Refuses random operators (a new draw on every call: a trace would bake in one) and a forward that asks
    whether it is being traced or exported (torch's own internal checks are not counted).
    """
    torch = _torch()
    from torch.overrides import TorchFunctionMode

    random_ops: list[str] = []

    class Calls(TorchFunctionMode):
        def __torch_function__(self, func, types, args=(), kwargs=None):  # noqa: ANN001, ANN204
            name = getattr(func, "__name__", "")
            if _random_op(name):
                random_ops.append(name)
            return func(*args, **(kwargs or {}))

    torch_dir = str(Path(torch.__file__).parent)
    codes = {functools.reduce(getattr, name.split(".")[1:], torch).__code__: name for name in _PROBES}
    builtins = {id(getattr(torch._C, name)): f"torch._C.{name}" for name in _C_PROBES}
    asked: list[str] = []

    def outside_torch(frame: Any) -> bool:
        return frame is not None and not frame.f_code.co_filename.startswith(torch_dir)

    def profile(frame: Any, event: str, arg: Any) -> None:
        if event == "call" and frame.f_code in codes and outside_torch(frame.f_back):
            asked.append(codes[frame.f_code])
        elif event == "c_call" and id(arg) in builtins and outside_torch(frame):
            asked.append(builtins[id(arg)])

    previous = sys.getprofile()
    with torch.random.fork_rng():
        torch.manual_seed(0)
        sys.setprofile(profile)
        try:
            with Calls():
                y = _run(path, module, x, tdtype)
        finally:
            sys.setprofile(previous)
    if random_ops:
        raise UnsupportedLayerError(
            path,
            f"forward() calls the random operator {random_ops[0]} (a new draw on every call): it cannot be "
            "verified",
        )
    if asked:
        raise UnsupportedLayerError(
            path,
            f"forward() asks whether it is being traced ({asked[0]}), so a trace could record another "
            "function than the one deployment runs: remove the check from forward()",
        )
    return y


_HARMLESS = (DeprecationWarning, PendingDeprecationWarning, FutureWarning)
"""Warnings about the exporter's own API (the TorchScript exporter is deprecated), not about the model."""


def _trace(path: Path, module: Any, width: int, tdtype: Any) -> bytes:
    """ONNX bytes from the TorchScript tracer; refused on any warning it emits about the model."""
    torch = _torch()
    example = torch.rand(2, width, generator=torch.Generator().manual_seed(0)).to(tdtype)
    buf = io.BytesIO()
    try:
        with torch.no_grad(), torch.random.fork_rng():
            # traced first, outside the ONNX exporter: a forward that reads the exporter's own state
            # (torch.onnx's GLOBALS) is traced as deployment runs it; every tracer warning counts, wherever
            # torch raises it (a forward's np.asarray(x) warns from inside torch/_tensor.py)
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                traced = torch.jit.trace(module, (example,), check_trace=False)
                # the exporter's note that a traced module has no Python signature is about the exporter
                warnings.filterwarnings("ignore", message="no signature found for", category=UserWarning)
                torch.onnx.export(
                    traced,
                    (example,),
                    buf,
                    dynamo=False,
                    opset_version=OPSET,
                    input_names=["x"],
                    output_names=["y"],
                    dynamic_axes={"x": {0: "N"}, "y": {0: "N"}},
                )
    except Exception as exc:
        raise UnsupportedLayerError(
            path, f"cannot export forward() to ONNX ({type(exc).__name__}: {first_line(exc)})"
        ) from None
    for w in caught:
        if not issubclass(w.category, _HARMLESS):
            text = " ".join(str(w.message).split())
            first = text.split(". ")[0].rstrip(".")  # its first sentence says what
            raise UnsupportedLayerError(
                path,
                "forward() has data-dependent control flow or does something the trace cannot capture "
                f"(the tracer warns: {w.category.__name__}: {first[:200]}); make forward() a straight-line "
                "function of its input",
            )
    return buf.getvalue()


def _agree(path: Path, module: Any, onnx_bytes: bytes, x: np.ndarray, ref: np.ndarray, tdtype: Any) -> None:
    """Refuse unless onnxruntime on ``onnx_bytes`` computes ``ref = module(x)``, batched and row by row."""
    np_dtype = np.float64 if tdtype == _torch().float64 else np.float32
    try:
        session = ort_session(onnx_bytes)
        name = session.get_inputs()[0].name
        got = [(session.run(None, {name: x.astype(np_dtype)})[0], ref, "a batch")]
        for i in [*range(SINGLE_ROWS // 2), *range(POINTS, POINTS + SINGLE_ROWS // 2)]:
            one = _run(path, module, x[i : i + 1], tdtype)
            got.append((session.run(None, {name: x[i : i + 1].astype(np_dtype)})[0], one, "one row"))
    except ModelLoadError:
        raise
    except Exception as exc:
        first = first_line(exc, type(exc).__name__)
        raise ModelLoadError(path, f"the exported ONNX file does not run in onnxruntime ({first})") from None
    for y, expected, how in got:
        y = np.asarray(y, dtype=np.float64)
        if y.shape != expected.shape:
            raise UnsupportedLayerError(
                path,
                f"the exported ONNX file maps {how} to shape {y.shape}, but module(x) gives "
                f"{expected.shape}: the trace did not capture forward()",
            )
        atol = ATOL * max(1.0, float(np.nanmax(np.abs(expected), initial=0.0)))
        if not np.allclose(y, expected, rtol=RTOL, atol=atol, equal_nan=True):
            gap = float(np.nanmax(np.abs(y - expected)))
            raise UnsupportedLayerError(
                path,
                f"the exported ONNX file and module(x) differ by up to {gap:.3g} on {how} of inputs from "
                f"[0, 1]^{x.shape[1]} and [-10, 10]^{x.shape[1]}: the trace did not capture what forward() "
                "computes (control flow or state the tracer cannot see); nothing was written",
            )
