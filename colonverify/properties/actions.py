"""The only place where "the policy picks action a" becomes output constraints.

The policy acts by ``argmax`` of its scores. "Action a is picked" is taken as ``y_a >= y_j`` for every
``j != a`` (ties count as picking a, the conservative reading), i.e. the polytope ``y_j - y_a <= 0``.
"""

from __future__ import annotations

import re
from typing import Any

import numpy as np

from colonverify.observation import ACTION_NAMES, SIDES
from colonverify.properties.property import HalfSpaces, Property


def action_index(name: str | int, n_outputs: int = len(ACTION_NAMES)) -> int:
    """Resolve an action given as a name (``"up"``), an ``a1``-style label or an index.

    Raises:
        ValueError: for an unknown name or an index outside ``0..n_outputs-1``.
    """
    if isinstance(name, bool) or not isinstance(name, (int, str)):
        raise ValueError(f"unknown action {name!r} (an action is a name, a0..a{n_outputs - 1} or an index)")
    if isinstance(name, int):
        idx = name
    else:
        key = name.strip().lower()
        if key in ACTION_NAMES:
            idx = ACTION_NAMES.index(key)
        elif key.startswith("a") and key[1:].isdigit():
            idx = int(key[1:])
        elif key.isdigit():
            idx = int(key)
        else:
            raise ValueError(
                f"unknown action {name!r} (use one of {', '.join(ACTION_NAMES)} or a0..a{n_outputs - 1})"
            )
    if not 0 <= idx < n_outputs:
        raise ValueError(f"action {name!r} is outside the network's {n_outputs} outputs")
    return idx


def picks_action(action: int, n_outputs: int) -> HalfSpaces:
    """Outputs for which ``argmax`` may choose ``action``: ``y_j - y_action <= 0`` for all ``j != action``."""
    others = [j for j in range(n_outputs) if j != action]
    A = np.zeros((len(others), n_outputs))
    A[np.arange(len(others)), others] = 1.0
    A[:, action] = -1.0
    return HalfSpaces(A, np.zeros(len(others)))


def forbidden_action_indices(prop: Property) -> tuple[int, ...]:
    """The actions a property forbids when every unsafe set is "the policy picks action a"
    (``picks_action``), in order of first appearance; empty for any other output constraint."""
    found: dict[int, None] = {}
    for region in prop.regions:
        for hs in region.unsafe:
            k = next((a for a in range(prop.n_outputs) if hs.same_as(picks_action(a, prop.n_outputs))), None)
            if k is None:
                return ()
            found[k] = None
    return tuple(found)


def presentation_key(prop: Property) -> tuple[int, tuple[Any, ...]]:
    """Where a property goes in a list of them: colon action properties in the paper's side order (up,
    down, left, right: ``SIDES``), then every other property by natural name order (``prop_2`` before
    ``prop_10``)."""
    forbidden = forbidden_action_indices(prop)
    rank = len(SIDES)
    if forbidden and prop.n_outputs == len(ACTION_NAMES):
        names = [ACTION_NAMES[k] for k in forbidden]
        rank = min((SIDES.index(n) for n in names if n in SIDES), default=len(SIDES))
    parts = re.split(r"(\d+)", prop.name)
    natural = tuple((0, int(t), "") if t.isdigit() else (1, 0, t) for t in parts if t)
    return rank, natural
