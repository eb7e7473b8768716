"""Soundness generator: a violation hidden in a tiny region never gets "holds", from any engine or format.

The construction of SoundnessBench (Zhou et al., 2024): a safe network plus a bump
``K * relu(eps - |x - c|_1)`` on the forbidden action's score, zero everywhere except in an L1 ball of
radius ``eps`` around ``c`` (away from the box's centre, corners and any fixed probe), where that action
wins by a wide lead. The bump is a ReLU network of its own (``relu(x - c)``, ``relu(c - x)``, then
``relu(eps - sum)``), run in parallel with the safe one, so every loader and engine sees a plain MLP.
Formats: ONNX, TorchScript, a state_dict through ``colonverify export --activation relu``, an SB3 DQN
``model.zip`` (the recorded fixture with its Q-network replaced) and the bare Network.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from nets import random_network

from colonverify.loaders import load_model
from colonverify.loaders.onnx import save_onnx  # noqa: I001
from colonverify.network import Affine, Network
from colonverify.properties import load_property
from colonverify.verify import Status, VerifyOptions, verify

ROOT = Path(__file__).resolve().parents[2]
UP = load_property(ROOT / "properties" / "theta_up.vnnlib")
SAFE_POLICY = ROOT / "models" / "pool" / "lppo_cert" / "lppo_colon3_s000.onnx"


def with_bump(net: Network, c: np.ndarray, eps: float, height: float, action: int) -> Network:
    """``net`` plus ``height / eps * relu(eps - |x - c|_1)`` on output ``action`` (needs 2+ hidden layers)."""
    n = net.input_dim
    assert len(net.layers) >= 3
    first, rest = net.layers[0], net.layers[1:]
    I = np.eye(n)
    layers = [Affine(np.vstack([first.W, I, -I]), np.concatenate([first.b, -c, c]))]
    for k, layer in enumerate(rest):
        m, w = layer.W.shape
        last = k == len(rest) - 1
        extra_in = 2 * n if k == 0 else 1
        W = np.zeros((m + (0 if last else 1), w + extra_in))
        W[:m, :w] = layer.W
        b = np.concatenate([layer.b, [] if last else [eps if k == 0 else 0.0]])
        if last:
            W[action, w] = height / eps
        elif k == 0:
            W[m, w:] = -1.0  # eps - sum_i |x_i - c_i|
        else:
            W[m, w] = 1.0  # the bump passes a ReLU unchanged
        layers.append(Affine(W, b))
    return Network(tuple(layers))


def _sb3_zip(net: Network, path: Path) -> Path:
    """``net`` as the Q-network of a DQN ``model.zip`` (the recorded fixture with its layers replaced)."""
    import io
    import json
    import zipfile

    import torch

    with zipfile.ZipFile(ROOT / "tests" / "data" / "sb3" / "dqn_relu.zip") as z:
        members = {n: z.read(n) for n in z.namelist()}
    meta = json.loads(members["data"])
    meta["policy_kwargs"] = {**meta["policy_kwargs"], "net_arch": list(net.hidden_sizes)}
    members["data"] = json.dumps(meta).encode()
    state = {}
    for prefix in ("q_net.q_net", "q_net_target.q_net"):
        for i, layer in enumerate(net.layers):
            state[f"{prefix}.{2 * i}.weight"] = torch.tensor(layer.W, dtype=torch.float32)
            state[f"{prefix}.{2 * i}.bias"] = torch.tensor(layer.b, dtype=torch.float32)
    buf = io.BytesIO()
    torch.save(state, buf)
    members["policy.pth"] = buf.getvalue()
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as z:
        for name, blob in members.items():
            z.writestr(name, blob)
    return path


def _cases():
    rng = np.random.default_rng(7)
    safe = load_model(SAFE_POLICY).network
    yield "shipped-16-64-64-5", safe
    yield "random-16-32-32-32-5", _safe_random(rng, [16, 32, 32, 32, 5])
    yield "random-16-24-24-5", _safe_random(rng, [16, 24, 24, 5])


def _safe_random(rng: np.random.Generator, sizes: list[int]) -> Network:
    """A random net made safe for theta_up by a large lead of action 0 (center)."""
    net = random_network(rng, sizes, scale=0.5)
    last = net.layers[-1]
    return Network((*net.layers[:-1], Affine(last.W, last.b + np.eye(5)[0] * 20.0)))


CASES = list(_cases())


TIMEOUT = 8.0  # each engine's budget in the full grid (``-m slow``)
FAST_TIMEOUT = 0.25  # the fast suite's one case: every engine's root bound and first pieces, not the search

GRID = [
    pytest.param(CASES[0][0], CASES[0][1], "onnx", FAST_TIMEOUT, id=f"onnx-{CASES[0][0]}-{FAST_TIMEOUT:g}s"),
    *(
        pytest.param(name, net, fmt, TIMEOUT, id=f"{fmt}-{name}", marks=pytest.mark.slow)
        for name, net in CASES
        for fmt in ("onnx", "torchscript", "state_dict", "sb3", "network")
    ),
]


@pytest.mark.parametrize("name,net,fmt,timeout", GRID)
def test_a_hidden_violation_is_never_proved_safe(name, net, fmt, timeout, tmp_path):
    rng = np.random.default_rng(sum(map(ord, name + fmt)))
    box = UP.regions[0].box
    c = box.lo + rng.uniform(0.17, 0.83, box.dim) * (box.hi - box.lo)
    eps = 2e-3
    bumped = with_bump(net, c, eps, height=200.0, action=1)
    # the safe net holds; the bumped one violates at c (and only within eps of it)
    assert bumped.forward(c)[1] == bumped.forward(c).max()
    far = box.lo + rng.random((4000, box.dim)) * (box.hi - box.lo)
    assert np.allclose(bumped.forward(far), net.forward(far))
    if fmt == "onnx":
        save_onnx(bumped, tmp_path / "m.onnx")
        model = load_model(tmp_path / "m.onnx")
    elif fmt in ("torchscript", "state_dict"):
        import torch

        mods = []
        for i, layer in enumerate(bumped.layers):
            lin = torch.nn.Linear(layer.in_dim, layer.out_dim)
            lin.weight.data = torch.tensor(layer.W, dtype=torch.float32)
            lin.bias.data = torch.tensor(layer.b, dtype=torch.float32)
            mods += [lin] + ([torch.nn.ReLU()] if i < len(bumped.layers) - 1 else [])
        seq = torch.nn.Sequential(*mods).eval()
        if fmt == "torchscript":
            torch.jit.save(torch.jit.script(seq), str(tmp_path / "m.pt"))
            model = load_model(tmp_path / "m.pt")
        else:  # a state_dict is verified through the artifact ``export`` writes from it
            from colonverify.loaders.export import export_onnx

            torch.save(seq.state_dict(), tmp_path / "sd.pt")
            model = load_model(export_onnx(tmp_path / "sd.pt", tmp_path / "m.onnx", activation="relu"))
    elif fmt == "sb3":
        model = load_model(_sb3_zip(bumped, tmp_path / "m.zip"))
    else:
        model = bumped
    if fmt != "network":  # the file computes the bumped network (float32 weights), bump included
        pts = np.vstack([c, far[:64]])
        np.testing.assert_allclose(model.network.forward(pts), bumped.forward(pts), rtol=1e-4, atol=1e-3)
    for method in ("auto", "split", "relu-split", "milp"):
        v = verify(model, UP, VerifyOptions(method=method, timeout=timeout))
        assert v.status is not Status.UNSAT, (fmt, method, v.reason)
        if v.status is Status.SAT:
            assert np.abs(v.counterexample.x - c).sum() <= eps * 1.01
