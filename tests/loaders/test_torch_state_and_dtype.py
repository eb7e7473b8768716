"""TorchScript constructs that made the translated network differ from what the file computes (found by a
red-team pass; each gave a wrong "holds"): refused, or translated with the rounding the runtime does."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from colonverify.bounds import symbolic_bounds
from colonverify.errors import ModelLoadError
from colonverify.loaders import load_model

torch = pytest.importorskip("torch")
nn = torch.nn


def _save(module, path):
    torch.jit.save(torch.jit.script(module.eval()), str(path))
    return path


class _CountsCalls(nn.Module):
    def __init__(self):
        super().__init__()
        self.lin = nn.Linear(2, 2)
        self.register_buffer("calls", torch.zeros(1))

    def forward(self, x):
        self.calls.add_(1.0)  # the module's state changes on every call
        return self.lin(x) + torch.relu(self.calls - 50.0) * 100.0


class _TensorLiteral(nn.Module):
    def __init__(self):
        super().__init__()
        self.lin = nn.Linear(1, 1).double()
        self.c = 1.0 - 5e-10  # float32 holds 1.0: TorchScript's torch.tensor([c]) is 1.0, eager torch's is c

    def forward(self, x):
        t = self.lin(x)
        return t * torch.tensor([self.c], dtype=torch.float64)


_L = 2.0**-20  # the input, in [2**-20, 2**-20 + 1e-7]
_G = Fraction(2) ** -31  # float32's spacing in [2**-8, 2**-7)
_g = int(0.006 / float(_G)) * _G
_C0 = float(_g + _G / 2 - Fraction(2) ** -40 - Fraction(_L))  # x + C0 just below a float32 midpoint
_C1 = float(_g + 37 * _G - 2 * Fraction(_L))  # 2x + C1 on the float32 grid


class _PromotingInPlace(nn.Module):
    def __init__(self):
        super().__init__()
        self.register_buffer("unused", torch.zeros(1, 1))
        self.c0, self.c1 = _C0, _C1

    def forward(self, x):
        y = torch.cat([x, x * 2.0], 1)
        # computed in float64, stored back into float32 y: one float32 rounding the translation must keep
        y += torch.cat([torch.full((1, 1), self.c0, dtype=torch.float64),
                        torch.full((1, 1), self.c1, dtype=torch.float64)], 1)  # fmt: skip
        return ((y[:, 0:1] - y[:, 1:2]) * 16384.0).double() + 10000.0


@pytest.mark.parametrize(
    "module, why",
    [
        (_CountsCalls, "in-place aten::add_ on a parameter, buffer or constant"),
        (_TensorLiteral, "torch.tensor()"),
    ],
)
def test_a_forward_whose_output_is_not_one_function_of_its_input_is_refused(tmp_path, module, why):
    torch.manual_seed(0)
    with pytest.raises(ModelLoadError, match=why):
        load_model(_save(module(), tmp_path / "m.pt"))


def test_an_in_place_result_keeps_its_target_s_float32_rounding(tmp_path):
    model = load_model(_save(_PromotingInPlace(), tmp_path / "m.pt"))
    net, layer = model.network, model.network.layers[0]
    x = np.array([float(np.float32(_L + 1.5 * 2.0**-40))])
    exact = Fraction(float(layer.W[0, 0])) * Fraction(float(x[0])) + Fraction(float(layer.b[0]))
    deviation = float(abs(Fraction(float(model.runtime(x[None])[0, 0])) - exact))
    bound = model.rounding.output_error(net, x, x, list(symbolic_bounds(net, x, x).pre))[0]
    assert deviation <= bound  # the translation that typed y as float64 from there on: 620x over


class _OutWrite(nn.Module):
    """A buffer changed through an ``out=`` operator (no trailing ``_`` in its name)."""

    def __init__(self):
        super().__init__()
        self.lin = nn.Linear(2, 2)
        self.register_buffer("calls", torch.zeros(1))

    def forward(self, x):
        torch.add(self.calls, 1.0, out=self.calls)
        return self.lin(x) + torch.relu(self.calls - 50.0) * 100.0


class _GradMode(nn.Module):
    """Another function when called with grad enabled (as a plain ``module(x)`` is) than under no_grad."""

    def __init__(self):
        super().__init__()
        self.lin = nn.Linear(2, 2)

    def forward(self, x):
        y = self.lin(x)
        if torch.is_grad_enabled():
            y = y + 100.0
        return y


class _BatchBranch(nn.Module):
    """One sample and a batch's rows get different functions."""

    def __init__(self):
        super().__init__()
        self.lin = nn.Linear(2, 2)

    def forward(self, x):
        y = self.lin(x)
        if x.size(0) == 1:
            return y
        return y + 100.0


class _BatchScale(nn.Module):
    def __init__(self):
        super().__init__()
        self.lin = nn.Linear(2, 2)

    def forward(self, x):
        return self.lin(x) * x.shape[0]


