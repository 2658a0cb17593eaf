"""The local policy: random Fourier features and incremental Bayesian linear regression."""

from __future__ import annotations

import numpy as np
import pytest

from r3l_torchrl._threads import single_blas_thread
from r3l_torchrl.modules import (
    BLRLocalPolicy,
    DeltaFeatures,
    RandomFourierFeatures,
    RandomLocalPolicy,
    ResidualBLRLocalPolicy,
    blr_posterior,
)


def _feed(pi, n, seed=0, dim=3):
    rng = np.random.default_rng(seed)
    phis, ys = [], []
    for _ in range(n):
        s, d, a = rng.uniform(-1, 1, dim), rng.normal(0, 0.1, dim), rng.uniform(-1, 1, pi.low.shape[0])
        pi.update(s, d, a)
        phis.append(pi.features(np.concatenate([s, d])))
        ys.append(a)
    return np.array(phis), np.array(ys)


def test_rff_approximate_the_squared_exponential_kernel():
    f = RandomFourierFeatures(4, n_features=4000, lengthscale=0.3, seed=0)
    rng = np.random.default_rng(1)
    x = rng.uniform(-0.3, 0.3, (50, 4))
    y = x + rng.normal(0, 0.2, (50, 4))
    approx = np.sum(f(x) * f(y), axis=1)
    exact = np.exp(-np.sum((x - y) ** 2, axis=1) / (2 * 0.3**2))
    assert np.max(np.abs(approx - exact)) < 0.08
    np.testing.assert_allclose(np.sum(f(x) * f(x), axis=1), 1.0, atol=1e-12)  # k(x, x) = 1


def test_rff_are_seeded_and_take_any_input_size():
    a = RandomFourierFeatures(156, seed=3)  # HandReach: 78 state dimensions, doubled
    b = RandomFourierFeatures(156, seed=3)
    c = RandomFourierFeatures(156, seed=4)
    x = np.random.default_rng(0).normal(size=156)
    assert a(x).shape == (300,)
    np.testing.assert_array_equal(a(x), b(x))
    assert not np.allclose(a(x), c(x))


def test_incremental_posterior_equals_closed_form():
    pi = BLRLocalPolicy(3, -np.ones(2), np.ones(2), refresh_every=0, seed=1)
    phi, y = _feed(pi, 700)
    mean, cov = blr_posterior(phi, y, 0.1, 1.0)
    np.testing.assert_allclose(pi.mu, mean, atol=1e-10, rtol=0)
    np.testing.assert_allclose(pi.covariance(), cov, atol=1e-10, rtol=0)
    pi.refresh()  # the exact recomputation agrees with the rank-1 path
    np.testing.assert_allclose(pi.mu, mean, atol=1e-10, rtol=0)
    np.testing.assert_allclose(pi.covariance(), cov, atol=1e-10, rtol=0)


def test_incremental_posterior_is_stable_over_100k_updates():
    pi = BLRLocalPolicy(2, -np.ones(1), np.ones(1), seed=0)  # default refresh schedule
    rng = np.random.default_rng(0)
    s = rng.uniform(-1, 1, (100_000, 2))
    d = rng.normal(0, 0.05, (100_000, 2))
    a = np.tanh(3 * d[:, 1:2] / 0.05) + rng.normal(0, 0.1, (100_000, 1))
    with single_blas_thread():
        for i in range(100_000):
            pi.update(s[i], d[i], a[i])
    phi = pi.features(np.concatenate([s, d], axis=1))
    mean, cov = blr_posterior(phi, a, 0.1, 1.0)
    assert np.max(np.abs(pi.mu - mean)) < 1e-6 * max(1.0, np.max(np.abs(mean)))
    assert np.max(np.abs(pi.covariance() - cov)) < 1e-8
    assert np.linalg.eigvalsh(pi.covariance()).min() > 0
    # And it learned the map: pushing toward positive velocity gives a positive action.
    assert pi.mean(np.zeros(2), np.array([0.0, 0.05]))[0] > 0.5


def test_actions_are_clipped_and_mixed_with_random_ones():
    pi = BLRLocalPolicy(1, np.array([-0.5]), np.array([0.5]), action_mode="mean", seed=0)
    for _ in range(300):
        pi.update(np.zeros(1), np.array([0.1]), np.array([5.0]))  # a target far outside
    rng = np.random.default_rng(0)
    assert pi.act(np.zeros(1), np.array([0.1]), rng)[0] == 0.5
    mixed = BLRLocalPolicy(1, np.array([-0.5]), np.array([0.5]), random_prob=0.2, seed=0)
    mixed.load_state_dict(pi.state_dict())
    acts = np.array([mixed.act(np.zeros(1), np.array([0.1]), rng)[0] for _ in range(2000)])
    share_random = np.mean(acts != 0.5)
    assert 0.15 < share_random < 0.25  # 0.2 of the actions are uniform random
    assert np.all(np.abs(acts) <= 0.5)


def test_random_policy_stays_in_bounds():
    pi = RandomLocalPolicy(np.array([-2.0, 0.0]), np.array([2.0, 1.0]))
    rng = np.random.default_rng(0)
    acts = np.array([pi.act(None, None, rng) for _ in range(1000)])
    assert np.all(acts >= [-2, 0]) and np.all(acts <= [2, 1])
    assert acts[:, 0].std() > 1.0


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"prior_precision": 0.0}, "precisions"),
        ({"action_mode": "greedy"}, "action_mode"),
        ({"random_prob": 1.5}, "random_prob"),
        ({"n_features": 301}, "even"),
        ({"lengthscale": -1.0}, "lengthscale"),
    ],
)
def test_bad_local_policy_settings(kwargs, match):
    with pytest.raises(ValueError, match=match):
        BLRLocalPolicy(2, -np.ones(1), np.ones(1), **kwargs)


