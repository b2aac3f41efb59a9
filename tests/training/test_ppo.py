"""MultipickPPO's update against rsl-rl's PPO.update on the same rollout: the same steps."""

import copy

import pytest
import torch
from rsl_rl.algorithms import PPO
from rsl_rl.storage import RolloutStorage
from tensordict import TensorDict

from multipick.training.config import ACTION_DISTRIBUTIONS
from multipick.training.models import MultipickMLPModel
from multipick.training.ppo import MultipickPPO
from multipick.training.storage import RowGatherStorage

ROWS, STEPS, ACTIONS = 16, 6, 3
GROUPS = {"actor": ["policy"], "critic": ["policy", "critic"]}
DISTRIBUTIONS = {
    "gaussian": {"class_name": ACTION_DISTRIBUTIONS["gaussian"], "init_std": 0.8, "std_type": "log"},
    "gaussian-per-state": {"class_name": ACTION_DISTRIBUTIONS["gaussian-per-state"], "init_std": 0.8, "std_type": "log"},
    "beta": {"class_name": ACTION_DISTRIBUTIONS["beta"]},
}


def algorithm(cls, distribution: str, mixed_precision: bool = False) -> PPO:
    """A PPO of ``cls`` on a rollout of random transitions, seeded so both classes get the same."""
    torch.manual_seed(0)
    obs = TensorDict({"policy": torch.randn(ROWS, 5), "critic": torch.randn(ROWS, 4)}, batch_size=[ROWS])
    actor = MultipickMLPModel(obs, GROUPS, "actor", ACTIONS, hidden_dims=(16, 16), obs_normalization=True,
                              distribution_cfg=dict(DISTRIBUTIONS[distribution]))  # fmt: skip
    critic = MultipickMLPModel(obs, GROUPS, "critic", 1, hidden_dims=(16, 16), obs_normalization=True)
    storage = RowGatherStorage.sharing(RolloutStorage("rl", ROWS, STEPS, obs, [ACTIONS], "cpu"))
    alg = cls(actor, critic, storage, num_learning_epochs=2, num_mini_batches=3, learning_rate=3e-3,
              desired_kl=0.01, use_mixed_precision=mixed_precision)  # fmt: skip
    generator = torch.Generator().manual_seed(1)
    with torch.inference_mode():
        for _ in range(STEPS):
            step_obs = TensorDict(
                {"policy": torch.randn(ROWS, 5, generator=generator), "critic": torch.randn(ROWS, 4, generator=generator)},
                batch_size=[ROWS],
            )
            alg.act(step_obs)
            alg.process_env_step(step_obs, torch.randn(ROWS, generator=generator), torch.zeros(ROWS), {})
        alg.compute_returns(step_obs)
    return alg


def updated(cls, distribution: str, compile_losses: bool = False, mixed_precision: bool = False):
    """The losses, learning rate and parameters after one update of ``cls``."""
    alg = algorithm(cls, distribution, mixed_precision)
    if compile_losses:
        alg.compile_losses()
    torch.manual_seed(5)  # the mini-batches' permutation
    losses = alg.update()
    params = {**{f"actor.{k}": v for k, v in alg.actor.state_dict().items()},
              **{f"critic.{k}": v for k, v in alg.critic.state_dict().items()}}  # fmt: skip
    return losses, alg.learning_rate, copy.deepcopy(params)


@pytest.mark.parametrize("distribution", sorted(DISTRIBUTIONS))
def test_update_takes_rsl_rls_steps(distribution, monkeypatch):
    with monkeypatch.context() as patched:  # MultipickPPO's own update, not rsl-rl's behind it
        patched.setattr(PPO, "update", lambda self: pytest.fail("rsl-rl's update ran"))
        losses, rate, params = updated(MultipickPPO, distribution)
    expected_losses, expected_rate, expected = updated(PPO, distribution)
    assert rate == expected_rate
    assert losses.keys() == expected_losses.keys()
    for key in losses:
        assert losses[key] == pytest.approx(expected_losses[key], rel=1e-5, abs=1e-7)
    torch.testing.assert_close(params, expected, rtol=1e-5, atol=1e-6)
    before = algorithm(PPO, distribution).actor.state_dict()
    assert any(not torch.equal(params[f"actor.{k}"], v) for k, v in before.items())  # the update moved the actor


@pytest.mark.long  # compiles the losses
@pytest.mark.parametrize("distribution", ["gaussian", "beta"])
def test_compiled_losses_take_the_same_steps(distribution):
    losses, rate, params = updated(MultipickPPO, distribution, compile_losses=True)
    expected_losses, expected_rate, expected = updated(PPO, distribution)
    assert rate == expected_rate
    for key in losses:
        assert losses[key] == pytest.approx(expected_losses[key], rel=1e-4, abs=1e-6)
    torch.testing.assert_close(params, expected, rtol=1e-4, atol=1e-5)


def test_mixed_precision_update_matches_rsl_rls():
    losses, _, params = updated(MultipickPPO, "gaussian", mixed_precision=True)
    expected_losses, _, expected = updated(PPO, "gaussian", mixed_precision=True)
    for key in losses:
        assert losses[key] == pytest.approx(expected_losses[key], rel=1e-4, abs=1e-6)
    torch.testing.assert_close(params, expected, rtol=1e-4, atol=1e-5)


@pytest.mark.long  # compiles the losses
def test_compiled_losses_are_not_compiled_again_when_the_noise_bound_moves():
    from torch._dynamo.utils import counters

    from multipick.training.noise import ActionNoiseBound

    bound = ActionNoiseBound(max_std=1.0, final_std=0.5, decay_iterations=4)
    alg = algorithm(MultipickPPO, "gaussian")
    alg.compile_losses()
    alg.update()  # compiles for the mini-batch shapes
    graphs = counters["stats"]["unique_graphs"]
    for iteration in (1, 2, 3):
        fresh = algorithm(MultipickPPO, "gaussian")  # a new rollout for the same kernel
        fresh._losses = alg._losses
        bound.apply(fresh.actor.distribution, iteration)
        fresh.update()
    assert counters["stats"]["unique_graphs"] == graphs
