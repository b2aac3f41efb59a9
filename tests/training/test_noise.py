"""The bound on the action noise: its schedule, and a projection that lets the learned std come down."""

import math

import pytest
import torch
from rsl_rl.modules.distribution import BetaDistribution, GaussianDistribution

from multipick.training.distributions import StateGaussianDistribution
from multipick.training.noise import ActionNoiseBound


def test_bound_anneals_linearly_then_stays():
    bound = ActionNoiseBound(max_std=1.0, final_std=0.2, decay_iterations=4)
    assert [bound.at(i) for i in range(6)] == pytest.approx([1.0, 0.8, 0.6, 0.4, 0.2, 0.2])
    assert ActionNoiseBound(max_std=0.7).at(1000) == 0.7


@pytest.mark.parametrize("std_type", ["log", "scalar"])
def test_apply_projects_the_learned_std_inside_the_bound(std_type):
    distribution = GaussianDistribution(3, init_std=1.0, std_range=(1e-6, 1.0), std_type=std_type)
    with torch.no_grad():  # as an update past the bound leaves it: a clamp alone gives it no gradient back
        if std_type == "log":
            distribution.log_std_param.copy_(torch.log(torch.tensor([2.0, 0.5, 0.1])))
        else:
            distribution.std_param.copy_(torch.tensor([2.0, 0.5, 0.1]))
    assert ActionNoiseBound(max_std=1.0, final_std=0.4, decay_iterations=1).apply(distribution, 5) == 0.4
    distribution.update(torch.zeros(1, 3))
    assert distribution.std[0].tolist() == pytest.approx([0.4, 0.4, 0.1])  # only the std above the bound moves
    learned = distribution.log_std_param.exp() if std_type == "log" else distribution.std_param
    assert learned.tolist() == pytest.approx([0.4, 0.4, 0.1])
    assert distribution.log_std_range[1] == pytest.approx(math.log(0.4))
    # At the bound the gradient flows again, so a loss that wants less noise lowers it
    distribution.update(torch.zeros(1, 3))
    distribution.std.sum().backward()
    parameter = distribution.log_std_param if std_type == "log" else distribution.std_param
    assert float(parameter.grad[0]) > 0.0


def test_apply_rejects_a_distribution_without_a_learned_std():
    with pytest.raises(ValueError, match="no learned std"):
        ActionNoiseBound(max_std=1.0).apply(torch.nn.Identity(), 0)


def test_apply_moves_the_soft_bound_of_a_std_the_actor_computes_per_state_and_rejects_the_beta():
    distribution = StateGaussianDistribution(3, init_std=1.0, std_range=(1e-6, 1.0))
    assert ActionNoiseBound(max_std=1.0, final_std=0.5, decay_iterations=2).apply(distribution, 1) == 0.75
    raw = torch.tensor([[math.log(2.0), math.log(0.5), math.log(0.1)], [math.log(0.3), math.log(0.75), 20.0]], requires_grad=True)
    distribution.update(torch.stack((torch.zeros(2, 3), raw), dim=-2))  # (states, mean | raw log-std, joints)
    std = distribution.std  # (states, joints)
    values = std.detach()
    assert bool((values <= 0.75).all()) and float(values[1, 2]) == pytest.approx(0.75, rel=1e-6)  # never past the bound
    assert float(values[0, 2]) == pytest.approx(0.1, rel=0.2) and float(values[1, 1]) < 0.75 * 0.71  # well under it: the output
    std.sum().backward()
    assert bool((raw.grad > 0).all())  # past the bound the gradient still flows, so the noise can come down
    with pytest.raises(ValueError, match="BetaDistribution has no learned std"):
        ActionNoiseBound(max_std=1.0).apply(BetaDistribution(3), 0)
