"""The kinematic Rauch-Tung-Striebel smoother: offline, over a chain's forward pass.

The process model is linear (constant velocity, ``x' = F(dt) x + w``, ``w ~ (0, Q(dt))``), so
the backward pass is the exact linear RTS recursion on the forward filter's stored moments; no
sigma points are needed (derivation: docs/smoother.md). For each frame k of a segment, last
frame first (``x_N|N`` is the filter's own)::

    x_k+1|k = F_k+1 x_k|k              P_k+1|k = F_k+1 P_k|k F_k+1^T + Q_k+1
    C_k     = P_k|k F_k+1^T P_k+1|k^-1
    x_k|N   = x_k|k + C_k (x_k+1|N - x_k+1|k)
    P_k|N   = P_k|k + C_k (P_k+1|N - P_k+1|k) C_k^T

``F_k+1`` and ``Q_k+1`` are the transition into frame k+1 over the ``dt`` the forward pass
predicted across (0 for a held state, see ``ChainFilter._model_dt``). The forward pass's
decisions stay as they were: the stored ``x_k|k, P_k|k`` are the posteriors after its gating,
swap and length screening and after its anatomical clip (the state the next prediction
started from), and a (re)initialisation or the chain's start begins a new segment: the
smoother never crosses one, since the state after it was not predicted from the one before.
A prior that the forward pass repaired (``redraw``) is stored as repaired and used as stored.

Memory: :class:`MomentLog` keeps per frame the state (float64, ``n`` values) and the upper
triangle of ``P_k|k`` (float32 by default, ``n (n + 1) / 2`` values); the predicted moments
are recomputed from them (``F`` and ``Q`` from ``dt``), so they cost nothing to store. Its full
blocks go to a :class:`BlockStore`: in memory by default, a file from the shell
(``kinect_ukf_ros.io.moment_file``), so the core reads and writes no file.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Protocol

import numpy as np

from .chains import Chain
from .kinematics import forward_kinematics
from .limits import clip_state
from .profiles import chain_value_velocity_idx, process_covariance


def transition_matrix(n: int, pairs: tuple[np.ndarray, np.ndarray], dt_s: float) -> np.ndarray:
    """The constant-velocity transition ``F(dt)`` (n, n): identity, and ``dt`` from each
    velocity of ``pairs = (value_idx, velocity_idx)`` to its value (``ChainFilter._transition``
    as a matrix)."""
    F = np.eye(n)
    F[pairs[0], pairs[1]] = dt_s
    return F


def rts_step(
    x_f: np.ndarray,
    P_f: np.ndarray,
    F: np.ndarray,
    Q: np.ndarray,
    x_next_s: np.ndarray,
    P_next_s: np.ndarray,
    P_pred: np.ndarray | None = None,
    return_gain: bool = False,
) -> tuple[np.ndarray, np.ndarray] | tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One backward step of the linear RTS smoother.

    Parameters
    ----------
    x_f : ndarray, shape (n,)
        Filtered state of frame k, ``x_k|k``.
    P_f : ndarray, shape (n, n)
        Its covariance ``P_k|k``.
    F, Q : ndarray, shape (n, n)
        Transition and process covariance from frame k into frame k+1.
    x_next_s, P_next_s : ndarray, shapes (n,), (n, n)
        Smoothed moments of frame k+1, ``x_k+1|N``, ``P_k+1|N``.
    P_pred : ndarray, shape (n, n), optional
        The prior ``P_k+1|k`` the forward pass used, where it is not ``F P_f F^T + Q`` (a
        repaired one); by default that product.
    return_gain : bool
        Also return the smoother gain ``C_k`` (n, n), from which the lag-one smoothed
        cross-covariance follows (:func:`lag_one_covariance`).

    Returns
    -------
    x_s, P_s : ndarray, shapes (n,), (n, n)
        ``x_k|N``, ``P_k|N`` (symmetrised); then ``C_k`` where ``return_gain``.
    """
    x_p = F @ x_f
    FP = F @ P_f
    if P_pred is None:
        P_pred = FP @ F.T + Q
        P_pred = 0.5 * (P_pred + P_pred.T)
    try:
        Ct = np.linalg.solve(P_pred, FP)  # C^T = P_pred^-1 F P_f (both symmetric)
    except np.linalg.LinAlgError:  # a singular prior (a state with no uncertainty): its pseudo-inverse
        Ct = np.linalg.lstsq(P_pred, FP, rcond=None)[0]
    C = Ct.T
    x_s = x_f + C @ (x_next_s - x_p)
    P_s = P_f + C @ (P_next_s - P_pred) @ Ct
    if return_gain:
        return x_s, 0.5 * (P_s + P_s.T), C
    return x_s, 0.5 * (P_s + P_s.T)


