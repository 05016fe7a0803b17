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
