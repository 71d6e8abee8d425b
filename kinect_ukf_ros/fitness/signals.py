"""The per-frame quantities the fitness scorers read, from filtered or raw skeletons.

One :class:`Sample` per frame holds what the four tests need: both knee and hip flexion
angles (rad), the heights and positions of the leg joints (m, camera space, +y up), the
thigh and shank lengths (m), the pelvis heading (rad) and a data quality in [0, 1]. The
scorers (:mod:`.scoring`) only ever see samples, so filtered and raw input are scored by
the same code with the same thresholds; only the extraction differs:

* **Filtered** (a row of ``core.merge.output_columns()``, from ``kinect-ukf filter`` or a live
  ``MergedStep``): knee and hip flexion are the filter's own DOFs
  (``knee_<side>_flexion``, ``hip_<side>_flexion``); joint positions are the filtered
  ones; lengths are the filter's calibrated link lengths
  (``length_hip_<side>_knee_<side>``, ``length_knee_<side>_ankle_<side>``); quality is
  ``observed_lower / 9``: the share of the lower chain's nine joints that entered the
  frame's update (joints left out by the innovation gate, not tracked or missing do
  not, so ``gated_lower`` lowers it through ``observed_lower``; a predict-only frame
  scores 0).
* **Raw** (the Kinect's own joints, :func:`samples_from_raw`): knee flexion is the angle
  between the thigh (hip to knee) and shank (knee to ankle) vectors, hip flexion the
  angle between the thigh and the trunk's downward line (spine_mid to spine_base), both
  by vector geometry, 0 when straight; lengths are that frame's joint distances;
  quality is the share of the nine lower-chain joints reported *tracked* (state 2).
  A joint that is not tracked (state 0) or not finite makes the values that need it NaN.

Both: the pelvis heading is ``atan2(-r_z, r_x)`` of the hip line ``r = hip_right -
hip_left`` (0 facing the sensor, turning to the person's left positive, as the
simulator's ``heading``), computed from positions in both cases.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from ..core.chains import CHAINS
from ..core.skeleton import JOINT_INDEX, TrackingState

SIDES = ("left", "right")
#: Joints a sample carries (positions, m).
JOINTS = ("spine_base", "hip_left", "knee_left", "ankle_left", "hip_right", "knee_right", "ankle_right")
#: The lower chain's observed joints (quality counts these).
LOWER_JOINTS = CHAINS["lower"].joint_names
N_LOWER = len(LOWER_JOINTS)


@dataclass(frozen=True)
class Sample:
    """What the scorers read from one frame.

    Attributes
    ----------
    time_s : float
        Frame time (s).
    knee_flexion_rad, hip_flexion_rad : dict of str -> float
        By side (``left``/``right``), radians, 0 straight, flexion positive. NaN unknown.
    positions_m : dict of str -> ndarray (3,)
        Camera-space positions (m) of :data:`JOINTS`; NaN unknown.
    thigh_length_m, shank_length_m : float
        Mean over both sides (m); NaN unknown.
    heading_rad : float
        Pelvis heading from the hip line, wrapped to (-pi, pi]; NaN unknown.
    quality : float
        Data quality in [0, 1] (see the module docstring).
    """

    time_s: float
    knee_flexion_rad: dict
    hip_flexion_rad: dict
    positions_m: dict
    thigh_length_m: float
    shank_length_m: float
    heading_rad: float
    quality: float

    def height_m(self, joint: str) -> float:
        """Camera y (m, up) of ``joint``."""
        return float(self.positions_m[joint][1])


def heading_from_hips_rad(hip_left_m: np.ndarray, hip_right_m: np.ndarray) -> float:
    """Heading (rad) of the hip line: 0 facing the sensor, turning left positive."""
    r = np.asarray(hip_right_m, float) - np.asarray(hip_left_m, float)
    return float(np.arctan2(-r[2], r[0]))


def _angle_rad(a: np.ndarray, b: np.ndarray) -> float:
    """Unsigned angle (rad) between vectors a and b; NaN if either is zero or not finite."""
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    if not (np.isfinite(na) and np.isfinite(nb)) or na == 0 or nb == 0:
        return float("nan")
    return float(np.arccos(np.clip(np.dot(a, b) / (na * nb), -1.0, 1.0)))


# ---- filtered --------------------------------------------------------------------------
class TableReader:
    """Turns rows of a filtered table (``core.merge.output_columns()`` names) into samples.

    Parameters
    ----------
    columns : sequence of str
        The table's column names; every column used must be present.
    """

    def __init__(self, columns: Sequence[str]) -> None:
        idx = {c: i for i, c in enumerate(columns)}
        need = ["time", "observed_lower"] + [f"{j}_{a}" for j in JOINTS for a in "xyz"]
        for s in SIDES:
            need += [f"knee_{s}_flexion", f"hip_{s}_flexion", f"length_hip_{s}_knee_{s}", f"length_knee_{s}_ankle_{s}"]
        missing = [c for c in need if c not in idx]
        if missing:
            raise KeyError(
                f"not a filtered table: missing column(s) {', '.join(missing[:4])}"
                + (" ..." if len(missing) > 4 else "")
            )
        self._i = {c: idx[c] for c in need}
        self._pos = {j: [idx[f"{j}_{a}"] for a in "xyz"] for j in JOINTS}

    def sample(self, row: Sequence[float]) -> Sample:
        """The sample of one row (values in the reader's column order)."""
        row = np.asarray(row, dtype=float)
        i = self._i
        pos = {j: row[k] for j, k in self._pos.items()}
        observed = float(row[i["observed_lower"]])
        quality = min(max(observed / N_LOWER, 0.0), 1.0) if np.isfinite(observed) else 0.0
        return Sample(
            time_s=float(row[i["time"]]),
            knee_flexion_rad={s: float(row[i[f"knee_{s}_flexion"]]) for s in SIDES},
            hip_flexion_rad={s: float(row[i[f"hip_{s}_flexion"]]) for s in SIDES},
            positions_m=pos,
            thigh_length_m=_mean2(row[i["length_hip_left_knee_left"]], row[i["length_hip_right_knee_right"]]),
            shank_length_m=_mean2(row[i["length_knee_left_ankle_left"]], row[i["length_knee_right_ankle_right"]]),
            heading_rad=heading_from_hips_rad(pos["hip_left"], pos["hip_right"]),
            quality=quality,
        )


def _mean2(a, b) -> float:
    """``float(np.mean([a, b]))`` to the bit (numpy sums from 0.0, then divides), without numpy's per-call cost."""
    return ((0.0 + float(a)) + float(b)) / 2


def samples_from_table(columns: Sequence[str], table: np.ndarray) -> Iterator[Sample]:
    """Samples of every row of a filtered table, in row order."""
    reader = TableReader(columns)
    for row in np.asarray(table, dtype=float):
        yield reader.sample(row)


def sample_from_merged(step) -> Sample:
    """The sample of a live ``core.merge.MergedStep`` (via its ``row()``)."""
    reader = _READERS.get("merged")
    if reader is None:
        from ..core.merge import output_columns

        reader = _READERS["merged"] = _merged_reader(tuple(output_columns()))
    return reader.sample(step.row())


_READERS: dict = {}


def _merged_reader(columns: tuple) -> TableReader:
    if columns not in _READERS:
        _READERS[columns] = TableReader(columns)
    return _READERS[columns]


# ---- raw -------------------------------------------------------------------------------
def sample_from_raw(time_s: float, positions_m: np.ndarray, states: np.ndarray) -> Sample:
    """The sample of one raw Kinect frame (25 joints, tracking states 0/1/2).

    Parameters
    ----------
    time_s : float
    positions_m : ndarray, shape (25, 3)
    states : ndarray, shape (25,)
    """
    positions_m = np.asarray(positions_m, dtype=float).reshape(-1, 3)
    states = np.asarray(states).reshape(-1)
    usable = (states > TrackingState.NOT_TRACKED) & np.isfinite(positions_m).all(axis=1)
    nan3 = np.full(3, np.nan)

    def p(name: str) -> np.ndarray:
        k = JOINT_INDEX[name]
        return positions_m[k] if usable[k] else nan3

    pos = {j: p(j) for j in JOINTS}
    trunk_down = p("spine_base") - p("spine_mid")
    knee, hip, thigh, shank = {}, {}, [], []
    for s in SIDES:
        th = pos[f"knee_{s}"] - pos[f"hip_{s}"]
        sh = pos[f"ankle_{s}"] - pos[f"knee_{s}"]
        knee[s] = _angle_rad(th, sh)
        hip[s] = _angle_rad(trunk_down, th)
        thigh.append(np.linalg.norm(th))
        shank.append(np.linalg.norm(sh))
    tracked = sum(int(states[JOINT_INDEX[j]] == TrackingState.TRACKED) for j in LOWER_JOINTS)
    return Sample(
        time_s=float(time_s),
        knee_flexion_rad=knee,
        hip_flexion_rad=hip,
        positions_m=pos,
        thigh_length_m=float(np.mean(thigh)),
        shank_length_m=float(np.mean(shank)),
        heading_rad=heading_from_hips_rad(pos["hip_left"], pos["hip_right"]),
        quality=tracked / N_LOWER,
    )


def samples_from_raw(times_s: np.ndarray, positions_m: np.ndarray, states: np.ndarray) -> Iterable[Sample]:
    """Samples of a raw recording (the main participant's arrays: (N,), (N, 25, 3), (N, 25))."""
    for t, p, s in zip(np.asarray(times_s, float), positions_m, states):
        yield sample_from_raw(float(t), p, s)
