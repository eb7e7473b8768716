"""The simulator computes what it computed before its speed work: golden rollouts, batch independence.

``tests/data/sim_golden.npz`` was recorded (``tests/env/golden_sim.py``) from the simulator as it was
before the kernels were optimised for issue 13 (commit b2c71cd). Replaying its actions must reproduce
every observation, reward, termination, truncation, cost, contact, final observation and episode total,
and (every 5 steps) the tips' position, heading, progress, distances and counters. The comparison is
exact (``assert_array_equal``, no tolerance): the optimised kernels evaluate the same floating-point
expressions per ray and per sphere as the old ones, and numba without fastmath neither reassociates nor
fuses them, so any difference is a change of what the simulator computes, not rounding.
"""

from __future__ import annotations

import numpy as np
import pytest
from golden_sim import FIELDS, GOLDEN, RUNS, rollout

from colonverify.env.config import EnvConfig
from colonverify.env.geometry import make_colon
from colonverify.env.simulator import Simulator


@pytest.fixture(scope="module")
def golden() -> dict[str, np.ndarray]:
    with np.load(GOLDEN) as data:
        return dict(data)


@pytest.mark.parametrize("name", list(RUNS))
def test_rollout_equals_the_golden_file(golden, name):
    got = rollout(name, actions=golden[f"{name}/actions"])
    for field in FIELDS:
        np.testing.assert_array_equal(got[field], golden[f"{name}/{field}"], err_msg=f"{name}/{field}")


def test_golden_rollouts_cover_the_interesting_cases(golden):
    """The file exercises contacts, terminations, truncations (and so auto-resets) and saturated cells."""
    assert sum(golden[f"{n}/terminated"].sum() for n in RUNS) > 0
    assert sum(golden[f"{n}/truncated"].sum() for n in RUNS) > 0
    for name in RUNS:
        assert 0.1 < golden[f"{name}/contact"].mean() < 0.9
        assert (golden[f"{name}/obs"] >= 1.0).any() and (golden[f"{name}/obs"] < 0.05).any()


def _run(sims, rng_seeds, actions):
    """Step each simulator with its slice of ``actions``, resetting finished tips from its own generator."""
    rngs = [np.random.default_rng(s) for s in rng_seeds]
    for sim, rng in zip(sims, rngs):
        sim.reset_tips(np.arange(sim.num_tips), rng)
    rows = []
    for a in actions:
        start, parts = 0, []
        for sim, rng in zip(sims, rngs):
            r = sim.step(a[start : start + sim.num_tips])
            start += sim.num_tips
            part = [r.obs, r.reward, r.cost, r.contact, r.terminated, r.truncated, sim.pos.copy()]
            done = np.flatnonzero(r.terminated | r.truncated)
            sim.reset_tips(done, rng)
            part.append(sim.observe())
            parts.append(part)
        rows.append([np.concatenate(col) for col in zip(*parts)])
    return [np.stack(col) for col in zip(*rows)]


@pytest.mark.parametrize("name", ["colon1", "colon3"])
def test_a_tip_row_does_not_depend_on_the_other_tips(name):
    """The rows of a 64-tip simulator equal two 32-tip simulators stepped with the same actions, bit for bit.

    The two halves draw their start states from their own generators in both set-ups (the 64-tip
    simulator resets each half's tips from that half's generator), so only the batching differs.
    """
    colon, config = make_colon(name), EnvConfig(max_steps=40)
    actions = np.random.default_rng(7).integers(0, 5, (100, 64))
    halves = [Simulator(colon, config, 32), Simulator(colon, config, 32)]
    split = _run(halves, [1, 2], actions)

    whole = Simulator(colon, config, 64)
    rngs = [np.random.default_rng(1), np.random.default_rng(2)]
    whole.reset_tips(np.arange(32), rngs[0])
    whole.reset_tips(np.arange(32, 64), rngs[1])
    rows = []
    for a in actions:
        r = whole.step(a)
        row = [r.obs, r.reward, r.cost, r.contact, r.terminated, r.truncated, whole.pos.copy()]
        done = np.flatnonzero(r.terminated | r.truncated)
        whole.reset_tips(done[done < 32], rngs[0])
        whole.reset_tips(done[done >= 32], rngs[1])
        row.append(whole.observe())
        rows.append(row)
    joint = [np.stack(col) for col in zip(*rows)]
    assert joint[4].any() or joint[5].any()  # some episodes ended, so resets were batched too
    for a, b in zip(joint, split):
        np.testing.assert_array_equal(a, b)
