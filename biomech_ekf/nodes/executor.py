"""The executor ``fusion_node``'s ``main()`` spins, and the workaround it needs on Jazzy.

:func:`make_executor` picks rclpy's ``EventsExecutor`` (the default) or the
SingleThreadedExecutor (``BIOMECH_EKF_EXECUTOR=single``); :func:`spin` spins either until the
context shuts down. The test harness (``test/ros_harness.py``) spins its nodes the same way.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.task import Future

from biomech_ekf.errors import ConfigError

#: ``BIOMECH_EKF_EXECUTOR=single`` runs main() on rclpy's SingleThreadedExecutor instead.
EXECUTOR_ENV = "BIOMECH_EKF_EXECUTOR"
SPIN_SLICE_S = 1.0


def make_executor(context: Any = None, kind: str | None = None) -> Any:
    """rclpy's ``EventsExecutor`` (``kind`` "events", the default), else a SingleThreadedExecutor.

    The SingleThreadedExecutor costs about 120 µs of CPU per message in Python (wait set rebuilt,
    ready entities sorted out, a task per callback): 0.33 of a core at the full body's 2700
    messages/s. The EventsExecutor dispatches from the rmw listener callbacks in C++ (about 30 µs
    per message; idle, 0.02 instead of 0.08 of a core). The SingleThreadedExecutor also takes one
    message per ready subscription per wait, whatever their rates: near its capacity the IMU topics
    fall behind the marker topic and their samples come after ``alignment.max_delay_s`` (late,
    counted, dropped). Measured on the rigid body through DDS at twice its rates, node and player in
    one process (``test_fusion_node.py``'s end-to-end test): the IMU 68–164 ms behind the markers
    (median) in 4 of 6 runs, 18–83 % of its samples late; on the EventsExecutor 3–5 ms, 0 late in 11
    runs. A node composed into a SingleThreadedExecutor needs that headroom, or a larger
    ``max_delay_s``. (The EventsExecutor is rclpy's experimental one: spun by it, that test once saw
    the marker topic held back ~0.7 s in a full suite run; not understood.) ``kind`` defaults to the environment
    variable ``BIOMECH_EKF_EXECUTOR`` ("single" selects the SingleThreadedExecutor); an rclpy
    without the EventsExecutor falls back to the SingleThreadedExecutor.
    """
    kind = (kind or os.environ.get(EXECUTOR_ENV) or "events").strip().lower()
    if kind == "events":
        try:
            from rclpy.experimental import EventsExecutor
        except ImportError:
            pass
        else:
            return EventsExecutor(context=context)
    elif kind != "single":
        raise ConfigError(f"{EXECUTOR_ENV} = {kind!r}: use 'events' or 'single'")
    return SingleThreadedExecutor(context=context)


def spin(executor: Any, context: Any = None, stopped: Callable[[], bool] | None = None) -> None:
    """Spin ``executor`` until ``context`` (default: rclpy's) shuts down or ``stopped()`` is true.

    Jazzy's EventsExecutor (rclpy 7.1) dispatches nothing when spun *without* a timeout
    (``spin()``, ``spin_once()``, ``spin_until_future_complete(f)``): it busy-waits and holds the
    GIL, so the node receives nothing, its timers never fire and SIGINT is ignored. Spun in
    slices with a timeout it works, hence the loop (its own SIGINT / SIGTERM handler ends the
    slice and shuts the context down).
    """
    if isinstance(executor, SingleThreadedExecutor):
        executor.spin()
        return
    context = context or rclpy.get_default_context()
    while context.ok() and not (stopped is not None and stopped()):
        executor.spin_until_future_complete(Future(), SPIN_SLICE_S)
