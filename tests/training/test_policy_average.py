"""The running average of the actor's weights: each update pulls it part of the way, buffers are the actor's."""

import pytest
import torch
from torch import nn

from multipick.training.policy_average import PolicyAverage


def small_actor() -> nn.Module:
    """A module with parameters and buffers (a normaliser's statistics stand-in)."""
    torch.manual_seed(0)
    return nn.Sequential(nn.Linear(3, 2), nn.BatchNorm1d(2))


def test_each_update_moves_the_average_part_of_the_way_and_takes_the_buffers():
    actor = small_actor()
    average = PolicyAverage(actor, decay=0.75)
    start = {name: value.clone() for name, value in average.state_dict().items()}
    with torch.no_grad():
        for parameter in actor.parameters():
            parameter.add_(1.0)
        actor[1].running_mean.fill_(5.0)
    average.update(actor)
    state = average.state_dict()
    for name, parameter in actor.named_parameters():  # a quarter of the way from where it was to the actor
        assert torch.allclose(state[name], start[name] + 0.25 * (parameter - start[name]))
    assert torch.equal(state["1.running_mean"], actor[1].running_mean)
    assert not average.model.training and not any(p.requires_grad for p in average.model.parameters())


def test_the_average_round_trips_and_restarts_as_the_actor():
    actor = small_actor()
    average = PolicyAverage(actor, decay=0.5)
    with torch.no_grad():
        actor[0].weight.mul_(3.0)
    average.update(actor)
    copy = PolicyAverage(small_actor(), decay=0.5)
    copy.load_state_dict(average.state_dict())
    assert all(torch.equal(a, b) for a, b in zip(copy.state_dict().values(), average.state_dict().values()))
    copy.restart(actor)
    assert torch.equal(copy.state_dict()["0.weight"], actor[0].weight)


@pytest.mark.parametrize("decay", [-0.1, 1.0])
def test_a_decay_outside_0_1_is_refused(decay):
    with pytest.raises(ValueError, match=f"average_decay={decay} is out of range"):
        PolicyAverage(small_actor(), decay)
