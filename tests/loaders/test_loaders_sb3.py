"""SB3 ``model.zip`` loader == SB3's own deterministic action; everything else refused in one clear line.

The fixtures under ``tests/data/sb3/`` were saved by Stable-Baselines3 (``make_fixtures.py``), with SB3's
``predict(deterministic=True)`` recorded next to them, so the differential tests run without SB3; the
live tests (skipped without it) compare with SB3 itself on freshly saved models.
"""

from __future__ import annotations

import hashlib
import io
import json
import pickle
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from suite import fast_and_slow
from typer.testing import CliRunner

from colonverify.cli import app
from colonverify.errors import ModelLoadError
from colonverify.loaders import MODEL_SUFFIXES, load_model
from colonverify.loaders import sb3 as sb3_loader
from colonverify.properties import default_property_paths, load_property
from colonverify.verify import Status, VerifyOptions, verify

DATA = Path(__file__).resolve().parents[1] / "data" / "sb3"
ACCEPTED = {
    "ppo_relu": "16-16-16-5",
    "ppo_dict": "16-16-8-5",
    "a2c_relu": "16-16-16-5",
    "dqn_relu": "16-16-16-5",
}
runner = CliRunner()


@pytest.fixture(scope="module")
def recorded():
    with np.load(DATA / "predictions.npz") as npz:
        return {k: npz[k] for k in npz.files}


# ---- differential: the loader against SB3's recorded predict ------------------------------------------


@pytest.mark.parametrize("name", sorted(ACCEPTED))
def test_matches_recorded_sb3_predict(name, recorded):
    model = load_model(DATA / f"{name}.zip")
    assert model.network.describe() == ACCEPTED[name]
    obs, action, scores = recorded["obs"], recorded[f"{name}_action"], recorded[f"{name}_scores"]
    ours, replay = model.network.forward(obs), model.runtime(obs)
    np.testing.assert_array_equal(ours.argmax(axis=1), action)
    np.testing.assert_array_equal(replay.argmax(axis=1), action)
    np.testing.assert_allclose(ours, scores, rtol=0, atol=1e-6)  # exact network vs SB3's float32
    np.testing.assert_allclose(replay, scores, rtol=1e-6, atol=1e-8)  # the same float32 ops


def test_zip_is_a_model_suffix_and_hash_is_of_the_bytes():
    assert ".zip" in MODEL_SUFFIXES
    path = DATA / "ppo_relu.zip"
    data = path.read_bytes()
    assert load_model(path).sha256() == hashlib.sha256(data).hexdigest()
    assert load_model(Path("renamed/elsewhere.zip"), data=data).sha256() == hashlib.sha256(data).hexdigest()


def test_translation_is_float32_and_flat():
    translated, layers = sb3_loader.read_sb3(DATA / "ppo_dict.zip")
    assert translated.input_dims == [None, 16] and translated.input_dtype == np.float32
    assert translated.rounding.dtype == "float32" and translated.rounding.input_u > 0
    assert [tuple(W.shape) for W, _ in layers] == [
        (16, 16),
        (8, 16),
        (5, 8),
    ]  # value branch (vf=[16]) dropped
    assert all(W.dtype == torch.float32 and b.dtype == torch.float32 for W, b in layers)


# ---- refusals --------------------------------------------------------------------------------------------


def _members(path: Path = DATA / "ppo_relu.zip") -> dict[str, bytes]:
    with zipfile.ZipFile(path) as z:
        return {n: z.read(n) for n in z.namelist()}


def _write(path: Path, members: dict[str, bytes]) -> Path:
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as z:
        for name, blob in members.items():
            z.writestr(name, blob)
    return path


def _patched(tmp_path: Path, edit_meta=None, edit_state=None, source: str = "ppo_relu") -> Path:
    """A copy of a fixture with its ``data`` JSON and/or ``policy.pth`` state dict edited."""
    members = _members(DATA / f"{source}.zip")
    if edit_meta is not None:
        meta = json.loads(members["data"])
        edit_meta(meta)
        members["data"] = json.dumps(meta).encode()
    if edit_state is not None:
        state = torch.load(io.BytesIO(members["policy.pth"]), weights_only=True)
        edit_state(state)
        buf = io.BytesIO()
        torch.save(state, buf)
        members["policy.pth"] = buf.getvalue()
    return _write(tmp_path / f"{source}_edited.zip", members)


