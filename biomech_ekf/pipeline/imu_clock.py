"""The IMU clock's offset from the markers', found online from the movement (issue 8).

An IMU system stamps on its own clock, with its own latency; a bridge that stamps at arrival adds
its transport's. Read at face value, a gyro δ late disagrees with the markers by δ times the
angular acceleration, and the filter fuses the two as if both were right: on the stress motion
(docs/benchmarks.md, section 6h) the full variant's 0.08° grew to 0.37° at δ = 5 ms, 1.36° at 20 ms,
and at 50 ms it lost the body (36°, 11 re-initialisations). BROAD's real streams are 3.5–4.2 ms
apart.

While no IMU has an offset of its own (``time_offset_s``, from ``calibrate --time-offsets``), the
pipeline hands every measurement to :class:`ImuClockSearch`. It cuts the marker time into windows
of ``window_s`` and estimates the offset on each window in which some IMU turned, with the
temporal calibration's estimator
(:func:`~biomech_ekf.calibration.rate_correlation.rigid_segment_offset` per IMU: its segment's
rate from the segment's own markers, no IK; 37 ms of CPU for a full-body window, done over the
marker frames that follow it, its markers stacked in one, then one IMU per frame, 2–4 ms each):

* **one clock per IMU system**: IMUs whose samples carry the same stamps (≥ :data:`SHARED_STAMPS`
  of them, in the first window in which they are heard) are one system on one clock; the IMUs that
  share their stamps with no other are on one clock together (unsynchronised IMUs, each sampled at
  its own phase, are most often one system's; alone, one IMU's offset is too noisy to apply:
  full body, 13 unsynchronised IMUs on time, one clock each applied −3.75 ms to some and took the
  full variant from 0.023° to 0.14°) (``groups="stamps"``, the default; ``"one"``: every IMU on
  one clock). Two systems (a wireless lower body, a wired upper body) are followed apart: each
  clock below is one system's;
* a window's δ is the median of the clock's IMUs' own offsets, with three or more IMUs its
  standard error ``1.2533 · 1.4826 · MAD / √n``;
* the offset is the mean of the last :data:`TRACKED_WINDOWS` windows' δ, each weighted by
  ``1 / (σ_δ² + σ_w²)``, σ_w = :data:`WINDOW_SHARED_ERROR_S` the error a window's IMUs share (a
  window of little movement counts little), or, once they span :data:`TRACKING_MIN_SPAN_S` and the
  line through them has a slope beyond 3 standard errors (a clock that drifts: crystals are
  20–100 ppm apart, 50 ppm is 3 ms a minute), that line, applied as a line in time; its standard
  error that of the weighted mean (scaled up by the windows' scatter where it exceeds their
  errors, the Birge ratio) or of the line's value (with fewer than three IMUs, the windows'
  spread, so one window alone
  decides nothing there: a hand-held object at 7 rad/s, IMU on time, gave +2.1 ms from a window
  holding its first second of motion, +0.3 ms from the next);
* applied to every IMU's stamps once ``|δ| ≥ min_offset_s`` and ``|δ| ≥ 3`` standard errors (the
  clocks disagree beyond what the estimate resolves), and from then on moved to each new estimate;
  every window with movement is estimated at first (:data:`REFINING_WINDOWS`), then one in
  :data:`TRACKING_EVERY` (one per 10 s at the default window: the drift is followed, at a fifth
  of the cost; 60 s of gait with IMU stamps 200 ppm slow, 12 ms behind at the end: 0.58° in the
  last 10 s with the first five windows only, 0.065° followed, 0.064° on time);
* a change of the applied offset by ``min_offset_s`` or more makes the pipeline drop what its IMUs'
  checks gathered on the old clock (``Pipeline._forget_old_clock``: the gyro alignment's pairs, the
  bias windows under way);
* moved gradually: each change ``Δ`` of the applied offset is ramped in from the end of the
  window that gave it over ``T = max(RAMP_MIN_S, |Δ| / RAMP_SLOPE)``. A step would hand the
  filter, at once, gyros δ·α off the velocity it had fused from them (stress motion, δ = −20 ms
  stepped: z̈ 229 rad/s² off and 1230 N·m for two frames); ramped, the IMU's time runs 25 % fast
  or slow for ``T`` (80 ms for 20 ms), and the stamps stay in order (no sample made late).
  Slower ramps held the filter longer on the wrong clock: 2 % (1 s for 20 ms) lost the body at
  twice the stress motion's speed (3 re-initialisations; 25 %: none).

A window whose IMUs' gyros barely turn (a still stand: no IMU's rate varies by the estimator's
``min_rate_rad_s``) is passed over without computing; one whose estimate fails is counted and the
next tried. The measurements are taken as they come, before the pipeline's checks: the estimator
leaves out frames whose markers misfit their segment's shape (a marker at the origin, swapped
labels) and stamps that repeat or go back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from biomech_ekf.calibration.rate_correlation import TimeOffsetConfig, rigid_segment_offset, segment_labels
from biomech_ekf.calibration.windows import ImuData, stack_markers
from biomech_ekf.errors import CalibrationError, ConfigError
from biomech_ekf.measurements import ImuSample, MarkerFrame, Measurement
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.pipeline.time_alignment import IMU_CLOCK_GROUPS

#: Share of an IMU's stamps in a window found among another's that makes them one system (one clock).
SHARED_STAMPS = 0.9
#: Standard errors beyond which an offset is the clocks', not the estimate's noise.
SIGNIFICANT_STANDARD_ERRORS = 3.0
#: The error a window's IMUs share, which their spread does not show: added in quadrature to a window's
#: standard error. On time, 480 windows of 120 stress sessions (1×–3×) scattered by 0.52 ms where their
#: IMUs' spreads gave a median 0.20 ms.
WINDOW_SHARED_ERROR_S = 0.0005
#: Fewest IMUs with estimates of their own whose spread gives a window's standard error.
_MIN_IMUS_FOR_SPREAD = 3
#: Windows with movement estimated one after another at the start ...
REFINING_WINDOWS = 5
#: ... then one window in this many (the clock's drift followed at a fraction of the cost) ...
TRACKING_EVERY = 5
#: ... and the offset fitted to the last this many estimates (a line in time once they span
#: TRACKING_MIN_SPAN_S: a clock's drift; their mean before).
TRACKED_WINDOWS = 8
TRACKING_MIN_SPAN_S = 6.0
#: Each change of the applied offset is ramped in over at least this long ...
RAMP_MIN_S = 0.05
#: ... and at most this fraction of a second per second (the IMU's time runs this much fast or slow).
RAMP_SLOPE = 0.25


#: An applied offset: (value s, slope s/s, at stamp s); the offset at stamp t is value + slope (t − at).
_Line = tuple[float, float, float]
_ZERO: _Line = (0.0, 0.0, 0.0)


def _value(line: _Line, stamp_s: float) -> float:
    value, slope, at_s = line
    return value + slope * (stamp_s - at_s) if slope else value


@dataclass(frozen=True)
class ClockEstimate:
    """The offset (s, added to IMU stamps) after some windows: the mean of their δ, its standard
    error (NaN while undecidable), the windows averaged, the fewest IMUs with estimates of their
    own in one of them, whether it is applied, and the marker stamp that ended the last window."""

    offset_s: float
    standard_error_s: float
    windows: int
    imus: int
    applied: bool
    at_s: float
    clock: tuple[str, ...] = ()  # the IMUs on this clock (model names)
    change_s: float = 0.0  # how far this estimate moves the applied offset (0 when not applied)


class _Clock:
    """One IMU system's clock: its windows' estimates, the offset applied to its IMUs' stamps."""

    def __init__(self, imus: list[int], names: tuple[str, ...], min_offset_s: float) -> None:
        self.imus = imus
        self.names = names
        self.min_offset_s = min_offset_s
        self.windows: list[tuple[float, float, int, float]] = []  # (δ, its standard error, IMUs, middle stamp)
        # the applied offset: it goes from the first line to the second from the stamp, over the ramp;
        # a line (value, slope, at stamp) is the offset at a stamp t: value + slope (t − at stamp)
        self.ramp: tuple[_Line, _Line, float] = (_ZERO, _ZERO, math.inf)
        self.result: ClockEstimate | None = None

    @property
    def applied(self) -> bool:
        return self.result is not None and self.result.applied

    def offset_at(self, stamp_s: float) -> float:
        old, new, at_s = self.ramp
        before = _value(old, stamp_s)
        if stamp_s <= at_s:
            return before
        change = _value(new, at_s) - _value(old, at_s)
        ramp_s = max(RAMP_MIN_S, abs(change) / RAMP_SLOPE)
        return before + (_value(new, stamp_s) - before) * min(1.0, (stamp_s - at_s) / ramp_s)

    def restart(self) -> None:
        line = self.ramp[1]
        self.ramp = (line, line, -math.inf)

    def update(self, window: tuple[float, float, int, float], at_s: float) -> ClockEstimate:
        """The mean over the windows with the one just estimated, applied or not (module docstring)."""
        self.windows = [*self.windows, window][-TRACKED_WINDOWS:]
        offsets = np.array([w[0] for w in self.windows])
        errors = np.array([w[1] for w in self.windows])
        stamps = np.array([w[3] for w in self.windows])
        span = stamps - stamps.mean()
        slope = 0.0
        if len(offsets) >= 3 and stamps[-1] - stamps[0] >= TRACKING_MIN_SPAN_S:
            # a drifting clock: the line through the estimates, where its slope is significant
            fitted = float(np.sum(span * (offsets - offsets.mean())) / np.sum(span**2))
            residual = offsets - offsets.mean() - fitted * span
            scatter = float(np.sum(residual**2)) / (len(offsets) - 2)
            if abs(fitted) >= SIGNIFICANT_STANDARD_ERRORS * math.sqrt(scatter / float(np.sum(span**2))):
                slope = fitted
        # The windows weighted by their own errors and the shared one (NaN where a window had fewer than
        # three IMUs), their standard error scaled up by the windows' scatter beyond those errors (the
        # Birge ratio): a window of little movement is a poor one, and once applied the offset is the mean
        # of the last windows, so an equal share kept one of them for 16 s (an on-time stress session,
        # −5.1 ± 1.5 ms from the motion's first second, then −0.0 ± 0.2 ms: −2.6, −1.7, −1.5 ms applied,
        # the full variant at 0.25° against 0.08° on time; docs/benchmarks.md, 6q).
        weights = 1.0 / (errors**2 + WINDOW_SHARED_ERROR_S**2)
        weighted = float(np.sum(weights * offsets) / np.sum(weights))
        combined = 1.0 / math.sqrt(float(np.sum(weights)))
        if len(offsets) >= 2 and math.isfinite(combined):
            chi2 = float(np.sum(weights * (offsets - weighted) ** 2))
            combined *= max(1.0, math.sqrt(chi2 / (len(offsets) - 1)))
        if slope:
            ahead_s = at_s - stamps.mean()  # its value at the stamp just reached
            offset = float(offsets.mean() + slope * ahead_s)
            error = math.sqrt(scatter * (1.0 / len(offsets) + ahead_s**2 / float(np.sum(span**2))))
            if math.isfinite(combined):
                error = max(error, combined)
        elif math.isfinite(combined):
            offset, error = weighted, combined
        elif len(offsets) >= 2:
            offset = float(offsets.mean())
            error = float(offsets.std(ddof=1)) / math.sqrt(len(offsets))
        else:
            offset, error = float(offsets[0]), math.nan  # one window of fewer than three IMUs decides nothing
        significant = abs(offset) >= self.min_offset_s and abs(offset) >= SIGNIFICANT_STANDARD_ERRORS * error
        applied = self.applied or bool(significant)
        change = 0.0
        if applied:
            current: _Line = (self.offset_at(at_s), self.ramp[1][1], at_s)
            self.ramp = (current, (offset, slope, at_s), at_s)
            change = offset - current[0]
        imus = min(w[2] for w in self.windows)
        self.result = ClockEstimate(offset, error, len(self.windows), imus, applied, at_s, self.names, change)
        return self.result


