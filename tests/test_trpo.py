"""TRPO: pure functions against closed forms, and an update on a fixed batch."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from r3l_torchrl.envs import get_task
from r3l_torchrl.modules.actor import make_actor
from r3l_torchrl.objectives import (
    LinearFeatureBaseline,
    TRPOLoss,
    TRPOStep,
    backtracking_line_search,
    conjugate_gradient,
    dapg_demo_advantage,
    fisher_vector_product,
    trpo_step,
)


def test_conjugate_gradient_solves_a_random_spd_system():
    g = torch.Generator().manual_seed(0)
    m = torch.randn(30, 30, generator=g, dtype=torch.float64)
    a = m @ m.T / 30 + torch.eye(30, dtype=torch.float64)
    b = torch.randn(30, generator=g, dtype=torch.float64)
    x = conjugate_gradient(lambda v: a @ v, b, iters=30, residual_tol=1e-20)
    torch.testing.assert_close(x, torch.linalg.solve(a, b), rtol=1e-8, atol=1e-8)
    # Fewer iterations than dimensions: an approximation, still a descent on the residual.
    x5 = conjugate_gradient(lambda v: a @ v, b, iters=5)
    assert (a @ x5 - b).norm() < b.norm()


def test_fisher_vector_product_matches_the_closed_form_for_a_linear_gaussian():
    # Policy N(W x, sigma^2 I): the KL Hessian in W is (1/sigma^2) E[x x^T] (per output row).
    torch.manual_seed(0)
    n, d, k, sigma = 256, 3, 2, 0.3
    x = torch.randn(n, d, dtype=torch.float64)
    w = torch.randn(k, d, dtype=torch.float64, requires_grad=True)
    w_old = w.detach().clone()
    mean_new = x @ w.T
    mean_old = x @ w_old.T
    kl = (((mean_new - mean_old) ** 2).sum(-1) / (2 * sigma**2)).mean()
    v = torch.randn(k * d, dtype=torch.float64)
    fv = fisher_vector_product(kl, [w], v, damping=0.1)
    cov = x.T @ x / n
    closed = ((v.view(k, d) @ cov) / sigma**2).reshape(-1) + 0.1 * v
    torch.testing.assert_close(fv, closed, rtol=1e-10, atol=1e-10)


def test_line_search_accepts_only_improving_steps_within_the_trust_region():
    # Objective -(x - 1)^2 from x0 = 0, KL = x^2 / 2 (max 0.02 -> |x| <= 0.2).
    evaluate = lambda x: (float(-((x - 1) ** 2) + 1), float(x**2 / 2))  # noqa: E731
    res = backtracking_line_search(
        evaluate, torch.tensor(0.0), torch.tensor(1.0), max_kl=0.02, backtrack_ratio=0.5, max_backtracks=10
    )
    assert res.accepted and res.step_fraction == 0.125 and res.kl <= 0.02 and res.improvement > 0
    # A step that never improves is refused: the parameters stay.
    worse = lambda x: (-float(x**2) - 1e-3, 0.0)  # noqa: E731
    res = backtracking_line_search(worse, torch.tensor(0.0), torch.tensor(1.0), max_kl=1.0)
    assert not res.accepted and float(res.params) == 0.0
    with pytest.raises(ValueError, match="backtrack_ratio"):
        backtracking_line_search(evaluate, torch.tensor(0.0), torch.tensor(1.0), max_kl=1, backtrack_ratio=1.5)


def _batch(actor, n=512, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs = torch.rand(n, 2, generator=g) * torch.tensor([1.8, 0.14]) - torch.tensor([1.2, 0.07])
    td = TensorDict({"observation": obs}, [n])
    with torch.no_grad():
        td = actor(td)
    # Advantage: pushing right (positive action) is good.
    td["advantage"] = (td["action"][:, 0] - td["loc"][:, 0]).sign()
    return td


def test_trpo_update_improves_the_surrogate_within_the_kl_bound():
    torch.manual_seed(0)
    actor = make_actor(get_task("r3l/MountainCarSparse-v0"), 1)
    loss = TRPOLoss(actor)
    td = _batch(actor)
    before = loss(td)
    assert before["kl"].abs() < 1e-6
    info = trpo_step(loss, td)
    after = loss(td)
    assert bool(info["accepted"])
    assert -after["loss_objective"] > -before["loss_objective"]
    assert 0 < float(after["kl"]) <= 0.01 * 1.0001
    assert float(info["kl"]) == pytest.approx(float(after["kl"]), rel=1e-5)
    with torch.no_grad():
        mean = actor.module[0](TensorDict({"observation": td["observation"]}, [512]))["loc"]
    assert mean.mean() > 0  # the policy moved toward the rewarded actions


def test_dapg_demo_advantage_is_the_decayed_weight_times_the_largest_advantage():
    adv = torch.tensor([-1.0, 0.5, 2.0])
    assert dapg_demo_advantage(adv, 0.1, 0.95, 0) == pytest.approx(0.2)
    assert dapg_demo_advantage(adv, 0.1, 0.95, 3) == pytest.approx(0.1 * 0.95**3 * 2.0)
    assert dapg_demo_advantage(adv, 0.1, 1.0, 500) == pytest.approx(0.2)  # no decay
    assert dapg_demo_advantage(torch.tensor([-1.0, -0.5]), 0.1, 0.95, 0) == 0.0  # nothing to copy
    for bad in ((-0.1, 0.95, 0), (0.1, 0.0, 0), (0.1, 1.5, 0), (0.1, 0.95, -1)):
        with pytest.raises(ValueError, match="decay in"):
            dapg_demo_advantage(adv, *bad)


def test_dapg_step_raises_the_demonstrations_likelihood_within_the_kl_bound():
    torch.manual_seed(0)
    actor = make_actor(get_task("r3l/MountainCarSparse-v0"), 1)
    loss = TRPOLoss(actor)
    td = _batch(actor)
    td["advantage"] = torch.zeros(512)  # the batch alone carries no gradient
    g = torch.Generator().manual_seed(1)
    obs = torch.rand(256, 2, generator=g) * torch.tensor([1.8, 0.14]) - torch.tensor([1.2, 0.07])
    demos = TensorDict({"observation": obs, "action": torch.full((256, 1), 0.8)}, [256])
    log_std = actor.module[0].module.log_std
    with torch.no_grad():
        before, std_before = loss.demo_log_prob(demos).mean(), log_std.clone()
    info = trpo_step(loss, td, demos=demos, demo_advantage=1.0)
    # The demonstrations move the mean only: their spread does not set the policy's noise.
    torch.testing.assert_close(log_std.detach(), std_before, atol=1e-6, rtol=0)
    assert bool(info["accepted"]) and float(info["improvement"]) > 0
    assert float(info["demo_log_prob"]) > float(before)
    assert 0 < float(loss(td)["kl"]) <= 0.01 * 1.0001  # the trust region is the batch's
    # The objective's value before the step: (N x 0 + w x N_D x ratio 1) / (N + N_D)
    assert float(info["surrogate_before"]) == pytest.approx(256 / (512 + 256))
    with torch.no_grad():
        mean = actor.module[0](TensorDict({"observation": obs}, [256]))["loc"]
    assert mean.mean() > 0  # toward the demonstrated 0.8
    with pytest.raises(ValueError, match="demo_advantage"):
        trpo_step(loss, td, demos=demos, demo_advantage=-1.0)


def test_a_zero_demo_advantage_is_the_plain_trpo_step():
    steps = []
    for demos in (None, TensorDict({"observation": torch.zeros(8, 2), "action": torch.ones(8, 1)}, [8])):
        torch.manual_seed(0)
        actor = make_actor(get_task("r3l/MountainCarSparse-v0"), 1)
        info = trpo_step(TRPOLoss(actor), _batch(actor), demos=demos, demo_advantage=0.0)
        assert "demo_log_prob" not in info.keys()
        steps.append(torch.cat([p.detach().reshape(-1) for p in actor.parameters()]))
    assert torch.equal(*steps)


def test_trpo_loss_keys_can_be_renamed():
    actor = make_actor(get_task("r3l/MountainCarSparse-v0"), 1)
    loss = TRPOLoss(actor)
    loss.set_keys(advantage="adv")
    td = _batch(actor)
    td["adv"] = td.pop("advantage")
    assert set(loss(td).keys()) == {"loss_objective", "kl", "entropy"}
    with pytest.raises(ValueError, match="max_kl"):
        TRPOStep(loss, max_kl=0)


def test_linear_baseline_fits_a_function_of_state_and_time():
    torch.manual_seed(0)
    obs = torch.rand(2000, 2)
    t = torch.randint(0, 200, (2000, 1))
    target = (3 * obs[:, :1] - obs[:, 1:] ** 2 + (t / 100.0) ** 2 - 1).double()
    b = LinearFeatureBaseline()
    assert b.predict(obs, t).abs().max() == 0
    b.fit(obs, t, target)
    torch.testing.assert_close(b.predict(obs, t).double(), target, atol=1e-4, rtol=0)
    assert math.isfinite(float(b.coeffs.sum()))


def test_value_network_baseline_fits_a_function_of_state():
    from r3l_torchrl.objectives import ValueNetworkBaseline

    torch.manual_seed(0)
    obs = torch.rand(4000, 2) * 2 - 1
    target = (torch.sin(2 * obs[:, :1]) + obs[:, 1:] ** 2).double()
    b = ValueNetworkBaseline(torch.tensor([-1.0, -1.0]), torch.tensor([1.0, 1.0]), epochs=60, lr=3e-3)
    before = ((b.predict(obs, None).double() - target) ** 2).mean()
    b.fit(obs, None, target)
    after = ((b.predict(obs, None).double() - target) ** 2).mean()
    assert after < 0.05 * before and after < 0.01


def test_value_network_baseline_normalised_targets_keep_predictions_and_reach_the_scale():
    """PopArt's step keeps every prediction through a change of statistics; the fit then
    reaches a sparse task's return scale in one batch, where the plain network is far off."""
    from r3l_torchrl.objectives import ValueNetworkBaseline

    torch.manual_seed(0)
    obs = torch.rand(4000, 2) * 2 - 1
    target = (-250 + 30 * torch.sin(2 * obs[:, :1]) + 10 * obs[:, 1:]).double()
    err = {}
    for norm in (False, True):
        torch.manual_seed(1)
        b = ValueNetworkBaseline(torch.tensor([-1.0, -1.0]), torch.tensor([1.0, 1.0]), normalize_targets=norm)
        b.fit(obs, None, target)
        err[norm] = float(((b.predict(obs, None).double() - target) ** 2).mean().sqrt())
    assert err[True] < 10 and err[False] > 100, err
    before = b.predict(obs, None)
    b._rescale(3 * target + 7)  # new statistics, same function
    torch.testing.assert_close(b.predict(obs, None), before, rtol=1e-5, atol=1e-3)
    assert abs(b.loc - float((3 * target + 7).mean())) < 1e-3
    fresh = ValueNetworkBaseline(torch.tensor([-1.0, -1.0]), torch.tensor([1.0, 1.0]), normalize_targets=True)
    fresh.load_state_dict(b.state_dict())
    torch.testing.assert_close(fresh.predict(obs, None), before, rtol=1e-5, atol=1e-3)
    plain = ValueNetworkBaseline(torch.tensor([-1.0, -1.0]), torch.tensor([1.0, 1.0]))
    with pytest.raises(ValueError, match="normalize_targets"):
        plain.load_state_dict(b.state_dict())


