"""The annealed target KL of the adaptive learning rate."""

import pytest

from multipick.training.config import TrainConfig
from multipick.training.kl_decay import KlDecay


def test_the_target_falls_linearly_then_stays():
    decay = KlDecay(0.01, 0.002, 4)
    assert [decay.at(i) for i in range(6)] == pytest.approx([0.01, 0.008, 0.006, 0.004, 0.002, 0.002])
    assert decay.at(4) == 0.002  # exactly the final target, not a rounding of it


def test_no_final_target_keeps_the_adaptive_schedule_as_it_was():
    assert TrainConfig(iterations=1).kl_decay() is None
    assert TrainConfig(iterations=1, final_desired_kl=0.001, kl_decay_iterations=10).kl_decay() == KlDecay(0.01, 0.001, 10)


@pytest.mark.parametrize(
    "fields, message",
    [
        ({"final_desired_kl": 0.0}, "final_desired_kl=0.0 is out of range"),
        ({"final_desired_kl": 0.05}, "final_desired_kl=0.05 is out of range"),
        ({"final_desired_kl": 0.001, "kl_decay_iterations": 0}, "kl_decay_iterations=0 is out of range"),
        ({"desired_kl": -1.0}, "desired_kl=-1.0 is out of range"),
    ],
)
def test_bad_targets_are_named(fields, message):
    with pytest.raises(ValueError, match=message):
        TrainConfig(iterations=1, **fields).validate()