class ImuClockSearch:
    """Collects windows of measurements and estimates each IMU clock's offset (module docstring)."""

    def __init__(
        self,
        model: BodyModel,
        gyro_bias_rad_s: np.ndarray,
        window_s: float,
        min_offset_s: float,
        groups: str = "stamps",
    ) -> None:
        if groups not in IMU_CLOCK_GROUPS:
            raise ConfigError(f"alignment imu_clock_groups = {groups!r}: must be one of {', '.join(IMU_CLOCK_GROUPS)}.")
        self.model = model
        self.window_s = float(window_s)
        self.min_offset_s = float(min_offset_s)
        self.groups = groups
        self.config = TimeOffsetConfig(resolution_s=0.001, min_duration_s=0.9 * self.window_s)
        self.bias = {name: gyro_bias_rad_s[i] for i, name in enumerate(model.imu_names)}  # subtracted per IMU
        self._frames: list[MarkerFrame] = []
        # per model IMU: the window's (stamp, gyro) samples with a finite gyro
        self._samples: dict[int, list[tuple[float, np.ndarray]]] = {}
        # per model IMU: its segment, and the columns of its markers among all IMU segments' labels
        segments = [segment_labels(model, name) for name in model.imu_names]
        self.labels = sorted({label for _, labels in segments for label in labels})
        column = {label: i for i, label in enumerate(self.labels)}
        self.segments = [(segment, np.array([column[lb] for lb in labels], dtype=int)) for segment, labels in segments]
        self.clocks: list[_Clock] = []
        self._clock_of: dict[int, _Clock] = {}  # model IMU → its clock, from the first window it is heard in
        self._unshared: _Clock | None = None  # the IMUs that share their stamps with no other IMU
        self._estimated = 0  # windows estimated (the schedule: REFINING_WINDOWS, then one in TRACKING_EVERY)
        self._skipped = 0  # moving windows passed over since the last one estimated (tracking)
        self.windows_still = 0  # windows passed over: no IMU's segment turned enough
        self.windows_failed = 0  # windows whose estimate failed (the reasons: last_failure)
        self.last_failure = ""
        self._job: _WindowEstimate | None = None  # the last window's estimate, under way

    @property
    def result(self) -> ClockEstimate | None:
        """The latest estimate of the clock with the most IMUs (None before its first window)."""
        clock = self._main_clock()
        return None if clock is None else clock.result

    def _main_clock(self) -> _Clock | None:
        return max(self.clocks, key=lambda c: len(c.imus)) if self.clocks else None

    def _estimating(self) -> bool:
        """Whether the window just ended is estimated: every one at the start, then one in
        TRACKING_EVERY (counted from the windows that had movement)."""
        if self._estimated < REFINING_WINDOWS:
            return True
        self._skipped += 1
        if self._skipped < TRACKING_EVERY:
            return False
        self._skipped = 0
        return True

    @property
    def applied(self) -> bool:
        """Whether some clock's offset is applied."""
        return any(clock.applied for clock in self.clocks)

    def offset_at(self, stamp_s: float, imu: int | None = None) -> float:
        """The offset (s) to add to a stamp ``stamp_s`` of IMU ``imu``'s clock (None: the clock with the
        most IMUs): the applied estimate (a line in time once the clock drifts), each change ramped in
        (module docstring); 0 while none is applied, or for an IMU not on a clock yet."""
        clock = self._main_clock() if imu is None else self._clock_of.get(imu)
        return 0.0 if clock is None else clock.offset_at(stamp_s)

    def clock_of(self, imu: int) -> ClockEstimate | None:
        """The latest estimate of IMU ``imu``'s clock."""
        clock = self._clock_of.get(imu)
        return None if clock is None else clock.result

    def restart(self) -> None:
        """After a filter reset (a clock jump, a re-initialisation): the window under way dropped (its
        stamps may be from before a jump), each applied offset taken whole from then on (no filter
        state to ramp it for; a ramp anchored at a stamp would not hold across a jump back)."""
        self._frames, self._samples, self._job = [], {}, None
        for clock in self.clocks:
            clock.restart()

    def add(self, measurement: Measurement) -> list[ClockEstimate]:
        """Take one measurement as it came (its stamp unshifted; a marker frame not after the last
        one is left out); the new estimates (one per clock with IMUs in the window) when this one
        ended a window that gave them, else none."""
        if not math.isfinite(measurement.stamp_s):
            return []
        if isinstance(measurement, ImuSample):
            index = self.model.imu_index_of(measurement.source, measurement.frame_id)
            gyro = np.asarray(measurement.angular_velocity_rad_s, dtype=float)
            if index is not None and np.isfinite(gyro).all():
                self._samples.setdefault(index, []).append((measurement.stamp_s, gyro))
            return []
        if not isinstance(measurement, MarkerFrame) or not measurement.labels:
            return []
        if self._frames and measurement.stamp_s <= self._frames[-1].stamp_s:
            return []  # a repeated or out-of-order stamp (the pipeline counts it): no rate from it
        found: list[ClockEstimate] = []
        if self._job is not None:  # one part of the last window's estimate per frame
            window = self._job.step()
            if self._job.done:
                found = self._update(window, measurement.stamp_s)
        if self._frames and measurement.stamp_s - self._frames[0].stamp_s >= self.window_s:
            if self._job is not None:  # a window shorter than its IMUs: finish the last one now
                found = self._update(self._job.finish(), measurement.stamp_s)
            self._assign_clocks()
            if not self._turned():
                self.windows_still += 1
            elif self._estimating():
                self._job = _WindowEstimate(self, self._frames, self._samples)
            self._frames, self._samples = [], {}
        self._frames.append(measurement)
        return found

    def _assign_clocks(self) -> None:
        """Put each IMU first heard in this window on a clock (``groups="stamps"``): that of the IMUs
        it shares SHARED_STAMPS of its stamps with (one system), a new one for IMUs first heard
        together that share them, and the IMUs that share their stamps with no other on one clock
        together (unsynchronised IMUs of one system, each at its own phase: an IMU's offset alone is
        too noisy to be its clock's; ``groups="one"``: every IMU there)."""
        new = sorted(i for i in self._samples if i not in self._clock_of)
        if not new:
            return
        stamps = {i: np.unique(np.round(np.array([t for t, _ in self._samples[i]]) * 1e6)) for i in self._samples}

        def shared(a: int, b: int) -> bool:
            common = np.intersect1d(stamps[a], stamps[b], assume_unique=True).size
            return common >= SHARED_STAMPS * min(stamps[a].size, stamps[b].size)

        systems = [c for c in self.clocks if c is not self._unshared]
        clusters: list[list[int]] = []
        for imu in new:
            joined = None
            if self.groups == "stamps":
                joined = next((c for c in systems if any(j in stamps and shared(imu, j) for j in c.imus)), None)
            if joined is not None:
                self._join(joined, imu)
                continue
            cluster = next((c for c in clusters if self.groups == "stamps" and shared(imu, c[0])), None)
            if cluster is None:
                clusters.append([imu])
            else:
                cluster.append(imu)
        for cluster in clusters:
            if len(cluster) >= 2:
                clock = _Clock([], (), self.min_offset_s)
                self.clocks.append(clock)
            else:
                if self._unshared is None:
                    self._unshared = _Clock([], (), self.min_offset_s)
                    self.clocks.append(self._unshared)
                clock = self._unshared
            for imu in cluster:
                self._join(clock, imu)

    def _join(self, clock: _Clock, imu: int) -> None:
        clock.imus.append(imu)
        clock.names = tuple(self.model.imu_names[i] for i in clock.imus)
        self._clock_of[imu] = clock

    def _update(self, window: dict[int, float] | None, at_s: float) -> list[ClockEstimate]:
        """Each clock's estimate with the window just estimated (None: it failed, counted)."""
        job, self._job = self._job, None
        if not window:
            self.windows_failed += 1
            self.last_failure = "; ".join(job.refused) if job is not None and job.refused else "no IMU sample"
            return []
        self._estimated += 1
        assert job is not None  # a window comes from a job
        middle_s = 0.5 * (job.frames[0].stamp_s + job.frames[-1].stamp_s)
        found = []
        for clock in self.clocks:
            own = np.array([window[i] for i in clock.imus if i in window])
            if not own.size:
                continue
            median = float(np.median(own))
            error = math.nan
            if own.size >= _MIN_IMUS_FOR_SPREAD:
                error = 1.2533 * 1.4826 * float(np.median(np.abs(own - median))) / math.sqrt(own.size)
            found.append(clock.update((median, error, int(own.size), middle_s), at_s))
        return found

    def _turned(self) -> bool:
        """Whether some IMU's gyro varied by the estimator's min_rate_rad_s in the window."""
        for samples in self._samples.values():
            values = np.array([rate for _, rate in samples])
            if len(values) > 1 and np.sqrt(np.mean(np.sum((values - values.mean(axis=0)) ** 2, axis=1))) >= (
                self.config.min_rate_rad_s
            ):
                return True
        return False


