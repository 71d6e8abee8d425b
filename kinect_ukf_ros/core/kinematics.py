"""Batched rotations and forward kinematics (the UKF's observation model H).

All functions broadcast over leading axes, so one call pushes every sigma point through
the chain. See ``chains.py`` for the conventions (intrinsic X-Z-Y Euler angles, body
frame X right / Y up / Z posterior).
"""

from __future__ import annotations

import numpy as np

from .chains import Chain
from .compiled import load_kernels


def matrix_from_euler_xzy(ax: np.ndarray, az: np.ndarray, ay: np.ndarray) -> np.ndarray:
    """Rotation matrices ``Rx(ax) @ Rz(az) @ Ry(ay)``.

    Parameters
    ----------
    ax, az, ay : ndarray, shape (...)
        Angles (rad) about X, Z and Y, applied intrinsically in that order.

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    return _matrix_from_cos_sin(np.cos(ax), np.sin(ax), np.cos(az), np.sin(az), np.cos(ay), np.sin(ay))


def _matrix_from_cos_sin(ca, sa, cb, sb, cc, sc) -> np.ndarray:
    """``Rx @ Rz @ Ry`` from the cosines and sines of the X, Z and Y angles (any equal shapes S),
    shape S + (3, 3)."""
    r = np.empty(np.shape(ca) + (3, 3))
    cbcc, sbcc, sbsc = cb * cc, sb * cc, sb * sc
    r[..., 0, 0] = cbcc
    r[..., 0, 1] = -sb
    r[..., 0, 2] = cb * sc
    r[..., 1, 0] = ca * sbcc + sa * sc
    r[..., 1, 1] = ca * cb
    r[..., 1, 2] = ca * sbsc - sa * cc
    r[..., 2, 0] = sa * sbcc - ca * sc
    r[..., 2, 1] = sa * cb
    r[..., 2, 2] = sa * sbsc + ca * cc
    return r


def _frames(chain: Chain, x2: np.ndarray) -> np.ndarray:
    """Block frames for states ``x2`` (S, n), blocks first: shape (B, S, 3, 3), the blocks in
    the order of ``_numpy_tables`` (tree level by level; ``block_frames`` gives chain order).

    The fast path's layout: each block's S matrices are contiguous, and the blocks of one tree
    level are contiguous, as are their parents, so composing a whole level with its parents is
    one batched product of two slices (the same products as one block at a time), written into
    a separate array (an output overlapping its input would make numpy copy the input first).
    """
    axis_index, axis_sign, levels, _, _ = _numpy_tables(chain)
    ang = x2.T[axis_index] * axis_sign  # (3, B, S): X, Z, Y angles
    (ca, cb, cc), (sa, sb, sc) = np.cos(ang), np.sin(ang)
    r = _matrix_from_cos_sin(ca, sa, cb, sb, cc, sc)
    f = np.empty_like(r)
    f[0] = r[0]  # the root block
    for children, parents in levels:  # parents come before children: R_block = R_parent @ R
        np.matmul(f[parents], r[children], out=f[children])
    return f


def _numpy_tables(chain: Chain) -> tuple:
    """The numpy path's tables (cached on the chain). Its blocks are ordered by tree level (the
    root first, then its children, their children, ...; stable within a level), so each level
    is a slice; returns the angle states per axis and block (3, B) and their signs (3, B, 1) in
    that order, the levels as ``(children, parents)`` index pairs (slices where the parents are
    contiguous or one block, else index arrays), each link's block in that order, and the order
    itself (position -> chain block)."""
    t = getattr(chain, "_fk_numpy_tables", None)
    if t is None:
        order = np.concatenate(chain.block_levels)
        pos = np.argsort(order)  # chain block -> position
        levels, start = [], 1
        for level in chain.block_levels[1:]:
            children = slice(start, start + len(level))
            start += len(level)
            par = pos[chain.block_parent[level]]
            if (par == par[0]).all():
                parents = slice(int(par[0]), int(par[0]) + 1)  # broadcast over the level
            elif (np.diff(par) == 1).all():
                parents = slice(int(par[0]), int(par[-1]) + 1)
            else:
                parents = par
            levels.append((children, parents))
        t = (
            np.ascontiguousarray(chain.block_axis_index[order].T),
            np.ascontiguousarray(chain.block_axis_sign[order].T)[:, :, None],
            tuple(levels),
            pos[chain.link_block],
            order,
        )
        object.__setattr__(chain, "_fk_numpy_tables", t)
    return t


def block_frames(chain: Chain, x: np.ndarray) -> np.ndarray:
    """Each block's frame in camera space, composed down the chain.

    Parameters
    ----------
    x : ndarray, shape (..., n)

    Returns
    -------
    ndarray, shape (..., n_blocks, 3, 3)
    """
    x = np.asarray(x, dtype=float)
    f = _frames(chain, x.reshape(-1, chain.n))[np.argsort(_numpy_tables(chain)[4])]  # chain order
    return np.moveaxis(f, 0, 1).reshape(x.shape[:-1] + f.shape[:1] + (3, 3))


def forward_kinematics(chain: Chain, x: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Joint positions H(x) of the chain's observed joints.

    Parameters
    ----------
    chain : Chain
    x : ndarray, shape (..., n)
        State vectors.
    directions : ndarray, shape (n_links, 3)
        Unit direction of each link in its block's frame at zero angles (the chain's
        defaults with the calibrated root-to-hip directions filled in).

    Returns
    -------
    ndarray, shape (..., n_obs, 3)
        Positions (m) in ``chain.joint_names`` order, root first. One state or many give
        the same bits for the same state (the reference path relies on it).

    Notes
    -----
    Computed by the numba kernel (``_kinematics_numba.py``) where numba is installed, else
    by :func:`forward_kinematics_numpy`; the two agree to a few ulps (the order of the sums).
    """
    if _kernel is None:
        return forward_kinematics_numpy(chain, x, directions)
    x = np.asarray(x, dtype=float)
    tables = _tables(chain)
    pos = _kernel(
        np.ascontiguousarray(x.reshape(-1, chain.n)),
        tables[0],
        tables[1],
        tables[2],
        tables[3],
        np.ascontiguousarray(directions, dtype=float),
        tables[4],
        tables[5],
    )
    return pos.reshape(x.shape[:-1] + (chain.n_obs, 3))