def _refusal(path: Path) -> str:
    with pytest.raises(ModelLoadError) as info:
        load_model(path)
    message = str(info.value)
    assert message.startswith(f"{path}: ") and "\n" not in message
    return message


def test_default_tanh_is_refused_with_the_fix():
    message = _refusal(DATA / "ppo_tanh.zip")
    assert "Tanh" in message and "SB3's default for PPO/A2C MlpPolicy" in message
    assert "policy_kwargs=dict(activation_fn=torch.nn.ReLU)" in message


def _set(section: str, **values):
    def edit(meta):
        meta[section] = {**meta.get(section, {}), **values}

    return edit


def _obs_box(shape, dtype="float32"):
    return _set(
        "observation_space",
        **{":type:": "<class 'gymnasium.spaces.box.Box'>", "_shape": shape, "dtype": dtype},
    )


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        (
            _set("policy_kwargs", activation_fn="<class 'torch.nn.modules.activation.LeakyReLU'>"),
            "uses LeakyReLU",
        ),
        (_set("policy_kwargs", activation_fn="functools.partial(<class 'x.Act'>)"), "not a torch activation"),
        (
            _set("policy_kwargs", features_extractor_class="<class '__main__.MyExtractor'>"),
            "features extractor MyExtractor",
        ),
        (
            _set("policy_class", __init__="<function ActorCriticCnnPolicy.__init__ at 0x7f>"),
            "CnnPolicy (image features extractor NatureCNN)",
        ),
        (
            _set("policy_class", __init__="<function MultiInputActorCriticPolicy.__init__ at 0x7f>"),
            "MultiInputPolicy (dict observations)",
        ),
        (_set("policy_class", __module__="stable_baselines3.sac.policies"), "continuous-action SAC"),
        (_set("policy_class", __module__="__main__"), "policy class __main__.ActorCriticPolicy"),
        (_set("policy_class", __init__=None), "policy class stable_baselines3.common.policies.?"),
        (_set("observation_space", **{":type:": "<class 'gymnasium.spaces.dict.Dict'>"}), "space is Dict"),
        (_set("observation_space", **{":type:": "<class 'gymnasium.spaces.discrete.Discrete'>"}), "one-hot"),
        (_obs_box([1, 36, 36], "uint8"), "image Box(1, 36, 36) of uint8"),
        (_obs_box([4, 4]), "wrap the env in gymnasium.wrappers.FlattenObservation"),
        (_obs_box(None), "no readable shape"),
        (_set("action_space", **{":type:": "<class 'gymnasium.spaces.box.Box'>"}), "action space is Box"),
        (_set("action_space", n="five"), "no readable size"),
        (_set("action_space", start="1"), "starts at 1"),
        (_set("action_space", n="4"), "the 4 actions"),
        (_set("policy_kwargs", net_arch=[16, 32]), "not the net_arch [16, 32]"),
    ],
)
def test_refused_metadata(tmp_path, edit, expected):
    assert expected in _refusal(_patched(tmp_path, edit_meta=edit))


def test_refusals_are_listed_at_once(tmp_path):
    edit_act = _set("policy_kwargs", activation_fn="<class 'torch.nn.modules.activation.ELU'>")

    def edit(meta):
        edit_act(meta)
        _set("action_space", **{":type:": "<class 'gymnasium.spaces.box.Box'>"})(meta)

    message = _refusal(_patched(tmp_path, edit_meta=edit))
    assert "action space is Box" in message and "uses ELU" in message


