"""Senior Fitness Test measures from a stream of :class:`~.signals.Sample` frames.

One streaming scorer per test, fed one frame at a time (:meth:`FitnessScorer.push`);
:meth:`FitnessScorer.score` gives the result as if the data ended at the last frame
pushed, so a live node publishes it after every frame and the offline functions
(:func:`score_table`, :func:`score_raw`) are the same scorer run over the whole
recording: live and offline agree by construction. No rclpy, no I/O.

Common to all tests
-------------------
* **Baseline**: the recording starts with the person still in the test's starting
  posture (seated for 30SCS and 8FUAG, standing for 2MS and US), as the protocols ask
  and as the filter's calibration needs. The medians over ``BASELINE_FROM_S`` to
  ``BASELINE_TO_S`` after the first frame (0.2-1.2 s; the first 0.2 s let the filter
  settle) give the reference posture: seated knee angle, standing joint heights, lengths.
* **Transition timing**: a rise (seated to standing) or a sit is timed on the mean knee
  flexion, which goes from one level A to another B. Its 25, 50 and 75 % crossings
  (linear interpolation between frames) give the midpoint ``t50`` and the duration
  ``D = (t75 - t25) / SPAN`` of a minimum-jerk movement (Flash and Hogan 1985, the
  usual model of smooth human point-to-point movements; ``SPAN`` = 0.281 is the share
  of its duration between its 25 and 75 % points); the movement starts at ``t50 - D/2``
  and ends at ``t50 + D/2``. This reads the start and end of a movement without a
  noise-dependent threshold near the flat ends, where any threshold is late.
* **Confidence** in [0, 1] = ``quality x coverage x clarity``: *quality* is the mean
  per-frame quality (``Sample.quality``; missing frames count 0) over the test window;
  *coverage* the share of the test window the recording holds (1 for a complete test, 0
  when the test never started); *clarity* is 0.7 to the power of the number of
  borderline decisions (a knee within 1 cm of the step target, a stand within 0.15 s of
  the 30 s end or with the knee within 5 deg of the stand threshold).

Per test (thresholds are constants of each class)
-------------------------------------------------
* **30SCS** (:class:`ChairStandScorer`): a full stand is counted when the mean knee
  flexion is at most 25 deg and the mean hip flexion at most 35 deg (hips and knees
  extended); the scorer re-arms when the knee bends again past halfway to the seated
  baseline. The stand's time is the end of its rise; the test window starts at the start
  of the first rise and lasts 30 s; a stand counts if its time is within the window.
* **2MS** (:class:`TwoMinuteStepScorer`): the target height of each knee is midway
  between its patella and the iliac crest, both estimated from the standing baseline and
  the calibrated leg lengths: the patella at the knee of the straight leg (the standing
  hip height minus the thigh length: the measured knee height carries the links'
  breathing), the crest ``(0.595 - 0.530) H`` above the standing hip (iliac crest 0.595 H,
  an anthropometric assumption; hip joint, the greater trochanter, 0.530 H, Winter 2009),
  with body height ``H = (thigh + shank) / 0.491`` (Drillis and Contini's ratios via
  Winter: thigh 0.245 H, shank 0.246 H). Measured from the hip, the target barely depends
  on H (0.13 m per m of leg-length error; docs/decisions.md). Each knee raise (the knee above
  halfway from standing to target, until it is back below) has its peak height read as the
  highest 3-frame centred mean within 0.15 s of its highest frame (the highest frame alone
  is biased up by the noise); it is a step when that peak reaches the target. The window: 120 s from the
  first knee lift (a quarter of the way to target). ``count`` is the right knee (the SFT's
  score); the left is in ``details``.
* **8FUAG** (:class:`UpAndGoScorer`): a trial starts when the mean knee flexion passes
  halfway from the seated baseline towards standing and ends when the person has been
  seated (knee past 80 % back to the seated baseline) for 0.5 s; the turn is the instant
  the heading is 90 deg from its value at the rise. ``time_s`` = first completed trial
  (rise start to sitting), the others are in ``repetitions`` and ``best_time_s`` is the
  SFT's best trial.
* **US** (:class:`UnipedalStanceScorer`): a foot is lifted when its ankle is more than
  5 cm above its standing height for 3 frames running (well above the ankle's noise);
  it is down again when its ankle has been below half its hold height (the median
  0.3-1.0 s after the lift) for 3 frames. The foot counts as off the ground while the
  ankle is more than 2 cm up (the protocol's "foot off the floor", as the simulator's
  truth): the instants it passes 2 cm are read on the minimum-jerk fits of the rise and
  of the descent (see transition timing), which are not fooled by a slow, noisy approach
  to the floor. The time is from lift to landing, capped at 30 s.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from ..core.body_ratios import HIP_HEIGHT_H, ILIAC_CREST_H, SHANK_H, THIGH_H
from ..core.profiles import EXERCISES
from ..core.skeleton import FRAME_PERIOD_S, FRAME_RATE_HZ
from ..io.json_safe import json_safe
from .signals import SIDES, Sample, TableReader, samples_from_raw

BASELINE_FROM_S = 0.2
BASELINE_TO_S = 1.2
CLARITY_FACTOR = 0.7


def _mj(u: float) -> float:
    u = min(max(u, 0.0), 1.0)
    return u**3 * (10 - 15 * u + 6 * u**2)


def _mj_inverse(y: float) -> float:
    lo, hi = 0.0, 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _mj(mid) < y else (lo, mid)
    return 0.5 * (lo + hi)


#: Share of a minimum-jerk movement's duration between its 25 % and 75 % points (0.281).
SPAN = 1.0 - 2.0 * _mj_inverse(0.25)


def _deg(x: float | None) -> float | None:
    return None if x is None or not np.isfinite(x) else float(np.degrees(x))


@dataclass
class Score:
    """A test's result (so far).

    Attributes
    ----------
    exercise : str
        ``2MS``, ``30SCS``, ``8FUAG`` or ``US``.
    count : int or None
        Full stands (30SCS) or right-knee steps (2MS); None for the timed tests.
    time_s : float or None
        8FUAG: rise start to seated (s); US: time on one foot (s, at most 30); None otherwise.
    repetitions : list of dict
        Each stand, step (right then left knee, each with ``side``), trial or lift, with its
        time (s) and detail (angles in degrees, heights in metres).
    confidence : float
        In [0, 1] (module docstring).
    complete : bool
        The test's whole window is in the data (30 s, 120 s, a finished trial, the foot put
        down or 30 s reached).
    phase : str
        What the scorer sees now (``baseline``, ``seated``, ``standing``, ``stepping``,
        ``up``, ``on_one_foot`` ...).
    details : dict
        Test-specific values (window, targets, left-knee count, foot ...).
    """

    exercise: str
    count: int | None
    time_s: float | None
    repetitions: list
    confidence: float
    complete: bool
    phase: str
    details: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-ready dict (NaN as null)."""
        return json_safe(
            {
                "exercise": self.exercise,
                "count": self.count,
                "time_s": self.time_s,
                "repetitions": self.repetitions,
                "confidence": self.confidence,
                "complete": self.complete,
                "phase": self.phase,
                "details": self.details,
            }
        )

    def summary(self) -> str:
        """One line for a terminal."""
        what = (
            f"count {self.count}"
            if self.count is not None
            else (f"time {self.time_s:.2f} s" if self.time_s is not None else "no result")
        )
        extra = ""
        if self.exercise == "2MS":
            extra = f" (left knee {self.details.get('count_left')})"
        elif self.exercise == "US" and self.details.get("foot"):
            extra = f" (on the {self.details.get('stance_foot')} foot, {self.details.get('foot')} lifted)"
        return (
            f"{self.exercise}: {what}{extra}, confidence {self.confidence:.2f}{'' if self.complete else ', incomplete'}"
        )


