"""IMU header stamps de-jittered against the sensor's own sample clock (``alignment.imu_dejitter_window_s``).

A driver that stamps each sample at its arrival adds the transport's jitter to every stamp, while
the sensor samples on a regular clock. A gyro sample stamped δ off disagrees with the state by δ × its
segment's angular acceleration (an accelerometer by δ × the jerk), which no filter can tell from
motion: at twice the stress motion's speed 1 ms of jitter took the full variant's torque from 0.15 to
0.87 N·m (docs/benchmarks.md, 6u).

Per IMU (its source and frame_id) the stamps of the last ``window_s`` are fitted by least squares to
a line against the sample count k, ``t = a + T k`` (the sensor's phase a and period T). A new sample's
count is where the line puts it, ``k = round((t − a) / T)`` (lost packets skip counts; a count found
wrong does not carry on to the next sample), and it is stamped ``a + T k``: the line's error σ/√N
instead of the jitter σ, unless the jitter passed half a period and put it on a neighbour's count.
Only a stamp within a quarter period of the line, whose count is certain, joins the fit, so a
neighbour's count never bends the line; the jitter is told from the share of stamps beyond it (a
Gaussian's, ``σ = ¼ T / (√2 erfc⁻¹(share))``), and stamps are replaced only while σ is below
:data:`MAX_JITTER_SHARE` of the period (beyond, jitter past half a period is no longer rare). A sample
the line puts at or before the last one passes as it came. While the jitter is below
:data:`MIN_JITTER_S` (a regular clock: its stamps fit the line to rounding) every stamp passes as it
came, bit for bit. :data:`RESTART_SAMPLES` stamps in a row off the line (a step of the clock), or more
than :data:`LOST_SHARE` of them over a while (a rate change, or jitter the line cannot count through),
start the line again (counted). Until a line has :data:`MIN_SAMPLES` samples, stamps pass as they came
(their counts from the median step; counts that do not fit the line settle again).

What the fit does not see: a latency common to every sample (the line's phase is the stamps' mean,
not the sampling instant): the IMU clock search (imu_clock.py) takes that as the clock's offset.
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from dataclasses import dataclass

#: stamps whose jitter about the line is below this (s) are a regular clock's: they pass as they came
MIN_JITTER_S = 1e-4
#: samples a line needs before it re-stamps
MIN_SAMPLES = 20
#: a stamp within this share of the period of the line has a certain count: it is re-stamped and fitted
CERTAIN_SHARE = 0.25
#: this many stamps in a row beyond the share start the line again (jitter of 1 ms at 200 Hz: 21 %
#: of the stamps are beyond it, 12 in a row once in 10⁸)
RESTART_SAMPLES = 12
#: re-stamped only while the jitter is below this share of the period: beyond it, jitter past half a
#: period (which puts a sample on its neighbour's count, a whole period off) is no longer rare
#: (1/8: 4 σ, 6·10⁻⁵ of the samples; at 1/5, 1 ms at 200 Hz, 1.2 % of them, and the full variant's
#: angle at 2× the stress motion went 0.115 → 0.134°)
MAX_JITTER_SHARE = 0.125
#: the share of stamps beyond CERTAIN_SHARE is averaged over about this many samples ...
_BEYOND_MEMORY = 200
#: ... and above this share the line has lost the stamps (a rate change, or jitter of a third of a
#: period: a Gaussian's share beyond a quarter period is half at σ = 0.37 T): it starts again (counted)
LOST_SHARE = 0.5


@dataclass
class LineState:
    """What one IMU's line reports (for /diagnostics)."""

    jitter_s: float = 0.0  # the stamps' jitter about the line (from the share beyond a quarter period)
    period_s: float = 0.0  # the line's slope: the sensor's sample period
    restamped: int = 0  # samples stamped by the line
    restarts: int = 0  # times the line started again (a clock or rate change)