def _put(key, value):
    return lambda sd: sd.__setitem__(key, value)


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        (_put("log_std", torch.zeros(5)), "does not have: log_std"),
        (_put("mlp_extractor.policy_net.1.weight", torch.zeros(16)), "mlp_extractor.policy_net.1"),
        (_put("mlp_extractor.policy_net.0.running_mean", torch.zeros(16)), "expected a Linear layer"),
        (
            _put("features_extractor.cnn.0.weight", torch.zeros(4, 1, 3, 3)),
            "features extractor has parameters",
        ),
        (
            _put("mlp_extractor.shared_net.0.weight", torch.zeros(16, 16)),
            "shared by the actor and the critic",
        ),
        (_put("action_net.weight", torch.zeros(5, 16, dtype=torch.float64)), "action_net.weight is float64"),
        (_put("action_net.bias", torch.tensor([0.0, float("nan"), 0, 0, 0])), "NaN or infinite"),
        (_put("action_net.bias", torch.zeros(4)), "not a Linear layer"),
        (lambda sd: [sd.pop("action_net.weight"), sd.pop("action_net.bias")], "no action_net"),
        (lambda sd: sd.clear(), "no action_net"),
    ],
)
def test_refused_state_dict(tmp_path, edit, expected):
    assert expected in _refusal(_patched(tmp_path, edit_state=edit))


def test_dqn_without_its_q_network_is_refused(tmp_path):
    def edit(sd):
        for key in [k for k in sd if k.startswith("q_net.")]:
            sd.pop(key)

    assert "no q_net.q_net.* layers" in _refusal(_patched(tmp_path, edit_state=edit, source="dqn_relu"))


def test_value_branch_and_target_network_do_not_matter(tmp_path, recorded):
    """NaN in parts that never reach the action are ignored (SB3's predict does not use them either)."""

    def poison(prefixes):
        def edit(sd):
            for key in sd:
                if key.startswith(prefixes):
                    sd[key] = torch.full_like(sd[key], float("nan"))

        return edit

    ppo = _patched(tmp_path, edit_state=poison(("value_net.", "mlp_extractor.value_net.")))
    np.testing.assert_array_equal(
        load_model(ppo).runtime(recorded["obs"]).argmax(1), recorded["ppo_relu_action"]
    )
    dqn = _patched(tmp_path, edit_state=poison(("q_net_target.",)), source="dqn_relu")
    np.testing.assert_array_equal(
        load_model(dqn).runtime(recorded["obs"]).argmax(1), recorded["dqn_relu_action"]
    )


def test_malicious_pickle_is_never_run(tmp_path):
    """Neither the cloudpickles in ``data`` nor a code-running ``policy.pth`` is executed."""
    marker = tmp_path / "pwned"

    class Payload:
        def __reduce__(self):
            return (Path.touch, (marker,))

    members = _members()
    meta = json.loads(members["data"])
    meta["policy_class"][":serialized:"] = __import__("base64").b64encode(pickle.dumps(Payload())).decode()
    members["data"] = json.dumps(meta).encode()
    path = _write(tmp_path / "evil_data.zip", members)
    # read, not run: SB3 would run it, so a pickle naming other classes than the readable copy is refused
    assert "pathlib.Path.touch" in _refusal(path)
    buf = io.BytesIO()
    torch.save({"action_net.weight": Payload()}, buf)
    members["policy.pth"] = buf.getvalue()
    message = _refusal(_write(tmp_path / "evil_pth.zip", members))
    assert "not a weights-only PyTorch state dict" in message
    assert not marker.exists()


