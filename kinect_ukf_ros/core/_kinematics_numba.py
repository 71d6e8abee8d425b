"""Forward kinematics compiled with numba: the same arithmetic as ``kinematics.forward_kinematics``.

Optional: loaded by ``compiled.py`` (with ``_structured_numba.py``, both or neither); where
numba is not installed, or cannot serve, ``kinematics.py`` keeps its numpy path. One loop per
state, so one state or many give the same bits for the same state, as the numpy path does: a block
whose angles (and parent's frame) are those of the first state reuses that state's frame, and a
link of such a block with the first state's length its vector, computed by the same code from the
same numbers (the sigma points of a state move few blocks each). ``cache=True`` keeps the compiled
code in numba's cache (beside the module where that folder is writable, else the user's cache
folder, or ``NUMBA_CACHE_DIR``), so only the first run for given sources pays the compilation;
every process still pays numba's import and the cache load (0.5-1 s of CPU here), at import.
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
    frames = np.empty((n_b, 9))  # row-major 3x3 per block
    frames0 = np.empty((n_b, 9))  # the first state's
    same = np.zeros(n_b, dtype=np.bool_)  # block b's frame is the first state's
    vec = np.empty((n_l, 3))
    vec0 = np.empty((n_l, 3))
    via, last = _path_parents(path)
    if n_s == 0:
        return out
    x0 = x2[0]
    for s in range(n_s):
        x = x2[s]
        for b in range(n_b):
            i0, i1, i2 = axis_index[b, 0], axis_index[b, 1], axis_index[b, 2]
            p = block_parent[b]
            if s > 0 and (p < 0 or same[p]) and _same_angles(x, x0, i0, i1, i2):
                same[b] = True
                continue
            same[b] = False
            a = x[i0] * axis_sign[b, 0]
            bz = x[i1] * axis_sign[b, 1]
            c = x[i2] * axis_sign[b, 2]
            ca, sa, cb, sb, cc, sc = np.cos(a), np.sin(a), np.cos(bz), np.sin(bz), np.cos(c), np.sin(c)
            r00 = cb * cc
            r01 = -sb
            r02 = cb * sc
            r10 = ca * sb * cc + sa * sc
            r11 = ca * cb
            r12 = ca * sb * sc - sa * cc
            r20 = sa * sb * cc - ca * sc
            r21 = sa * cb
            r22 = sa * sb * sc + ca * cc
            if p < 0:
                frames[b, 0], frames[b, 1], frames[b, 2] = r00, r01, r02
                frames[b, 3], frames[b, 4], frames[b, 5] = r10, r11, r12
                frames[b, 6], frames[b, 7], frames[b, 8] = r20, r21, r22
            else:  # parents come before children: R_block = R_parent @ R
                g = frames0 if same[p] else frames
                for i in range(3):
                    f0, f1, f2 = g[p, 3 * i], g[p, 3 * i + 1], g[p, 3 * i + 2]
                    frames[b, 3 * i] = f0 * r00 + f1 * r10 + f2 * r20
                    frames[b, 3 * i + 1] = f0 * r01 + f1 * r11 + f2 * r21
                    frames[b, 3 * i + 2] = f0 * r02 + f1 * r12 + f2 * r22
            if s == 0:
                for k in range(9):
                    frames0[b, k] = frames[b, k]
        for li in range(n_l):
            b = link_block[li]
            k = length_idx[li]
            length = x[k]
            if s > 0 and same[b] and _same(length, x0[k]):
                vec[li, 0], vec[li, 1], vec[li, 2] = vec0[li, 0], vec0[li, 1], vec0[li, 2]
                continue
            g = frames0 if same[b] else frames
            d0, d1, d2 = directions[li, 0], directions[li, 1], directions[li, 2]
            for i in range(3):
                vec[li, i] = (g[b, 3 * i] * d0 + g[b, 3 * i + 1] * d1 + g[b, 3 * i + 2] * d2) * length
            if s == 0:
                vec0[li, 0], vec0[li, 1], vec0[li, 2] = vec[li, 0], vec[li, 1], vec[li, 2]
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