def lag_one_covariance(P_next_s: np.ndarray, C: np.ndarray) -> np.ndarray:
    """The lag-one smoothed cross-covariance ``P_k+1,k|N = cov(x_k+1, x_k | y_1..N) = P_k+1|N C_k^T``
    (n, n) (Shumway and Stoffer 1982; docs/smoother.md), from ``P_k+1|N`` and the gain ``C_k`` of
    :func:`rts_step`."""
    return P_next_s @ C.T


def increment_second_moment(
    x_s: np.ndarray, P_s: np.ndarray, x_next_s: np.ndarray, P_next_s: np.ndarray, C: np.ndarray, F: np.ndarray
) -> np.ndarray:
    """Diagonal of ``E[e e^T | y_1..N]`` for the process noise ``e = x_k+1 - F x_k`` of one step (n,).

    ``E[e e^T] = d d^T + P_k+1|N - L F^T - F L^T + F P_k|N F^T`` with ``d = x_k+1|N - F x_k|N`` and
    ``L = P_k+1,k|N`` (:func:`lag_one_covariance`): the expectation the EM M-step for Q averages
    (Shumway and Stoffer 1982). For a velocity state (its row of F is the identity's) it is
    ``E[(v_k+1 - v_k)^2 | y_1..N]``.
    """
    L = lag_one_covariance(P_next_s, C)
    d = x_next_s - F @ x_s
    FP = F @ P_s
    return d * d + np.diagonal(P_next_s) - 2.0 * np.sum(L * F, axis=1) + np.sum(FP * F, axis=1)


