"""Observation screening: which joints of a frame enter the UKF update, and how much each counts.

Pure functions over arrays, one per test, and :func:`screen`, which runs them in order on one
frame of one chain and returns a :class:`Screening`. ``ChainFilter`` sequences predict ->
screen -> update; nothing here touches the filter.

The tests (the paper's own "future work": use the prediction to find large deviations):

* **Left/right swaps** (:func:`unswap`) of the distal limb joints (knees, ankles, feet; elbows,
  wrists), the Kinect's classic error, are exchanged back.
* **Link lengths** (:func:`length_outliers`): a joint that breaks its calibrated link lengths by
  more than a tolerance gets an observation variance of at least that length error squared
  (:func:`length_covariance`): it still anchors the limb, but a 25 cm jump counts as a 25 cm SD
  observation; a joint that slid along its link alone (a Kinect knee 10 cm up a thigh pointing
  at the sensor) gets it along the link only, so it still shows the limb's direction.
* **Innovation gate** (:func:`innovation_gate`): each joint's 3-D innovation against its block of
  the innovation covariance S, a chi-square threshold scaled by the joint's recent typical
  distance; a refused joint leaves the frame's update.
* **Hinge jumps** (:func:`hinge_jumps`): a knee whose observed flexion (hip-knee-ankle) is more
  than ``HINGE_JUMP_RAD`` per frame from the predicted one moved faster than any knee bends: of
  the knee and ankle, the one farther from its prediction is refused (a one-frame Kinect ankle
  flipped about the knee, UI-PRMD straight-leg raise).
* **Limb below** (:func:`limb_below`): the joints below a refused one that moved with it are
  refused too (the limb jumped as a whole).
* **Persistence** (:func:`release_persistent`): a joint refused for several frames in a row
  passes again: outliers and occlusion jumps last a few frames, a limb moving faster than the
  profile expects keeps failing and must be followed.
* **Divergence** (:func:`diverging`): a frame with half the joints refused, or an NIS far above
  its degrees of freedom; ``ChainFilter`` restarts after a run of them.

Rows: the screened arrays hold the frame's usable joints only (``mask`` over the chain's
joints, ``Chain.joint_names`` order), one row per usable joint; :class:`MaskRows` maps between
the two.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .compiled import load_kernels
from .limits import HINGES, observed_flexion

#: Optional: the per-joint arithmetic compiled (the "fast" extra): ``_structured_numba``, or None (the numpy path).
_kernels = load_kernels().structured

#: The plain-distance swap test and the limb-below test act only on joints this far (m) from their prediction.
SWAP_MIN_OFFSET_M = 0.08
#: The side test: summed over the leg pairs, how far (m) the joints labelled left must lie to
#: the right of those labelled right (or to their left) to decide alone. Legs hip-width apart
#: give about +0.5 m; swapped, -0.5 m.
SIDE_MARGIN_M = 0.15
#: Joint kinds whose left/right labels the Kinect swaps; the leg kinds also get the side test.
SWAP_KINDS = ("knee", "ankle", "foot", "elbow", "wrist")
LEG_KINDS = ("knee", "ankle", "foot")
#: Memory of the gate's running level of accepted distances, in frames (about 0.5 s at 30 Hz).
LEVEL_MEMORY_FRAMES = 15.0
#: A joint's innovation within this cosine of its link's line counts as a slide along the link (45 deg).
SLIDE_COS = np.cos(np.pi / 4)
#: A knee's observed flexion this far (rad) from its predicted flexion, per frame at 30 Hz, is a jump
#: no knee makes (1350 deg/s beyond the predicted motion; the Kinect's one-frame ankle flips read 60-100 deg).
HINGE_JUMP_RAD = float(np.radians(45.0))
#: An update whose NIS exceeds this many times its degrees of freedom counts as diverging.
DIVERGENCE_NIS_RATIO = 10.0


def bits(indices) -> int:
    """The bit mask with bit i set for each chain joint index i (``gated_mask``)."""
    return sum(1 << int(i) for i in indices)


@dataclass(frozen=True)
class Layout:
    """The chain geometry the tests need, in chain joint indices (``Chain.joint_names`` order).

    Attributes
    ----------
    n_joints : int
    swap_pairs : ndarray, shape (n_pairs, 2)
        (left, right) joints whose labels may be swapped.
    leg_pair : ndarray of bool, shape (n_pairs,)
        The pairs the side test judges (legs).
    hips : tuple of int or None
        (left, right) hips, the side test's reference line; None in a chain without them.
    below : ndarray of bool, shape (n_joints, n_joints)
        ``below[j, k]``: joint k lies below joint j (beyond the link ending at j).
    link_parent, link_child : ndarray of int, shape (n_links,)
        Each link's end joints.
    link_below : ndarray of bool, shape (n_joints, n_links)
        ``link_below[j, l]``: joint j lies below link l (link l is on j's path from the root).
    hinges : ndarray of int, shape (n_hinges, 3)
        (hip, knee, ankle) of each knee of the chain (``limits.HINGES``).
    """

    n_joints: int
    swap_pairs: np.ndarray
    leg_pair: np.ndarray
    hips: tuple[int, int] | None
    below: np.ndarray
    link_parent: np.ndarray
    link_child: np.ndarray
    link_below: np.ndarray
    hinges: np.ndarray

    @classmethod
    def of_chain(cls, chain) -> Layout:
        """The layout of a :class:`~kinect_ukf_ros.core.chains.Chain`."""
        names = chain.joint_names
        kinds = [k for k in SWAP_KINDS if f"{k}_left" in names]
        pairs = np.array([(names.index(f"{k}_left"), names.index(f"{k}_right")) for k in kinds], int).reshape(-1, 2)
        hips = (names.index("hip_left"), names.index("hip_right")) if "hip_left" in names else None
        child_link = {link.child_joint: i for i, link in enumerate(chain.links)}
        below = np.array(
            [(chain.path[:, child_link[j]] > 0) if j in child_link else np.zeros(len(names), bool) for j in names]
        )
        np.fill_diagonal(below, False)
        return cls(
            n_joints=len(names),
            swap_pairs=pairs,
            leg_pair=np.array([k in LEG_KINDS for k in kinds], bool),
            hips=hips,
            below=below,
            link_parent=np.asarray(chain.link_parent_obs),
            link_child=np.asarray(chain.link_child_obs),
            link_below=chain.path > 0,
            hinges=np.array(
                [[names.index(j) for j in joints] for _, joints, _ in HINGES if all(j in names for j in joints)], int
            ).reshape(-1, 3),
        )


@dataclass(frozen=True)
class MaskRows:
    """Where the usable joints of one frame sit among its rows (a ``mask`` over the chain's joints).

    Attributes
    ----------
    used : ndarray of int
        The chain indices of the usable joints, in row order.
    row : ndarray of int, shape (n_joints,)
        Each chain joint's row (-1 where not usable).
    swap_a, swap_b : ndarray of int
        Rows of the swap pairs whose two joints are both usable (left, right).
    legs : ndarray of int
        Which of those pairs are leg pairs (indices into ``swap_a``/``swap_b``).
    hips : tuple of int or None
        Rows of the (left, right) hips, None unless both are usable.
    """

    used: np.ndarray
    row: np.ndarray
    swap_a: np.ndarray
    swap_b: np.ndarray
    legs: np.ndarray
    hips: tuple[int, int] | None

    @classmethod
    def of_mask(cls, layout: Layout, mask: np.ndarray) -> MaskRows:
        used = np.flatnonzero(mask)
        row = np.full(layout.n_joints, -1)
        row[used] = np.arange(len(used))
        both = [k for k, (a, b) in enumerate(layout.swap_pairs) if mask[a] and mask[b]]
        pairs = layout.swap_pairs[both]
        legs = np.flatnonzero(layout.leg_pair[both]) if both else np.zeros(0, int)
        hips = layout.hips
        hips = (int(row[hips[0]]), int(row[hips[1]])) if hips and mask[list(hips)].all() else None
        return cls(used=used, row=row, swap_a=row[pairs[:, 0]], swap_b=row[pairs[:, 1]], legs=legs, hips=hips)


def _norm(v: np.ndarray) -> float:
    """``np.linalg.norm`` of a vector (the same bits: the square root of ``v.dot(v)``), without its wrapper."""
    return math.sqrt(v.dot(v))


def block_information(S: np.ndarray, n: int) -> np.ndarray:
    """Inverses (n, 3, 3) of the per-joint (3, 3) diagonal blocks of an innovation covariance
    ``S`` whose first ``3 n`` rows are ``n`` joints' x, y, z (compiled where numba is installed:
    the adjugate formula, equal to rounding; non-finite where a block is singular)."""
    if _kernels is not None:
        return _kernels.block_information(np.ascontiguousarray(S, dtype=float), n)
    idx = np.arange(3 * n).reshape(n, 3)
    return np.linalg.inv(S[idx[:, :, None], idx[:, None, :]])


def mahalanobis2(y: np.ndarray, info: np.ndarray) -> np.ndarray:
    """Squared Mahalanobis distances ``y_j^T info_j y_j`` (n,) of innovations ``y`` (n, 3)."""
    if _kernels is not None:
        return _kernels.mahalanobis2(np.ascontiguousarray(y, dtype=float), np.ascontiguousarray(info, dtype=float))
    return np.einsum("ji,jik,jk->j", y, info, y)


def leg_side(zj: np.ndarray, rows: MaskRows) -> float:
    """How far (m) the leg joints labelled left lie to the left of those labelled right, summed
    over the usable leg pairs, along the observed right-hip -> left-hip line of ``zj`` (n, 3);
    0.0 without both hips or a leg pair (or with the hips on one point)."""
    if rows.hips is None or not rows.legs.size:
        return 0.0
    if _kernels is not None:
        zj = np.ascontiguousarray(zj, dtype=float)  # MaskRows' indices are int64 already
        return _kernels.leg_side(zj, rows.hips[0], rows.hips[1], rows.swap_a, rows.swap_b, rows.legs)
    lateral = zj[rows.hips[0]] - zj[rows.hips[1]]  # right hip -> left hip
    norm = _norm(lateral)
    if not norm > 0:
        return 0.0
    return float(np.sum((zj[rows.swap_a[rows.legs]] - zj[rows.swap_b[rows.legs]]) @ (lateral / norm)))


def unswap(
    zj: np.ndarray,
    rows: MaskRows,
    zpj: np.ndarray | None = None,
    info: np.ndarray | None = None,
    d2: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray | None, bool]:
    """Undo a left/right swap of the limbs' distal joints.

    Two tests:

    * **Sides** (legs, observations only, :func:`leg_side`): when the joints labelled left lie
      to the right of those labelled right by more than ``SIDE_MARGIN_M``, the labels are
      exchanged back; when they lie clearly to the left, no prediction can exchange them. It
      needs no prediction, so it holds while the filter settles, and it cannot lock in a swap
      the filter followed (which, once it ended, fits the prediction "better exchanged").
    * **Prediction** (all pairs, when ``zpj`` is given): the paired joints fit the prediction
      far better exchanged: their summed squared Mahalanobis distance below a quarter of the
      unexchanged one, or the same in plain distances for joints more than
      ``SWAP_MIN_OFFSET_M`` (RMS) off their prediction (a loose profile's predicted covariance
      can hold a 25 cm swap within 2 sigma while the exchanged legs fit ten times better).
      Arms are judged by this test only: crossed arms are a posture (the chair stand's).

    Parameters
    ----------
    zj : ndarray, shape (n, 3)
        Observed positions of the usable joints.
    rows : MaskRows
    zpj : ndarray, shape (n, 3), optional
        Their predicted positions; None: the side test only.
    info : ndarray, shape (n, 3, 3)
        Inverses of their innovation covariance blocks (:func:`block_information`), with ``zpj``.
    d2 : ndarray, shape (n,)
        Their squared Mahalanobis distances, with ``zpj``.

    Returns
    -------
    (zj, d2, swapped)
        The positions with the pairs exchanged back (the input array when not swapped), their
        distances (recomputed on the exchanged rows), and whether they were exchanged.
    """
    ra, rb = rows.swap_a, rows.swap_b
    if not ra.size:
        return zj, d2, False
    side = leg_side(zj, rows)
    d2s_rows = None
    if side < -SIDE_MARGIN_M:
        swap = True
    elif zpj is None or side > SIDE_MARGIN_M:
        swap = False
    elif _kernels is not None:
        c = np.ascontiguousarray
        swap, d2s_rows = _kernels.swap_test(
            c(zj, dtype=float),
            c(zpj, dtype=float),
            c(info, dtype=float),
            c(d2, dtype=float),
            ra,
            rb,
            SWAP_MIN_OFFSET_M,
        )
    else:
        pair_rows = np.concatenate([ra, rb])
        exchanged = np.concatenate([zj[rb], zj[ra]]) - zpj[pair_rows]
        d2s_rows = mahalanobis2(exchanged, info[pair_rows])
        swap = d2s_rows.sum() < 0.25 * d2[pair_rows].sum()
        if not swap:
            un = zj[pair_rows] - zpj[pair_rows]
            e_ex, e_un = np.einsum("ij,ij->", exchanged, exchanged), np.einsum("ij,ij->", un, un)
            swap = e_ex < 0.25 * e_un and e_un > len(pair_rows) * SWAP_MIN_OFFSET_M**2
    if not swap:
        return zj, d2, False
    pair_rows = np.concatenate([ra, rb])
    zs = zj.copy()
    zs[ra], zs[rb] = zj[rb], zj[ra]
    if d2 is not None:
        if d2s_rows is None:
            exchanged = zs[pair_rows] - zpj[pair_rows]
            d2s_rows = mahalanobis2(exchanged, info[pair_rows])
        d2 = d2.copy()
        d2[pair_rows] = d2s_rows
    return zs, d2, True


def length_outliers(
    zj: np.ndarray,
    d2: np.ndarray,
    mask: np.ndarray,
    rows: MaskRows,
    layout: Layout,
    lengths_m: np.ndarray,
    tol_m: float,
    with_directions: bool = False,
    zp: np.ndarray | None = None,
):
    """How far (m) each usable joint (rows of ``zj``, (n, 3)) breaks the link lengths
    ``lengths_m`` (n_links,), 0 for joints that do not break them by more than ``tol_m``.

    A link is broken when both its ends are usable and their distance differs from its length
    by more than ``tol_m``. A joint all of whose usable links (at least two) are broken is a
    point outlier. A broken link not explained by a point outlier at one of its ends is blamed
    on the end farther from its prediction (``d2``, the joints' squared Mahalanobis distances):
    the parent joint alone (it moved off across its parent link, which kept its length), or
    every usable joint below the link (the limb below moved off as a whole: an occlusion
    jump). A blamed joint gets the largest length error it is blamed for. Non-finite
    distances count as broken by an infinite error.

    With the predicted positions ``zp`` (n, 3), a broken link whose child joint slid along it
    alone (its innovation within 45 deg of the predicted link's line, and none of the usable
    joints below it with an innovation within half of the child's of the child's, the
    :func:`limb_below` test) is blamed on the child alone, along the predicted link: a Kinect
    knee sliding up a thigh that points at the sensor at the bottom of a squat, not a limb that
    jumped (a jump across the link moves the observed link's direction with it, so the test
    takes the predicted one).

    With ``with_directions``, returns ``(off_by, directions)``: also, per joint, the unit
    vector (n, 3) of the predicted link along which it is off (parent to child), NaN where it is
    off in no known direction (a point outlier, a parent, a limb that moved as a whole: the
    error is then taken in every direction).
    """
    used, row = rows.used, rows.row
    pa, ch = layout.link_parent, layout.link_child
    n_joints = layout.n_joints
    out = np.zeros(len(used))
    dirs = np.full((len(used), 3), np.nan)
    result = (out, dirs) if with_directions else out
    if _kernels is not None:  # the same bits
        err, both, any_broken = _kernels.link_errors(  # Layout's and MaskRows' indices are int64 already
            np.ascontiguousarray(zj, dtype=float),
            row,
            pa,
            ch,
            np.ascontiguousarray(mask, dtype=bool),
            np.ascontiguousarray(lengths_m, dtype=float),
            float(tol_m),
        )
        if not any_broken:
            return result
    else:
        both = mask[pa] & mask[ch]
        if not both.any():
            return result
        err = np.zeros(len(pa))
        vec = np.full((len(pa), 3), np.nan)
        vec[both] = zj[row[ch[both]]] - zj[row[pa[both]]]
        norm = np.linalg.norm(vec, axis=1)
        err[both] = np.abs(norm[both] - lengths_m[both])
        err[both & ~np.isfinite(err)] = np.inf
    broken = both & ~(err <= tol_m)
    if not broken.any():
        return result
    n_links = np.bincount(pa[both], minlength=n_joints) + np.bincount(ch[both], minlength=n_joints)
    n_broken = np.bincount(pa[broken], minlength=n_joints) + np.bincount(ch[broken], minlength=n_joints)
    point = (n_links >= 2) & (n_broken == n_links)
    for li in np.flatnonzero(broken):
        if point[pa[li]] or point[ch[li]]:
            blamed = np.array([row[j] for j in (pa[li], ch[li]) if point[j]])
        elif d2[row[pa[li]]] > d2[row[ch[li]]]:
            blamed = np.array([row[pa[li]]])
        else:
            blamed = row[layout.link_below[:, li] & mask]
            child = row[ch[li]]
            if zp is not None:
                u = zp[child] - zp[row[pa[li]]]
                nu = _norm(u)
                u = u / nu if nu > 0 else np.full(3, np.nan)
                if _slid_alone(zj - zp, child, blamed[blamed != child], u):
                    if err[li] > out[child]:
                        out[child], dirs[child] = err[li], u
                    continue
        larger = err[li] > out[blamed]
        out[blamed[larger]] = err[li]
        dirs[blamed[larger]] = np.nan
    return result


def _slid_alone(y: np.ndarray, child: int, below: np.ndarray, unit: np.ndarray) -> bool:
    """Whether the joint of row ``child`` slid along its link (``unit``) without the joints of rows
    ``below`` (at least one): its innovation (``y`` (n, 3)) lies within :data:`SLIDE_COS` of the
    link's line, and none of theirs is within half of the child's of the child's."""
    if not below.size:
        return False
    yc = y[child]
    nc = _norm(yc)
    if not (np.isfinite(nc) and nc > 0 and np.isfinite(y[below]).all() and np.isfinite(unit).all()):
        return False
    along = abs(float(yc @ unit)) >= SLIDE_COS * nc
    return along and bool((np.linalg.norm(y[below] - yc, axis=1) >= 0.5 * nc).all())


def length_covariance(off_by_m: np.ndarray, directions: np.ndarray, r_m2: np.ndarray) -> np.ndarray:
    """Covariance (n, 3, 3) to add to the isotropic observation variances ``r_m2`` (n,) so that
    each joint off its link lengths by ``off_by_m`` (:func:`length_outliers`) counts with at
    least that error squared along its broken link's unit ``directions`` (n, 3), and as before
    across it (a length constrains a joint along its link only); isotropic where the direction
    is not finite. 0 where the variance already covers the error; the error is capped at 1 km."""
    extra = np.maximum(np.minimum(off_by_m, 1e3) ** 2 - r_m2, 0.0)
    u = np.where(np.isfinite(directions).all(axis=1, keepdims=True), directions, 0.0)
    iso = ~np.isfinite(directions).all(axis=1)
    cov = extra[:, None, None] * np.einsum("ni,nj->nij", u, u)
    cov[iso] = extra[iso, None, None] * np.eye(3)
    return cov


def length_variance(off_by_m: np.ndarray, r_m2: np.ndarray) -> np.ndarray:
    """Variance (m^2, per usable joint) to add to observation variances ``r_m2`` so that each
    joint off its link lengths by ``off_by_m`` (:func:`length_outliers`) counts with at least
    that error squared; 0 where it already does (the error is capped at 1 km: finite)."""
    return np.maximum(np.minimum(off_by_m, 1e3) ** 2 - r_m2, 0.0)


def innovation_gate(d2: np.ndarray, level: np.ndarray, chi2: float) -> np.ndarray:
    """Joints refused: squared distance ``d2`` above ``chi2`` times the joint's running
    ``level`` of accepted distances over its expected 3 (when that is above 1), or not finite.

    The threshold follows each joint's recent typical distance: where the profile
    under-predicts real motion (arms swinging under a tight upper-body table), every frame is
    "far" and only a jump beyond that is an outlier.
    """
    return ~(d2 <= chi2 * np.maximum(1.0, level / 3.0))


def hinge_jumps(
    zj: np.ndarray, zpj: np.ndarray, mask: np.ndarray, rows: MaskRows, layout: Layout, frames: int = 1
) -> np.ndarray:
    """Rows (n,) refused for a hinge jump: for each knee whose three joints are usable and whose
    observed flexion (``zj`` (n, 3)) is more than ``HINGE_JUMP_RAD`` x ``frames`` from the flexion of
    the predicted joints (``zpj``), the one of its knee and ankle farther from its prediction.

    Why: at the top of a straight-leg raise the Kinect flips the ankle about the knee for a frame or
    two (60-80 cm, the knee reading 100 deg against 20); under 2MS's loose leg table that passes the
    chi-square gate (d2 10 against 16), and the velocity it leaves carries the knee to its bound."""
    if _kernels is not None:  # the same arithmetic (the same bits on 10^4 random triples)
        c = np.ascontiguousarray
        return _kernels.hinge_jumps(
            c(zj, dtype=float),
            c(zpj, dtype=float),
            c(mask, dtype=bool),
            rows.row,
            layout.hinges,
            HINGE_JUMP_RAD * max(frames, 1),
        )
    out = np.zeros(len(zj), bool)
    for h in layout.hinges:
        if not mask[h].all():
            continue
        r = rows.row[h]
        jump = abs(observed_flexion(*zj[r]) - observed_flexion(*zpj[r]))
        if jump > HINGE_JUMP_RAD * max(frames, 1):  # NaN (coincident points) never refuses
            b, c = r[1], r[2]
            far = c if _norm(zj[c] - zpj[c]) >= _norm(zj[b] - zpj[b]) else b
            out[far] = True
    return out


def limb_below(gated: np.ndarray, y: np.ndarray, mask: np.ndarray, rows: MaskRows, layout: Layout) -> np.ndarray:
    """``gated`` (n,) plus the usable joints below a gated one that moved with it: an innovation
    (``y`` (n, 3)) within half the gated joint's own of it, for a gated joint at least
    ``SWAP_MIN_OFFSET_M`` off. A limb translated as a whole is an occlusion jump; a limb
    rotating about its root moves its far joints further. (The knee of a jumped leg tends to
    fail the gate first: the larger R of ankles and feet lets them pass.)"""
    out = gated.copy()
    for r in np.flatnonzero(gated):
        yj = y[r]
        nj = _norm(yj)
        if not np.isfinite(nj) or nj < SWAP_MIN_OFFSET_M:
            continue
        below = rows.row[layout.below[rows.used[r]] & mask]
        if below.size:
            close = np.linalg.norm(y[below] - yj, axis=1) < 0.5 * nj
            out[below[close]] = True
    return out


def release_persistent(gated: np.ndarray, run: np.ndarray, d2: np.ndarray, max_frames: int) -> np.ndarray:
    """``gated`` less the joints already refused ``max_frames`` frames in a row (``run``) with a
    finite distance: such a joint moves in a way the profile did not expect, it is not jumping."""
    return gated & ~((run >= max_frames) & np.isfinite(d2))


def level_gain(frames: int) -> float:
    """The running level's gain over ``frames`` frames at 30 Hz: what ``frames`` steps of the
    exponential mean over ``LEVEL_MEMORY_FRAMES`` amount to, so the memory is a time at any rate."""
    return 1.0 - (1.0 - 1.0 / LEVEL_MEMORY_FRAMES) ** frames


def gate_memory(
    gated: np.ndarray, passed: np.ndarray, d2: np.ndarray, run: np.ndarray, level: np.ndarray, frames: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """The next ``(run, level)`` of the usable joints: frames (at 30 Hz) refused by the gate in a
    row, 0 once a joint ``passed`` it on its own (a released joint keeps counting, so it keeps
    passing until it fits the gate again), and the running mean of the accepted (not ``gated``)
    finite distances (capped at 1e6), an exponential mean over ``LEVEL_MEMORY_FRAMES``;
    ``frames`` is the frames elapsed since the last update."""
    level = level.copy()
    ok = ~gated & np.isfinite(d2)
    level[ok] += (np.minimum(d2[ok], 1e6) - level[ok]) * level_gain(frames)
    return np.where(passed, 0, run + frames), level


def diverging(n_used: int, n_gated: int, nis: float) -> bool:
    """A frame of a diverging filter: half or more of the usable joints refused, or the update's
    NIS above ``DIVERGENCE_NIS_RATIO`` times its degrees of freedom (3 per joint used)."""
    return n_gated * 2 >= n_used + n_gated or nis > DIVERGENCE_NIS_RATIO * 3 * max(n_used, 1)


@dataclass(frozen=True)
class GateMemory:
    """What the gate carries from frame to frame, per chain joint (n_joints,): ``run``, frames
    refused in a row; ``level``, the running mean of accepted squared distances (3, the
    chi-square mean, to start)."""

    run: np.ndarray
    level: np.ndarray

    @classmethod
    def fresh(cls, n_joints: int) -> GateMemory:
        return cls(run=np.zeros(n_joints, dtype=int), level=np.full(n_joints, 3.0))


@dataclass(frozen=True)
class Screening:
    """One frame's screening of one chain's usable joints (n rows).

    Attributes
    ----------
    z : ndarray, shape (3 n,)
        The observation, left/right pairs exchanged back where ``swapped``.
    keep : ndarray of bool, shape (n,)
        Rows that enter the update (not refused by the gate).
    extra_cov_m2 : ndarray, shape (n, 3, 3), or None
        Covariance to add to each row's observation covariance (length outliers: along the
        broken link, :func:`length_covariance`); None when no joint breaks its link lengths.
    gated_mask : int
        Joints refused or down-weighted, as chain-joint bits (``StepResult.gated_mask``).
    swapped : bool
    n_gated, n_swaps, n_downweighted : int
        Counter increments: joints refused, swaps undone (0 or 1), joints down-weighted.
    memory : GateMemory
        The gate's memory after this frame.
    """

    z: np.ndarray
    keep: np.ndarray
    extra_cov_m2: np.ndarray | None
    gated_mask: int
    swapped: bool
    n_gated: int
    n_swaps: int
    n_downweighted: int
    memory: GateMemory


def screen(
    z: np.ndarray,
    r_m2: np.ndarray,
    mask: np.ndarray,
    rows: MaskRows,
    layout: Layout,
    memory: GateMemory,
    lengths_m: np.ndarray,
    *,
    chi2: float,
    max_frames: int,
    length_tol_m: float,
    prediction: tuple[np.ndarray, np.ndarray] | None = None,
    frames: int = 1,
    predicted_joints: np.ndarray | None = None,
) -> Screening:
    """Screen one frame's observation of the usable joints.

    With a ``prediction`` ``(z_pred (>= 3 n,), S (>= 3 n, >= 3 n))``, the predicted
    observation and innovation covariance whose first ``3 n`` rows are the joints: the swap
    test (sides and prediction), length outliers, the innovation gate with the limb below and
    the release of persistent refusals; the gate's memory moves on. Without one (the filter
    settling from a generic posture, no prediction to test against): the side test only,
    memory unchanged.

    Parameters
    ----------
    z : ndarray, shape (3 n,)
        Observed positions of the usable joints (m), x y z per joint.
    r_m2 : ndarray, shape (n,)
        Their observation variances (m^2).
    mask : ndarray of bool, shape (n_joints,)
        The usable joints; ``rows`` is ``MaskRows.of_mask(layout, mask)``.
    memory : GateMemory
    lengths_m : ndarray, shape (n_links,)
        The predicted link lengths.
    chi2, max_frames, length_tol_m
        The profile's ``gate_chi2``, ``gate_max_frames`` and ``gate_length_m``.
    frames : int
        Frames (at 30 Hz) since the last update: the gate's run and level count time.
    predicted_joints : ndarray, shape (>= 3 n,), optional
        The joints of the predicted state itself (``h`` of the prior mean), for the hinge test; default
        ``z_pred``. The unscented mean of a wide prior's joints is no posture: averaging a leg's sigma
        points draws the ankle in towards the knee (simulated 2MS at 15 Hz: its knee read 105-178 deg
        against an observed 1-4), and the hinge test refused sound knees and ankles on it.
    """
    n = len(rows.used)
    zj = z.reshape(n, 3)
    if prediction is None:
        zs, _, swapped = unswap(zj, rows)
        return Screening(
            z=zs.ravel(),
            keep=np.ones(n, bool),
            extra_cov_m2=None,
            gated_mask=0,
            swapped=swapped,
            n_gated=0,
            n_swaps=int(swapped),
            n_downweighted=0,
            memory=memory,
        )
    zp, S = prediction
    zpj = zp[: 3 * n].reshape(n, 3)
    if _kernels is not None:  # block_information and mahalanobis2 in one call
        c = np.ascontiguousarray
        zj, zpj = c(zj, dtype=float), c(zpj, dtype=float)
        info, d2 = _kernels.block_distances(c(S, dtype=float), zj, zpj)
    else:
        info = block_information(S, n)
        d2 = mahalanobis2(zj - zpj, info)
    zhj = zpj if predicted_joints is None else np.asarray(predicted_joints)[: 3 * n].reshape(n, 3)
    zj, d2, swapped = unswap(zj, rows, zpj, info, d2)
    off_by, directions = length_outliers(
        zj, d2, mask, rows, layout, lengths_m, length_tol_m, with_directions=True, zp=zpj
    )
    off = off_by > 0
    extra = length_covariance(off_by, directions, r_m2) if off.any() else None
    if _kernels is not None:
        return _screen_tail_compiled(
            zj, zpj, zhj, d2, mask, rows, layout, memory, chi2, max_frames, frames, off, extra, swapped
        )
    level, run = memory.level[mask], memory.run[mask]
    gated = innovation_gate(d2, level, chi2) | hinge_jumps(zj, zhj, mask, rows, layout, frames)
    if gated.any():
        gated = limb_below(gated, zj - zpj, mask, rows, layout)
    passed = ~gated
    gated = release_persistent(gated, run, d2, max_frames)
    run, level = gate_memory(gated, passed, d2, run, level, frames)
    new_run, new_level = memory.run.copy(), memory.level.copy()
    new_run[mask], new_level[mask] = run, level
    return Screening(
        z=zj.ravel(),
        keep=~gated,
        extra_cov_m2=extra,
        gated_mask=bits(rows.used[off]) | bits(rows.used[gated]),
        swapped=swapped,
        n_gated=int(gated.sum()),
        n_swaps=int(swapped),
        n_downweighted=int(off.sum()),
        memory=GateMemory(run=new_run, level=new_level),
    )


def _screen_tail_compiled(zj, zpj, zhj, d2, mask, rows, layout, memory, chi2, max_frames, frames, off, extra, swapped):
    """:func:`screen` from the gate on, compiled: the same tests and memory in two calls (the limb
    below, where a joint is refused, in numpy between them); ``zhj`` the joints the hinge test takes."""
    c = np.ascontiguousarray
    zj, zpj, d2, mask = c(zj, dtype=float), c(zpj, dtype=float), c(d2, dtype=float), c(mask, dtype=bool)
    zhj = zpj if zhj is zpj else c(zhj, dtype=float)
    row, hinges = rows.row, layout.hinges  # int64 already
    level_all, run_all = c(memory.level, dtype=float), c(memory.run, dtype=np.int64)
    gated = _kernels.gate(d2, level_all[mask], chi2, zj, zhj, mask, row, hinges, HINGE_JUMP_RAD * max(frames, 1))
    if gated.any():
        gated = c(limb_below(gated, zj - zpj, mask, rows, layout), dtype=bool)
    keep, run, level, n_gated, gated_mask = _kernels.gate_memory(
        gated, d2, run_all, level_all, rows.used, c(off, dtype=bool),
        int(max_frames), int(frames), level_gain(frames),
    )  # fmt: skip
    return Screening(
        z=zj.ravel(),
        keep=keep,
        extra_cov_m2=extra,
        gated_mask=int(gated_mask),
        swapped=swapped,
        n_gated=int(n_gated),
        n_swaps=int(swapped),
        n_downweighted=int(off.sum()),
        memory=GateMemory(run=run, level=level),
    )