class _WindowEstimate:
    """One window's estimate, done a part per marker frame (the markers stacked, then one IMU each:
    2–4 ms each, where the whole window takes 37 ms for the full body)."""

    def __init__(
        self, search: ImuClockSearch, frames: list[MarkerFrame], samples: dict[int, list[tuple[float, np.ndarray]]]
    ) -> None:
        self.imu_names = search.model.imu_names
        self.labels, self.segments, self.bias, self.config = search.labels, search.segments, search.bias, search.config
        self.frames = frames
        self.samples = samples
        self.pending = sorted(samples)
        self.stacked: tuple[np.ndarray, np.ndarray] | None = None
        self.found: dict[int, float] = {}  # model IMU → its own offset
        self.refused: list[str] = []
        self.done = False

    def step(self) -> dict[int, float] | None:
        """Do the next part; once done, each IMU's own offset (None when none had one: ``refused``
        says why)."""
        if self.stacked is None:
            stamps, positions, _ = stack_markers(self.frames, self.labels)
            self.stacked = (stamps, positions)
        elif self.pending:
            index = self.pending.pop(0)
            samples = sorted(self.samples[index], key=lambda sample: sample[0])
            gyro = np.array([rate for _, rate in samples])
            imu = ImuData(np.array([stamp for stamp, _ in samples]), gyro, np.full_like(gyro, np.nan), np.empty((0, 4)))
            name = self.imu_names[index]
            segment, columns = self.segments[index]
            stamps, positions = self.stacked
            try:
                offset = rigid_segment_offset(
                    name, segment, stamps, positions[:, columns], imu, self.bias[name], self.config
                )
                self.found[index] = offset.offset_s
            except CalibrationError as exc:
                self.refused.append(str(exc))
        if self.pending:
            return None
        self.done = True
        return self.found or None

    def finish(self) -> dict[int, float] | None:
        """Every remaining part at once."""
        while True:
            window = self.step()
            if self.done:
                return window
