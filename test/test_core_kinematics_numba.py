"""The compiled forward kinematics (optional, numba) against the numpy one it replaces."""

import numpy as np
import pytest

from kinect_ukf_ros.core import kinematics
from kinect_ukf_ros.core.chains import CHAINS
from kinect_ukf_ros.evaluation.synthetic import chain_directions

pytest.importorskip("numba")


@pytest.mark.parametrize("name", ["lower", "upper"])
def test_compiled_kinematics_equal_the_numpy_ones(name):
    chain = CHAINS[name]
    rng = np.random.default_rng(5)
    x = rng.normal(scale=0.6, size=(4, 53, chain.n))
    x[..., chain.length_idx] = rng.uniform(0.05, 0.5, size=(4, 53, len(chain.length_idx)))
    d = chain_directions(name)
    fast = kinematics.forward_kinematics(chain, x, d)
    ref = kinematics.forward_kinematics_numpy(chain, x, d)
    assert kinematics.FK_BACKEND == "numba"
    assert fast.shape == ref.shape == (4, 53, chain.n_obs, 3)
    np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-14)
    # One state or many: the same bits for the same state.
    assert np.array_equal(kinematics.forward_kinematics(chain, x[2, 7], d), fast[2, 7])


def test_a_non_finite_angle_spoils_the_joints_below_it():
    """NaN in an angle makes the joints it moves NaN (the numpy path's sums over the path
    matrix spread it to every joint; either way the chain filter then discards the update)."""
    chain = CHAINS["lower"]
    x = np.zeros(chain.n)
    x[chain.length_idx] = 0.3
    x[chain.angle_idx[4]] = np.nan
    d = chain_directions("lower")
    bad = np.isnan(kinematics.forward_kinematics(chain, x, d)).any(axis=1)
    assert bad.any() and not bad[0]  # the root is where it is
    assert np.isnan(kinematics.forward_kinematics_numpy(chain, x, d))[bad].all()


@pytest.mark.parametrize("name", ["lower", "upper"])
def test_states_that_share_blocks_with_the_first_give_their_own_bits(name):
    """Sigma points move few blocks each: a block the first state shares (down to the sign of a
    zero angle) reuses its frame, and every state still gets the bits it gets alone."""
    chain = CHAINS[name]
    rng = np.random.default_rng(6)
    x0 = rng.normal(scale=0.6, size=chain.n)
    x0[chain.length_idx] = rng.uniform(0.05, 0.5, size=len(chain.length_idx))
    x0[chain.angle_idx[0]] = 0.0
    x = np.repeat(x0[None], 2 * len(chain.angle_idx) + 3, axis=0)
    for k, i in enumerate(chain.angle_idx):  # each later angle moved, as the sigma points' triangular spread does
        x[1 + k, chain.angle_idx[k:]] += 1e-3 * (k + 1)
        x[1 + len(chain.angle_idx) + k, i] = x0[i]  # unchanged
    x[-2, chain.angle_idx[0]] = -0.0  # the same value, the other zero
    x[-1, chain.length_idx] *= 1.5
    d = chain_directions(name)
    batch = kinematics.forward_kinematics(chain, x, d)
    for s in range(len(x)):
        alone = kinematics.forward_kinematics(chain, x[s], d)
        assert np.array_equal(batch[s], alone) and np.array_equal(np.signbit(batch[s]), np.signbit(alone)), s
    np.testing.assert_allclose(batch, kinematics.forward_kinematics_numpy(chain, x, d), rtol=0, atol=1e-14)
