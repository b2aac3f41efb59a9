"""The training configuration's translation into rsl-rl's ``train_cfg``."""

import pytest

from multipick.training.config import TrainConfig


@pytest.mark.parametrize("clipped", [True, False])
def test_value_clip_and_passes_reach_ppo(clipped):
    algorithm = TrainConfig(clipped_value_loss=clipped, learning_epochs=2, mini_batches=8).rsl_rl()["algorithm"]
    assert algorithm["use_clipped_value_loss"] is clipped
    assert (algorithm["num_learning_epochs"], algorithm["num_mini_batches"]) == (2, 8)
