"""Tiny training budgets shared by the training tests."""

import pytest

from multipick.training.config import TrainConfig


@pytest.fixture
def tiny_config(tmp_path):
    """A few worlds, a few steps, eager worlds: seconds per run."""

    def make(**changes):
        config = TrainConfig(
            task="pick", envs_per_worker=16, iterations=2, minutes=None, steps_per_env=8, hidden_dims=(32, 32),
            learning_epochs=2, mini_batches=2, compile_env=False, compile_networks=False, log_root=str(tmp_path / "logs"), run_name="tiny",
            save_interval=1, validation_episodes=8,
        )
        for key, value in changes.items():
            setattr(config, key, value)
        return config

    return make
