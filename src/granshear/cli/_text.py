"""Module docstrings as plain ``--help`` text: no reStructuredText markup, no notes to
developers."""

from __future__ import annotations

import argparse
import math
import re

__all__ = ["plain", "positive_float", "seed_int"]


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0 (the error names the value; argparse adds the flag)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be finite and > 0, got {text!r}")
    return v


#: the largest seed taken: every random generator here (numpy's, LAMMPS' through it) is
#: reproducible from one of these
MAX_SEED = 2**32 - 1


def seed_int(text: str) -> int:
    """argparse type: a random seed, an integer in [0, MAX_SEED] (``--seed -1`` was an
    internal "ValueError: expected non-negative integer" in every command taking one)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if not 0 <= v <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"must be an integer in [0, {MAX_SEED}] (any one "
                                         f"gives a reproducible run), got {text!r}")
    return v


def plain(doc: str | None) -> str:
    """``doc`` without ``literal`` quotes, :role:`targets` and "Registered by" lines."""
    text = doc or ""
    text = re.sub(r":[a-z]+:`~?([^`]+)`", r"\1", text)
    text = text.replace("``", "")
    lines = [ln for ln in text.splitlines() if "Registered by" not in ln]
    return "\n".join(lines).strip()


def err_text(x, spec: str = ".2g") -> str:
    """A standard error for the terminal: ``"not determined"`` for None, NaN or inf."""
    return "not determined" if x is None or not math.isfinite(x) else f"{x:{spec}}"
