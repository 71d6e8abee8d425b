"""One chain's estimate at one frame (:class:`StepResult`), apart from the filter that makes it.

Readers of results that run no filter (the merger node, ``core.merge``, the state-message decoder)
import it from here, so that they load none of the filter's modules and none of its compiled
kernels (numba's, about 170 MB and a second per process, or a long compile on a fresh install).
``core.chain_filter`` re-exports it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .counters import ChainCounters


@dataclass
class StepResult(ChainCounters):
    """One chain's estimate at one frame, with the chain's counters as of this frame
    (``counters.ChainCounters``: keyword fields, cumulative since the last reset).

    Attributes
    ----------
    chain : str
    time_s : float
    positions_m : ndarray, shape (n_obs, 3)
        Filtered joint positions H(x), in ``Chain.joint_names`` order.
    angles_rad, velocities_rad_s : ndarray, shape (n_dof,)
        In ``Chain.dof_names`` order.
    lengths_m : ndarray, shape (n_links,)
    root_velocity_m_s : ndarray, shape (3,)
    nis : float
        Normalised innovation squared ``y^T S^-1 y`` of the joint observations (chi-square
        with ``3 * n_observed`` degrees of freedom when the model fits; 0.0 for a
        predict-only step).
    n_observed : int
        Joints used in the update.
    predict_only : bool
    profile : str
    gated_mask : int
        Joints not trusted this frame: left out by the innovation gate, or down-weighted
        for breaking their link lengths; bit i is ``Chain.joint_names[i]``. ``n_gated``
        counts the gated ones (``gated_total`` since the reset).
    diverged : bool
        This frame triggered a divergence restart (``divergences`` since the reset).
    swapped : bool
        This frame's left/right limb joints were exchanged back (``swaps_total`` since the reset).
    angle_sd_rad, velocity_sd_rad_s : ndarray, shape (n_dof,), or None
        Standard deviations of the angles and angular velocities from the filter's covariance (the
        square roots of its diagonal), in ``Chain.dof_names`` order; large where the joints cannot
        see an angle (README, "not observable"). None where not computed.
    """

    chain: str
    time_s: float
    positions_m: np.ndarray
    angles_rad: np.ndarray
    velocities_rad_s: np.ndarray
    lengths_m: np.ndarray
    root_velocity_m_s: np.ndarray
    nis: float
    n_observed: int
    predict_only: bool
    profile: str = ""
    gated_mask: int = 0
    n_gated: int = 0
    diverged: bool = False
    swapped: bool = False
    angle_sd_rad: np.ndarray | None = None
    velocity_sd_rad_s: np.ndarray | None = None