@pytest.mark.parametrize(
    ("make", "expected"),
    [
        (lambda d: (d / "m.zip").write_bytes(b"PK\x03\x04 not really"), "not a zip archive"),
        # the tail cut off: the archive's directory is gone (the one of the embedded policy.pth may be found)
        (
            lambda d: (d / "m.zip").write_bytes((DATA / "ppo_relu.zip").read_bytes()[:-200]),
            "not a Stable-Baselines3 model",
        ),
        (
            lambda d: (d / "m.zip").write_bytes((DATA / "ppo_relu.zip").read_bytes()[:5000]),
            "not a zip archive",
        ),
        (
            lambda d: _write(d / "m.zip", {k: v for k, v in _members().items() if k != "policy.pth"}),
            "no 'policy.pth'",
        ),
        (
            lambda d: _write(d / "m.zip", {k: v for k, v in _members().items() if k != "data"}),
            "no 'data' member",
        ),
        (
            lambda d: _write(d / "m.zip", {**_members(), "data": b"{not json"}),
            "not valid JSON (line 1, column 2)",
        ),
        (lambda d: _write(d / "m.zip", {**_members(), "data": b"\xff\xfe"}), "not valid JSON"),
        (lambda d: _write(d / "m.zip", {**_members(), "data": b"[1, 2]"}), "a JSON list, not an object"),
        (lambda d: _write(d / "m.zip", {**_members(), "policy.pth": b"junk"}), "not a weights-only"),
        (lambda d: _write(d / "m.zip", {**_members(), "policy.pth": _tensor_bytes()}), "holds a Tensor"),
    ],
)
def test_damaged_archives(tmp_path, make, expected):
    make(tmp_path)
    assert expected in _refusal(tmp_path / "m.zip")


def _tensor_bytes() -> bytes:
    buf = io.BytesIO()
    torch.save(torch.zeros(3), buf)
    return buf.getvalue()