# ---- helpers ---------------------------------------------------------------------------
def _crossing_before(t: list, x: list, i_from: int, level: float, rising: bool, i_min: int = 0) -> float | None:
    """Time of the last crossing of ``level`` before index ``i_from`` (inclusive), going up
    (``rising``) or down, by linear interpolation; None if none after ``i_min``."""
    sign = 1.0 if rising else -1.0
    k = min(i_from, len(x) - 1)
    while k > i_min:
        a, b = sign * (x[k - 1] - level), sign * (x[k] - level)
        if a < 0.0 <= b:
            return t[k - 1] + (t[k] - t[k - 1]) * (-a / (b - a))
        k -= 1
    return None


def _crossing_after(
    t: list, x: list, i_from: int, level: float, rising: bool, i_max: int | None = None
) -> float | None:
    """Time of the first crossing of ``level`` after index ``i_from``; None if none."""
    sign = 1.0 if rising else -1.0
    end = len(x) if i_max is None else min(len(x), i_max + 1)
    for k in range(max(i_from, 0) + 1, end):
        a, b = sign * (x[k - 1] - level), sign * (x[k] - level)
        if a < 0.0 <= b:
            return t[k - 1] + (t[k] - t[k - 1]) * (-a / (b - a))
    return None


def _transition(t: list, x: list, i_mid: int, a: float, b: float, i_lo: int, i_hi: int):
    """Start, midpoint and end (s) of the transition of x from level a to level b whose 50 %
    crossing is the last one at or before ``i_mid`` (searched within [i_lo, i_hi]).

    Returns (start_s, mid_s, end_s) or None when the crossings are not all found.
    """
    rising = b > a
    lv = {f: a + f * (b - a) for f in (0.25, 0.5, 0.75)}
    t50 = _crossing_before(t, x, i_mid, lv[0.5], rising, i_lo)
    if t50 is None:
        return None
    k50 = bisect.bisect_left(t, t50)
    t25 = _crossing_before(t, x, k50, lv[0.25], rising, i_lo)
    t75 = _crossing_after(t, x, k50 - 1, lv[0.75], rising, i_hi)
    if t25 is None or t75 is None or not t75 > t25:
        return None
    d = min(max((t75 - t25) / SPAN, 0.1), 4.0)
    return t50 - 0.5 * d, t50, t50 + 0.5 * d


