"""Argument types shared by the ``biomech-ekf`` subcommands."""

from __future__ import annotations

import argparse
import re
from collections.abc import Sequence

from biomech_ekf.calibration.windows import TimeWindow
from biomech_ekf.errors import CalibrationError

#: Options whose value is a window; ``-2:-1`` (from the bag end) must reach them as a value.
WINDOW_OPTIONS = ("--static", "--functional", "--time-offsets")
_WINDOW_TEXT = re.compile(r"^-?[0-9.eE+-]*:-?[0-9.eE+-]*$")


def window_argument(text: str) -> tuple[float, float]:
    """'START:END' in seconds from the start of the bag."""
    try:
        start, end = (float(v) for v in text.split(":"))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"'{text}' is not START:END in seconds") from exc
    if not end > start:
        raise argparse.ArgumentTypeError(f"window '{text}' ends before it starts")
    return start, end


DISCOVERY_PAUSE_S = 0.5  # play without --wait-subscribers: the pause before the first message
WAIT_TIMEOUT_S = 30.0  # play --wait-subscribers: how long to wait at most (default)


def add_wait_arguments(parser: argparse.ArgumentParser) -> None:
    """``--wait-subscribers N`` and ``--wait-timeout S`` of ``play`` and ``biomech-ekf play``."""
    parser.add_argument(
        "--wait-subscribers",
        type=int,
        default=0,
        metavar="N",
        help="wait until N subscriptions matched the marker topic before the first message (default 0: "
        f"a {DISCOVERY_PAUSE_S:g} s pause)",
    )
    parser.add_argument(
        "--wait-timeout",
        type=float,
        default=WAIT_TIMEOUT_S,
        metavar="S",
        help=f"give up waiting for subscribers after S seconds (default {WAIT_TIMEOUT_S:g})",
    )


def calibration_window_argument(text: str) -> TimeWindow:
    """'START:END' in seconds from the bag start; negative from the bag end; or header stamps
    (see :class:`~biomech_ekf.calibration.windows.TimeWindow`)."""
    try:
        return TimeWindow.parse(text)
    except CalibrationError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


def join_negative_windows(argv: Sequence[str]) -> list[str]:
    """``--static -2:-1`` → ``--static=-2:-1``: argparse takes a value starting with '-' that is
    no plain negative number for an option, and would refuse the window."""
    out: list[str] = []
    for token in argv:
        if out and out[-1] in WINDOW_OPTIONS and token.startswith("-") and _WINDOW_TEXT.match(token):
            out[-1] = f"{out[-1]}={token}"
        else:
            out.append(token)
    return out
