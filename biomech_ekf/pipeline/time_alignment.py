"""Stamp-ordered release of measurements from several asynchronous sources.

Filtering uses header stamps, never arrival time. A measurement is released once every
*active* source has reached its stamp, or ``max_delay_s`` after it arrived, whichever comes
first. A source is active while it has sent something within ``sensor_timeout_s`` (of arrival
time); a silent source stops holding the others back. A measurement older than what was
already released is *late*: it is rejected and counted, never reordered silently.

Clock jumps: the arrival clock going back by more than ``clock_jump_s`` (a looped bag,
``use_sim_time``) is one at once. A source's own stamps jumping, back by more than
``clock_jump_s`` or ahead of its arrival time by more than ``sensor_timeout_s``, is one only once
``jump_confirm_messages`` of its messages in a row agree: until then each is rejected as late (a
single message stamped 0 or a century ahead must not reset the filter). The caller is told of a
confirmed jump, so it can reset.
"""

from __future__ import annotations

import heapq
import itertools
from dataclasses import dataclass, field
from typing import Generic, TypeVar

from biomech_ekf.errors import ConfigError

T = TypeVar("T")


@dataclass(frozen=True)
class AlignmentConfig:
    """Tunables of the time alignment (seconds)."""

    max_delay_s: float = 0.1
    sensor_timeout_s: float = 0.5
    clock_jump_s: float = 1.0
    smooth_lagged_data: bool = False  # insert late measurements by re-filtering from history
    history_length_s: float = 0.5  # how far back smooth_lagged_data reaches
    jump_confirm_messages: int = 3  # messages of a source in a row past a jump that make it a clock jump

    def __post_init__(self) -> None:
        for name in ("max_delay_s", "sensor_timeout_s", "clock_jump_s", "history_length_s"):
            value = getattr(self, name)
            if not value > 0.0:
                raise ConfigError(f"alignment {name} = {value}: must be a positive number of seconds.")
        if self.jump_confirm_messages < 1:
            raise ConfigError(
                f"alignment jump_confirm_messages = {self.jump_confirm_messages}: must be at least 1 message."
            )


@dataclass
class PushResult(Generic[T]):
    """What a push did: measurements now released in stamp order, and what was refused."""

    released: list[tuple[str, T]] = field(default_factory=list)
    late: bool = False
    clock_jump: bool = False  # a confirmed jump: the caller resets
    stamp_jump: str = ""  # "backwards" or "forwards" when the stamp jumped (confirmed or rejected as late)


@dataclass
class SourceState:
    """Bookkeeping of one source."""

    last_stamp_s: float = float("-inf")
    last_arrival_s: float = float("-inf")
    received: int = 0
    late: int = 0
    jumped: int = 0  # messages in a row past a stamp jump, not yet confirmed


class TimeAligner(Generic[T]):
    """Buffer that releases (source, item) pairs in header-stamp order."""

    def __init__(self, config: AlignmentConfig) -> None:
        self.config = config
        self.sources: dict[str, SourceState] = {}
        self._heap: list[tuple[float, int, int, float, str, T]] = []
        self._sequence = itertools.count()
        self.released_until_s = float("-inf")
        self.now_s = float("-inf")

    def clear(self) -> None:
        """Drop everything buffered and forget the released time (after a reset)."""
        self._heap.clear()
        self.released_until_s = float("-inf")
        self.now_s = float("-inf")  # the arrival clock may have jumped back too (looped bag, sim time)
        for state in self.sources.values():
            state.last_stamp_s = float("-inf")
            state.last_arrival_s = float("-inf")
            state.jumped = 0

    @property
    def buffered(self) -> int:
        return len(self._heap)

    def push(
        self, source: str, stamp_s: float, arrival_s: float, item: T, last_at_stamp: bool = False
    ) -> PushResult[T]:
        """Add one measurement; returns what this arrival releases.

        ``last_at_stamp``: among measurements of one stamp, release this one after the others
        (a marker frame, whose estimate must include the IMU samples of its own instant).
        """
        result: PushResult[T] = PushResult()
        state = self.sources.setdefault(source, SourceState())
        state.received += 1
        # A jump is the arrival clock going back, or a source's own stamps jumping (confirmed by
        # the source's next messages): a source merely lagging behind the others (overload,
        # transport delay) is late, not a jump.
        cfg = self.config
        if arrival_s < self.now_s - cfg.clock_jump_s:
            result.clock_jump, result.stamp_jump = True, "backwards"
            return result
        if stamp_s < state.last_stamp_s - cfg.clock_jump_s:
            result.stamp_jump = "backwards"
        elif stamp_s - state.last_stamp_s > arrival_s - state.last_arrival_s + cfg.sensor_timeout_s:
            result.stamp_jump = "forwards"
        if result.stamp_jump:
            state.jumped += 1
            if state.jumped >= cfg.jump_confirm_messages:
                result.clock_jump = True
            else:
                state.late += 1
                result.late = True
            return result
        state.jumped = 0
        if stamp_s < self.released_until_s:
            state.late += 1
            result.late = True
            return result
        state.last_stamp_s = max(state.last_stamp_s, stamp_s)
        state.last_arrival_s = arrival_s
        self.now_s = max(self.now_s, arrival_s)
        heapq.heappush(self._heap, (stamp_s, int(last_at_stamp), next(self._sequence), arrival_s, source, item))
        result.released = self.poll(self.now_s)
        return result

    def active_sources(self, now_s: float) -> list[str]:
        """Sources heard from within the timeout."""
        return [
            name for name, state in self.sources.items() if now_s - state.last_arrival_s <= self.config.sensor_timeout_s
        ]

    def silent_sources(self, now_s: float) -> list[str]:
        """Sources that were heard from once but are now past the timeout."""
        return [
            name
            for name, state in self.sources.items()
            if state.received and now_s - state.last_arrival_s > self.config.sensor_timeout_s
        ]

    def poll(self, now_s: float) -> list[tuple[str, T]]:
        """Release what is ready at arrival-clock time ``now_s`` (call from a timer too)."""
        self.now_s = max(self.now_s, now_s)
        active = self.active_sources(self.now_s)
        horizon = min((self.sources[s].last_stamp_s for s in active), default=float("inf"))
        released = []
        while self._heap:
            stamp_s, _, _, arrival_s, source, item = self._heap[0]
            if stamp_s > horizon and self.now_s - arrival_s < self.config.max_delay_s:
                break
            heapq.heappop(self._heap)
            self.released_until_s = max(self.released_until_s, stamp_s)
            released.append((source, item))
        return released

    def flush(self) -> list[tuple[str, T]]:
        """Release everything buffered (end of a recording)."""
        released = []
        while self._heap:
            stamp_s, _, _, _, source, item = heapq.heappop(self._heap)
            self.released_until_s = max(self.released_until_s, stamp_s)
            released.append((source, item))
        return released
