"""The training networks: MultipickMLPModel against rsl-rl's MLPModel, and the per-role model."""

import pytest
import torch
from rsl_rl.models import MLPModel
from tensordict import TensorDict

from multipick.training.models import MultipickMLPModel, PerRoleMLPModel

pytestmark = pytest.mark.long  # compiles networks

GROUPS = {"actor": ["policy"], "critic": ["policy", "critic"]}
DISTRIBUTION = {"class_name": "GaussianDistribution", "init_std": 1.0, "std_type": "log"}


def observations(rows: int, seed: int) -> TensorDict:
    """A policy group of 6 columns (the last two a one-hot role) and a critic group of 3."""
    g = torch.Generator().manual_seed(seed)
    role = torch.nn.functional.one_hot(torch.arange(rows) % 2, 2).float()
    policy = torch.cat((10.0 + 3.0 * torch.randn(rows, 4, generator=g), role), dim=-1)
    return TensorDict({"policy": policy, "critic": torch.randn(rows, 3, generator=g)}, batch_size=[rows])


def pair(obs_set: str, **kwargs):
    """The same network as MultipickMLPModel and as rsl-rl's MLPModel, weights shared."""
    obs = observations(8, 0)
    ours = MultipickMLPModel(obs, GROUPS, obs_set, 3, hidden_dims=(16, 16), obs_normalization=True, **kwargs)
    theirs = MLPModel(obs, GROUPS, obs_set, 3, hidden_dims=(16, 16), obs_normalization=True, **kwargs)
    theirs.load_state_dict(ours.state_dict())
    return ours, theirs


def test_gives_rsl_rl_outputs_for_one_group_and_for_several():
    for obs_set, kwargs in (("actor", {"distribution_cfg": DISTRIBUTION}), ("critic", {})):
        ours, theirs = pair(obs_set, **kwargs)
        for seed in (1, 2):
            batch = observations(256, seed)
            ours.update_normalization(batch)
            theirs.update_normalization(batch)
        torch.testing.assert_close(ours.state_dict(), theirs.state_dict(), rtol=1e-4, atol=1e-5)
        batch = observations(64, 3)
        torch.testing.assert_close(ours(batch), theirs(batch), rtol=1e-4, atol=1e-4)


def test_single_group_input_is_read_without_a_copy():
    ours, _ = pair("actor", distribution_cfg=DISTRIBUTION)
    batch = observations(32, 4)
    assert ours.model_input(batch).data_ptr() == batch["policy"].data_ptr()


def test_per_role_model_answers_each_row_with_its_role_network():
    obs = observations(8, 0)
    model = PerRoleMLPModel(obs, GROUPS, "actor", 3, hidden_dims=(16,), obs_normalization=True, role_columns=(4, 6))
    batch = observations(10, 5)
    out = model(batch)  # (10, 3)
    latent = model.obs_normalizer(batch["policy"])
    for row in range(10):
        network = model.mlp.networks[row % 2]
        torch.testing.assert_close(out[row], network(latent[row : row + 1])[0])


def test_per_role_model_answers_each_row_with_its_role_network_for_a_two_part_output():
    obs = observations(8, 0)
    beta = {"class_name": "BetaDistribution"}
    model = PerRoleMLPModel(obs, GROUPS, "actor", 3, hidden_dims=(16,), obs_normalization=True, distribution_cfg=beta, role_columns=(4, 6))
    batch = observations(10, 5)
    latent = model.obs_normalizer(batch["policy"])
    out = model.mlp(torch.cat((latent, batch["policy"][:, 4:6]), dim=-1))  # (10, alpha | beta, 3)
    assert out.shape == (10, 2, 3)
    for row in range(10):
        torch.testing.assert_close(out[row], model.mlp.networks[row % 2](latent[row : row + 1])[0])
    actions = model(batch)  # the Beta's mean on [-1, 1]
    assert actions.shape == (10, 3) and bool((actions.abs() < 1).all())


def test_every_distribution_samples_and_scores_in_float32_under_the_updates_bfloat16_autocast():
    # What PPO's update does with the actor under mixed precision (the default where bfloat16 is native)
    for distribution in (DISTRIBUTION, {"class_name": "BetaDistribution"}):
        obs = observations(8, 0)
        model = MultipickMLPModel(obs, GROUPS, "actor", 3, hidden_dims=(16,), obs_normalization=True, distribution_cfg=distribution)
        batch = observations(32, 6)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            actions = model(batch, stochastic_output=True)
            log_prob = model.get_output_log_prob(actions.detach())
        assert actions.dtype == log_prob.dtype == torch.float32 and bool(torch.isfinite(log_prob).all())


def _outputs_and_gradients(model, batch, bfloat16: bool):
    """The model's output for ``batch`` and the gradient of its summed square, under autocast or not."""
    model.zero_grad()
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bfloat16):
        out = model(batch)
    out.float().square().sum().backward()
    return out.detach().float(), [p.grad.clone() for p in model.mlp.parameters()]


def test_the_compiled_network_gives_the_eager_outputs_and_gradients_and_follows_the_normaliser():
    # Both precisions through the shared network; the per-role network (the same compiled path) in float32
    for model_class, kwargs, precisions in (
        (MultipickMLPModel, {}, (False, True)), (PerRoleMLPModel, {"role_columns": (4, 6)}, (False,))
    ):
        obs = observations(8, 0)
        model = model_class(obs, GROUPS, "critic", 3, hidden_dims=(16, 16), obs_normalization=True, **kwargs)
        model.update_normalization(observations(256, 1))
        batch = observations(64, 2)
        eager = {bf16: _outputs_and_gradients(model, batch, bf16) for bf16 in precisions}
        model.compile_network((64,))
        for bf16, (out, grads) in eager.items():
            compiled_out, compiled_grads = _outputs_and_gradients(model, batch, bf16)
            tolerance = {"rtol": 2e-2, "atol": 2e-2} if bf16 else {"rtol": 1e-5, "atol": 1e-5}
            torch.testing.assert_close(compiled_out, out, **tolerance)
            for compiled_grad, grad in zip(compiled_grads, grads):
                torch.testing.assert_close(compiled_grad, grad, **{k: 10 * v for k, v in tolerance.items()})
        model.update_normalization(observations(256, 3))  # new statistics reach the compiled kernel
        with torch.no_grad():
            expected = model._network(model.model_input(batch))
            torch.testing.assert_close(model(batch), expected, rtol=1e-5, atol=1e-5)
            assert not torch.allclose(expected, eager[False][0], atol=1e-3)
        other = observations(10, 4)  # another row count runs eager
        with torch.no_grad():
            torch.testing.assert_close(model(other), model._network(model.model_input(other)))
