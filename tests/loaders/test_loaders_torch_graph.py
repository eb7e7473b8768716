"""What a model's forward computes is what is verified: TorchScript graphs, and pickled modules exported.

Each wrapper below differs from the module tree it holds (a sign, a scale, an offset, a permutation,
a skip connection, an unused child...): walking children instead of forward would verify the wrong
function. Every model is saved scripted and traced (read by the TorchScript loader) and pickled, then
exported to ONNX (``colonverify export``: traced as deployment runs it, read by the ONNX loader); the
Network must equal torch's output.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
from torch import nn

from colonverify.errors import ModelLoadError, UnsupportedLayerError
from colonverify.loaders import load_model
from colonverify.loaders.export import export_onnx

N_IN = 6


def _mlp(sizes=(N_IN, 8, 4), seed=0):
    torch.manual_seed(seed)
    mods = []
    for i, (a, b) in enumerate(zip(sizes, sizes[1:])):
        mods.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            mods.append(nn.ReLU())
    return nn.Sequential(*mods)


class Negated(nn.Module):
    def __init__(self):
        super().__init__()
        self.net = _mlp()

    def forward(self, x):
        return -self.net(x)


class ScaledInput(nn.Module):
    def __init__(self):
        super().__init__()
        self.net = _mlp()

    def forward(self, x):
        return self.net(2 * x)


class Offset(nn.Module):
    def __init__(self):
        super().__init__()
        self.net = _mlp()

    def forward(self, x):
        return self.net(x) + 1


class CustomLinear(nn.Linear):
    """A subclass whose forward is not nn.Linear's."""

    def forward(self, x):
        return torch.nn.functional.linear(x, self.weight, self.bias) * 0.5 - 0.25


class Subclassed(nn.Module):
    def __init__(self):
        super().__init__()
        torch.manual_seed(1)
        self.a = CustomLinear(N_IN, 8)
        self.b = nn.Linear(8, 3)

    def forward(self, x):
        return self.b(torch.relu(self.a(x)))


class UnusedChild(nn.Module):
    def __init__(self):
        super().__init__()
        torch.manual_seed(2)
        self.unused = nn.Linear(N_IN, 5)
        self.net = _mlp(seed=3)

    def forward(self, x):
        return self.net(x)


class Permuted(nn.Module):
    def __init__(self):
        super().__init__()
        self.net = _mlp(seed=4)
        self.perm = [5, 3, 1, 0, 2, 4]

    def forward(self, x):
        return self.net(x[:, self.perm])


class Skip(nn.Module):
    def __init__(self):
        super().__init__()
        torch.manual_seed(5)
        self.inp = nn.Linear(N_IN, 8)
        self.w = nn.Linear(8, 8)
        self.out = nn.Linear(8, 3)

    def forward(self, x):
        h = self.inp(x)
        h = h + torch.relu(self.w(h))
        return self.out(h)


class Normed(nn.Module):
    def __init__(self):
        super().__init__()
        torch.manual_seed(6)
        self.bn = nn.BatchNorm1d(N_IN)
        self.net = _mlp(seed=7)
        with torch.no_grad():
            self.bn.running_mean.uniform_(-1, 1)
            self.bn.running_var.uniform_(0.5, 2)
            self.bn.weight.uniform_(0.5, 1.5)
            self.bn.bias.uniform_(-0.5, 0.5)

    def forward(self, x):
        return self.net(self.bn(x))


class Clamped(nn.Module):
    def __init__(self):
        super().__init__()
        torch.manual_seed(8)
        self.a = nn.Linear(N_IN, 8)
        self.b = nn.Linear(8, 3)

    def forward(self, x):
        return self.b(torch.clamp(self.a(x), min=0))


class Reshaped(nn.Module):
    """Flatten/view/slice/cat/transposes/divisions and a Dropout in eval mode."""

    def __init__(self):
        super().__init__()
        torch.manual_seed(9)
        self.a = nn.Linear(N_IN, 8)
        self.drop = nn.Dropout(0.3)
        self.b = nn.Linear(12, 3)

    def forward(self, x):
        h = self.drop(torch.relu(self.a(x)))
        h = torch.cat([h, x[:, :4] / 3.0], dim=1).view(x.size(0), -1)
        return (self.b(h).t() - 0.5).t().contiguous()


