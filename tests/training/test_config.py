"""The training configuration's translation into rsl-rl's ``train_cfg``."""

import pytest
import torch

from multipick.training.config import TrainConfig, native_bfloat16


@pytest.mark.parametrize("clipped", [True, False])
def test_value_clip_and_passes_reach_ppo(clipped):
    algorithm = TrainConfig(clipped_value_loss=clipped, learning_epochs=2, mini_batches=8).rsl_rl()["algorithm"]
    assert algorithm["use_clipped_value_loss"] is clipped
    assert (algorithm["num_learning_epochs"], algorithm["num_mini_batches"]) == (2, 8)


def test_the_update_runs_in_bfloat16_where_the_device_computes_it_natively(monkeypatch):
    for native in (True, False):
        monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda native=native: native, raising=False)
        monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False, raising=False)
        assert native_bfloat16("cpu") is native
        assert TrainConfig().rsl_rl("cpu")["algorithm"]["use_mixed_precision"] is native
        for asked in (True, False):  # an explicit setting wins over the hardware
            assert TrainConfig(mixed_precision=asked).rsl_rl("cpu")["algorithm"]["use_mixed_precision"] is asked
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: True, raising=False)
    assert native_bfloat16("cpu")  # AMX alone is native too


def test_each_action_distribution_reaches_the_actor_and_beta_takes_no_std_bound():
    cfg = TrainConfig(max_std=1.0).rsl_rl()["actor"]["distribution_cfg"]
    assert cfg == {"class_name": "GaussianDistribution", "init_std": 1.0, "std_type": "log", "std_range": (1e-6, 1.0)}
    per_state = TrainConfig(action_distribution="gaussian-per-state", init_std=0.5).rsl_rl()["actor"]["distribution_cfg"]
    assert per_state == {"class_name": "multipick.training.distributions:StateGaussianDistribution", "init_std": 0.5, "std_type": "log"}
    assert TrainConfig(action_distribution="beta").rsl_rl()["actor"]["distribution_cfg"] == {"class_name": "BetaDistribution"}
    TrainConfig(action_distribution="beta").validate()
    with pytest.raises(ValueError, match="max_std=1.0 bounds a Gaussian's std and action_distribution=beta has none"):
        TrainConfig(action_distribution="beta", max_std=1.0).validate()
    with pytest.raises(ValueError, match="action_distribution"):
        TrainConfig(action_distribution="laplace").validate()


def test_the_critic_takes_its_own_layer_sizes_or_the_actors():
    same = TrainConfig(hidden_dims=(64, 32)).rsl_rl()
    assert same["actor"]["hidden_dims"] == same["critic"]["hidden_dims"] == [64, 32]
    wider = TrainConfig(hidden_dims=(64, 32), critic_hidden_dims=(256, 256, 128)).rsl_rl()
    assert (wider["actor"]["hidden_dims"], wider["critic"]["hidden_dims"]) == ([64, 32], [256, 256, 128])
    with pytest.raises(ValueError, match=r"critic_hidden_dims=\(\) must be one or more positive layer sizes"):
        TrainConfig(critic_hidden_dims=()).validate()


def test_the_critic_follows_the_policy_unless_told_apart():
    models = "multipick.training.models:"
    shared, per_role = models + "MultipickMLPModel", models + "PerRoleMLPModel"
    for policy, critic, expected in (("shared", None, (shared, shared)), ("per-role", None, (per_role, per_role)),
                                     ("shared", "per-role", (shared, per_role)), ("per-role", "shared", (per_role, shared))):  # fmt: skip
        cfg = TrainConfig(policy=policy, critic=critic).rsl_rl()
        assert (cfg["actor"]["class_name"], cfg["critic"]["class_name"]) == expected
    with pytest.raises(ValueError, match="critic='central' is not allowed; allowed values: 'shared', 'per-role'"):
        TrainConfig(critic="central").validate()