# ---- base class ------------------------------------------------------------------------
class FitnessScorer:
    """Streaming scorer of one test: ``push`` frames, read ``score()`` at any time.

    Subclasses implement ``_on_baseline`` and ``_step`` and ``score``. The per-frame
    quality is kept as a running sum so the window's mean quality costs O(log n).
    """

    exercise = ""
    #: A scorer keeps at most this much of the input (s from its first frame) and ignores
    #: later frames: every test is over well within it (the longest, 2MS, takes 2 minutes
    #: from the first lift), and a live scorer left running must not grow without bound
    #: (docs/decisions.md). ``~/reset`` or an exercise change on the merger starts a new test.
    MAX_SPAN_S = 600.0
    #: And at most this many frames (those of MAX_SPAN_S at 30 Hz, both ends counted), however close their
    #: stamps: a recording replayed faster than real time is stamped as it is sent (a 10x replay sends 300
    #: frames per stamped second), and the span alone would then let the scorer hold ten times as many
    #: frames (docs/decisions.md). At 30 Hz the two bounds keep the same frames.
    MAX_FRAMES = int(MAX_SPAN_S * FRAME_RATE_HZ) + 1

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Forget everything: the next frame starts a new test."""
        self.t: list[float] = []
        self._cum_quality = [0.0]
        self.t_first: float | None = None
        self.baseline: dict | None = None
        self._baseline_buf: list[Sample] = []
        self.n_frames = 0
        self.n_ignored = 0  # frames after MAX_SPAN_S or MAX_FRAMES

    # -- feeding -------------------------------------------------------------------------
    def push(self, sample: Sample) -> None:
        """Feed one frame (times increasing; an earlier or repeated time is ignored)."""
        if self.t and not sample.time_s > self.t[-1]:
            return
        if self.t_first is not None and (
            sample.time_s - self.t_first > self.MAX_SPAN_S or self.n_frames >= self.MAX_FRAMES
        ):
            self.n_ignored += 1
            return
        self.n_frames += 1
        self.t.append(sample.time_s)
        q = sample.quality if np.isfinite(sample.quality) else 0.0
        self._cum_quality.append(self._cum_quality[-1] + min(max(q, 0.0), 1.0))
        if self.t_first is None:
            self.t_first = sample.time_s
        if self.baseline is None:
            dt = sample.time_s - self.t_first
            if dt >= BASELINE_FROM_S:
                self._baseline_buf.append(sample)
            if dt >= BASELINE_TO_S:
                base = self._make_baseline(self._baseline_buf)
                if base is not None:
                    self.baseline = base
                    self._baseline_buf = []
                    self._on_baseline()
            self._step_pre(sample)
            return
        self._step(sample)

    def push_many(self, samples: Iterable[Sample]) -> FitnessScorer:
        for s in samples:
            self.push(s)
        return self

    # -- hooks ---------------------------------------------------------------------------
    def _make_baseline(self, buf: list[Sample]) -> dict | None:
        def med(values):
            v = np.array([x for x in values if np.isfinite(x)])
            return float(np.median(v)) if v.size else float("nan")

        base = {
            "knee_flexion_rad": {s: med(b.knee_flexion_rad[s] for b in buf) for s in SIDES},
            "hip_flexion_rad": {s: med(b.hip_flexion_rad[s] for b in buf) for s in SIDES},
            "height_m": {j: med(b.positions_m[j][1] for b in buf) for j in buf[0].positions_m} if buf else {},
            "thigh_length_m": med(b.thigh_length_m for b in buf),
            "shank_length_m": med(b.shank_length_m for b in buf),
        }
        needed = (
            list(base["knee_flexion_rad"].values())
            + [base["thigh_length_m"], base["shank_length_m"]]
            + [
                base["height_m"].get(j, float("nan"))
                for j in ("hip_left", "hip_right", "knee_left", "knee_right", "ankle_left", "ankle_right")
            ]
        )
        if not all(np.isfinite(needed)):
            return None  # keep collecting until the legs have been seen
        return base

    def _on_baseline(self) -> None:
        pass

    def _step_pre(self, sample: Sample) -> None:
        pass

    def _step(self, sample: Sample) -> None:
        raise NotImplementedError

    def score(self) -> Score:
        raise NotImplementedError

    # -- shared --------------------------------------------------------------------------
    def quality_between(self, t_from: float, t_to: float) -> float:
        """Mean frame quality over [t_from, t_to] (s); frames missing from the 30 Hz grid count 0."""
        if not self.t or not t_to > t_from:
            return 0.0
        i0 = bisect.bisect_left(self.t, t_from)
        i1 = bisect.bisect_right(self.t, t_to)
        total = self._cum_quality[i1] - self._cum_quality[i0]
        expected = max(1.0, (t_to - t_from) * FRAME_RATE_HZ)
        return float(min(1.0, total / expected))

    def _base_score(self, **kw) -> Score:
        score = Score(exercise=self.exercise, **kw)
        if self.n_ignored:
            score.details["frames_ignored_after_max_span"] = self.n_ignored
        return score


def _mean_knee(sample: Sample) -> float:
    v = [sample.knee_flexion_rad[s] for s in SIDES if np.isfinite(sample.knee_flexion_rad[s])]
    return float(np.mean(v)) if v else float("nan")


def _mean_hip(sample: Sample) -> float:
    v = [sample.hip_flexion_rad[s] for s in SIDES if np.isfinite(sample.hip_flexion_rad[s])]
    return float(np.mean(v)) if v else float("nan")


class _HeldSeries:
    """A signal sampled per frame with NaN replaced by the last finite value."""

    def __init__(self) -> None:
        self.x: list[float] = []

    def append(self, v: float) -> float:
        if not np.isfinite(v):
            v = self.x[-1] if self.x else float("nan")
        self.x.append(v)
        return v


# ---- 30-second chair stand -------------------------------------------------------------
class ChairStandScorer(FitnessScorer):
    """30-second chair stand: full stands within 30 s of the first rise (module docstring)."""

    exercise = "30SCS"
    WINDOW_S = 30.0
    STAND_KNEE_RAD = math.radians(25.0)
    STAND_HIP_RAD = math.radians(35.0)
    BORDER_S = 0.15
    BORDER_KNEE_RAD = math.radians(5.0)

    def reset(self) -> None:
        super().reset()
        self.knee = _HeldSeries()
        self.hip = _HeldSeries()
        self.i0 = 0  # index of the first post-baseline frame in self.t
        self.state = "baseline"
        self.reps: list[dict] = []
        self._open: dict | None = None  # the stand in progress
        self._since_last = 0  # index where the current seated phase began

    def _step_pre(self, sample: Sample) -> None:
        self.knee.append(_mean_knee(sample))
        self.hip.append(_mean_hip(sample))

    def _on_baseline(self) -> None:
        b = self.baseline
        self.k_seated = float(np.mean(list(b["knee_flexion_rad"].values())))
        self.k_rearm = 0.5 * (self.k_seated + self.STAND_KNEE_RAD)
        self.state = "seated"
        self.i0 = len(self.t) - 1
        self._since_last = self.i0

    def _step(self, sample: Sample) -> None:
        k = self.knee.append(_mean_knee(sample))
        h = self.hip.append(_mean_hip(sample))
        i = len(self.t) - 1
        if self.state == "seated":
            if k <= self.STAND_KNEE_RAD and h <= self.STAND_HIP_RAD:
                self.state = "standing"
                self._open = {"i_in": i, "i_min": i, "i_seated_from": self._since_last}
        elif self.state == "standing":
            op = self._open
            if k < self.knee.x[op["i_min"]]:
                op["i_min"] = i
            if k > self.k_rearm:
                self.reps.append(self._rep(op, i))
                self._open = None
                self._since_last = i
                self.state = "seated"

    def _rep(self, op: dict, i_end: int) -> dict:
        t, x = self.t, self.knee.x
        k_min = x[op["i_min"]]
        lo = op["i_seated_from"]
        tr = _transition(t, x, op["i_min"], self.k_seated, k_min, lo, op["i_min"])
        if tr is None:  # crossings not all found: the first frame past the stand threshold
            start, end = t[op["i_in"]], t[op["i_in"]]
        else:
            start, _, end = tr
        seated_peak = max(x[lo : op["i_in"] + 1]) if op["i_in"] >= lo else float("nan")
        return {
            "time_s": end,
            "rise_start_s": start,
            "knee_flexion_min_deg": _deg(k_min),
            "knee_flexion_peak_deg": _deg(seated_peak),
            "hip_flexion_min_deg": _deg(min(self.hip.x[op["i_in"] : i_end + 1])),
        }

    def score(self) -> Score:
        reps = list(self.reps)
        if self._open is not None:
            reps.append(self._rep(self._open, len(self.t) - 1))
        if self.baseline is None or not reps:
            return self._base_score(
                count=0 if self.baseline is not None else None,
                time_s=None,
                repetitions=[],
                confidence=0.0,
                complete=False,
                phase=self.state,
                details={
                    "window_start_s": None,
                    "window_end_s": None,
                    "seated_knee_flexion_deg": _deg(getattr(self, "k_seated", None)),
                },
            )
        start = reps[0]["rise_start_s"]
        end = start + self.WINDOW_S
        last = self.t[-1] + FRAME_PERIOD_S
        border = 0
        for r in reps:
            r["in_window"] = bool(start - 1e-9 <= r["time_s"] <= end)
            if abs(r["time_s"] - end) < self.BORDER_S or (
                r["knee_flexion_min_deg"] is not None
                and math.radians(r["knee_flexion_min_deg"]) > self.STAND_KNEE_RAD - self.BORDER_KNEE_RAD
            ):
                border += 1
        count = sum(r["in_window"] for r in reps)
        coverage = min(1.0, max(0.0, (last - start) / self.WINDOW_S))
        quality = self.quality_between(start, min(end, last))
        confidence = quality * coverage * CLARITY_FACTOR**border
        return self._base_score(
            count=int(count),
            time_s=None,
            repetitions=reps,
            confidence=float(confidence),
            complete=last >= end,
            phase=self.state,
            details={
                "window_start_s": start,
                "window_end_s": end,
                "stands_after_window": len(reps) - count,
                "quality": quality,
                "coverage": coverage,
                "borderline": border,
                "seated_knee_flexion_deg": _deg(self.k_seated),
            },
        )


# ---- 2-minute step ---------------------------------------------------------------------
#: Leg length (hip to ankle) as a fraction of body height (core.body_ratios).
THIGH_PLUS_SHANK_H = THIGH_H + SHANK_H


class TwoMinuteStepScorer(FitnessScorer):
    """2-minute step: knee raises to the SFT target height within 120 s (module docstring)."""

    exercise = "2MS"
    WINDOW_S = 120.0
    BORDER_M = 0.01
    PEAK_FIT_S = 0.15
    CONFIRM_DROP_M = 0.03

    def reset(self) -> None:
        super().reset()
        self.state = "baseline"
        self.ky: dict = {s: _HeldSeries() for s in SIDES}
        self.side_state = {s: "down" for s in SIDES}
        self.lifts: dict[str, list] = {s: [] for s in SIDES}  # finished excursions above the re-arm level
        self._open: dict[str, dict | None] = {s: None for s in SIDES}
        self.start_s: float | None = None

    def _step_pre(self, sample: Sample) -> None:
        for s in SIDES:
            self.ky[s].append(sample.height_m(f"knee_{s}"))

    def _on_baseline(self) -> None:
        b = self.baseline
        h = (b["thigh_length_m"] + b["shank_length_m"]) / THIGH_PLUS_SHANK_H
        hip = {s: b["height_m"][f"hip_{s}"] for s in SIDES}
        crest = {s: hip[s] + (ILIAC_CREST_H - HIP_HEIGHT_H) * h for s in SIDES}
        self.body_height_m = h
        self.crest_m = 0.5 * (crest["left"] + crest["right"])
        self.patella_m = {s: hip[s] - b["thigh_length_m"] for s in SIDES}
        self.target_m = {s: 0.5 * (self.patella_m[s] + crest[s]) for s in SIDES}
        self.rearm_m = {s: self.patella_m[s] + 0.5 * (self.target_m[s] - self.patella_m[s]) for s in SIDES}
        self.lift_m = {s: self.patella_m[s] + 0.25 * (self.target_m[s] - self.patella_m[s]) for s in SIDES}
        self.state = "standing"

    def _step(self, sample: Sample) -> None:
        t = sample.time_s
        i = len(self.t) - 1
        for s in SIDES:
            raw = sample.height_m(f"knee_{s}")
            y = self.ky[s].append(raw)
            if not np.isfinite(raw):
                continue
            if self.start_s is None and y > self.lift_m[s]:
                self.start_s = t
                self.state = "stepping"
            op = self._open[s]
            if self.side_state[s] == "down":
                if y >= self.rearm_m[s]:
                    self.side_state[s] = "up"
                    self._open[s] = {"i_peak": i, "knee": sample.knee_flexion_rad[s], "hip": sample.hip_flexion_rad[s]}
            else:
                if y > self.ky[s].x[op["i_peak"]]:
                    op["i_peak"] = i
                for key, v in (("knee", sample.knee_flexion_rad[s]), ("hip", sample.hip_flexion_rad[s])):
                    if np.isfinite(v) and not v <= op[key]:
                        op[key] = v
                if y < self.rearm_m[s]:
                    self.lifts[s].append(self._lift(s, op))
                    self._open[s] = None
                    self.side_state[s] = "down"

    def _peak(self, side: str, i_peak: int) -> tuple[float, float]:
        """Peak time (s) and height (m) of an excursion: the highest 3-frame centred mean of
        the knee height within PEAK_FIT_S of its highest frame (the highest frame alone is
        biased up by the noise; a parabola through the flat top of a raise overshoots it)."""
        t, y = self.t, self.ky[side].x
        i0 = max(1, bisect.bisect_left(t, t[i_peak] - self.PEAK_FIT_S))
        i1 = min(len(t) - 1, bisect.bisect_right(t, t[i_peak] + self.PEAK_FIT_S))
        if i1 <= i0:
            return t[i_peak], y[i_peak]
        yy = np.asarray(y[i0 - 1 : i1 + 1])
        mean3 = (yy[:-2] + yy[1:-1] + yy[2:]) / 3.0
        k = int(np.argmax(mean3))
        return t[i0 + k], float(mean3[k])

    def _lift(self, side: str, op: dict) -> dict:
        tp, yp = self._peak(side, op["i_peak"])
        return {
            "side": side,
            "time_s": tp,
            "peak_height_above_target_m": yp - self.target_m[side],
            "reached": bool(yp >= self.target_m[side]),
            "knee_flexion_peak_deg": _deg(op["knee"]),
            "hip_flexion_peak_deg": _deg(op["hip"]),
        }

    def score(self) -> Score:
        if self.baseline is None:
            return self._base_score(
                count=None,
                time_s=None,
                repetitions=[],
                confidence=0.0,
                complete=False,
                phase=self.state,
                details={"count_left": None},
            )
        lifts = {s: list(self.lifts[s]) for s in SIDES}
        for s in SIDES:
            op = self._open[s]
            # an excursion still open counts once past its peak: PEAK_FIT_S later and 3 cm lower
            if (
                op is not None
                and self.t[-1] - self.t[op["i_peak"]] >= self.PEAK_FIT_S
                and self.ky[s].x[-1] < self.ky[s].x[op["i_peak"]] - self.CONFIRM_DROP_M
            ):
                lifts[s].append(self._lift(s, op))
        last = self.t[-1] + FRAME_PERIOD_S
        start = self.start_s
        end = None if start is None else start + self.WINDOW_S
        counts, border, reps, short = {}, 0, {}, {}
        for s in SIDES:
            inside = [r for r in lifts[s] if end is None or r["time_s"] <= end]
            reps[s] = [r for r in inside if r["reached"]]
            short[s] = len(inside) - len(reps[s])
            counts[s] = len(reps[s])
            border += sum(abs(r["peak_height_above_target_m"]) < self.BORDER_M for r in inside)
        if start is None:
            coverage, quality = 0.0, self.quality_between(self.t_first, last)
        else:
            coverage = min(1.0, (last - start) / self.WINDOW_S)
            quality = self.quality_between(start, min(end, last))
        confidence = quality * coverage * CLARITY_FACTOR**border
        reps_all = [{k: v for k, v in r.items() if k != "reached"} for r in reps["right"] + reps["left"]]
        return self._base_score(
            count=counts["right"],
            time_s=None,
            repetitions=reps_all,
            confidence=float(confidence),
            complete=end is not None and last >= end,
            phase=self.state,
            details={
                "count_left": counts["left"],
                "window_start_s": start,
                "window_end_s": end,
                "target_height_m": dict(self.target_m),
                "standing_knee_height_m": dict(self.patella_m),
                "iliac_crest_height_m": self.crest_m,
                "body_height_estimate_m": self.body_height_m,
                "lifts_below_target": dict(short),
                "quality": quality,
                "coverage": coverage,
                "borderline": border,
            },
        )


# ---- 8-foot up-and-go ------------------------------------------------------------------
class UpAndGoScorer(FitnessScorer):
    """8-foot up-and-go: rise start to seated again, with the turn (module docstring)."""

    exercise = "8FUAG"
    RISE_FRACTION = 0.5
    SEATED_FRACTION = 0.8
    SEATED_HOLD_S = 0.5
    TURN_RAD = math.radians(90.0)
    STAND_LEVEL_LOOK_S = 0.8
    STAND_KNEE_RAD = math.radians(25.0)

    def reset(self) -> None:
        super().reset()
        self.knee = _HeldSeries()
        self.heading: list[float] = []
        self.state = "baseline"
        self.trials: list[dict] = []
        self._open: dict | None = None
        self._seated_since: int | None = None
        self._since_last = 0

    def _push_heading(self, sample: Sample) -> None:
        h = sample.heading_rad
        if not np.isfinite(h):
            h = self.heading[-1] if self.heading else float("nan")
        elif self.heading and np.isfinite(self.heading[-1]):
            prev = self.heading[-1]
            h = prev + math.remainder(h - prev, 2 * math.pi)  # unwrapped
        self.heading.append(h)

    def _step_pre(self, sample: Sample) -> None:
        self.knee.append(_mean_knee(sample))
        self._push_heading(sample)

    def _on_baseline(self) -> None:
        self.k_seated = float(np.mean(list(self.baseline["knee_flexion_rad"].values())))
        self.state = "seated"
        self._since_last = len(self.t) - 1

    def _level(self, fraction_to_standing: float) -> float:
        return self.k_seated + fraction_to_standing * (self.STAND_KNEE_RAD * 0.4 - self.k_seated)

    def _step(self, sample: Sample) -> None:
        k = self.knee.append(_mean_knee(sample))
        self._push_heading(sample)
        i = len(self.t) - 1
        if self.state == "seated":
            if k < self._level(self.RISE_FRACTION):
                self.state = "up"
                self._open = {"i_rise": i, "i_from": self._since_last, "h0": None, "turn_s": None}
        elif self.state == "up":
            op = self._open
            if op["h0"] is None and self.t[i] - self.t[op["i_rise"]] >= 0.3:
                op["h0"] = float(np.nanmedian(self.heading[op["i_rise"] : i + 1]))
            if op["h0"] is not None and op["turn_s"] is None and abs(self.heading[i] - op["h0"]) >= self.TURN_RAD:
                h_prev, h_now = abs(self.heading[i - 1] - op["h0"]), abs(self.heading[i] - op["h0"])
                w = (self.TURN_RAD - h_prev) / (h_now - h_prev) if h_now > h_prev else 1.0
                op["turn_s"] = self.t[i - 1] + w * (self.t[i] - self.t[i - 1])
            seated_level = self.k_seated + (1 - self.SEATED_FRACTION) * (self._level(1.0) - self.k_seated)
            if k > seated_level:
                if self._seated_since is None:
                    self._seated_since = i
                if self.t[i] - self.t[self._seated_since] >= self.SEATED_HOLD_S:
                    self.trials.append(self._trial(op, self._seated_since, i, finished=True))
                    self._open, self._seated_since = None, None
                    self._since_last = i
                    self.state = "seated"
            else:
                self._seated_since = None

    def _trial(self, op: dict, i_seated: int | None, i_now: int, finished: bool) -> dict:
        t, x = self.t, self.knee.x
        i_rise = op["i_rise"]
        i_look = bisect.bisect_right(t, t[i_rise] + self.STAND_LEVEL_LOOK_S)
        k_stand = min(x[i_rise : max(i_look, i_rise + 1)])
        i_hi = min(i_look, len(x) - 1)
        rise = _transition(t, x, i_hi, self.k_seated, k_stand, op["i_from"], i_hi)
        rise_start, rise_end = (rise[0], rise[2]) if rise else (t[i_rise], t[i_rise])
        out = {
            "rise_start_s": rise_start,
            "standing_s": rise_end,
            "turn_s": op["turn_s"],
            "sit_start_s": None,
            "sit_end_s": None,
            "time_s": None,
            "completed": False,
            "knee_flexion_min_deg": _deg(min(x[i_rise : i_now + 1])),
        }
        if finished:
            i_mid = bisect.bisect_right(t, t[i_seated] + self.SEATED_HOLD_S) - 1
            mid = self._level(0.5)
            # the sit's 50 % crossing is the last upward crossing of the midpoint before seated
            t50 = _crossing_before(t, x, i_seated, mid, True, i_rise)
            if t50 is not None:
                k50 = bisect.bisect_left(t, t50)
                i_lo = bisect.bisect_left(t, t50 - self.STAND_LEVEL_LOOK_S)
                k_stand2 = min(x[i_lo : k50 + 1])
                sit = _transition(t, x, k50, k_stand2, self.k_seated, max(i_lo - 1, i_rise), i_mid)
            else:
                sit = None
            sit_start, sit_end = (sit[0], sit[2]) if sit else (t[i_seated], t[i_seated])
            out.update(
                sit_start_s=sit_start,
                sit_end_s=sit_end,
                time_s=sit_end - rise_start,
                completed=op["turn_s"] is not None,
            )
        return out

    def score(self) -> Score:
        trials = list(self.trials)
        if self._open is not None:
            trials.append(self._trial(self._open, None, len(self.t) - 1, finished=False))
        done = [tr for tr in trials if tr["completed"]]
        last = self.t[-1] + FRAME_PERIOD_S if self.t else 0.0
        first = done[0] if done else None
        if first is not None:
            quality = self.quality_between(first["rise_start_s"], first["sit_end_s"])
            confidence, time_s = quality, first["time_s"]
        else:
            quality = self.quality_between(self.t_first, last) if self.t else 0.0
            confidence, time_s = 0.0, None
        for k, tr in enumerate(trials):
            tr["trial"] = k + 1
        return self._base_score(
            count=None,
            time_s=time_s,
            repetitions=trials,
            confidence=float(confidence),
            complete=first is not None,
            phase=self.state,
            details={
                "best_time_s": min((tr["time_s"] for tr in done), default=None),
                "rise_start_s": first and first["rise_start_s"],
                "turn_s": first and first["turn_s"],
                "sit_end_s": first and first["sit_end_s"],
                "trials_completed": len(done),
                "seated_knee_flexion_deg": _deg(getattr(self, "k_seated", None)),
                "quality": quality,
            },
        )


# ---- unipedal stance -------------------------------------------------------------------
class UnipedalStanceScorer(FitnessScorer):
    """Unipedal stance: time one foot is held off the ground, at most 30 s (module docstring)."""

    exercise = "US"
    LIFT_M = 0.02
    DETECT_M = 0.05
    DOWN_FRACTION = 0.5
    RUN_FRAMES = 3
    HOLD_FROM_S, HOLD_TO_S = 0.3, 1.0
    CAP_S = 30.0

    def reset(self) -> None:
        super().reset()
        self.state = "baseline"
        self.foot: str | None = None
        self.elev: dict = {s: _HeldSeries() for s in SIDES}
        self._run: dict = {s: 0 for s in SIDES}  # frames running above DETECT_M
        self.i_lift_det: int | None = None
        self.i_down_det: int | None = None
        self._below = 0
        self.peak_knee = float("nan")

    def _on_baseline(self) -> None:
        self.base_ankle = {s: self.baseline["height_m"][f"ankle_{s}"] for s in SIDES}
        self.state = "standing"

    def _step_pre(self, sample: Sample) -> None:
        for s in SIDES:
            self.elev[s].append(float("nan"))

    def _step(self, sample: Sample) -> None:
        i = len(self.t) - 1
        e = {s: self.elev[s].append(sample.height_m(f"ankle_{s}") - self.base_ankle[s]) for s in SIDES}
        if self.state == "standing":
            for s in SIDES:
                self._run[s] = self._run[s] + 1 if e[s] > self.DETECT_M else 0
                if self._run[s] >= self.RUN_FRAMES:
                    self.foot, self.i_lift_det, self.state = s, i, "on_one_foot"
                    break
        elif self.state == "on_one_foot":
            k = sample.knee_flexion_rad[self.foot]
            if np.isfinite(k) and not k <= self.peak_knee:
                self.peak_knee = k
            if self.t[i] - self.t[self.i_lift_det] < self.HOLD_TO_S:
                return
            hold = self._hold_level(self.i_lift_det)
            self._below = self._below + 1 if e[self.foot] < self.DOWN_FRACTION * hold else 0
            if self._below >= self.RUN_FRAMES:
                self.i_down_det, self.state = i, "down"

    def _hold_level(self, i_det: int) -> float:
        t, x = self.t, self.elev[self.foot].x
        i0 = bisect.bisect_left(t, t[i_det] + self.HOLD_FROM_S)
        i1 = bisect.bisect_right(t, t[i_det] + self.HOLD_TO_S)
        v = x[i0 : max(i1, i0 + 1)]
        return float(np.median(v)) if v else float("nan")

    def _lift_time(self) -> float:
        """Time the ankle passed LIFT_M on the way up: on the minimum-jerk fit of the rise from
        the standing level (0) to the hold level; the plain crossing when that fails."""
        t, x, i = self.t, self.elev[self.foot].x, self.i_lift_det
        i_lo = bisect.bisect_left(t, t[i] - 2.0)
        plain = _crossing_before(t, x, i, self.LIFT_M, True, i_lo)
        if t[-1] - t[i] >= self.HOLD_TO_S:
            hold = self._hold_level(i)
            i_hi = bisect.bisect_right(t, t[i] + self.HOLD_TO_S) - 1
            tr = _transition(t, x, i_hi, 0.0, hold, i_lo, i_hi)
            if tr is not None and hold > self.LIFT_M:
                return tr[0] + (tr[2] - tr[0]) * _mj_inverse(self.LIFT_M / hold)
        return plain if plain is not None else t[i]

    def _down_time(self) -> float:
        """Time the ankle came back to LIFT_M: minimum-jerk fit of the descent from the hold
        level just before it to 0."""
        t, x, i = self.t, self.elev[self.foot].x, self.i_down_det
        i_lo = self.i_lift_det
        hold = self._hold_level(self.i_lift_det)
        t50 = _crossing_before(t, x, i, 0.5 * hold, False, i_lo)
        if t50 is not None:
            j0 = bisect.bisect_left(t, t50 - 1.0)
            j1 = bisect.bisect_left(t, t50 - 0.3)
            v = x[max(j0, i_lo) : max(j1, i_lo + 1)]
            level = float(np.median(v)) if v else hold
            tr = _transition(t, x, i, level, 0.0, i_lo, min(len(x) - 1, bisect.bisect_right(t, t[i] + 1.0)))
            if tr is not None and level > self.LIFT_M:
                return tr[0] + (tr[2] - tr[0]) * _mj_inverse((level - self.LIFT_M) / level)
        plain = _crossing_after(t, x, i_lo, self.LIFT_M, False)
        return plain if plain is not None else t[i]

    def score(self) -> Score:
        last = self.t[-1] + FRAME_PERIOD_S if self.t else 0.0
        if self.i_lift_det is None:
            return self._base_score(
                count=None,
                time_s=None,
                repetitions=[],
                confidence=0.0,
                complete=False,
                phase=self.state,
                details={"foot": None, "stance_foot": None},
            )
        lift_s = self._lift_time()
        down_s = self._down_time() if self.i_down_det is not None else None
        end = down_s if down_s is not None else last
        held = end - lift_s
        time_s = min(self.CAP_S, held)
        complete = down_s is not None or held >= self.CAP_S
        coverage = 1.0 if complete else min(1.0, max(0.0, held) / self.CAP_S)
        quality = self.quality_between(lift_s, min(end, lift_s + self.CAP_S))
        stance = "right" if self.foot == "left" else "left"
        rep = {
            "foot": self.foot,
            "lift_s": lift_s,
            "down_s": down_s,
            "time_s": time_s,
            "knee_flexion_peak_deg": _deg(self.peak_knee),
            "ankle_elevation_hold_m": self._hold_level(self.i_lift_det),
        }
        return self._base_score(
            count=None,
            time_s=float(time_s),
            repetitions=[rep],
            confidence=float(quality * coverage),
            complete=bool(complete),
            phase=self.state,
            details={
                "foot": self.foot,
                "stance_foot": stance,
                "lift_s": lift_s,
                "down_s": down_s,
                "capped": held >= self.CAP_S,
                "quality": quality,
                "coverage": coverage,
            },
        )


SCORERS = {"2MS": TwoMinuteStepScorer, "30SCS": ChairStandScorer, "8FUAG": UpAndGoScorer, "US": UnipedalStanceScorer}


def make_scorer(exercise: str) -> FitnessScorer:
    """A fresh streaming scorer of ``exercise`` (one of :data:`EXERCISES`)."""
    try:
        return SCORERS[exercise]()
    except KeyError:
        raise ValueError(f"unknown exercise {exercise!r}: expected one of {', '.join(EXERCISES)}") from None


def score_samples(exercise: str, samples: Iterable[Sample]) -> Score:
    """Run the streaming scorer of ``exercise`` over ``samples`` and return its final score."""
    return make_scorer(exercise).push_many(samples).score()


def score_table(exercise: str, columns, table: np.ndarray) -> Score:
    """Score a filtered output table (``core.merge.output_columns()`` names), row by row."""
    reader = TableReader(columns)
    scorer = make_scorer(exercise)
    for row in np.asarray(table, dtype=float):
        scorer.push(reader.sample(row))
    return scorer.score()


def score_raw(exercise: str, times_s: np.ndarray, positions_m: np.ndarray, states: np.ndarray) -> Score:
    """Score raw (unfiltered) Kinect joints with the same scorer (angles by vector geometry)."""
    return score_samples(exercise, samples_from_raw(times_s, positions_m, states))
