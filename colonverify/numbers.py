"""How numbers are shown to people: rounded in the direction that keeps them true (a lower bound down,
an upper bound up, never a nonzero share as ``0%``). Human output only: JSON and CSV carry full values.
"""

from __future__ import annotations

import decimal
import math


def format_margin(margin: float | None) -> str:
    """A verdict's margin with its sign and three significant digits ('' when unknown)."""
    if margin is None or not math.isfinite(margin):
        return ""
    return f"{margin:+.3g}"


def significant(value: float, digits: int = 3) -> str:
    """``value`` with ``digits`` significant digits (``-0.00048``, ``0.0312``, ``12.3``): a nonzero value is
    never shown as 0, and zero never as ``-0``."""
    if value == 0:
        return "0"
    text = f"{value:.{digits}g}"
    if "e" in text:  # 1e-05: the plain decimal reads better in a table, and it is not much longer
        exponent = int(text.split("e")[1])
        text = f"{value:.{max(0, digits - 1 - exponent)}f}" if -7 <= exponent < digits else text
    return text


SHARES = ("success_rate", "normalized_distance")
"""Metrics that are fractions in [0, 1] (``fixed(..., share=True)``)."""


def fixed(value: float, digits: int, share: bool = False) -> str:
    """``value`` with ``digits`` decimals, never shown as a round number it is not: a positive value as
    ``<0.001`` rather than ``0.000``, and a ``share`` (a fraction in [0, 1]) below 1 rounded down, so
    0.99971 is ``0.999``, not ``1.000`` (the end reached, every episode a success)."""
    if not math.isfinite(value):
        return f"{value}"
    step = 10.0**-digits
    text = f"{value:.{digits}f}"
    if 0 < value < step / 2:
        return f"<{step:.{digits}f}"
    if share and value < 1 and float(text) >= 1:
        return f"{math.floor(value / step) * step:.{digits}f}"
    return text


def percent_floor(value: float) -> str:
    """A lower bound on a fraction as a percentage, never rounded up: 0.99971 -> ``99.971%`` (not 100%),
    0.00002 -> ``0.002%`` (not 0%); exactly 0 and 1 are ``0%`` and ``100%``."""
    return _percent(value, "ROUND_FLOOR")


def percent_ceil(value: float) -> str:
    """An upper bound on a fraction as a percentage, never rounded down (``percent_floor``'s mirror)."""
    return _percent(value, "ROUND_CEILING")


def _percent(value: float, rounding: str) -> str:
    """``value`` (its shortest decimal form) in percent, rounded in direction ``rounding`` to one decimal,
    or to two significant digits of the value or of its distance to 100% where one decimal shows neither."""
    if not math.isfinite(value):
        return "?"
    if value <= 0.0:
        return "0%"
    if value >= 1.0:
        return "100%"
    p = decimal.Decimal(repr(float(value))) * 100
    digits = max(1, 1 - (p.adjusted()), 1 - (100 - p).adjusted())  # adjusted(): the decimal exponent
    text = format(p.quantize(decimal.Decimal(1).scaleb(-digits), rounding=rounding), "f")
    whole, _, decimals = text.partition(".")
    return f"{whole}.{decimals.rstrip('0') or '0'}%"


def format_seconds(seconds: float | None) -> str:
    """A duration for people: two significant digits below 10 s (0.033, 2.5), whole seconds above; a
    positive time is never shown as 0."""
    if seconds is None or not math.isfinite(seconds):
        return "-"
    if seconds >= 10:
        return f"{seconds:.0f}"
    if seconds <= 0:
        return "0"
    return f"{seconds:.2g}" if seconds >= 1e-4 else "<0.0001"
