"""Merging the two chains' estimates of one frame into one skeleton.

The paper leaves the two roots unreconciled and suggests averaging them; this module
does that: the merged root is the mean of the two chains' spine_base estimates, and
each chain's joints are translated by (merged root - its own root), so every link
keeps its filtered length and direction. Angles, angular velocities and lengths are
each chain's own. A missing chain (``None``) leaves its part out; ``row()`` fills
its columns with NaN (offline output always has both).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache, lru_cache

import numpy as np

from .chains import CHAIN_NAMES, CHAINS
from .skeleton import JOINT_NAMES
from .step_result import StepResult

#: Every joint either chain models, in Kinect JointType order (19 joints).
MODELLED_JOINTS: tuple[str, ...] = tuple(j for j in JOINT_NAMES if any(j in CHAINS[c].joint_names for c in CHAIN_NAMES))


@dataclass
class MergedStep:
    """The merged estimate of one frame.

    Attributes
    ----------
    time_s : float
    chains : tuple of str
        Chains present.
    joint_names : tuple of str
        Joints present, in ``MODELLED_JOINTS`` order.
    positions_m : ndarray, shape (n_joints, 3)
    dof_names : tuple of str
    angles_rad, velocities_rad_s : ndarray, shape (n_dof,)
    link_names : tuple of str
    lengths_m : ndarray, shape (n_links,)
    root_velocity_m_s : ndarray, shape (3,)
        Mean of the chains' root velocities.
    nis : dict
        ``{chain: nis}`` of the chains present.
    results : dict
        ``{chain: StepResult}``.
    """

    time_s: float
    chains: tuple[str, ...]
    joint_names: tuple[str, ...]
    positions_m: np.ndarray
    dof_names: tuple[str, ...]
    angles_rad: np.ndarray
    velocities_rad_s: np.ndarray
    link_names: tuple[str, ...]
    lengths_m: np.ndarray
    root_velocity_m_s: np.ndarray
    nis: dict
    results: dict

    def row(self) -> np.ndarray:
        """Values in ``output_columns()`` order (NaN for a missing chain's columns)."""
        lay = _layout(self.chains)
        out = np.full(lay.n_columns, np.nan)
        out[0] = self.time_s
        out[lay.position_columns] = self.positions_m.reshape(-1)
        out[lay.angle_columns] = self.angles_rad
        out[lay.velocity_columns] = self.velocities_rad_s
        out[lay.root_velocity_columns] = self.root_velocity_m_s
        out[lay.length_columns] = self.lengths_m
        cols = _column_index()
        for c in self.chains:
            r = self.results[c]
            out[cols[f"nis_{c}"]] = r.nis
            out[cols[f"observed_{c}"]] = r.n_observed
            out[cols[f"gated_{c}"]] = r.gated_mask
        return out


@lru_cache(maxsize=1)
def output_columns() -> tuple[str, ...]:
    """Columns of the merged output: time; ``<joint>_x/_y/_z`` (m) of the modelled joints;
    ``<dof>`` (rad) and ``<dof>_vel`` (rad/s) of both chains (lower first);
    ``spine_base_vx/_vy/_vz`` (m/s); ``length_<parent>_<child>`` (m); ``nis_<chain>``;
    ``observed_<chain>`` (joints used in the update); ``gated_<chain>`` (bit mask of the
    joints the innovation gate left out, bit i = ``Chain.joint_names[i]``)."""
    cols = ["time"]
    for j in MODELLED_JOINTS:
        cols += [f"{j}_x", f"{j}_y", f"{j}_z"]
    for c in CHAIN_NAMES:
        for d in CHAINS[c].dof_names:
            cols += [d, f"{d}_vel"]
    cols += ["spine_base_vx", "spine_base_vy", "spine_base_vz"]
    for c in CHAIN_NAMES:
        cols += list(CHAINS[c].link_names)
    cols += [f"nis_{c}" for c in CHAIN_NAMES]
    cols += [f"observed_{c}" for c in CHAIN_NAMES]
    cols += [f"gated_{c}" for c in CHAIN_NAMES]
    return tuple(cols)


@cache
def chain_columns(chain: str) -> tuple[str, ...]:
    """The output columns only ``chain`` fills: NaN in a row where that chain has no result."""
    joints = [j for j in CHAINS[chain].joint_names if j != "spine_base" and j in MODELLED_JOINTS]
    cols = [f"{j}_{a}" for j in joints for a in "xyz"]
    cols += [x for d in CHAINS[chain].dof_names for x in (d, f"{d}_vel")]
    cols += list(CHAINS[chain].link_names) + [f"nis_{chain}", f"observed_{chain}", f"gated_{chain}"]
    return tuple(cols)


@lru_cache(maxsize=1)
def _column_index() -> dict[str, int]:
    return {c: i for i, c in enumerate(output_columns())}


@dataclass(frozen=True)
class _Layout:
    """The merged names of a set of chains (both, or one) and where their values go: computed once per set,
    so a frame's merge and row are a few numpy calls instead of ~100 Python operations (the merger node
    does one per frame)."""

    joint_names: tuple[str, ...]
    dof_names: tuple[str, ...]
    link_names: tuple[str, ...]
    #: Rows of the chains' stacked joint positions (in ``chains`` order) that give ``joint_names``,
    #: the first chain's where a joint is in two; ``root_row``: spine_base's row in the result.
    take: np.ndarray
    root_row: int
    n_columns: int
    position_columns: np.ndarray
    angle_columns: np.ndarray
    velocity_columns: np.ndarray
    root_velocity_columns: np.ndarray
    length_columns: np.ndarray


@cache
def _layout(chains: tuple[str, ...]) -> _Layout:
    first: dict[str, int] = {}
    offset = 0
    for c in chains:
        for k, name in enumerate(CHAINS[c].joint_names):
            first.setdefault(name, offset + k)
        offset += len(CHAINS[c].joint_names)
    joint_names = tuple(j for j in MODELLED_JOINTS if j in first)
    dof_names = tuple(d for c in chains for d in CHAINS[c].dof_names)
    link_names = tuple(k for c in chains for k in CHAINS[c].link_names)
    cols = _column_index()
    return _Layout(
        joint_names=joint_names,
        dof_names=dof_names,
        link_names=link_names,
        take=np.array([first[j] for j in joint_names], dtype=np.intp),
        root_row=joint_names.index("spine_base"),
        n_columns=len(cols),
        position_columns=np.array([cols[f"{j}_{a}"] for j in joint_names for a in "xyz"], dtype=np.intp),
        angle_columns=np.array([cols[d] for d in dof_names], dtype=np.intp),
        velocity_columns=np.array([cols[f"{d}_vel"] for d in dof_names], dtype=np.intp),
        root_velocity_columns=np.array([cols["spine_base_vx"] + i for i in range(3)], dtype=np.intp),
        length_columns=np.array([cols[k] for k in link_names], dtype=np.intp),
    )


def merge_step(lower: StepResult | None, upper: StepResult | None) -> MergedStep:
    """Merge the two chains' results of one frame (either may be None, not both)."""
    results = {c: r for c, r in (("lower", lower), ("upper", upper)) if r is not None}
    if not results:
        raise ValueError("merge_step needs at least one chain's result")
    chains = tuple(results)
    rs = tuple(results.values())
    lay = _layout(chains)
    root = _mean([r.positions_m[0] for r in rs])
    shifted = [r.positions_m + (root - r.positions_m[0]) for r in rs]
    positions = (np.concatenate(shifted) if len(shifted) > 1 else shifted[0])[lay.take]
    positions[lay.root_row] = root
    return MergedStep(
        time_s=rs[0].time_s,
        chains=chains,
        joint_names=lay.joint_names,
        positions_m=positions,
        dof_names=lay.dof_names,
        angles_rad=np.concatenate([r.angles_rad for r in rs]),
        velocities_rad_s=np.concatenate([r.velocities_rad_s for r in rs]),
        link_names=lay.link_names,
        lengths_m=np.concatenate([r.lengths_m for r in rs]),
        root_velocity_m_s=_mean([r.root_velocity_m_s for r in rs]),
        nis={c: r.nis for c, r in results.items()},
        results=results,
    )


def _mean(arrays: list[np.ndarray]) -> np.ndarray:
    """``np.mean(arrays, axis=0)`` with its operations (the first summed with the next ones in order,
    then divided by their count), for one frame's values and for stacks of frames alike, so that
    :func:`merge_step` and :func:`merge_rows` give the same bits; a fifth of ``np.mean``'s time on one
    frame's two roots."""
    total = arrays[0].copy()
    for a in arrays[1:]:
        total += a
    total /= len(arrays)
    return total


def merge_rows(lower: list[StepResult] | None, upper: list[StepResult] | None) -> np.ndarray:
    """The rows of many frames at once: row i is ``merge_step(lower[i], upper[i]).row()``, bit for bit.

    One chain may be None (absent in every one of these frames, as ``merge_step(x, None)``), not
    both; the lists present have the same length (the frames already paired). The frames' arrays
    are stacked and merged column by column, with the per-frame function's operations in its order
    (the roots' mean, each chain's translation, a joint of two chains taken from the first), which
    costs a few numpy calls per column instead of ~100 Python operations per frame.

    Returns
    -------
    ndarray, shape (n_frames, len(output_columns()))
    """
    results = {c: r for c, r in (("lower", lower), ("upper", upper)) if r is not None}
    if not results:
        raise ValueError("merge_rows needs at least one chain's results")
    sizes = {len(r) for r in results.values()}
    if len(sizes) != 1:
        raise ValueError(f"merge_rows: the chains' results are not paired (lengths {sorted(sizes)})")
    n = sizes.pop()
    cols = _column_index()
    out = np.full((n, len(cols)), np.nan)
    if n == 0:
        return out
    positions = {c: np.array([s.positions_m for s in r], dtype=float) for c, r in results.items()}
    root = _mean([p[:, 0] for p in positions.values()])
    taken: set[str] = set()
    for c, p in positions.items():
        shifted = p + (root - p[:, 0])[:, None, :]
        for k, name in zip(range(p.shape[1]), CHAINS[c].joint_names):
            if name in taken or name not in MODELLED_JOINTS:
                continue
            taken.add(name)
            i = cols[f"{name}_x"]
            out[:, i : i + 3] = shifted[:, k]
    i = cols["spine_base_x"]
    out[:, i : i + 3] = root
    out[:, 0] = [s.time_s for s in next(iter(results.values()))]
    for c, r in results.items():
        chain = CHAINS[c]
        angles = np.array([s.angles_rad for s in r], dtype=float)
        velocities = np.array([s.velocities_rad_s for s in r], dtype=float)
        for d, name in enumerate(chain.dof_names):
            out[:, cols[name]] = angles[:, d]
            out[:, cols[f"{name}_vel"]] = velocities[:, d]
    i = cols["spine_base_vx"]
    out[:, i : i + 3] = _mean([np.array([s.root_velocity_m_s for s in r], dtype=float) for r in results.values()])
    for c, r in results.items():
        lengths = np.array([s.lengths_m for s in r], dtype=float)
        for k, name in enumerate(CHAINS[c].link_names):
            out[:, cols[name]] = lengths[:, k]
    for c, r in results.items():
        out[:, cols[f"nis_{c}"]] = [s.nis for s in r]
        out[:, cols[f"observed_{c}"]] = [s.n_observed for s in r]
        out[:, cols[f"gated_{c}"]] = [s.gated_mask for s in r]
    return out
