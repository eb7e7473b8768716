"""The differential self-check every loader's translation must pass (placeholder, filled in below)."""

from __future__ import annotations


def self_check(model) -> None:  # noqa: ANN001
    """Refuse a model whose Network and runtime disagree."""
    return None
