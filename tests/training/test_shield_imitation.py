"""Shield imitation: touching mean moves get safe targets, and fitting pulls the actor's mean to them."""

import math
from types import SimpleNamespace

import pytest
import torch
from torch import nn

import multipick
from multipick.training.agent_rows import AgentRowsEnv
from multipick.training.run import run_training
from multipick.training.shield_imitation import ShieldImitation


def reckless_mean(obs) -> torch.Tensor:
    """Full speed, always the same way for each row: it runs into whatever lies on its path."""
    rows = obs["policy"]
    return torch.sin(13 * rows[:, :4].sum(-1, keepdim=True) + torch.arange(4)).sign()


def rows_env(task: str, num_envs: int) -> AgentRowsEnv:
    return AgentRowsEnv(multipick.make_vec_env(task, num_envs=num_envs, seed=3, max_steps=30))


@pytest.mark.parametrize("task", ["pick", "dual"])
def test_touching_mean_moves_are_labelled_with_the_closest_safe_moves(task):
    env = rows_env(task, 12)
    world = env.env.world
    A, n = env.num_agents, env.num_actions
    imitation = ShieldImitation(env, 1.0, candidates=16, capacity=4096)
    labelled_worlds, freed = 0, 0
    with torch.inference_mode():
        for _ in range(30):
            obs = env.get_observations()
            mean = reckless_mean(obs)  # (B A, n)
            touching = world.contact_if_moved(mean.view(-1, 1, A, n)).squeeze(1)  # (B, A)
            before = imitation.filled
            imitation.label(obs, mean)
            assert imitation.filled - before == int(touching.sum())  # the rows of the touching arms only
            worlds = touching.any(dim=-1).nonzero().squeeze(-1)
            if worlds.numel():
                rows = (worlds[:, None] * A + torch.arange(A))[touching[worlds]]
                assert torch.equal(imitation.observations["policy"][before : imitation.filled], obs["policy"][rows])
                targets = imitation.targets[before : imitation.filled]
                moves = mean.view(-1, A, n)[worlds].clone()  # the other arms make their mean move
                moves[touching[worlds]] = targets
                free = ~world.contact_if_moved(moves.unsqueeze(1), worlds).any(dim=-1).squeeze(1)  # (j,)
                labelled = torch.zeros_like(moves)
                labelled[touching[worlds]] = targets
                stood = (labelled == 0).flatten(1).all(dim=-1)  # the touching arms stand still
                assert (free | stood).all()  # a free move, or standing still (every arm, where nothing else was)
                freed += int(free.sum())
            labelled_worlds += worlds.numel()
            env.step(mean)
    assert labelled_worlds > 0 and freed > 0
    assert imitation.touching_share() == pytest.approx(labelled_worlds / (30 * env.num_worlds))
    assert imitation.touching_share() == 0.0  # the count restarts


def test_the_ring_keeps_the_latest_rows():
    env = rows_env("pick", 12)
    imitation = ShieldImitation(env, 1.0, capacity=5)
    obs = env.get_observations()
    for start in (0, 4):  # 4 rows, then 4 more: the last 5 stay
        targets = torch.arange(start, start + 4, dtype=torch.float32)[:, None].expand(4, env.num_actions)
        imitation._keep(obs[start : start + 4], targets)
    assert imitation.filled == 5
    assert sorted(imitation.targets[:, 0].tolist()) == [3.0, 4.0, 5.0, 6.0, 7.0]


class RowActor(nn.Module):
    """A linear policy mean over the ``policy`` rows, as the actor's deterministic output."""

    def __init__(self, obs_dim: int, actions: int):
        super().__init__()
        self.linear = nn.Linear(obs_dim, actions)

    def forward(self, obs):
        return self.linear(obs["policy"])


def test_fitting_moves_the_mean_towards_the_safe_targets():
    env = rows_env("pick", 12)
    imitation = ShieldImitation(env, 1.0, candidates=16, batch_rows=64, steps=20)
    with torch.inference_mode():
        for _ in range(30):
            obs = env.get_observations()
            mean = reckless_mean(obs)
            imitation.label(obs, mean)
            env.step(mean)
    assert imitation.filled > 0
    torch.manual_seed(0)
    actor = RowActor(env.env.observation_dim, env.num_actions)
    alg = SimpleNamespace(
        actor=actor, device="cpu", use_mixed_precision=False, optimizer=torch.optim.Adam(actor.parameters(), lr=1e-2),
        is_multi_gpu=False, max_grad_norm=1.0,
    )  # fmt: skip
    first = imitation.fit(alg)
    for _ in range(5):
        last = imitation.fit(alg)
    assert last < 0.5 * first


def test_a_worker_without_labels_steps_with_the_others_on_zero_gradients():
    env = rows_env("pick", 4)
    imitation = ShieldImitation(env, 1.0, steps=3)
    actor = RowActor(env.env.observation_dim, env.num_actions)
    start = {k: v.clone() for k, v in actor.state_dict().items()}
    reduced = []
    alg = SimpleNamespace(
        actor=actor, device="cpu", use_mixed_precision=False, optimizer=torch.optim.Adam(actor.parameters(), lr=1e-2),
        is_multi_gpu=True, max_grad_norm=1.0, reduce_parameters=lambda: reduced.append([p.grad.clone() for p in actor.parameters()]),
    )  # fmt: skip
    assert math.isnan(imitation.fit(alg, anywhere=lambda flag: False))  # no worker has labels: no step at all
    assert not reduced
    assert imitation.fit(alg, anywhere=lambda flag: True) == 0.0  # another worker has some
    assert len(reduced) == 3  # it joins every gradient average, with zeros
    assert all(not grad.any() for grads in reduced for grad in grads)
    assert all(torch.equal(start[k], v) for k, v in actor.state_dict().items())


def test_a_run_with_shield_imitation_reports_its_loss_and_how_often_the_mean_would_touch(tiny_config):
    summary = run_training(tiny_config(iterations=2, imitate_shield=1.0), quiet=True)
    touched = False
    for record in summary["history"]:
        assert 0.0 <= record["mean_move_touching"] <= 1.0
        touched |= record["mean_move_touching"] > 0
        loss = record["losses"]["imitation"]
        assert loss >= 0.0 if touched else math.isnan(loss)  # a step once there is a label, none before
    with pytest.raises(ValueError, match="imitate_shield=-1.0 is out of range"):
        run_training(tiny_config(imitate_shield=-1.0, run_name="negative"), quiet=True)


def test_with_from_success_the_imitation_waits_for_the_training_success_rate():
    env = rows_env("pick", 12)
    imitation = ShieldImitation(env, 1.0, candidates=16, from_success=0.5)
    alg = SimpleNamespace(actor=RowActor(env.env.observation_dim, env.num_actions), device="cpu")
    with torch.inference_mode():
        for _ in range(10):
            obs = env.get_observations()
            imitation.label(obs, reckless_mean(obs))
            env.step(reckless_mean(obs))
    assert imitation.filled == 0 and imitation.touching_share() == 0.0  # nothing tested yet
    assert math.isnan(imitation.fit(alg))  # nor fitted
    assert not imitation.reached(float("nan")) and not imitation.reached(0.4)  # no validation yet; too few succeeded
    assert imitation.reached(0.5)
    imitation.start()
    assert imitation.started
    resumed = ShieldImitation(env, 1.0, from_success=0.5)
    resumed.restore(imitation.state())
    assert resumed.started