@pytest.mark.parametrize(
    "module, why",
    [
        (_OutWrite, "aten::add writing into its argument 'out'"),
        (_GradMode, "aten::is_grad_enabled"),
        (_BatchBranch, "aten::eq on the batch size"),
        (_BatchScale, "aten::mul on the batch size"),
    ],
)
def test_state_mode_and_batch_size_are_refused(tmp_path, module, why):
    """Each of these is a wrong holds where the translation (one sample, no_grad, the file's first state)
    is not what ``torch.jit.load(f)(x)`` computes at deployment."""
    torch.manual_seed(0)
    with pytest.raises(ModelLoadError, match=why):
        load_model(_save(module(), tmp_path / "m.pt"))


class _Flatten(nn.Module):
    def __init__(self):
        super().__init__()
        self.lin = nn.Linear(4, 2)

    def forward(self, x):
        return self.lin(x.view(x.size(0), -1).reshape(x.shape[0], 4))


def test_the_batch_size_may_shape_a_reshape(tmp_path):
    torch.manual_seed(0)
    model = load_model(_save(_Flatten(), tmp_path / "m.pt"))
    x = np.random.default_rng(0).uniform(0, 1, (5, 4))
    assert np.allclose(model.network.forward(x), model.runtime(x), atol=1e-6)


class _Casts(nn.Module):
    """float64 weights, scores returned in float32: every cast rounds (``.float()`` is ``aten::to.dtype``)."""

    def __init__(self, how):
        super().__init__()
        self.lin = nn.Linear(1, 2).double()
        self.how = how
        with torch.no_grad():
            self.lin.weight.zero_()
            self.lin.bias.copy_(torch.tensor([1.0, 1.0 + 1e-9], dtype=torch.float64))

    def forward(self, x):
        y = self.lin(x)
        if self.how == "float":
            return y.float()
        if self.how == "to":
            return y.to(torch.float32)
        return y.to(dtype=torch.float32)


@pytest.mark.parametrize("how", ["float", "to", "to_kw"])
def test_a_cast_in_forward_is_translated_with_its_rounding(tmp_path, how):
    """The two scores are 1 and 1 + 1e-9 in float64 and both 1.0 in float32 after the cast: a translation
    that drops the cast keeps them apart by 1e-9 and its rounding bound does not cover the tie."""
    model = load_model(_save(_Casts(how), tmp_path / "m.pt"))
    x = np.zeros((1, 1))
    y = model.runtime(x)[0]
    assert y[0] == y[1]
    net = model.network
    bound = model.rounding.output_error(net, x[0], x[0], list(symbolic_bounds(net, x[0], x[0]).pre))
    gap = net.forward(x)[0]
    assert abs(gap[1] - gap[0]) <= bound[0] + bound[1]


def test_a_cast_to_float16_in_forward_is_refused(tmp_path):
    class Half(nn.Module):
        def __init__(self):
            super().__init__()
            self.lin = nn.Linear(2, 2)

        def forward(self, x):
            return self.lin(x).half().float()

    with pytest.raises(ModelLoadError, match="float16 is not supported"):
        load_model(_save(Half(), tmp_path / "m.pt"))


class _WriteThroughAlias(nn.Module):
    """z is a constant; z.add_(h) makes it input-dependent, and its view w (or a list holding it) too."""

    def __init__(self, hold: str):
        super().__init__()
        self.lin = nn.Linear(2, 2)
        self.hold = hold

    def forward(self, x):
        z = torch.zeros(1, 2).expand(x.size(0), 2).contiguous()
        w = z[:, :]
        held = [z]
        z.add_(self.lin(x))
        return w + 1.0 if self.hold == "view" else held[0] + 1.0


class _ListCounter(nn.Module):
    def __init__(self):
        super().__init__()
        self.lin = nn.Linear(2, 2)
        self.kept = [torch.zeros(1)]

    def forward(self, x):
        g = self.kept[0]
        g.add_(1.0)  # a tensor inside a list attribute: the module's state all the same
        return self.lin(x) * g


class _TransposedBatch(nn.Module):
    def __init__(self):
        super().__init__()
        self.lin = nn.Linear(2, 2)

    def forward(self, x):
        return self.lin(x) * x.t().size(1)  # the batch size, read on another axis


class _BatchShapedSum(nn.Module):
    def __init__(self):
        super().__init__()
        self.lin = nn.Linear(2, 2)

    def forward(self, x):
        return self.lin(x) * torch.ones(x.size(0), 1).sum()  # N at deployment, 1 here


@pytest.mark.parametrize(
    "make, why",
    [
        (lambda: _WriteThroughAlias("view"), "view or alias is used later|shaped by the batch size"),
        (lambda: _WriteThroughAlias("list"), "view or alias is used later|shaped by the batch size"),
        (_ListCounter, "in-place aten::add_ on a parameter, buffer or constant"),
        (_TransposedBatch, "on the batch size"),
        (_BatchShapedSum, "on a constant shaped by the batch size"),
    ],
)
def test_writes_through_aliases_state_in_containers_and_batch_reads_are_refused(tmp_path, make, why):
    torch.manual_seed(0)
    with pytest.raises(ModelLoadError, match=why):
        load_model(_save(make(), tmp_path / "m.pt"))


