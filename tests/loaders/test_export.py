"""``colonverify export``: a pickled module or a state_dict becomes an ONNX file that computes what
``module(x)`` computes as deployed (eval mode, ``torch.no_grad()``, real tensors), or nothing is written.

The modules below once fooled the torch.fx translation that ``check`` used to run on pickled modules: fx
runs ``forward`` on proxies, not tensors, so a branch on what the argument is (``mask is None``,
``isinstance(x, torch.Tensor)``, ``is_fx_tracing()``, ``is_grad_enabled()``), an in-place ``+=`` outside
``forward``'s own source, an overridden ``_call_impl`` or an instance attribute ``forward`` made it verify
another function than the one deployment runs. Exported, each must compute what ``module(x)`` computes.
"""

from __future__ import annotations

import functools

import numpy as np
import onnx
import pytest
import torch
from torch import nn
from typer.testing import CliRunner

from colonverify.cli import app
from colonverify.errors import ModelLoadError, UnsupportedLayerError, UsageError
from colonverify.loaders import load_model
from colonverify.loaders.export import export_onnx

N_IN = 5


def _mlp(seed=0, sizes=(N_IN, 6, 3), act=nn.ReLU):
    torch.manual_seed(seed)
    mods = []
    for i, (a, b) in enumerate(zip(sizes, sizes[1:])):
        mods += [nn.Linear(a, b)] + ([act()] if i < len(sizes) - 2 else [])
    return nn.Sequential(*mods).eval()


class _Base(nn.Module):
    def __init__(self):
        super().__init__()
        self.net = _mlp()


class MaskIsNone(_Base):
    def forward(self, x, mask=None):
        if mask is None:  # fx: mask is a Proxy, never None
            return self.net(x)
        return -self.net(x)


class IsTensor(_Base):
    def forward(self, x):
        if isinstance(x, torch.Tensor):  # fx: x is a Proxy, not a Tensor
            return self.net(x)
        return -self.net(x)


class FxTracing(_Base):
    def forward(self, x):
        if torch.fx._symbolic_trace.is_fx_tracing():
            return self.net(x)
        return -self.net(x)


class GradEnabled(_Base):
    def forward(self, x):
        if torch.is_grad_enabled():  # fx traced with grad on; deployment runs under no_grad
            return self.net(x)
        return -self.net(x)


class AugInHelper(_Base):
    def shift(self, h):
        g = h
        g += 1.0  # in place: h changes too
        return h

    def forward(self, x):
        return self.shift(self.net(x))


def _shifted(fn):
    @functools.wraps(fn)
    def wrapper(self, x):
        h = fn(self, x)
        g = h
        g += 1.0
        return h

    return wrapper


class AugInDecorator(_Base):
    @_shifted
    def forward(self, x):
        return self.net(x)


class CallImplOverride(_Base):
    def forward(self, x):
        return self.net(x)

    def _call_impl(self, *args, **kwargs):
        return -super()._call_impl(*args, **kwargs)


class InstanceForward(_Base):
    def forward(self, x):
        return self.net(x)

    def negated(self, x):
        return -self.net(x)


def _instance_forward():
    m = InstanceForward()
    m.forward = m.negated  # module(x) calls the instance attribute
    return m


FOOLING = [MaskIsNone, IsTensor, FxTracing, GradEnabled, AugInHelper, AugInDecorator, CallImplOverride]
FOOLING += [_instance_forward]


def _deployed(module, x):
    with torch.no_grad():
        return module.eval()(torch.as_tensor(x, dtype=torch.float32)).double().numpy()


def _x(n=200):
    rng = np.random.default_rng(1)
    return np.concatenate([rng.uniform(0, 1, (n, N_IN)), rng.uniform(-10, 10, (n, N_IN))])