class Tanh(nn.Module):
    def __init__(self):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(N_IN, 4), nn.Tanh(), nn.Linear(4, 2))

    def forward(self, x):
        return self.net(x)


class DataDependent(nn.Module):
    def __init__(self):
        super().__init__()
        self.net = _mlp()

    def forward(self, x):
        if x.sum() > 0:
            return self.net(x)
        return -self.net(x)


WRAPPERS = [Negated, ScaledInput, Offset, Subclassed, UnusedChild, Permuted, Skip, Normed, Clamped, Reshaped]


def _save(module, path, how):
    """The model file ``how`` gives: TorchScript (script, trace), or the ONNX export of a pickle (export)."""
    module = module.eval()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if how == "export":
            torch.save(module, path)
            return export_onnx(path, path.with_suffix(".onnx"))
        if how == "script":
            torch.jit.script(module).save(str(path))
        else:
            dtype = next(module.parameters()).dtype
            torch.jit.trace(module, torch.zeros(2, N_IN, dtype=dtype)).save(str(path))
    return path


def _x(n=200):
    return np.random.default_rng(0).uniform(-2, 2, (n, N_IN))


@pytest.mark.parametrize("how", ["export", "script", "trace"])
@pytest.mark.parametrize("cls", WRAPPERS, ids=lambda c: c.__name__)
def test_forward_is_translated(tmp_path, cls, how):
    module = cls().eval()
    model = load_model(_save(module, tmp_path / "m.pt", how))
    x = _x()
    with torch.no_grad():
        ref = module(torch.as_tensor(x, dtype=torch.float32)).double().numpy()
    y = model.network.forward(x)
    np.testing.assert_allclose(y, ref, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(model.runtime(x), ref, rtol=1e-6, atol=1e-6)
    assert model.rounding.dtype == "float32"


def test_negation_is_not_dropped(tmp_path):
    """The bug this file guards against: -net(x) verified as net(x)."""
    module = Negated().eval()
    model = load_model(_save(module, tmp_path / "m.pt", "export"))
    x = _x(20)
    with torch.no_grad():
        plain = module.net(torch.as_tensor(x, dtype=torch.float32)).numpy()
    np.testing.assert_allclose(model.network.forward(x), -plain, atol=1e-5)


def test_skip_carries_through_relu(tmp_path):
    model = load_model(_save(Skip().eval(), tmp_path / "m.pt", "export"))
    assert model.network.input_dim == N_IN and model.network.output_dim == 3


@pytest.mark.parametrize("how", ["export", "script", "trace"])
def test_float64_model_keeps_its_arithmetic(tmp_path, how):
    module = Offset().double().eval()
    model = load_model(_save(module, tmp_path / "m.pt", how))
    x = _x()
    with torch.no_grad():
        ref = module(torch.as_tensor(x)).numpy()
    np.testing.assert_allclose(model.network.forward(x), ref, rtol=1e-12, atol=1e-12)
    assert model.rounding.dtype == "float64"


@pytest.mark.parametrize("how", ["export", "script", "trace"])
def test_tanh_refused_by_name(tmp_path, how):
    with pytest.raises(UnsupportedLayerError, match="unsupported (construct|ONNX operators?):? .*[Tt]anh"):
        load_model(_save(Tanh(), tmp_path / "m.pt", how))


@pytest.mark.parametrize("how", ["export", "script"])
def test_data_dependent_control_flow_refused(tmp_path, how):
    with pytest.raises(UnsupportedLayerError, match="data-dependent control flow|control flow that depends"):
        load_model(_save(DataDependent(), tmp_path / "m.pt", how))
    assert not (tmp_path / "m.onnx").exists()


def test_training_mode_dropout_in_torchscript_refused(tmp_path):
    """A TorchScript graph keeps the mode it was scripted in: training-mode Dropout is random."""
    module = nn.Sequential(nn.Linear(N_IN, 4), nn.ReLU(), nn.Dropout(0.5), nn.Linear(4, 2)).train()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.jit.script(module).save(str(tmp_path / "m.pt"))
    with pytest.raises(UnsupportedLayerError, match="training mode"):
        load_model(tmp_path / "m.pt")


@pytest.mark.parametrize("layer", ["dropout", "batchnorm"])
def test_a_module_saved_in_training_mode_is_exported_as_deployed_in_eval_mode(tmp_path, layer):
    torch.manual_seed(0)
    first = nn.Dropout(0.5) if layer == "dropout" else nn.BatchNorm1d(N_IN)
    module = nn.Sequential(first, nn.Linear(N_IN, 4), nn.ReLU(), nn.Linear(4, 2))
    if layer == "batchnorm":
        with torch.no_grad():
            first.running_mean.uniform_(-1, 1)
            first.running_var.uniform_(0.5, 2)
    torch.save(module.train(), tmp_path / "m.pt")
    model = load_model(export_onnx(tmp_path / "m.pt", tmp_path / "m.onnx"))
    x = _x()
    with torch.no_grad():
        ref = module.eval()(torch.as_tensor(x, dtype=torch.float32)).double().numpy()
    np.testing.assert_allclose(model.runtime(x), ref, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(model.network.forward(x), ref, rtol=1e-5, atol=1e-5)


def test_batchnorm_without_running_statistics_is_refused(tmp_path):
    """Even in eval mode it normalises with the batch's statistics: one row's action depends on the others."""
    module = nn.Sequential(nn.BatchNorm1d(N_IN, track_running_stats=False), nn.Linear(N_IN, 2))
    with pytest.raises(UnsupportedLayerError, match="no running statistics"):
        _save(module, tmp_path / "m.pt", "export")


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_half_parameters_refused(tmp_path, dtype):
    with pytest.raises(UnsupportedLayerError, match="only float32 and float64"):
        _save(_mlp().to(dtype), tmp_path / "m.pt", "export")


class _Product(nn.Module):
    def __init__(self):
        super().__init__()
        self.a = nn.Linear(N_IN, 3)

    def forward(self, x):
        return self.a(x) * self.a(x)


@pytest.mark.parametrize("how", ["export", "script"])
def test_product_of_inputs_refused(tmp_path, how):
    with pytest.raises(ModelLoadError, match="not linear"):
        load_model(_save(_Product(), tmp_path / "m.pt", how))


def test_inplace_relu_sequential(tmp_path):
    torch.manual_seed(0)
    module = nn.Sequential(nn.Linear(N_IN, 8), nn.ReLU(inplace=True), nn.Linear(8, 2)).eval()
    for how in ("export", "script", "trace"):
        model = load_model(_save(module, tmp_path / f"{how}.pt", how))
        x = _x(50)
        with torch.no_grad():
            ref = module(torch.as_tensor(x, dtype=torch.float32)).numpy()
        np.testing.assert_allclose(model.network.forward(x), ref, rtol=1e-5, atol=1e-5)


def _export_sd(sd, path, activation="relu"):
    """``torch.save(sd, path)``, then ``colonverify export path -o path.onnx --activation relu``."""
    torch.save(sd, path)
    return export_onnx(path, path.with_suffix(".onnx"), activation)


def test_named_state_dict_in_key_order(tmp_path):
    """Keys 'input', 'hidden', 'output' sorted alphabetically would put 'hidden' first."""
    torch.manual_seed(0)
    sd = {}
    for name, (a, b) in zip(["input", "hidden", "output"], [(N_IN, 8), (8, 7), (7, 3)]):
        lin = nn.Linear(a, b)
        sd[f"{name}.weight"], sd[f"{name}.bias"] = lin.weight.detach(), lin.bias.detach()
    model = load_model(_export_sd(sd, tmp_path / "sd.pth"))
    assert model.network.describe() == f"{N_IN}-8-7-3"
    x = _x(30)
    h = x
    for i, name in enumerate(["input", "hidden", "output"]):
        h = h @ sd[f"{name}.weight"].double().numpy().T + sd[f"{name}.bias"].double().numpy()
        h = np.maximum(h, 0) if i < 2 else h
    np.testing.assert_allclose(model.network.forward(x), h, rtol=1e-6, atol=1e-6)


def test_state_dict_misfit_bias(tmp_path):
    with pytest.raises(ModelLoadError, match="does not fit"):
        _export_sd({"fc.weight": torch.zeros(4, N_IN), "fc.bias": torch.zeros(3)}, tmp_path / "sd.pth")
    assert not (tmp_path / "sd.onnx").exists()


@pytest.mark.parametrize(
    "entry, match",
    [(torch.zeros(4, N_IN).to_sparse(), "sparse"), (torch.zeros(4, 0), "empty")],
    ids=["sparse", "zero-width"],
)
def test_state_dict_sparse_or_empty_weight_refused(tmp_path, entry, match):
    with pytest.raises(ModelLoadError, match=match):
        _export_sd({"fc.weight": entry, "fc.bias": torch.zeros(4)}, tmp_path / "sd.pth")


def test_cli_refusal_is_one_error_line(tmp_path):
    from typer.testing import CliRunner

    from colonverify.cli import app

    torch.save(Tanh(), tmp_path / "m.pt")
    (tmp_path / "p.vnnlib").write_text(
        "".join(f"(declare-const X_{i} Real)\n" for i in range(N_IN))
        + "(declare-const Y_0 Real)\n(declare-const Y_1 Real)\n"
        + "".join(f"(assert (>= X_{i} 0))\n(assert (<= X_{i} 1))\n" for i in range(N_IN))
        + "(assert (>= Y_0 Y_1))\n"
    )
    result = CliRunner().invoke(
        app, ["check", str(tmp_path / "m.pt"), "--property", str(tmp_path / "p.vnnlib")]
    )
    assert result.exit_code == 2, result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert sum(ln.startswith("error:") for ln in lines) == 1, result.output
    assert "colonverify export" in result.output
    exported = CliRunner().invoke(app, ["export", str(tmp_path / "m.pt"), "-o", str(tmp_path / "m.onnx")])
    assert exported.exit_code == 0, exported.output
    result = CliRunner().invoke(
        app, ["check", str(tmp_path / "m.onnx"), "--property", str(tmp_path / "p.vnnlib")]
    )
    assert result.exit_code == 2 and "Tanh" in result.output, result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert sum(ln.startswith("error:") for ln in lines) == 1, result.output


class _FirstSample(nn.Module):
    def __init__(self):
        super().__init__()
        self.a = nn.Linear(N_IN, 3)

    def forward(self, x):
        return self.a(x)[0]


@pytest.mark.parametrize("how", ["export", "script", "trace"])
def test_selecting_a_sample_refused(tmp_path, how):
    with pytest.raises(ModelLoadError, match="without mixing or selecting samples|not 512 rows"):
        load_model(_save(_FirstSample(), tmp_path / "m.pt", how))


class _TwoUnsupported(nn.Module):
    def __init__(self):
        super().__init__()
        self.a = nn.Linear(N_IN, 3)

    def forward(self, x):
        return torch.sigmoid(self.a(torch.tanh(x)))


@pytest.mark.parametrize("how", ["export", "script", "trace"])
def test_all_unsupported_listed_at_once(tmp_path, how):
    match = "unsupported constructs: .*tanh.*; .*sigmoid|unsupported ONNX operators: Tanh .*, Sigmoid"
    with pytest.raises(UnsupportedLayerError, match=match):
        load_model(_save(_TwoUnsupported(), tmp_path / "m.pt", how))


def test_float64_checkpoint_state_dict(tmp_path):
    module = _mlp().double().eval()
    model = load_model(_export_sd({"state_dict": module.state_dict(), "epoch": 3}, tmp_path / "ck.pth"))
    x = _x()
    with torch.no_grad():
        ref = module(torch.as_tensor(x)).numpy()
    np.testing.assert_allclose(model.network.forward(x), ref, rtol=1e-12, atol=1e-12)
    assert model.rounding.dtype == "float64"


@pytest.mark.parametrize("dtype", [torch.int32, torch.int64, torch.uint8, torch.bool])
def test_integer_state_dict_refused(tmp_path, dtype):
    """A state_dict's tensors are checked as a module's parameters are (they once reached torch and
    ended in an internal error)."""
    with pytest.raises(UnsupportedLayerError, match="only float32 and float64"):
        _export_sd({k: v.to(dtype) for k, v in _mlp().state_dict().items()}, tmp_path / "sd.pt")


def test_state_dict_mixing_dtypes_within_a_layer_refused(tmp_path):
    sd = _mlp().state_dict()
    sd["0.bias"] = sd["0.bias"].double()  # nn.Linear would silently round it to float32
    with pytest.raises(UnsupportedLayerError, match="mixes float32 and float64"):
        _export_sd(sd, tmp_path / "sd.pt")


class _RawMatmul(nn.Module):
    """``x @ W`` with raw (in, out) parameters: no Linear says the input width."""

    def __init__(self):
        super().__init__()
        g = torch.Generator().manual_seed(3)
        self.w1 = nn.Parameter(torch.randn(N_IN, 7, generator=g))
        self.w2 = nn.Parameter(torch.randn(7, 3, generator=g))

    def forward(self, x):
        return torch.relu(x @ self.w1 - 0.3) @ self.w2


@pytest.mark.parametrize("how", ["export", "script"])
def test_raw_matmul_parameters_give_the_input_width(tmp_path, how):
    module = _RawMatmul().eval()
    model = load_model(_save(module, tmp_path / "m.pt", how))
    assert model.network.input_dim == N_IN
    x = np.random.default_rng(0).uniform(-1, 1, (5, N_IN))
    with torch.no_grad():
        expected = module(torch.tensor(x, dtype=torch.float32)).numpy()
    np.testing.assert_allclose(model.network.forward(x), expected, rtol=1e-4, atol=1e-4)


def _bump_hook(module, inputs, output):
    """A forward hook that adds a local ReLU bump at x = 0.75 (pickled with the module)."""
    x = inputs[0]
    return output + 100 * torch.relu(0.01 - (x - 0.75).abs().sum(dim=1, keepdim=True))


@pytest.mark.parametrize("where", ["root", "child", "global"])
def test_forward_hooks_are_refused(tmp_path, where):
    """``module(x)`` runs hooks outside forward: pickled callables, or (global) not in the file at all."""
    module = _mlp((2, 4, 1)).eval()
    target = module if where == "root" else module[0]
    handle = None
    if where == "global":
        handle = torch.nn.modules.module.register_module_forward_hook(lambda m, i, o: o)
    else:
        target.register_forward_hook(_bump_hook)
    try:
        with pytest.raises(UnsupportedLayerError, match="forward hook"):
            _save(module, tmp_path / "m.pt", "export")
        assert not (tmp_path / "m.onnx").exists()
    finally:
        if handle is not None:
            handle.remove()


def test_torchscript_root_hook_is_refused(tmp_path):
    from typing import Tuple  # noqa: UP035 -- TorchScript reads the annotation

    def double(module, inputs: Tuple[torch.Tensor], output: torch.Tensor):  # noqa: UP006
        return output * 2

    module = _mlp().eval()
    module.register_forward_hook(double)
    torch.jit.script(module).save(str(tmp_path / "m.pt"))
    with pytest.raises(UnsupportedLayerError, match="forward hook"):
        load_model(tmp_path / "m.pt")


class _BufferLinear(nn.Module):
    """y = W x + b with W, b float64 buffers and no parameters at all."""

    def __init__(self):
        super().__init__()
        self.register_buffer("W", torch.tensor([[1e6]], dtype=torch.float64))
        self.register_buffer("b", torch.tensor([-1e5], dtype=torch.float64))

    def forward(self, x):
        return x @ self.W.T + self.b


@pytest.mark.parametrize("how", ["export", "script"])
def test_buffer_only_float64_model_is_run_in_the_dtype_it_was_translated_for(tmp_path, how):
    """The replay runtime feeds the dtype the translation assumed (parameters and buffers alike): float32
    inputs would make 1e6 x - 1e5 reach 0.0015 at x = 0.1, where float64 gives 0."""
    module = _BufferLinear().eval()
    model = load_model(_save(module, tmp_path / "m.pt", how))
    assert model.rounding.dtype == "float64"
    x = np.array([[0.1]])
    with torch.no_grad():
        ref = module(torch.tensor(x)).numpy()
    np.testing.assert_array_equal(model.runtime(x), ref)


class _HalvesItsInput(nn.Module):
    def __init__(self):
        super().__init__()
        self.l = nn.Linear(1, 1).double()
        with torch.no_grad():
            self.l.weight.fill_(1.0)
            self.l.bias.fill_(0.0)

    def forward(self, x):
        x.mul_(0.5)
        return self.l(x)


def test_a_forward_that_writes_into_its_input_leaves_the_caller_s_array_alone(tmp_path):
    module = _HalvesItsInput().eval()
    model = load_model(_save(module, tmp_path / "m.pt", "script"))
    x = np.array([[1.0]])
    assert model.runtime(x)[0, 0] == 0.5 and x[0, 0] == 1.0


def test_a_forward_that_writes_into_its_input_is_not_exported(tmp_path):
    """An ONNX graph cannot change its caller's tensor as module(x) does: the tracer warns, export refuses."""
    with pytest.raises(UnsupportedLayerError, match="trace cannot capture .*mutation"):
        _save(_HalvesItsInput().eval(), tmp_path / "m.pt", "export")


class _AliasThenInplace(nn.Module):
    """g aliases h (detach shares its storage); relu_ then changes both: torch returns fc(relu(h))."""

    def __init__(self, alias: str):
        super().__init__()
        self.fc1, self.fc2, self.fc3, self.alias = nn.Linear(N_IN, 4), nn.Linear(4, 2), nn.Linear(4, 2), alias

    def forward(self, x):
        h = self.fc1(x)
        g = h.clone() if self.alias == "clone" else h.detach()
        torch.relu_(h)
        return self.fc2(g) + self.fc3(h)


def _agrees_with(model, module) -> None:
    x = _x()
    with torch.no_grad():
        ref = module(torch.as_tensor(x, dtype=torch.float32)).double().numpy()
    np.testing.assert_allclose(model.network.forward(x), ref, rtol=1e-5, atol=1e-5)


def test_an_alias_changed_by_a_later_in_place_op_is_refused_and_a_clone_is_not(tmp_path):
    """TorchScript: the translation cannot follow the detach alias through relu_, so it refuses."""
    with pytest.raises(UnsupportedLayerError, match="view or alias is used later"):
        load_model(_save(_AliasThenInplace("detach").eval(), tmp_path / "a.pt", "script"))
    module = _AliasThenInplace("clone").eval()
    _agrees_with(load_model(_save(module, tmp_path / "c.pt", "script")), module)


@pytest.mark.parametrize("alias", ["detach", "clone"])
def test_an_alias_changed_by_a_later_in_place_op_is_exported_as_module_x_computes_it(tmp_path, alias):
    """Traced by torch.jit.trace (outside the ONNX exporter, which got the detach alias wrong: fc2 of h
    before relu_), the export computes module(x); the export's own self-check would refuse it otherwise."""
    module = _AliasThenInplace(alias).eval()
    _agrees_with(load_model(_save(module, tmp_path / "a.pt", "export")), module)


class _RareNoise(nn.Module):
    def __init__(self):
        super().__init__()
        self.fc = nn.Linear(N_IN, 1)

    def forward(self, x):
        return self.fc(x) + (torch.rand(1) < 0.02).float() * 100.0


@pytest.mark.parametrize("how", ["export", "script"])
def test_random_operators_in_forward_are_refused(tmp_path, how):
    """A trace bakes the one draw made while tracing into a constant: verifying it would verify one call."""
    with pytest.raises(UnsupportedLayerError, match="random operator"):
        load_model(_save(_RareNoise().eval(), tmp_path / "m.pt", how))


class _AugAssign(nn.Module):
    def __init__(self):
        super().__init__()
        self.fc = nn.Linear(N_IN, 2)

    def forward(self, x):
        h = self.fc(x)
        g = h
        g += 1.0  # in place on h as well in eager torch (torch.fx recorded g = g + 1.0)
        return h


@pytest.mark.parametrize("how", ["export", "script", "trace"])
def test_augmented_assignment_in_forward_is_in_place_as_in_eager_torch(tmp_path, how):
    module = _AugAssign().eval()
    model = load_model(_save(module, tmp_path / "m.pt", how))
    x = _x()
    with torch.no_grad():
        ref = module(torch.as_tensor(x, dtype=torch.float32)).double().numpy()
    np.testing.assert_allclose(model.network.forward(x), ref, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(model.runtime(x), ref, rtol=1e-6, atol=1e-6)