def rts_smooth(x_f: np.ndarray, P_f: np.ndarray, F: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The RTS smoother of one segment (no break in it).

    Parameters
    ----------
    x_f : ndarray, shape (N, n)
        Filtered states ``x_k|k``.
    P_f : ndarray, shape (N, n, n)
    F, Q : ndarray, shape (N, n, n)
        ``F[k]``, ``Q[k]``: the transition into frame k (``F[0]``, ``Q[0]`` are not used), as
        filterpy's ``KalmanFilter.rts_smoother(Xs, Ps, Fs, Qs)`` takes them.

    Returns
    -------
    x_s : ndarray, shape (N, n)
    P_s : ndarray, shape (N, n, n)
        Smoothed moments; the last frame's are the filtered ones.
    """
    x_f = np.asarray(x_f, dtype=float)
    P_f = np.asarray(P_f, dtype=float)
    x_s, P_s = x_f.copy(), P_f.copy()
    for k in range(len(x_f) - 2, -1, -1):
        x_s[k], P_s[k] = rts_step(x_f[k], P_f[k], F[k + 1], Q[k + 1], x_s[k + 1], P_s[k + 1])
    return x_s, P_s


#: Frames per block of a :class:`MomentLog` (a block of the upper chain: about 10 MB).
BLOCK_FRAMES = 1024


class BlockStore(Protocol):
    """Where a :class:`MomentLog` keeps its full blocks: each block a tuple of arrays, put once,
    in order, read back by index (the backward pass: last first), discarded from the end."""

    def put(self, block: tuple[np.ndarray, ...]) -> None:
        """Keep ``block`` as the next one (index: the number put before it)."""

    def get(self, i: int) -> tuple[np.ndarray, ...]:
        """Block ``i``, arrays equal to those put (dtype, shape and bits)."""

    def discard_from(self, i: int) -> None:
        """Blocks ``i`` and later will not be read again."""

    def close(self) -> None:
        """Release everything held (the store is not used after)."""


class MemoryBlocks:
    """The default :class:`BlockStore`: the blocks in memory, as put."""

    def __init__(self) -> None:
        self._blocks: list[tuple[np.ndarray, ...] | None] = []

    def put(self, block: tuple[np.ndarray, ...]) -> None:
        self._blocks.append(block)

    def get(self, i: int) -> tuple[np.ndarray, ...]:
        block = self._blocks[i]
        if block is None:
            raise IndexError(f"moment block {i} was discarded")
        return block

    def discard_from(self, i: int) -> None:
        for j in range(max(0, i), len(self._blocks)):
            self._blocks[j] = None

    def close(self) -> None:
        self._blocks.clear()

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for b in self._blocks if b is not None for a in b)


class MomentLog:
    """The forward pass's moments of one chain, one entry per result it gave, for the smoother.

    Entries are gathered in blocks of ``chunk`` frames (the state in float64, the upper triangle
    of ``P`` in ``dtype``, the ``dt`` and the segment flag); a full block goes to ``store``, so the
    log itself holds only the block being filled and the one last read back. With a store that
    writes to a file (``kinect_ukf_ros.io.moment_file``) its memory does not grow with the
    recording's length; every entry reads back with the bits it was given, whatever the store.

    Parameters
    ----------
    n : int
        State dimension.
    dtype : numpy dtype
        Storage type of the covariances (float32 by default: half the memory; the backward
        pass computes in float64). The states are kept in float64.
    chunk : int
        Frames per block.
    store : BlockStore, optional
        Where the full blocks go; by default :class:`MemoryBlocks`. The log owns it
        (:meth:`close`).
    """

    def __init__(self, n: int, dtype=np.float32, chunk: int = BLOCK_FRAMES, store: BlockStore | None = None) -> None:
        self.n = int(n)
        self.dtype = np.dtype(dtype)
        self._chunk = int(chunk)
        self._tri = np.triu_indices(self.n)
        self._store = MemoryBlocks() if store is None else store
        self._filling: tuple[np.ndarray, ...] | None = None  # block number len // chunk, not yet put
        self._read: tuple[int, tuple[np.ndarray, ...]] | None = None  # the block last read back
        self._live = 0  # blocks below this index can be read (see release_from)
        self.repaired_priors: dict[int, np.ndarray] = {}  # index -> the prior P_k|k-1 as the forward pass used it
        self._len = 0

    def __len__(self) -> int:
        return self._len

    @property
    def nbytes(self) -> int:
        """Memory held by the stored moments (bytes; a store's file not counted)."""
        held = [self._filling, self._read[1] if self._read else None]
        return (
            sum(a.nbytes for b in held if b is not None for a in b)
            + getattr(self._store, "nbytes", 0)
            + sum(p.nbytes for p in self.repaired_priors.values())
        )

    def _new_block(self) -> tuple[np.ndarray, ...]:
        c = self._chunk
        return (
            np.empty((c, self.n)),
            np.empty((c, len(self._tri[0])), dtype=self.dtype),
            np.empty(c),
            np.empty(c, dtype=bool),
        )

    def append(
        self, x: np.ndarray, P: np.ndarray, dt_s: float, start: bool, repaired_prior: np.ndarray | None = None
    ) -> None:
        """One result's filtered moments (``x`` (n,), ``P`` (n, n), after the anatomical clip),
        the ``dt_s`` its prediction ran over, whether it starts a segment (a (re)initialisation:
        its state was not predicted from the previous one), and the prior the forward pass
        used where it repaired it."""
        i, j = divmod(self._len, self._chunk)
        if j == 0:
            if self._filling is not None:
                self._store.put(self._filling)
            self._filling = self._new_block()
            self._live = i + 1
        xb, Pb, dtb, startb = self._filling
        xb[j] = x
        Pb[j] = np.asarray(P)[self._tri]
        dtb[j] = float(dt_s)
        startb[j] = bool(start) or self._len == 0
        if repaired_prior is not None:
            self.repaired_priors[self._len] = np.array(repaired_prior, dtype=float)
        self._len += 1

    def _entry(self, k: int) -> tuple[tuple[np.ndarray, ...], int]:
        if not 0 <= k < self._len:
            raise IndexError(f"moment {k} of {self._len}")
        i, j = divmod(k, self._chunk)
        if i >= self._live:
            raise IndexError(f"moment {k} was released")
        if i == (self._len - 1) // self._chunk:
            return self._filling, j
        if self._read is None or self._read[0] != i:
            self._read = (i, self._store.get(i))
        return self._read[1], j

    def state(self, k: int) -> np.ndarray:
        block, j = self._entry(k)
        return block[0][j]

    def covariance(self, k: int) -> np.ndarray:
        """``P_k|k`` (n, n), float64."""
        block, j = self._entry(k)
        P = np.empty((self.n, self.n))
        P[self._tri] = block[1][j]
        P.T[self._tri] = block[1][j]
        return P

    def release_from(self, k: int) -> None:
        """Free the blocks that hold only entries ``k`` and later (a backward pass that has passed
        them): those entries can no longer be read."""
        i = -(-k // self._chunk)
        if i >= self._live:
            return
        self._live = i
        self._store.discard_from(i)
        if self._read is not None and self._read[0] >= i:
            self._read = None
        if i <= (self._len - 1) // self._chunk:
            self._filling = None

    def dt(self, k: int) -> float:
        block, j = self._entry(k)
        return float(block[2][j])

    def starts_segment(self, k: int) -> bool:
        block, j = self._entry(k)
        return bool(block[3][j])

    def close(self) -> None:
        """Release the store (its file, if it has one); the log is not read after."""
        self._filling = self._read = None
        self._live = 0
        self._store.close()


def _backward(log: MomentLog, pairs: tuple[np.ndarray, np.ndarray], q_frame: np.ndarray, release: bool):
    """The RTS backward pass over ``log``, last entry first: yields ``(k, x_k|N, P_k|N, step)``, ``step``
    None where ``k`` is a segment's last entry (its filtered moments), else ``(dt_s, F, C_k, x_k+1|N,
    P_k+1|N)`` of the step from k+1 back to k. ``release`` as in :func:`smooth_moments`."""
    n = log.n
    x_s = P_s = None
    next_start, next_dt = True, 0.0  # entry k+1's segment flag and dt (read before its block is freed)
    for k in range(len(log) - 1, -1, -1):
        x_f, P_f = log.state(k), log.covariance(k)
        if next_start:
            x_k, P_k, step = x_f.copy(), P_f, None
        else:
            repaired = log.repaired_priors.pop(k + 1, None) if release else log.repaired_priors.get(k + 1)
            F = transition_matrix(n, pairs, next_dt)
            x_k, P_k, C = rts_step(
                x_f, P_f, F, process_covariance(q_frame, pairs, next_dt), x_s, P_s, repaired, return_gain=True
            )
            step = (next_dt, F, C, x_s, P_s)
        next_start, next_dt = log.starts_segment(k), log.dt(k)
        if release:
            log.release_from(k)
        yield k, x_k, P_k, step
        x_s, P_s = x_k, P_k


def smooth_increments(log: MomentLog, pairs: tuple[np.ndarray, np.ndarray], q_frame: np.ndarray):
    """The process noise's smoothed second moments, step by step, last first: yields
    ``(k, dt_s, m)`` for every entry ``k`` whose successor ``k + 1`` is in the same segment, with
    ``dt_s`` the elapsed time the forward pass predicted across from k to k+1 and ``m`` (n,) the
    diagonal of ``E[e e^T | y_1..N]``, ``e = x_k+1 - F(dt) x_k`` (:func:`increment_second_moment`).

    The backward pass is :func:`smooth_moments`' (:func:`_backward`: same segments, same repaired
    priors, same arithmetic); the log is not released. ``pairs``: the model's (value, velocity)
    indices, ``profiles.chain_value_velocity_idx(chain)`` for a chain. What the EM estimate of Q
    averages (``evaluation/tuning.py``).
    """
    for k, x_k, P_k, step in _backward(log, pairs, q_frame, release=False):
        if step is not None:
            dt, F, C, x_next, P_next = step
            yield k, dt, increment_second_moment(x_k, P_k, x_next, P_next, C, F)


def smooth_moments(log: MomentLog, chain: Chain, q_frame: np.ndarray, release: bool = False):
    """Smoothed moments of every entry of ``log``, last first: yields ``(k, x_k|N, P_k|N)``.

    ``release``: free the log's storage block by block as the pass leaves it behind
    (:meth:`MomentLog.release_from`), so its memory is gone when the pass ends; the log is
    then used up.

    ``q_frame`` (n,) is the per-frame process variance table the forward pass used
    (``Profile.process_variance(chain)``); Q(dt) follows from it as in the forward pass.
    Segments (see :class:`MomentLog`) are smoothed independently; each one's last frame is
    its filtered moments. Only one frame's smoothed moments are held at a time.
    """
    for k, x_s, P_s, _ in _backward(log, chain_value_velocity_idx(chain), q_frame, release):
        yield k, x_s, P_s


def smooth_results(
    results: Sequence,
    log: MomentLog,
    chain: Chain,
    q_frame: np.ndarray,
    directions: np.ndarray,
    bounds: tuple[np.ndarray, np.ndarray] | None = None,
    release: bool = False,
    in_place: bool = False,
) -> list:
    """The chain's results with the smoothed estimate in place of the filtered one.

    ``results`` are the forward pass's ``StepResult`` (one per ``log`` entry, same order). Each
    smoothed state is brought into the anatomical ``bounds`` as the forward pass does
    (``limits.clip_state`` with the smoothed covariance), then its joint positions follow from
    the forward kinematics with the calibrated ``directions`` (all frames in one call: the batched
    kinematics' last bits depend on the batch's size). The state fields (positions, angles,
    velocities, lengths, root velocity, standard deviations) are the smoothed ones; the rest (NIS,
    joints used, gating, counters) are the forward pass's. ``release``: free the log as the backward
    pass goes (:func:`smooth_moments`); it is used up. ``in_place``: ``results`` (a list) gets the
    smoothed results in place of its entries and is returned, so the filtered and the smoothed
    results are never both held whole.
    """
    if len(results) != len(log):
        raise ValueError(f"{len(results)} results but {len(log)} logged moments")
    out = results if in_place else list(results)
    if not len(log):
        return out
    states = np.empty((len(log), log.n))
    sds = np.empty((len(log), log.n))
    for k, x, P in smooth_moments(log, chain, q_frame, release):
        if bounds is not None:
            x, _ = clip_state(chain, x, bounds[0], bounds[1], P)
        states[k] = x
        sds[k] = np.sqrt(np.clip(np.diagonal(P), 0.0, None))
    positions = forward_kinematics(chain, states, directions)  # all frames at once
    for k in range(len(out)):
        out[k] = dataclasses.replace(
            out[k],
            positions_m=positions[k],
            angles_rad=states[k, chain.angle_idx],
            velocities_rad_s=states[k, chain.vel_idx],
            lengths_m=states[k, chain.length_idx],
            root_velocity_m_s=states[k, 3:6],
            angle_sd_rad=sds[k, chain.angle_idx],
            velocity_sd_rad_s=sds[k, chain.vel_idx],
        )
    return out