class _StampLine:
    """One IMU's stamps of certain count over the window, and their least-squares line."""

    def __init__(self, window_s: float, state: LineState | None = None) -> None:
        self.window_s = window_s
        self.state = state or LineState()
        self._handed_last = -math.inf  # the last stamp handed out: none goes back past it
        self._start()

    def _start(self) -> None:
        self._k: deque[int] = deque()
        self._t: deque[float] = deque()
        self._anchor_k, self._anchor_t = 0, 0.0
        self._sums = [0.0, 0.0, 0.0, 0.0, 0.0]  # Σx, Σy, Σxx, Σxy, Σyy about the anchors
        self._count = -1
        self._settling: list[float] = []  # the first stamps, before the line has its counts
        self._off = 0
        self._beyond = 0.0  # the share of stamps beyond CERTAIN_SHARE of the line (averaged)
        self._judged = 0  # stamps that share is of

    def _settle(self) -> None:
        """Count the first stamps by their median step (a lost packet: a step of two or more) and fit them."""
        stamps = self._settling
        steps = sorted(b - a for a, b in itertools.pairwise(stamps) if b > a)
        if not steps:
            self._settling = stamps[-1:]
            return
        typical = steps[len(steps) // 2]
        k = 0
        self._add(0, stamps[0])
        for previous, stamp in itertools.pairwise(stamps):
            k += max(1, round((stamp - previous) / typical))
            self._add(k, stamp)
        self._settling = []
        line = self._line()
        if line is None or line[2] > CERTAIN_SHARE * line[1]:  # a step miscounted: again from the later half
            later = stamps[len(stamps) // 2 :]
            self._start()
            self._settling = later

    def stamp(self, raw_s: float) -> float:
        """The stamp to use for a sample stamped ``raw_s`` (module docstring)."""
        line = self._line()
        if line is None:  # settling: the first stamps counted at once by their median step
            if not self._k:
                self._settling.append(raw_s)
                if len(self._settling) >= MIN_SAMPLES:
                    self._settle()
            return self._handed(raw_s)
        intercept, period, sigma = line
        k = round((raw_s - intercept) / period)
        fitted = intercept + period * k
        if k <= self._count:  # the line puts it at or before the last sample: as it came
            return self._handed(raw_s)
        beyond = abs(raw_s - fitted) > CERTAIN_SHARE * period
        self._judged += 1
        self._beyond += (float(beyond) - self._beyond) / min(self._judged, _BEYOND_MEMORY)
        if self._judged >= _BEYOND_MEMORY and self._beyond > LOST_SHARE:  # the line lost the stamps
            self.state.restarts += 1
            self._start()
            self._settling.append(raw_s)
            return self._handed(raw_s)
        jitter_s = max(sigma, _jitter_of_share(self._beyond, CERTAIN_SHARE * period))
        if beyond:  # its count likely, not certain: not fitted
            self._off += 1
            if self._off >= RESTART_SAMPLES:
                self.state.restarts += 1
                self._start()
                self._settling.append(raw_s)
                return self._handed(raw_s)
        else:
            self._off = 0
            self._add(k, raw_s)
        self._count = k
        self.state.jitter_s, self.state.period_s = jitter_s, period
        if jitter_s < MIN_JITTER_S or jitter_s > MAX_JITTER_SHARE * period or fitted <= self._handed_last:
            return self._handed(raw_s)
        self.state.restamped += 1
        return self._handed(fitted)

    def _handed(self, stamp_s: float) -> float:
        self._handed_last = max(self._handed_last, stamp_s)
        return stamp_s

    def _add(self, k: int, t: float) -> None:
        if not self._k:
            self._anchor_k, self._anchor_t = k, t
        self._count = k
        self._k.append(k)
        self._t.append(t)
        self._accumulate(k, t, 1.0)
        while t - self._t[0] > self.window_s:
            self._accumulate(self._k.popleft(), self._t.popleft(), -1.0)
        if self._k[0] - self._anchor_k > 4 * len(self._k):  # re-anchored now and then: the sums' precision
            self._anchor_k, self._anchor_t = self._k[0], self._t[0]
            self._sums = [0.0, 0.0, 0.0, 0.0, 0.0]
            for kk, tt in zip(self._k, self._t, strict=True):
                self._accumulate(kk, tt, 1.0)

    def _accumulate(self, k: int, t: float, sign: float) -> None:
        x, y = float(k - self._anchor_k), t - self._anchor_t
        sums = self._sums
        sums[0] += sign * x
        sums[1] += sign * y
        sums[2] += sign * x * x
        sums[3] += sign * x * y
        sums[4] += sign * y * y

    def _line(self) -> tuple[float, float, float] | None:
        """(intercept at k = 0, period, residual RMS) of the window's stamps, or None (too few)."""
        n = len(self._k)
        if n < MIN_SAMPLES:
            return None
        sx, sy, sxx, sxy, syy = self._sums
        var_x = sxx - sx * sx / n
        if var_x <= 0.0:
            return None
        cov = sxy - sx * sy / n
        period = cov / var_x
        if not period > 0.0:
            return None
        sigma = math.sqrt(max(syy - sy * sy / n - period * cov, 0.0) / (n - 2))
        intercept = self._anchor_t + (sy - period * sx) / n - period * self._anchor_k
        return intercept, period, sigma


def _jitter_of_share(share: float, half_width_s: float) -> float:
    """The Gaussian jitter σ that puts ``share`` of the stamps beyond ±``half_width_s`` (s; 0 for none):
    the residual RMS of the fitted stamps only sees those inside."""
    if share <= 0.0:
        return 0.0
    return half_width_s / (math.sqrt(2.0) * _inverse_erfc(min(share, 0.999)))


def _inverse_erfc(y: float) -> float:
    """x with erfc(x) = y, 0 < y < 2 (bisection: called once per sample, 40 steps)."""
    low, high = -6.0, 6.0
    for _ in range(40):
        middle = 0.5 * (low + high)
        if math.erfc(middle) > y:
            low = middle
        else:
            high = middle
    return 0.5 * (low + high)


class StampDejitter:
    """The lines of every IMU (by source and frame_id); :meth:`stamp` per sample as it comes."""

    def __init__(self, window_s: float) -> None:
        self.window_s = float(window_s)
        self.lines: dict[tuple[str, str], _StampLine] = {}

    def line(self, key: tuple[str, str]) -> _StampLine:
        """IMU ``key``'s line (a new one for an IMU not seen yet)."""
        line = self.lines.get(key)
        if line is None:
            line = self.lines[key] = _StampLine(self.window_s)
        return line

    def stamp(self, key: tuple[str, str], raw_s: float) -> float:
        """The stamp of a sample of IMU ``key`` stamped ``raw_s`` (module docstring)."""
        return self.line(key).stamp(raw_s)

    def restart(self) -> None:
        """After a clock jump (the pipeline's reset): every line starts again, its counts kept."""
        self.lines = {key: _StampLine(self.window_s, line.state) for key, line in self.lines.items()}

    @property
    def restamped(self) -> int:
        return sum(line.state.restamped for line in self.lines.values())

    @property
    def restarts(self) -> int:
        return sum(line.state.restarts for line in self.lines.values())