@pytest.mark.parametrize("make", FOOLING, ids=lambda m: m.__name__.strip("_"))
def test_a_construct_that_fooled_fx_is_exported_as_deployment_runs_it(tmp_path, make):
    module = make()
    torch.save(module, tmp_path / "m.pt")
    model = load_model(export_onnx(tmp_path / "m.pt", tmp_path / "m.onnx"))
    x = _x()
    expected = _deployed(module, x)
    np.testing.assert_allclose(model.runtime(x), expected, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(model.network.forward(x), expected, rtol=1e-5, atol=1e-5)


class DataDependent(_Base):
    def forward(self, x):
        if x.sum() > 0:
            return self.net(x)
        return -self.net(x)


def test_data_dependent_control_flow_is_refused_and_nothing_is_written(tmp_path):
    torch.save(DataDependent(), tmp_path / "m.pt")
    (tmp_path / "m.onnx").write_bytes(b"before")
    with pytest.raises(UnsupportedLayerError, match="data-dependent control flow") as err:
        export_onnx(tmp_path / "m.pt", tmp_path / "m.onnx")
    assert str(err.value).startswith(f"{tmp_path / 'm.pt'}: ")
    assert (tmp_path / "m.onnx").read_bytes() == b"before"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.onnx", "m.pt"]  # no temporary file left


class AsksIfTraced(_Base):
    def __init__(self, how):
        super().__init__()
        self.how = how

    def forward(self, x):
        traced = torch.jit.is_tracing() if self.how == "jit" else torch.onnx.is_in_onnx_export()
        if traced:
            return self.net(x)
        return self.net(x) + 100 * torch.relu(x[:, :1] - 0.999)  # differs only near x0 = 1


@pytest.mark.parametrize("how", ["jit", "onnx"])
def test_a_forward_that_asks_whether_it_is_traced_is_refused(tmp_path, how):
    """The trace would record the first branch; the random self-check points might never see the other."""
    torch.save(AsksIfTraced(how), tmp_path / "m.pt")
    with pytest.raises(UnsupportedLayerError, match=r"asks whether it is being traced \(torch\.(jit|onnx)"):
        export_onnx(tmp_path / "m.pt", tmp_path / "m.onnx")
    assert not (tmp_path / "m.onnx").exists()


class TracedOnly(_Base):
    def forward(self, x):
        if torch._C._get_tracing_state() is not None:
            return self.net(x)
        return -self.net(x)


def test_the_tracing_state_builtin_is_seen_too(tmp_path):
    torch.save(TracedOnly(), tmp_path / "m.pt")
    with pytest.raises(UnsupportedLayerError, match="_get_tracing_state"):
        export_onnx(tmp_path / "m.pt", tmp_path / "m.onnx")


class AlwaysDropout(_Base):
    def forward(self, x):
        return self.net(nn.functional.dropout(x, 0.5, training=True))  # random even in eval mode


def test_a_random_forward_is_refused(tmp_path):
    torch.save(AlwaysDropout(), tmp_path / "m.pt")
    state = torch.get_rng_state()
    with pytest.raises(UnsupportedLayerError, match="different outputs for the same inputs"):
        export_onnx(tmp_path / "m.pt", tmp_path / "m.onnx")
    assert torch.equal(torch.get_rng_state(), state)  # the caller's random stream is left as it was


def test_export_leaves_the_caller_s_random_state_alone(tmp_path):
    torch.save(_mlp(), tmp_path / "m.pt")
    state = torch.get_rng_state()
    export_onnx(tmp_path / "m.pt", tmp_path / "m.onnx")
    assert torch.equal(torch.get_rng_state(), state)


def test_a_state_dict_needs_its_activation_stated(tmp_path):
    torch.save(_mlp().state_dict(), tmp_path / "sd.pth")
    with pytest.raises(ModelLoadError, match="does not state the activation .*--activation relu"):
        export_onnx(tmp_path / "sd.pth", tmp_path / "sd.onnx")
    model = load_model(export_onnx(tmp_path / "sd.pth", tmp_path / "sd.onnx", activation="relu"))
    x = _x()
    np.testing.assert_allclose(model.runtime(x), _deployed(_mlp(), x), rtol=1e-5, atol=1e-5)


def test_a_tanh_state_dict_exported_with_relu_is_the_user_s_declaration(tmp_path):
    """The weights of a Tanh network carry no activation: ``--activation relu`` is what the user states, and
    the ONNX file says it in its bytes (Relu nodes): the verdict is about that network, not the Tanh one."""
    tanh = _mlp(act=nn.Tanh)
    torch.save(tanh.state_dict(), tmp_path / "sd.pth")
    out = export_onnx(tmp_path / "sd.pth", tmp_path / "sd.onnx", activation="relu")
    ops = [node.op_type for node in onnx.load(str(out)).graph.node]
    assert "Relu" in ops and "Tanh" not in ops
    relu = _mlp(act=nn.ReLU)  # the same seed: the same weights
    x = _x()
    model = load_model(out)
    np.testing.assert_allclose(model.runtime(x), _deployed(relu, x), rtol=1e-5, atol=1e-5)
    assert np.abs(model.runtime(x) - _deployed(tanh, x)).max() > 0.1


def test_tanh_is_refused_as_unverifiable_and_other_activations_as_unknown(tmp_path):
    torch.save(_mlp().state_dict(), tmp_path / "sd.pth")
    with pytest.raises(UsageError, match="colonverify verifies ReLU networks"):
        export_onnx(tmp_path / "sd.pth", tmp_path / "sd.onnx", activation="tanh")
    with pytest.raises(UsageError, match="must be one of relu, got 'gelu'"):
        export_onnx(tmp_path / "sd.pth", tmp_path / "sd.onnx", activation="gelu")
    assert not (tmp_path / "sd.onnx").exists()


def test_activation_is_refused_for_a_module(tmp_path):
    torch.save(_mlp(), tmp_path / "m.pt")
    with pytest.raises(UsageError, match="^activation is for a state_dict"):
        export_onnx(tmp_path / "m.pt", tmp_path / "m.onnx", activation="relu")


@pytest.mark.parametrize("kind", ["onnx", "torchscript", "zip"])
def test_a_closed_artifact_is_not_converted(tmp_path, kind):
    module = _mlp()
    if kind == "onnx":
        torch.save(module, tmp_path / "m.pt")
        path = export_onnx(tmp_path / "m.pt", tmp_path / "m.onnx")
    elif kind == "torchscript":
        path = tmp_path / "s.pt"
        torch.jit.script(module).save(str(path))
    else:
        path = tmp_path / "model.zip"
        path.write_bytes(b"PK")
    with pytest.raises(ModelLoadError, match="already a closed artifact .*colonverify check"):
        export_onnx(path, tmp_path / "out.onnx")
    assert not (tmp_path / "out.onnx").exists()


# ---- the command line ---------------------------------------------------------------------------------


def _invoke(*args):
    res = CliRunner().invoke(app, [str(a) for a in args], env={"COLUMNS": "200"})
    return res.exit_code, [ln for ln in res.stderr.splitlines() if ln.strip()], res.stdout


def _prop(tmp_path):
    path = tmp_path / "p.vnnlib"
    path.write_text(
        "".join(f"(declare-const X_{i} Real)\n" for i in range(N_IN))
        + "".join(f"(declare-const Y_{j} Real)\n" for j in range(3))
        + "".join(f"(assert (>= X_{i} 0))\n(assert (<= X_{i} 1))\n" for i in range(N_IN))
        + "(assert (>= Y_0 1000))\n"
    )
    return path


@pytest.mark.parametrize("kind", ["module", "state_dict"])
def test_check_refuses_what_is_not_a_closed_artifact_and_names_the_export_fix(tmp_path, kind):
    path = tmp_path / ("m.pt" if kind == "module" else "sd.pth")
    torch.save(_mlp() if kind == "module" else _mlp().state_dict(), path)
    code, err, out = _invoke("check", path, _prop(tmp_path))
    assert code == 2 and out == "", (code, err, out)
    assert len(err) == 1 and err[0].startswith(f"error: {path}: "), err
    fix = f"colonverify export {path} -o {path.with_suffix('.onnx')}"
    if kind == "module":
        assert "not a closed artifact" in err[0] and "Python code" in err[0] and err[0].endswith(fix)
    else:
        assert "does not state the activation" in err[0] and err[0].endswith(fix + " --activation relu")


@pytest.mark.parametrize("kind", ["module", "state_dict"])
def test_the_fix_works_export_then_check(tmp_path, kind):
    path = tmp_path / ("m.pt" if kind == "module" else "sd.pth")
    torch.save(_mlp() if kind == "module" else _mlp().state_dict(), path)
    extra = [] if kind == "module" else ["--activation", "relu"]
    code, err, out = _invoke("export", path, "-o", tmp_path / "out" / "m.onnx", *extra)
    assert code == 0 and err == [], err
    assert out.startswith(f"wrote {tmp_path / 'out' / 'm.onnx'}: ")
    code, err, out = _invoke("check", tmp_path / "out" / "m.onnx", _prop(tmp_path))
    assert code == 0 and err == [], (code, err, out)  # Y_0 >= 1000 never happens on [0, 1]^5


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["-o", "{tmp}/m.txt"], "must end in .onnx"),
        (["-o", "{tmp}/m.onnx", "--activation", "tanh"], "colonverify verifies ReLU networks"),
        (["-o", "{tmp}/m.onnx", "--activation", "relu"], "--activation is for a state_dict"),
        (["-o", "{tmp}"], "--output"),
    ],
)
def test_export_bad_input_is_one_error_line_and_writes_nothing(tmp_path, args, needle):
    torch.save(_mlp(), tmp_path / "m.pt")
    code, err, out = _invoke("export", tmp_path / "m.pt", *[a.format(tmp=tmp_path) for a in args])
    assert code == 2 and out == "" and len(err) == 1 and err[0].startswith("error: "), (code, err)
    assert needle in err[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.pt"]


def test_export_refusal_through_the_cli_names_the_file(tmp_path):
    torch.save(DataDependent(), tmp_path / "m.pt")
    code, err, out = _invoke("export", tmp_path / "m.pt", "-o", tmp_path / "m.onnx")
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith(f"error: {tmp_path / 'm.pt'}: forward() has data-dependent control flow")
    assert not (tmp_path / "m.onnx").exists()


class ViaNumpy(_Base):
    def forward(self, x):
        if float(np.asarray(x[:, :1]).max()) > 0.999:  # the tracer warns from inside torch/_tensor.py
            return -self.net(x)
        return self.net(x)


class CountsCalls(_Base):
    def __init__(self):
        super().__init__()
        self.calls = 0

    def forward(self, x):
        self.calls += 1  # Python state: the first calls (those export makes) differ from the later ones
        bump = 100.0 if self.calls <= 3 else 0.0
        return self.net(x) + bump * torch.relu(x[:, :1] - 0.999)


@pytest.mark.parametrize(
    "module, why",
    [
        (ViaNumpy, "Converting a tensor to a NumPy array"),
        (CountsCalls, r"changes the module's state \(calls\)"),
    ],
)
def test_what_export_cannot_trace_faithfully_is_refused(tmp_path, module, why):
    torch.save(module(), tmp_path / "m.pt")
    with pytest.raises(UnsupportedLayerError, match=why):
        export_onnx(tmp_path / "m.pt", tmp_path / "m.onnx")
    assert not (tmp_path / "m.onnx").exists()


class ReadsExporterState(_Base):
    def forward(self, x):
        from torch.onnx._internal.torchscript_exporter._globals import GLOBALS

        if GLOBALS.in_onnx_export:  # read as an attribute: no call to watch
            return self.net(x)
        return self.net(x) + 100 * torch.relu(x[:, :1] - 0.999)


def test_a_forward_reading_the_exporter_s_state_is_traced_as_deployed(tmp_path):
    """The trace runs outside the ONNX exporter, so it records the function deployment runs."""
    pytest.importorskip("torch.onnx._internal.torchscript_exporter._globals")
    module = ReadsExporterState()
    torch.save(module, tmp_path / "m.pt")
    model = load_model(export_onnx(tmp_path / "m.pt", tmp_path / "m.onnx"))
    x = np.zeros((1, N_IN))
    x[0, 0] = 0.9999
    np.testing.assert_allclose(model.runtime(x), _deployed(module, x), rtol=1e-5, atol=1e-5)


CALLS = 0


class GlobalCounter(_Base):
    def forward(self, x):
        global CALLS
        CALLS += 1  # state in the module's globals, not in the nn.Module
        return self.net(x) * (1.0 + float(CALLS > 100))


class ClassCounter(_Base):
    calls = 0

    def forward(self, x):
        type(self).calls += 1  # state in the class
        return self.net(x) * (1.0 + float(type(self).calls > 100))


@pytest.mark.parametrize(
    "module, where", [(GlobalCounter, "global CALLS"), (ClassCounter, "ClassCounter.calls")]
)
def test_state_kept_outside_the_module_is_seen_too(tmp_path, module, where):
    torch.save(module(), tmp_path / "m.pt")
    with pytest.raises(UnsupportedLayerError, match=f"changes the module's state \\({where}\\)"):
        export_onnx(tmp_path / "m.pt", tmp_path / "m.onnx")