def forward_kinematics_numpy(chain: Chain, x: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """:func:`forward_kinematics` in numpy alone (the path where numba is not installed)."""
    x = np.asarray(x, dtype=float)
    x2 = x.reshape(-1, chain.n)
    frames = _frames(chain, x2)[_numpy_tables(chain)[3]]  # (L, S, 3, 3)
    vec = np.einsum("lsij,lj->lsi", frames, directions) * x2.T[chain.length_idx][:, :, None]
    # The sum over each joint's path: tensordot(path, vec, axes=(1, 0)) without its wrapper (the same product).
    pos = np.dot(chain.path, vec.reshape(len(vec), -1)).reshape(chain.n_obs, len(x2), 3).transpose(1, 0, 2)
    pos += x2[:, None, 0:3]  # (S, O, 3)
    return pos.reshape(x.shape[:-1] + (chain.n_obs, 3))


def kernel_arguments(chain: Chain, directions: np.ndarray) -> tuple | None:
    """The compiled forward kinematics' arguments after the states (the chain's tables and its link
    ``directions``), for a compiled caller that runs it itself (``StructuredUKF``); None without numba."""
    if _kernel is None:
        return None
    t = _tables(chain)
    return t[0], t[1], t[2], t[3], np.ascontiguousarray(directions, dtype=float), t[4], t[5]


def _tables(chain: Chain) -> tuple:
    """The chain's index tables in the dtypes the kernel is compiled for (cached on the chain)."""
    t = getattr(chain, "_fk_tables", None)
    if t is None:
        t = (
            chain.block_axis_index.astype(np.int64),
            chain.block_axis_sign.astype(float),
            chain.block_parent.astype(np.int64),
            chain.link_block.astype(np.int64),
            chain.length_idx.astype(np.int64),
            np.ascontiguousarray(chain.path, dtype=float),
        )
        object.__setattr__(chain, "_fk_tables", t)
    return t


#: Optional: the compiled kernel (the "fast" extra), or None (the numpy path).
_kernel = None if load_kernels().kinematics is None else load_kernels().kinematics.forward_kinematics_kernel

#: Which forward kinematics runs: "numba" or "numpy".
FK_BACKEND = load_kernels().backend
