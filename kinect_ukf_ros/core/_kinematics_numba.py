"""Forward kinematics compiled with numba: the same arithmetic as ``kinematics.forward_kinematics``.

Optional: importing this module raises ImportError where numba is not installed, and
``kinematics.py`` then keeps its numpy path. One loop per state, so one state or many give
the same bits for the same state, as the numpy path does: a block whose angles (and parent's
frame) are those of the first state reuses that state's frame, computed by the same code from the
same numbers (the sigma points of a state move few blocks each). ``cache=True`` keeps the compiled
code beside the module (or in numba's user cache where that is not writable), so only the
first run on a machine pays the compilation; every process still pays numba's import and the
cache load (0.5-1 s of CPU here), at import.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: Compiled (or loaded from the cache) when this module is imported, not at the first call: a
#: node then pays it before it subscribes, instead of falling behind its input at the first frame.
SIGNATURE = "f8[:, :, ::1](f8[:, ::1], i8[:, ::1], f8[:, ::1], i8[::1], i8[::1], f8[:, ::1], i8[::1], f8[:, ::1])"


@njit("b1(f8, f8)", cache=True, nogil=True)
def _same(a, b):
    """``a`` and ``b`` are the same number, sign of zero included (a result of either has the same bits)."""
    return a == b and (a != 0.0 or math.copysign(1.0, a) == math.copysign(1.0, b))


@njit(cache=True, nogil=True)
def _same_angles(x, x0, i0, i1, i2):
    """States ``x`` and ``x0`` have the same numbers at ``i0``, ``i1`` and ``i2``."""
    return _same(x[i0], x0[i0]) and _same(x[i1], x0[i1]) and _same(x[i2], x0[i2])


@njit(cache=True, nogil=True)
def _path_parents(path):
    """For each joint o, ``via[o]``: an earlier joint q whose path is o's less o's last link
    ``last[o]`` (so o's position is q's plus that link: the path sum's own order), or -1."""
    n_o, n_l = path.shape
    via = np.full(n_o, -1, dtype=np.int64)
    last = np.full(n_o, -1, dtype=np.int64)
    for o in range(n_o):
        for li in range(n_l):
            if path[o, li] != 0.0:
                last[o] = li
        if last[o] < 0 or path[o, last[o]] != 1.0:
            continue
        for q in range(o):
            match = path[q, last[o]] == 0.0
            for li in range(n_l):
                if li != last[o] and path[q, li] != path[o, li]:
                    match = False
            if match:
                via[o] = q
                break
    return via, last


@njit(SIGNATURE, cache=True, nogil=True)
def forward_kinematics_kernel(x2, axis_index, axis_sign, block_parent, link_block, directions, length_idx, path):
    """Joint positions (S, O, 3) of states ``x2`` (S, n); the chain's tables as ``chains.Chain``
    holds them (``path`` (O, L) the 0/1 link incidence of each joint)."""
    n_s = x2.shape[0]
    n_b = axis_index.shape[0]
    n_l = link_block.shape[0]
    n_o = path.shape[0]
    out = np.empty((n_s, n_o, 3))
    frames = np.empty((n_b, 3, 3))
    frames0 = np.empty((n_b, 3, 3))  # the first state's
    same = np.zeros(n_b, dtype=np.bool_)  # block b's frame is the first state's
    r = np.empty((3, 3))
    vec = np.empty((n_l, 3))
    via, last = _path_parents(path)
    for s in range(n_s):
        x = x2[s]
        for b in range(n_b):
            i0, i1, i2 = axis_index[b, 0], axis_index[b, 1], axis_index[b, 2]
            p = block_parent[b]
            if s > 0 and (p < 0 or same[p]) and _same_angles(x, x2[0], i0, i1, i2):
                same[b] = True
                frames[b] = frames0[b]
                continue
            same[b] = False
            a = x[i0] * axis_sign[b, 0]
            bz = x[i1] * axis_sign[b, 1]
            c = x[i2] * axis_sign[b, 2]
            ca, sa, cb, sb, cc, sc = np.cos(a), np.sin(a), np.cos(bz), np.sin(bz), np.cos(c), np.sin(c)
            r[0, 0] = cb * cc
            r[0, 1] = -sb
            r[0, 2] = cb * sc
            r[1, 0] = ca * sb * cc + sa * sc
            r[1, 1] = ca * cb
            r[1, 2] = ca * sb * sc - sa * cc
            r[2, 0] = sa * sb * cc - ca * sc
            r[2, 1] = sa * cb
            r[2, 2] = sa * sb * sc + ca * cc
            if p < 0:
                frames[b] = r
            else:  # parents come before children: R_block = R_parent @ R
                for i in range(3):
                    for j in range(3):
                        frames[b, i, j] = (
                            frames[p, i, 0] * r[0, j] + frames[p, i, 1] * r[1, j] + frames[p, i, 2] * r[2, j]
                        )
        if s == 0:
            frames0[:] = frames
        for li in range(n_l):
            f = frames[link_block[li]]
            d = directions[li]
            length = x[length_idx[li]]
            for i in range(3):
                vec[li, i] = (f[i, 0] * d[0] + f[i, 1] * d[1] + f[i, 2] * d[2]) * length
        for o in range(n_o):
            q = via[o]
            if q >= 0:  # the same sums, in the same order, as the loop below
                li = last[o]
                out[s, o, 0] = out[s, q, 0] + vec[li, 0]
                out[s, o, 1] = out[s, q, 1] + vec[li, 1]
                out[s, o, 2] = out[s, q, 2] + vec[li, 2]
                continue
            px, py, pz = x[0], x[1], x[2]
            for li in range(n_l):
                if path[o, li] != 0.0:
                    px += vec[li, 0]
                    py += vec[li, 1]
                    pz += vec[li, 2]
            out[s, o, 0] = px
            out[s, o, 1] = py
            out[s, o, 2] = pz
    return out
