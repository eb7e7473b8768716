"""Torch files == torch on random inputs: TorchScript read directly, pickled modules and state_dicts through
``colonverify export`` (ONNX); the two that are not closed artifacts are refused by ``load_model``."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from nets import torch_mlp

from colonverify.errors import ModelLoadError, UnsupportedLayerError
from colonverify.loaders import load_model
from colonverify.loaders.export import export_onnx


def _check(path, module, n_in=16):
    model = load_model(path)
    x = np.random.default_rng(0).uniform(0, 1, (25, n_in))
    with torch.no_grad():
        ref = module(torch.as_tensor(x, dtype=torch.float32)).numpy()
    np.testing.assert_allclose(model.network.forward(x), ref, atol=1e-5)
    np.testing.assert_allclose(model.runtime(x), ref, atol=1e-6)
    return model


def _exported(obj, path, activation=None):
    """``torch.save(obj, path)``, then ``colonverify export path -o path.onnx``: the ONNX path."""
    torch.save(obj, path)
    return export_onnx(path, path.with_suffix(".onnx"), activation)


def test_pickled_sequential(tmp_path):
    m = torch_mlp([16, 20, 10, 5])
    assert _check(_exported(m, tmp_path / "m.pt"), m).network.describe() == "16-20-10-5"


def test_torchscript(tmp_path):
    m = torch_mlp([16, 20, 5], seed=4)
    torch.jit.script(m).save(str(tmp_path / "m.pt"))
    _check(tmp_path / "m.pt", m)


def test_state_dict_with_many_layers_orders_numerically(tmp_path):
    m = torch_mlp([16, 8, 8, 8, 8, 8, 8, 5], seed=5)  # keys 0..12: "10" must come after "8"
    _check(_exported(m.state_dict(), tmp_path / "sd.pth", "relu"), m)


def test_nested_sequential_with_flatten_identity(tmp_path):
    torch.manual_seed(0)
    m = torch.nn.Sequential(
        torch.nn.Flatten(),
        torch.nn.Sequential(torch.nn.Linear(16, 12), torch.nn.ReLU()),
        torch.nn.Identity(),
        torch.nn.Linear(12, 5),
    ).eval()
    _check(_exported(m, tmp_path / "n.pt"), m)


def test_unsupported_layers_listed(tmp_path):
    m = torch.nn.Sequential(
        torch.nn.Linear(16, 8), torch.nn.Tanh(), torch.nn.Linear(8, 5), torch.nn.Sigmoid()
    )
    with pytest.raises(UnsupportedLayerError, match=r"Tanh \(/1/Tanh\), Sigmoid \(/3/Sigmoid\)"):
        load_model(_exported(m, tmp_path / "u.pt"))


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
    assert _check(_exported(m, tmp_path / "c.pt"), m).network.describe() == "16-5"


@pytest.mark.parametrize("zipped", [True, False], ids=["zip", "legacy"])
def test_a_pickled_module_is_refused_unread_with_the_export_fix(tmp_path, monkeypatch, zipped):
    """Recognised without unpickling: loading it would run the pickle's code (and import its classes)."""
    torch.save(_TwoBranch(), tmp_path / "m.pt", _use_new_zipfile_serialization=zipped)

    def no_unpickling(*args, **kwargs):
        assert kwargs.get("weights_only") is True, "check must not unpickle arbitrary objects"
        return real_load(*args, **kwargs)

    real_load = torch.load
    monkeypatch.setattr(torch, "load", no_unpickling)
    with pytest.raises(ModelLoadError) as err:
        load_model(tmp_path / "m.pt")
    message = str(err.value)
    assert message.startswith(f"{tmp_path / 'm.pt'}: a pickled module")
    assert "_TwoBranch" in message and "not a closed artifact" in message and "Python code" in message
    assert message.endswith(f"colonverify export {tmp_path / 'm.pt'} -o {tmp_path / 'm.onnx'}")


@pytest.mark.parametrize("checkpoint", [False, True], ids=["state_dict", "checkpoint"])
def test_a_state_dict_is_refused_with_the_export_fix(tmp_path, checkpoint):
    sd = torch_mlp([16, 8, 5]).state_dict()
    torch.save({"state_dict": sd, "epoch": 3} if checkpoint else sd, tmp_path / "sd.pth")
    with pytest.raises(ModelLoadError, match="does not state the activation") as err:
        load_model(tmp_path / "sd.pth")
    assert str(err.value).endswith(
        f"colonverify export {tmp_path / 'sd.pth'} -o {tmp_path / 'sd.onnx'} --activation relu"
    )


def test_not_a_model(tmp_path):
    torch.save([1, 2, 3], tmp_path / "l.pt")
    with pytest.raises(ModelLoadError, match="contains a list, expected a TorchScript model"):
        load_model(tmp_path / "l.pt")
    (tmp_path / "g.pt").write_text("garbage")
    with pytest.raises(ModelLoadError, match="not a readable PyTorch file"):
        load_model(tmp_path / "g.pt")
