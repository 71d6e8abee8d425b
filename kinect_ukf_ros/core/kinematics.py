"""Batched rotations and forward kinematics (the UKF's observation model H).

All functions broadcast over leading axes, so one call pushes every sigma point through
the chain. See ``chains.py`` for the conventions (intrinsic X-Z-Y Euler angles, body
frame X right / Y up / Z posterior).
"""
from __future__ import annotations

import numpy as np

from .chains import Chain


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
    """``Rx @ Rz @ Ry`` from the cosines and sines of the X, Z and Y angles."""
    r = np.empty(np.shape(ca) + (3, 3))
    r[..., 0, 0] = cb * cc
    r[..., 0, 1] = -sb
    r[..., 0, 2] = cb * sc
    r[..., 1, 0] = ca * sb * cc + sa * sc
    r[..., 1, 1] = ca * cb
    r[..., 1, 2] = ca * sb * sc - sa * cc
    r[..., 2, 0] = sa * sb * cc - ca * sc
    r[..., 2, 1] = sa * cb
    r[..., 2, 2] = sa * sb * sc + ca * cc
    return r


def block_rotations(chain: Chain, x: np.ndarray) -> np.ndarray:
    """Each block's rotation relative to its parent frame.

    Parameters
    ----------
    x : ndarray, shape (..., n)

    Returns
    -------
    ndarray, shape (..., n_blocks, 3, 3)
    """
    ang = x[..., chain.block_axis_index] * chain.block_axis_sign  # (..., B, 3); absent axes -> 0
    c, s = np.cos(ang), np.sin(ang)
    return _matrix_from_cos_sin(c[..., 0], s[..., 0], c[..., 1], s[..., 1], c[..., 2], s[..., 2])


def block_frames(chain: Chain, x: np.ndarray) -> np.ndarray:
    """Each block's frame in camera space, composed down the chain.

    Returns
    -------
    ndarray, shape (..., n_blocks, 3, 3)
    """
    frames = block_rotations(chain, x)
    for level in chain.block_levels[1:]:  # one tree level at a time: R_block = R_parent @ R
        frames[..., level, :, :] = frames[..., chain.block_parent[level], :, :] @ frames[..., level, :, :]
    return frames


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
        Positions (m) in ``chain.joint_names`` order, root first.
    """
    x = np.asarray(x, dtype=float)
    frames = block_frames(chain, x)[..., chain.link_block, :, :]  # (..., L, 3, 3)
    vec = (frames @ directions[:, :, None])[..., 0] * x[..., chain.length_idx, None]  # (..., L, 3)
    return x[..., None, 0:3] + chain.path @ vec
