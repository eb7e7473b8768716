"""Torch loader == torch on random inputs (TorchScript, pickled module, state_dict); clear errors else."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from nets import torch_mlp

from colonverify.errors import ModelLoadError, UnsupportedLayerError
from colonverify.loaders import load_model


def _check(path, module, n_in=16):
    model = load_model(path)
    x = np.random.default_rng(0).uniform(0, 1, (25, n_in))
    with torch.no_grad():
        ref = module(torch.as_tensor(x, dtype=torch.float32)).numpy()
    np.testing.assert_allclose(model.network.forward(x), ref, atol=1e-5)
    np.testing.assert_allclose(model.runtime(x), ref, atol=1e-6)
    return model


def test_pickled_sequential(tmp_path):
    m = torch_mlp([16, 20, 10, 5])
    torch.save(m, tmp_path / "m.pt")
    assert _check(tmp_path / "m.pt", m).network.describe() == "16-20-10-5"


def test_torchscript(tmp_path):
    m = torch_mlp([16, 20, 5], seed=4)
    torch.jit.script(m).save(str(tmp_path / "m.pt"))
    _check(tmp_path / "m.pt", m)


def test_state_dict_with_many_layers_orders_numerically(tmp_path):
    m = torch_mlp([16, 8, 8, 8, 8, 8, 8, 5], seed=5)  # keys 0..12: "10" must come after "8"
    torch.save(m.state_dict(), tmp_path / "sd.pth")
    _check(tmp_path / "sd.pth", m)


def test_nested_sequential_with_flatten_identity(tmp_path):
    torch.manual_seed(0)
    m = torch.nn.Sequential(
        torch.nn.Flatten(),
        torch.nn.Sequential(torch.nn.Linear(16, 12), torch.nn.ReLU()),
        torch.nn.Identity(),
        torch.nn.Linear(12, 5),
    ).eval()
    torch.save(m, tmp_path / "n.pt")
    _check(tmp_path / "n.pt", m)


def test_unsupported_layers_listed(tmp_path):
    m = torch.nn.Sequential(
        torch.nn.Linear(16, 8), torch.nn.Tanh(), torch.nn.Linear(8, 5), torch.nn.Sigmoid()
    )
    torch.save(m, tmp_path / "u.pt")
    with pytest.raises(UnsupportedLayerError, match=r"Tanh \(module '1'\); Sigmoid \(module '3'\)"):
        load_model(tmp_path / "u.pt")


class _TwoBranch(torch.nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.a = torch.nn.Linear(16, 5)
        self.b = torch.nn.Linear(16, 5)

    def forward(self, x):
        return self.a(x) + self.b(x)


def test_two_branch_module_follows_forward(tmp_path):
    torch.manual_seed(0)
    m = _TwoBranch().eval()
    torch.save(m, tmp_path / "c.pt")
    assert _check(tmp_path / "c.pt", m).network.describe() == "16-5"


def test_not_a_model(tmp_path):
    torch.save([1, 2, 3], tmp_path / "l.pt")
    with pytest.raises(ModelLoadError, match="expected an nn.Module or a state_dict"):
        load_model(tmp_path / "l.pt")
    (tmp_path / "g.pt").write_text("garbage")
    with pytest.raises(ModelLoadError, match="not a readable PyTorch file"):
        load_model(tmp_path / "g.pt")