def test_a_traced_constant_written_in_place_is_state(tmp_path):
    counter = torch.zeros(1)

    class Traced(nn.Module):
        def __init__(self):
            super().__init__()
            self.lin = nn.Linear(2, 2)

        def forward(self, x):
            counter.add_(1.0)  # the trace captures the global as a constant, written on every call
            return self.lin(x) * counter

    traced = torch.jit.trace(Traced().eval(), (torch.rand(2, 2),), check_trace=False)
    torch.jit.save(traced, str(tmp_path / "m.pt"))
    with pytest.raises(ModelLoadError, match="on a parameter, buffer or constant"):
        load_model(tmp_path / "m.pt")


class _ZerosIdioms(nn.Module):
    def __init__(self, how):
        super().__init__()
        self.lin, self.how = nn.Linear(2, 3), how

    def forward(self, x):
        h = self.lin(x)
        if self.how == "zeros":
            z = torch.zeros(x.size(0), 3)
        elif self.how == "new_zeros":
            z = x.new_zeros(x.size(0), 3)
        else:
            z = torch.zeros_like(h)
        return torch.relu(h + z + 0.5)


@pytest.mark.parametrize("how", ["zeros", "new_zeros", "zeros_like"])
def test_a_batch_shaped_constant_used_elementwise_is_translated(tmp_path, how):
    torch.manual_seed(0)
    model = load_model(_save(_ZerosIdioms(how), tmp_path / "m.pt"))
    x = np.random.default_rng(0).uniform(-1, 1, (7, 2))
    np.testing.assert_allclose(model.network.forward(x), model.runtime(x), atol=1e-6)


class _FirstRow(nn.Module):
    def __init__(self):
        super().__init__()
        self.lin = nn.Linear(2, 2)

    def forward(self, x):
        return self.lin(x) + self.lin(x[0:1])  # every row gets row 0's scores too


def test_a_model_that_mixes_the_rows_of_a_batch_is_refused(tmp_path):
    torch.manual_seed(0)
    with pytest.raises(ModelLoadError, match="one input's outputs depend on another input"):
        load_model(_save(_FirstRow(), tmp_path / "m.pt"))


class _TailRows(nn.Module):
    def __init__(self):
        super().__init__()
        self.lin = nn.Linear(2, 2)

    def forward(self, x):
        h = self.lin(x)
        return torch.cat([h[:2], h[2:] + h[:1]], 0)  # rows from the third on get row 0 added


def test_a_slice_past_the_batch_of_one_is_refused(tmp_path):
    torch.manual_seed(0)
    with pytest.raises(ModelLoadError, match="has no elements"):
        load_model(_save(_TailRows(), tmp_path / "m.pt"))


class _Padded(nn.Module):
    """The input padded with zeros before the first Linear: no layer's width is the input's (16)."""

    def __init__(self):
        super().__init__()
        self.lin = nn.Linear(20, 5)
        self.scale = 0.3

    def forward(self, x):
        h = torch.cat([x, torch.zeros(x.size(0), 4)], 1)
        return torch.relu(self.lin(h)) * torch.tensor(self.scale)  # a float32 literal: fl32(0.3) in both


def test_a_padded_input_s_width_is_found_and_a_float32_literal_is_translated(tmp_path):
    torch.manual_seed(0)
    model = load_model(_save(_Padded(), tmp_path / "m.pt"))
    assert model.network.input_dim == 16
    x = np.random.default_rng(0).uniform(0, 1, (7, 16))
    np.testing.assert_allclose(model.network.forward(x), model.runtime(x), atol=1e-6)


class _Dueling(nn.Module):
    """A dueling Q head: value plus advantage minus the advantage's mean over the actions."""

    def __init__(self):
        super().__init__()
        self.trunk, self.v, self.a = nn.Linear(16, 8), nn.Linear(8, 1), nn.Linear(8, 5)

    def forward(self, x):
        h = torch.relu(self.trunk(x))
        a = self.a(h)
        return self.v(h) + a - a.mean(1, keepdim=True) + 1e-3 * a.sum()


def test_a_mean_over_the_actions_is_translated(tmp_path):
    torch.manual_seed(0)
    module = _Dueling()
    with pytest.raises(ModelLoadError, match="one input's outputs depend on another input"):
        load_model(_save(module, tmp_path / "all.pt"))  # a.sum() over every axis, the batch's included
    torch.manual_seed(0)
    model = load_model(_save(_DuelingMean(), tmp_path / "m.pt"))
    x = np.random.default_rng(0).uniform(0, 1, (7, 16))
    np.testing.assert_allclose(model.network.forward(x), model.runtime(x), atol=1e-6)


class _DuelingMean(_Dueling):
    def forward(self, x):
        h = torch.relu(self.trunk(x))
        a = self.a(h)
        return self.v(h) + a - a.mean(1, keepdim=True)