def test_corrupted_member_is_refused(tmp_path):
    """A flipped byte inside the compressed policy.pth fails the zip's CRC (or inflate): refused."""
    raw = bytearray(_write(tmp_path / "ok.zip", _members()).read_bytes())
    with zipfile.ZipFile(tmp_path / "ok.zip") as z:
        info = z.getinfo("policy.pth")
    start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra)
    raw[start + info.compress_size // 2] ^= 0xFF
    (tmp_path / "bad.zip").write_bytes(bytes(raw))
    assert "member 'policy.pth' cannot be unpacked" in _refusal(tmp_path / "bad.zip")


def test_zip_bomb_is_not_unpacked(tmp_path, monkeypatch):
    members = _members()
    members["data"] = members["data"] + b" " * (1 << 20)  # 1 MiB of padding: compresses to about 1 kB
    path = _write(tmp_path / "bomb.zip", members)
    assert path.stat().st_size < 40_000
    monkeypatch.setattr(sb3_loader, "MAX_DATA_BYTES", 1 << 19)
    assert "member 'data' unpacks to 1058895 bytes, over the 512 KiB allowed" in _refusal(path)


def test_zip_member_larger_than_declared_is_refused(tmp_path, monkeypatch):
    """A member that unpacks to more than its header declares is never read past the declared size."""
    path = _write(tmp_path / "bomb.zip", {**_members(), "data": b" " * (1 << 20)})
    original = zipfile.ZipFile.getinfo

    def lying(self, name):
        info = original(self, name)
        info.file_size = 10
        return info

    monkeypatch.setattr(zipfile.ZipFile, "getinfo", lying)
    monkeypatch.setattr(sb3_loader, "MAX_DATA_BYTES", 1 << 16)
    assert "member 'data' cannot be unpacked (BadZipFile): the archive is damaged" in _refusal(path)


# ---- through the CLI -------------------------------------------------------------------------------------


def test_cli_check_sb3_zip_gives_verdicts():
    path = DATA / "ppo_relu.zip"
    result = runner.invoke(app, ["check", str(path), "--json"])
    assert result.exit_code == 1, result.output  # 0/1/3 by verdict: three of the four properties are violated
    report = json.loads(result.stdout)
    assert report["network"] == "16-16-16-5"
    status = {r["property"]: r["status"] for r in report["results"]}
    assert status == {"theta_up": "sat", "theta_down": "sat", "theta_left": "unsat", "theta_right": "sat"}
    replay = load_model(path).runtime
    for r in report["results"]:
        if r["status"] == "sat":  # the counterexample is the file's own float32 computation
            np.testing.assert_allclose(
                replay(np.array([r["counterexample"]["input"]]))[0], r["counterexample"]["output"]
            )


def test_cli_check_table():
    result = runner.invoke(app, ["check", str(DATA / "dqn_relu.zip"), "--method", "milp"])
    assert result.exit_code in (0, 1, 3), result.output
    assert "dqn_relu.zip" in result.stdout and "theta_up" in result.stdout
    assert "holds" in result.stdout or "violated" in result.stdout


def _one_error_line(args: list[str], *expected: str) -> str:
    result = runner.invoke(app, args)
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert "Traceback" not in result.output and result.stdout == ""
    for text in expected:
        assert text in lines[0], lines[0]
    return lines[0]


def test_cli_refuses_tanh_in_one_line():
    path = str(DATA / "ppo_tanh.zip")
    _one_error_line(["check", path], path, "Tanh", "activation_fn=torch.nn.ReLU")


@pytest.mark.parametrize(
    ("members", "expected"),
    [
        (None, "not a zip archive"),
        ({k: v for k, v in _members().items() if k != "policy.pth"}, "no 'policy.pth' member"),
        ({**_members(), "data": b'{"policy_class": '}, "member 'data' is not valid JSON"),
    ],
)
def test_cli_refuses_broken_zips_in_one_line(tmp_path, members, expected):
    path = tmp_path / "model.zip"
    if members is None:
        path.write_bytes((DATA / "ppo_relu.zip").read_bytes()[:1000])
    else:
        _write(path, members)
    _one_error_line(["check", str(path)], str(path), expected)


# ---- verdicts: two engines agree on an SB3 policy --------------------------------------------------------


@pytest.mark.parametrize("name", fast_and_slow(["ppo_relu", "dqn_relu"], fast={"dqn_relu"}))
def test_milp_and_split_agree(name):
    model = load_model(DATA / f"{name}.zip")
    for prop_path in default_property_paths():
        prop = load_property(prop_path)
        milp = verify(model, prop, VerifyOptions(method="milp", timeout=30))
        split = verify(model, prop, VerifyOptions(method="split", timeout=30))
        assert milp.status in (Status.SAT, Status.UNSAT), (prop_path.name, milp)
        assert milp.status == split.status, (prop_path.name, milp, split)


# ---- live: against SB3 itself (skipped without it) -------------------------------------------------------


def _live_env():
    gym = pytest.importorskip("gymnasium")
    return gym.make("colonverify.env:ColonNav-v0", colon="colon0")


def _live_obs(n: int = 500) -> np.ndarray:
    rng = np.random.default_rng(7)
    return np.vstack([rng.uniform(0, 1, (n, 16)), rng.uniform(-3, 3, (n // 5, 16))]).astype(np.float32)


@pytest.mark.parametrize("name", fast_and_slow(sorted(ACCEPTED), fast=sorted(ACCEPTED)[:1]))
def test_live_committed_fixtures_against_sb3(name):
    sb3 = pytest.importorskip("stable_baselines3")
    algo = {"ppo": sb3.PPO, "a2c": sb3.A2C, "dqn": sb3.DQN}[name.split("_")[0]]
    reference = algo.load(DATA / f"{name}.zip", device="cpu")  # our own fixture: safe to unpickle
    obs = _live_obs()
    expected = reference.predict(obs, deterministic=True)[0]
    model = load_model(DATA / f"{name}.zip")
    np.testing.assert_array_equal(model.runtime(obs).argmax(1), expected)
    np.testing.assert_array_equal(model.network.forward(obs).argmax(1), expected)


LIVE_CONFIGS = {
    "ppo_list": ("PPO", dict(net_arch=[24, 12])),
    "ppo_no_hidden": ("PPO", dict(net_arch=[])),
    "ppo_dict": ("PPO", dict(net_arch=dict(pi=[12, 6], vf=[4]))),
    "ppo_dict_pi_only": ("PPO", dict(net_arch=dict(pi=[8], vf=[]))),
    "ppo_unshared_extractor": ("PPO", dict(net_arch=[8], share_features_extractor=False)),
    "a2c": ("A2C", dict(net_arch=[10, 10, 10])),
    "dqn_explicit_relu": ("DQN", dict(net_arch=[12])),
}


@pytest.mark.parametrize("config", sorted(LIVE_CONFIGS))
def test_live_fresh_models_against_sb3_predict(tmp_path, config):
    sb3 = pytest.importorskip("stable_baselines3")
    algo_name, kwargs = LIVE_CONFIGS[config]
    algo = getattr(sb3, algo_name)
    extra = {"buffer_size": 1} if algo_name == "DQN" else {}
    reference = algo(
        "MlpPolicy", _live_env(), policy_kwargs=dict(activation_fn=torch.nn.ReLU, **kwargs), seed=5, **extra
    )
    with torch.no_grad():  # spread the weights so the argmax varies across observations
        for p in reference.policy.parameters():
            p.mul_(30.0)
    reference.save(tmp_path / "model.zip")
    obs = _live_obs()
    expected = reference.predict(obs, deterministic=True)[0]
    assert len(np.unique(expected)) > 1
    model = load_model(tmp_path / "model.zip")
    np.testing.assert_array_equal(model.runtime(obs).argmax(1), expected)
    np.testing.assert_array_equal(model.network.forward(obs).argmax(1), expected)


def test_live_refusals(tmp_path):
    sb3 = pytest.importorskip("stable_baselines3")
    gym = pytest.importorskip("gymnasium")
    spaces = gym.spaces

    class Images(gym.Env):
        observation_space = spaces.Box(0, 255, (36, 36, 1), dtype=np.uint8)
        action_space = spaces.Discrete(3)

        def reset(self, seed=None, options=None):
            return self.observation_space.sample(), {}

        def step(self, action):
            return self.observation_space.sample(), 0.0, True, False, {}

    class Dicts(Images):
        observation_space = spaces.Dict({"a": spaces.Box(0, 1, (3,)), "b": spaces.Box(0, 1, (2,))})

    cases = {
        "tanh": (
            sb3.PPO("MlpPolicy", _live_env(), policy_kwargs=dict(net_arch=[8])),
            "Tanh activations (SB3's default",
        ),
        "a2c_tanh": (sb3.A2C("MlpPolicy", _live_env(), policy_kwargs=dict(net_arch=[8])), "uses Tanh"),
        "cnn": (sb3.PPO("CnnPolicy", Images(), n_steps=8, batch_size=8), "CnnPolicy"),
        "dict": (sb3.PPO("MultiInputPolicy", Dicts(), n_steps=8, batch_size=8), "MultiInputPolicy"),
        "sac": (sb3.SAC("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[8]), buffer_size=1), "SAC"),
        "dqn_silu": (
            sb3.DQN("MlpPolicy", _live_env(), policy_kwargs=dict(activation_fn=torch.nn.SiLU), buffer_size=1),
            "uses SiLU",
        ),
    }
    for name, (reference, expected) in cases.items():
        reference.save(tmp_path / f"{name}.zip")
        assert expected in _refusal(tmp_path / f"{name}.zip"), name


# What SB3's load applies beyond the readable copies (found by a red-team pass): each made a wrong holds or
# a traceback before.


def test_variables_sb3_writes_onto_the_model_at_load_are_refused(tmp_path):
    """SB3 sets every entry of pytorch_variables.pth onto the model after policy.pth: here it would move
    the action logits; an empty one (what PPO/A2C/DQN save) is fine."""
    members = _members()
    buf = io.BytesIO()
    torch.save({"policy.action_net.bias": torch.tensor([0.0, 10.0, 0.0, 0.0, 0.0])}, buf)
    members["pytorch_variables.pth"] = buf.getvalue()
    message = _refusal(_write(tmp_path / "vars.zip", members))
    assert "pytorch_variables.pth" in message and "policy.action_net.bias" in message
    assert torch.load(io.BytesIO(_members()["pytorch_variables.pth"]), weights_only=True) == {}
    assert load_model(DATA / "ppo_relu.zip").network.describe() == "16-16-16-5"


def test_a_pickle_naming_another_activation_than_its_readable_copy_is_refused(tmp_path):
    """SB3 builds the policy from the ':serialized:' cloudpickle, not from the readable activation_fn."""

    def edit(meta):
        kwargs = {"activation_fn": torch.nn.Tanh, "net_arch": [16, 16]}
        meta["policy_kwargs"][":serialized:"] = __import__("base64").b64encode(pickle.dumps(kwargs)).decode()

    message = _refusal(_patched(tmp_path, edit_meta=edit))
    assert "torch.nn.modules.activation.Tanh" in message and "ReLU" in message


def test_the_fixtures_pickles_name_what_their_readable_copies_say():
    """The opcode reader on what SB3 really writes: the policy class, ReLU and its optimiser, the spaces."""
    meta = json.loads(_members()["data"])
    b64 = __import__("base64").b64decode
    assert sb3_loader._pickle_globals(b64(meta["policy_class"][":serialized:"])) == {
        ("stable_baselines3.common.policies", "ActorCriticPolicy")
    }
    kwargs = sb3_loader._pickle_globals(b64(meta["policy_kwargs"][":serialized:"]))
    assert ("torch.nn.modules.activation", "ReLU") in kwargs
    space = sb3_loader._pickle_globals(b64(meta["observation_space"][":serialized:"]))
    assert ("gymnasium.spaces.box", "Box") in space


@pytest.mark.parametrize("index", ["00", "\u0662", "\u00b2", "9" * 5000])
def test_a_layer_index_a_sequential_cannot_have_is_refused(tmp_path, index):
    """'00' would replace layer 0, an Arabic-Indic or superscript digit passed str.isdigit (the latter then
    crashed int()), 5000 digits crashed int() too: all are keys SB3's strict load refuses."""

    def edit(state):
        state[f"mlp_extractor.policy_net.{index}.weight"] = state["mlp_extractor.policy_net.0.weight"].clone()
        state[f"mlp_extractor.policy_net.{index}.bias"] = state["mlp_extractor.policy_net.0.bias"].clone()

    message = _refusal(_patched(tmp_path, edit_state=edit))
    assert "does not have" in message and len(message) < 400


def test_a_tensor_without_values_and_a_layer_of_no_neurons_are_refused(tmp_path):
    def meta_tensor(state):
        state["action_net.bias"] = torch.empty(5, device="meta")

    assert "no values" in _refusal(_patched(tmp_path, edit_state=meta_tensor))

    def no_neurons(state):
        state["mlp_extractor.policy_net.2.weight"] = torch.zeros(0, 16)
        state["mlp_extractor.policy_net.2.bias"] = torch.zeros(0)
        state["action_net.weight"] = torch.zeros(5, 0)

    def no_arch(meta):
        meta["policy_kwargs"].pop("net_arch", None)

    assert "nonzero width" in _refusal(_patched(tmp_path, edit_meta=no_arch, edit_state=no_neurons))


def test_logits_the_softmax_cannot_tell_apart_are_not_a_holds(tmp_path):
    """SB3 picks argmax(Categorical(logits).probs): logits 2**-30 apart get equal float32 probabilities and
    the lower index wins, so "never up" (action 1) must not hold although its logit is below action 2's,
    even at a tolerance far below the probabilities' rounding."""

    def tie(state):
        for key in list(state):
            if key.startswith(("mlp_extractor.policy_net", "action_net")):
                state[key] = torch.zeros_like(state[key])
        state["action_net.bias"] = torch.tensor([-100.0, 0.0, 2.0**-30, -100.0, -100.0])

    model = load_model(_patched(tmp_path, edit_state=tie))
    logits = torch.as_tensor(model.runtime(np.full((1, 16), 0.9)), dtype=torch.float32)
    assert int(torch.distributions.Categorical(logits=logits).probs.argmax(1)) == 1  # SB3: up
    prop = load_property(next(p for p in default_property_paths() if p.stem == "theta_up"))
    verdict = verify(model, prop, VerifyOptions(tolerance=1e-12, timeout=10))
    assert verdict.status is not Status.UNSAT