def test_returns_to_go_restart_at_each_path_and_match_the_geometric_sum():
    from r3l_torchrl.objectives import returns_to_go

    gamma, lengths = 0.9, [4, 1, 6]
    first = torch.cat([torch.arange(n) == 0 for n in lengths])
    g = returns_to_go(-torch.ones(sum(lengths), 1), first, gamma)
    # -1 a step until the path ends: G = -(1 - gamma^k) / (1 - gamma), k steps left
    k = torch.cat([torch.arange(n, 0, -1, dtype=torch.float64) for n in lengths])
    torch.testing.assert_close(g, -(1 - gamma**k) / (1 - gamma))
    rewards = torch.tensor([0.0, 0.0, 5.0, 1.0])  # one path: the 5 reaches back discounted
    torch.testing.assert_close(
        returns_to_go(rewards, torch.tensor([True, False, False, False]), 0.5),
        torch.tensor([0.25 * 5 + 0.125, 0.5 * 5 + 0.25, 5.5, 1.0], dtype=torch.float64),
    )


def test_pretrain_value_fits_the_demonstrations_returns_to_go():
    """Paths of -1 rewards ending at the goal: after pretraining the value network
    predicts minus the discounted steps left (the plain network starts near 0)."""
    from r3l_torchrl.objectives import ValueNetworkBaseline
    from r3l_torchrl.train.trpo import pretrain_value

    torch.manual_seed(0)
    gamma, n, paths = 0.99, 60, 20
    progress = torch.arange(1, n + 1, dtype=torch.float32) / n  # observation: how far along
    obs = torch.stack([progress, torch.zeros(n)], -1).repeat(paths, 1) + 0.01 * torch.randn(n * paths, 2)
    depth = torch.arange(1, n + 1).repeat(paths)
    demos = TensorDict(
        {"observation": obs, "next": {"reward": -torch.ones(n * paths, 1)}, "tree": {"depth": depth}},
        batch_size=[n * paths],
    )
    target = -(1 - gamma ** (n - depth + 1.0)) / (1 - gamma)
    b = ValueNetworkBaseline(torch.tensor([0.0, -1.0]), torch.tensor([1.0, 1.0]), lr=1e-2)
    assert float((b.predict(obs, None).squeeze(-1) - target).abs().mean()) > 20
    pretrain_value(b, demos, gamma, epochs=100)
    assert float((b.predict(obs, None).squeeze(-1) - target).abs().mean()) < 3


def test_explained_variance_is_one_for_a_perfect_baseline_and_zero_for_the_mean():
    from r3l_torchrl.train.trpo import explained_variance

    target = torch.tensor([1.0, 2.0, 4.0, 9.0])
    assert explained_variance(target.clone(), target) == 1.0
    assert abs(explained_variance(torch.full((4,), float(target.mean())), target)) < 1e-12
    half = torch.tensor([0.5, -0.5, 0.5, -0.5])  # an error uncorrelated with the target
    expected = 1 - float(half.double().var() / target.double().var())
    assert abs(explained_variance(target - half, target) - expected) < 1e-12 and 0 < expected < 1
