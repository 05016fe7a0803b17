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

One clock for all: a confirmed stamp jump is put to the vote of the other sources heard within
``sensor_timeout_s``. A source *moved* with it when its own stamps jumped by the same offset
(within ``max(clock_jump_s, sensor_timeout_s)``); it *stayed* when it delivered a message on its
old clock more than ``max_delay_s`` after the jump began (what was in transit before the jump is
no vote); otherwise it is not yet known. More than half of the sources moved (the jumping one
counted): a clock jump, reset. More than half stayed: the jumping source's clock *disagrees*
with the others; its messages are rejected (``clock_disagrees``) while its stamps stay off, and
it no longer holds the release back; the filter goes on with the others. A tie with every source
known: the side of the reference source (the markers) wins, a clock jump when it is on neither.
Not yet known: the message is rejected as a stamp jump, and the next one votes again. The sources
that did not move with a clock jump are carried over to the new clock
(:meth:`TimeAligner.carry_over`): a message of theirs stamped on the old clock (still in transit,
or a source left on it) is then a stamp jump of its own, rejected as late or by the same vote.
"""

from __future__ import annotations

import heapq
import itertools
import math
from dataclasses import dataclass, field
from typing import Generic, TypeVar

from biomech_ekf.errors import ConfigError

T = TypeVar("T")


#: How the IMU clock search puts IMUs on clocks (pipeline/imu_clock.py): by their shared stamps, or all on one.
IMU_CLOCK_GROUPS = ("stamps", "one")


@dataclass(frozen=True)
class AlignmentConfig:
    """Tunables of the time alignment (seconds)."""

    max_delay_s: float = 0.1
    sensor_timeout_s: float = 0.5
    clock_jump_s: float = 1.0
    smooth_lagged_data: bool = False  # insert late measurements by re-filtering from history
    history_length_s: float = 0.5  # how far back smooth_lagged_data reaches
    jump_confirm_messages: int = 3  # messages of a source in a row past a jump that make it a clock jump
    # IMU samples stamped within this of the first of a group are one update (Pipeline._process_imus;
    # 0: one update per distinct stamp). 3 ms: synchronised IMUs up to 333 Hz are never fused;
    # unsynchronised ones, or faster, are (one kinematics pass per window, not per stamp).
    imu_window_s: float = 0.003
    # Each IMU's first sample stamped up to this after a marker frame, when nearer to it than the IMU's
    # previous one, joins the frame's update (Pipeline._FrameFollowers); the frame is released with the
    # samples up to it (TimeAligner._lookahead_reached). 5 ms: the nearest sample at IMU rates from 100 Hz.
    imu_after_frame_s: float = 0.005
    # While no IMU has a time_offset_s of its own: windows of this much marker time in which the IMU
    # clock's offset is estimated (every window with movement at first, then one in five, for the whole
    # session: pipeline/imu_clock.py; 0 = off), and the smallest offset applied.
    imu_clock_window_s: float = 2.0
    imu_clock_min_offset_s: float = 0.001
    # "stamps": IMUs sharing their stamps are one system on one clock, each found apart (those sharing
    # their stamps with no other are on one clock together); "one": every IMU on one clock.
    imu_clock_groups: str = "stamps"
    # Each IMU's header stamps over this much time fitted to a line against its sample count, and a
    # stamp jittered off it (a driver stamping at arrival) replaced by the line's (stamp_dejitter.py);
    # a regular clock's stamps pass as they came. 0 = off.
    imu_dejitter_window_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("max_delay_s", "sensor_timeout_s", "clock_jump_s", "history_length_s"):
            value = getattr(self, name)
            if not value > 0.0:
                raise ConfigError(f"alignment {name} = {value}: must be a positive number of seconds.")
        if not 0.0 <= self.imu_window_s < self.max_delay_s:
            raise ConfigError(
                f"alignment imu_window_s = {self.imu_window_s}: must be >= 0 s (0: one IMU update per stamp) and "
                f"below max_delay_s ({self.max_delay_s} s); e.g. 0.004 fuses the samples of 4 ms in one update."
            )
        if not 0.0 <= self.imu_after_frame_s < self.max_delay_s:
            raise ConfigError(
                f"alignment imu_after_frame_s = {self.imu_after_frame_s}: must be >= 0 s (0: a marker frame's "
                f"estimate has only the IMU samples up to its stamp) and below max_delay_s ({self.max_delay_s} s); "
                "e.g. 0.005 puts the IMU sample nearest each frame into its estimate at IMU rates from 100 Hz."
            )
        if not (self.imu_clock_window_s == 0.0 or 1.0 <= self.imu_clock_window_s <= 60.0):
            raise ConfigError(
                f"alignment imu_clock_window_s = {self.imu_clock_window_s}: must be 0 (off) or 1-60 s of marker "
                "time; e.g. 2 estimates the IMU clock's offset from the first 2 s of movement."
            )
        if not 0.0 <= self.imu_clock_min_offset_s < 1.0:
            raise ConfigError(
                f"alignment imu_clock_min_offset_s = {self.imu_clock_min_offset_s}: must be in [0, 1) s; "
                "e.g. 0.001 leaves an IMU clock less than 1 ms off the markers' as stamped."
            )
        if not (self.imu_dejitter_window_s == 0.0 or 0.2 <= self.imu_dejitter_window_s <= 60.0):
            raise ConfigError(
                f"alignment imu_dejitter_window_s = {self.imu_dejitter_window_s}: must be 0 (off) or 0.2-60 s; "
                "e.g. 1.0 fits each IMU's stamps of the last second to its sample clock."
            )
        if self.imu_clock_groups not in IMU_CLOCK_GROUPS:
            raise ConfigError(
                f"alignment imu_clock_groups = {self.imu_clock_groups!r}: must be 'stamps' (IMUs sharing their "
                "stamps share a clock, each system's offset found apart) or 'one' (every IMU on one clock)."
            )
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
    clock_disagrees: bool = False  # the source's clock disagrees with the other sources': rejected
    jump_offset_s: float = 0.0  # of a stamp jump: its stamp minus where the source's clock would be
    voters: tuple[int, int, int] = (0, 0, 0)  # of a decided jump: sources that moved, that stayed, heard
    # of a clock jump: the sources that did not move with it → (their last stamp on the new
    # clock, its arrival), for carry_over
    stayed: dict[str, tuple[float, float]] = field(default_factory=dict)


@dataclass
class SourceState:
    """Bookkeeping of one source."""

    last_stamp_s: float = float("-inf")
    last_arrival_s: float = float("-inf")
    received: int = 0
    late: int = 0
    jumped: int = 0  # messages in a row past a stamp jump, not yet confirmed
    last_heard_s: float = float("-inf")  # arrival of its last message, accepted or not (the clock vote)
    jump_offset_s: float = 0.0  # of the stamp jump it is in (jumped > 0)
    jump_since_s: float = float("-inf")  # arrival of the first message of that jump
    reference: bool = False  # its side wins a tie of the clock vote (the marker source)
    disagrees: bool = False  # the vote found its clock off the others': its messages rejected
    follows: bool = False  # what a lookahead waits for (IMUs: push(follows=True))
    interval_s: float = float("inf")  # its stamp interval: the shortest recent one


class TimeAligner(Generic[T]):
    """Buffer that releases (source, item) pairs in header-stamp order."""

    def __init__(self, config: AlignmentConfig) -> None:
        self.config = config
        self.sources: dict[str, SourceState] = {}
        # (stamp, last_at_stamp, sequence, lookahead_s, arrival, source, item)
        self._heap: list[tuple[float, int, int, float, float, str, T]] = []
        self._sequence = itertools.count()
        self.released_until_s = float("-inf")
        self.now_s = float("-inf")

    def clear(self) -> list[str]:
        """Drop everything buffered and forget the released time (after a reset); returns the
        source of each measurement dropped."""
        dropped = [entry[5] for entry in self._heap]
        self._heap.clear()
        self.released_until_s = float("-inf")
        self.now_s = float("-inf")  # the arrival clock may have jumped back too (looped bag, sim time)
        for state in self.sources.values():
            state.last_stamp_s = float("-inf")
            state.last_arrival_s = float("-inf")
            state.last_heard_s = float("-inf")
            state.jumped = 0
            state.disagrees = False
        return dropped

    def carry_over(self, stayed: dict[str, tuple[float, float]]) -> None:
        """After the clear of a clock jump: the sources that did not move with it
        (``PushResult.stayed``) keep their last stamp, moved to the new clock, and its arrival; so
        a message of theirs on the old clock is a stamp jump of its own (rejected as late, or by the
        vote of the sources that moved), one on the new clock is taken."""
        for name, (stamp_s, arrival_s) in stayed.items():
            state = self.sources[name]
            state.last_stamp_s, state.last_arrival_s = stamp_s, arrival_s

    @property
    def buffered(self) -> int:
        return len(self._heap)

    def horizon_s(self) -> float:
        """The stamp every active source (:meth:`active_sources`) has reached: nothing stamped
        before it is still to come (unless late). +inf without an active source. One pass, no
        list: it runs at every message (2700 a second on the full body)."""
        now_s, timeout_s = self.now_s, self.config.sensor_timeout_s
        horizon = float("inf")
        for state in self.sources.values():
            if state.last_stamp_s < horizon and now_s - state.last_arrival_s <= timeout_s and not state.disagrees:
                horizon = state.last_stamp_s
        return horizon

    def push(
        self,
        source: str,
        stamp_s: float,
        arrival_s: float,
        item: T,
        last_at_stamp: bool = False,
        reference: bool = False,
        lookahead_s: float = 0.0,
        follows: bool = False,
    ) -> PushResult[T]:
        """Add one measurement; returns what this arrival releases.

        ``last_at_stamp``: among measurements of one stamp, release this one after the others
        (a marker frame, whose estimate must include the IMU samples of its own instant).
        ``reference``: the source's side wins a tie of the clock vote (the marker source).
        ``lookahead_s``: release it followed at once by what the other sources sent up to ``stamp +
        lookahead_s``, once nothing more can come inside it (:meth:`_lookahead_reached`): a marker
        frame with the IMU samples just after it. ``follows``: the source's messages are what a
        lookahead waits for (IMUs).
        """
        result: PushResult[T] = PushResult()
        state = self.sources.setdefault(source, SourceState())
        state.received += 1
        state.reference = reference
        state.follows = follows
        # A jump is the arrival clock going back, or a source's own stamps jumping (confirmed by
        # the source's next messages): a source merely lagging behind the others (overload,
        # transport delay) is late, not a jump.
        cfg = self.config
        if arrival_s < self.now_s - cfg.clock_jump_s:
            result.clock_jump, result.stamp_jump = True, "backwards"
            return result
        state.last_heard_s = arrival_s
        if stamp_s < state.last_stamp_s - cfg.clock_jump_s:
            result.stamp_jump = "backwards"
        elif stamp_s - state.last_stamp_s > arrival_s - state.last_arrival_s + cfg.sensor_timeout_s:
            result.stamp_jump = "forwards"
        if result.stamp_jump:
            result.jump_offset_s = (stamp_s - state.last_stamp_s) - (arrival_s - state.last_arrival_s)
            if not state.jumped:
                state.jump_offset_s, state.jump_since_s = result.jump_offset_s, arrival_s
            state.jumped += 1
            confirmed = state.jumped >= cfg.jump_confirm_messages
            vote = self._clock_vote(source, state, arrival_s, result) if confirmed else None
            if vote is True:
                result.clock_jump = True
            elif vote is False:
                state.disagrees = result.clock_disagrees = True
            else:
                state.late += 1
                result.late = True
            return result
        state.jumped = 0
        state.disagrees = False
        # Late or not, the source was heard on its clock: it is active, the others wait for it
        # (max_delay_s at most). A late message that left it out would keep all its next ones late.
        if stamp_s > state.last_stamp_s:  # the shortest recent interval (a dropped sample barely raises it)
            interval_s = stamp_s - state.last_stamp_s
            state.interval_s = min(interval_s, 0.9 * state.interval_s + 0.1 * interval_s)
        state.last_stamp_s = max(state.last_stamp_s, stamp_s)
        state.last_arrival_s = arrival_s
        self.now_s = max(self.now_s, arrival_s)
        if stamp_s < self.released_until_s:
            state.late += 1
            result.late = True
            return result
        entry = (stamp_s, int(last_at_stamp), next(self._sequence), lookahead_s, arrival_s, source, item)
        heapq.heappush(self._heap, entry)
        result.released = self.poll(self.now_s)
        return result

    def _clock_vote(self, source: str, state: SourceState, arrival_s: float, result: PushResult[T]) -> bool | None:
        """Whether the confirmed stamp jump of ``source`` is the clock's (True: reset), its own
        (False: its clock disagrees), or not yet known (None); see the module docstring."""
        cfg = self.config
        tolerance = max(cfg.clock_jump_s, cfg.sensor_timeout_s)
        moved, stayed, heard = [source], [], 1
        reference_stayed = False  # a tie goes to the marker source's side: a clock jump unless it stayed
        for name, other in self.sources.items():
            if name == source or arrival_s - other.last_heard_s > cfg.sensor_timeout_s:
                continue
            heard += 1
            if other.jumped and abs(other.jump_offset_s - state.jump_offset_s) <= tolerance:
                moved.append(name)
            elif other.jumped or other.last_arrival_s > state.jump_since_s + cfg.max_delay_s:
                stayed.append(name)
                reference_stayed |= other.reference
        result.voters = (len(moved), len(stayed), heard)
        if 2 * len(moved) > heard:
            vote: bool | None = True
        elif 2 * len(stayed) > heard:
            vote = False
        elif len(moved) + len(stayed) == heard:  # a tie, every source known
            vote = not reference_stayed
        else:
            return None
        if vote:  # every source that did not move (stayed, not yet known, silent) goes on the new clock
            offset = state.jump_offset_s
            result.stayed = {
                name: (other.last_stamp_s + offset, other.last_arrival_s)
                for name, other in self.sources.items()
                if name not in moved
            }
        return vote

    def active_sources(self, now_s: float) -> list[str]:
        """Sources heard from within the timeout (one whose clock disagrees is not waited for)."""
        return [
            name
            for name, state in self.sources.items()
            if now_s - state.last_arrival_s <= self.config.sensor_timeout_s and not state.disagrees
        ]

    def silent_sources(self, now_s: float) -> list[str]:
        """Sources that were heard from once but are now past the timeout."""
        return [
            name
            for name, state in self.sources.items()
            if state.received and now_s - state.last_arrival_s > self.config.sensor_timeout_s
        ]

    def release_until(self, stamp_s: float) -> None:
        """The caller has filtered up to ``stamp_s`` without a measurement (a silence predicted
        through): anything stamped before it is late from now on."""
        self.released_until_s = max(self.released_until_s, stamp_s)

    def poll(self, now_s: float) -> list[tuple[str, T]]:
        """Release what is ready at arrival-clock time ``now_s`` (call from a timer too)."""
        self.now_s = max(self.now_s, now_s)
        if not self._heap:
            return []
        horizon = self.horizon_s()
        released: list[tuple[str, T]] = []
        heap = self._heap
        while heap:
            stamp_s, _, _, lookahead_s, arrival_s, source, item = heap[0]
            waited = self.now_s - arrival_s >= self.config.max_delay_s
            if stamp_s > horizon and not waited:
                break
            until_s = stamp_s + lookahead_s
            if lookahead_s > 0.0:
                until_s = self._lookahead_reached(source, stamp_s, until_s, waited)
                if until_s < stamp_s:
                    break  # the other sources may still send something inside its lookahead
            heapq.heappop(heap)
            self.released_until_s = max(self.released_until_s, stamp_s)
            released.append((source, item))
            # what the others sent up to until_s follows it (never past its own source's next)
            while lookahead_s > 0.0 and heap and heap[0][0] <= until_s and heap[0][5] != source:
                follower = heapq.heappop(heap)
                self.released_until_s = max(self.released_until_s, follower[0])
                released.append((follower[5], follower[6]))
        return released

    def _lookahead_reached(self, source: str, stamp_s: float, until_s: float, waited: bool) -> float:
        """Of a measurement of ``source`` with a lookahead to ``until_s``: the stamp up to which the
        other sources' messages may follow it now; -inf while a source that ``follows`` (IMUs) may
        still send its first sample after the measurement inside the lookahead, or any source may
        still send something stamped before what would follow (it would be late).

        Each following source has either passed ``until_s``, or sent its first sample after the
        measurement and will send nothing more inside the lookahead (its last stamp plus its
        stamp interval reaches ``until_s``: unsynchronised IMUs up to 1 / lookahead): what follows
        is every such first sample (up to the latest of them). Or the sources that are not so all
        stand at one stamp at or after the measurement's (synchronised IMUs, also faster ones: each
        one's first sample after it has come, or one at its stamp) and nothing lies between that
        stamp and ``until_s``: up to that stamp. Either way a frame waits no longer than until every
        IMU's sample nearest after it has come, and the other sources (force plates) only have to
        reach what follows. Else wait, up to ``max_delay_s``, after which what has come up to
        ``until_s`` follows."""
        if waited:
            return until_s
        now_s, timeout_s = self.now_s, self.config.sensor_timeout_s
        common = others = math.inf  # common: the one stamp the following sources still open stand at
        followers = False
        for name, state in self.sources.items():
            if name == source or state.disagrees or now_s - state.last_arrival_s > timeout_s:
                continue
            last_s = state.last_stamp_s
            if not state.follows:
                others = min(others, last_s)
                continue
            followers = True
            if last_s >= until_s or (last_s > stamp_s and last_s + state.interval_s >= until_s):
                continue  # passed, or its first sample after the measurement is in and its next is past
            if last_s < stamp_s or (common != math.inf and last_s != common):
                return -math.inf
            common = last_s
        if not followers:
            return stamp_s
        first: dict[str, float] = {}  # each following source's first sample inside the lookahead
        for entry in self._heap:
            if stamp_s < entry[0] <= until_s and entry[5] != source and self.sources[entry[5]].follows:
                first[entry[5]] = min(first.get(entry[5], math.inf), entry[0])
        if common != math.inf:
            if any(stamp > common for stamp in first.values()):
                return -math.inf  # one sent its first sample after the common stamp: wait for until_s
            cap_s = common
        else:
            cap_s = max(first.values(), default=stamp_s)
        return cap_s if others >= cap_s else -math.inf

    def flush(self) -> list[tuple[str, T]]:
        """Release everything buffered (end of a recording)."""
        released = []
        while self._heap:
            stamp_s, _, _, _, _, source, item = heapq.heappop(self._heap)
            self.released_until_s = max(self.released_until_s, stamp_s)
            released.append((source, item))
        return released
