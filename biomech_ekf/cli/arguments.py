"""Argument types shared by the ``biomech-ekf`` subcommands."""

from __future__ import annotations

import argparse


def window_argument(text: str) -> tuple[float, float]:
    """'START:END' in seconds from the start of the bag."""
    try:
        start, end = (float(v) for v in text.split(":"))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"'{text}' is not START:END in seconds") from exc
    if not end > start:
        raise argparse.ArgumentTypeError(f"window '{text}' ends before it starts")
    return start, end
