"""Export round trip: actor -> Network -> ONNX -> verification loader == torch actor (and the same argmax)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from colonverify.loaders import load_model
from colonverify.train.onnx_export import actor_to_network, export_onnx
from colonverify.train.policy import ActorCritic


@pytest.mark.parametrize("hidden", [(64, 64), (32,), (16, 8, 8)])
def test_onnx_round_trip_matches_torch_actor(tmp_path, hidden):
    torch.manual_seed(0)
    agent = ActorCritic(hidden, cost_critic=True)
    with torch.no_grad():  # larger weights than the 0.01 output init, so outputs differ visibly
        for p in agent.actor.parameters():
            p.normal_(0.0, 0.5)
    path = tmp_path / "policy.onnx"
    export_onnx(agent.actor, path)
    assert not (tmp_path / "policy.onnx.tmp").exists()
    loaded = load_model(path)
    assert loaded.network.describe() == "-".join(map(str, (16, *hidden, 5)))
    x = np.random.default_rng(1).uniform(0.0, 1.0, (200, 16)).astype(np.float32)
    with torch.no_grad():
        y_torch = agent.actor(torch.from_numpy(x)).double().numpy()
    y_net = loaded.network.forward(x)
    y_ort = loaded.runtime(x)
    np.testing.assert_allclose(y_net, y_torch, atol=1e-5)
    np.testing.assert_allclose(y_ort, y_torch, atol=1e-5)
    assert (y_net.argmax(1) == y_torch.argmax(1)).all()
    assert (y_ort.argmax(1) == agent.greedy(torch.from_numpy(x)).numpy()).all()


def test_actor_to_network_rejects_non_mlp():
    with pytest.raises(ValueError):
        actor_to_network(nn.Sequential(nn.Linear(16, 8), nn.Tanh(), nn.Linear(8, 5)))
    with pytest.raises(ValueError):
        actor_to_network(nn.Sequential(nn.Linear(16, 8), nn.ReLU()))