# ------------------------------------------------------------- the residual local policy
@pytest.mark.parametrize("state, dims", [(False, None), (True, None), (True, [0, 2])])
def test_residual_policy_regresses_the_change_from_the_node_action_in_closed_form(state, dims):
    # a - a_node is regressed on [delta[dims], (s), 1]: the posterior must be the closed
    # form's on those features and targets, whether fed one by one or in batches.
    rng = np.random.default_rng(0)
    dim, k, n = 4, 3, 300
    s, d = rng.uniform(-1, 1, (n, dim)), rng.normal(0, 0.5, (n, dim))
    base = rng.uniform(-0.5, 0.5, (n, k))
    used = d if dims is None else d[:, dims]
    feats = np.concatenate([used, s, np.ones((n, 1))] if state else [used, np.ones((n, 1))], axis=1)
    true_w = rng.normal(size=(feats.shape[1], k))
    a = base + feats @ true_w + rng.normal(0, 0.01, (n, k))
    kw = dict(condition_on_state=state, delta_dims=dims)
    one = ResidualBLRLocalPolicy(dim, -5 * np.ones(k), 5 * np.ones(k), refresh_every=0, **kw)
    for i in range(n):
        one.update(s[i], d[i], a[i], node_action=base[i])
    batched = ResidualBLRLocalPolicy(dim, -5 * np.ones(k), 5 * np.ones(k), refresh_every=0, **kw)
    for lo in range(0, n, 7):  # Woodbury steps of 7 rows
        batched.update_batch(s[lo : lo + 7], d[lo : lo + 7], a[lo : lo + 7], node_actions=base[lo : lo + 7])
    mean, cov = blr_posterior(feats, a - base, 1.0, 1.0)
    for pi in (one, batched):
        np.testing.assert_allclose(pi.mu, mean, atol=1e-9, rtol=0)
        np.testing.assert_allclose(pi.covariance(), cov, atol=1e-9, rtol=0)
    np.testing.assert_allclose(mean, true_w, atol=0.1)  # and it recovers the map (shrunk a little)
    # Actions: the node's action plus the mean correction plus noise_std * half-range noise.
    quiet = ResidualBLRLocalPolicy(dim, -np.ones(k), np.ones(k), noise_std=0.0, **kw)
    quiet.mu = mean.copy()
    x, at = np.array([0.1, -0.2, 0.0, 0.3]), np.array([0.5, 0.0, -0.4, 0.2])
    node = np.array([0.2, -0.1, 0.4])
    phi = np.concatenate([x if dims is None else x[dims], at if state else [], [1.0]])
    want = np.clip(node + phi @ mean, -1, 1)
    np.testing.assert_allclose(quiet.act(at, x, rng, node_action=node), want)
    np.testing.assert_allclose(quiet.act_batch(at[None], x[None], rng, node_actions=node[None])[0], want)
    noisy = ResidualBLRLocalPolicy(dim, -np.ones(k), 3 * np.ones(k), noise_std=0.1, **kw)
    draws = noisy.act_batch(np.zeros((4000, dim)), np.zeros((4000, dim)), rng, node_actions=np.ones((4000, k)))
    np.testing.assert_allclose(draws.mean(0), 1.0, atol=0.01)
    np.testing.assert_allclose(draws.std(0), 0.2, atol=0.01)  # 0.1 x half of the range 4


def test_delta_features_pick_delta_coordinates_and_the_state():
    x = np.arange(8.0).reshape(1, 8)  # s = [0, 1, 2, 3], delta = [4, 5, 6, 7]
    np.testing.assert_array_equal(DeltaFeatures(4)(x), [[4, 5, 6, 7, 1]])
    f = DeltaFeatures(4, dims=[3, 1], with_state=True)
    assert f.n_features == 7
    np.testing.assert_array_equal(f(x), [[7, 5, 0, 1, 2, 3, 1]])
    np.testing.assert_array_equal(f(x[0]), [7, 5, 0, 1, 2, 3, 1])  # one input, no batch


@pytest.mark.parametrize(
    "dims, match",
    [
        ([], "dims must name at least one coordinate"),
        ([0, 4], r"dims \[4\] are outside the 4-d state"),
        ([-1], r"dims \[-1\] are outside"),
        ([1, 1], r"dims \[1, 1\] repeat a coordinate"),
    ],
)
def test_bad_delta_feature_dims(dims, match):
    with pytest.raises(ValueError, match=match):
        DeltaFeatures(4, dims=dims)
    with pytest.raises(ValueError, match=match):
        ResidualBLRLocalPolicy(4, -np.ones(1), np.ones(1), delta_dims=dims)


def test_bad_residual_policy_input():
    with pytest.raises(ValueError, match="noise_std must be a finite number >= 0, got -0.1"):
        ResidualBLRLocalPolicy(2, -np.ones(1), np.ones(1), noise_std=-0.1)
    pi = ResidualBLRLocalPolicy(2, -np.ones(3), np.ones(3))
    with pytest.raises(ValueError, match=r"node_action has shape \(2,\), expected \(3,\)"):
        pi.act(np.zeros(2), np.zeros(2), np.random.default_rng(0), node_action=np.zeros(2))
    with pytest.raises(ValueError, match=r"features take 6-d inputs, the local policy's \[s, delta\] has 4"):
        BLRLocalPolicy(2, -np.ones(1), np.ones(1), features=DeltaFeatures(3))
    first = ResidualBLRLocalPolicy(2, -np.ones(3), np.ones(3), condition_on_state=False)
    with pytest.raises(ValueError, match=r"saved posterior mean has shape \(3, 3\), this policy's \(5, 3\)"):
        pi.load_state_dict(first.state_dict())  # a state of the first version's features
