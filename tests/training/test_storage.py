"""The rollout storage's mini-batches: the same rows as rsl-rl's, gathered by ``index_select``."""

import pytest
import torch
from rsl_rl.storage import RolloutStorage
from tensordict import TensorDict

from multipick.training.storage import RowGatherStorage

ROWS, STEPS, ACTIONS = 6, 5, 3


def filled_storage() -> RolloutStorage:
    """A rollout of random transitions: two observation groups of different widths."""
    generator = torch.Generator().manual_seed(0)
    obs = TensorDict({"policy": torch.zeros(ROWS, 4), "critic": torch.zeros(ROWS, 7)}, batch_size=[ROWS])
    storage = RolloutStorage("rl", ROWS, STEPS, obs, [ACTIONS], "cpu")
    for _ in range(STEPS):
        t = RolloutStorage.Transition()
        t.observations = TensorDict(
            {"policy": torch.randn(ROWS, 4, generator=generator), "critic": torch.randn(ROWS, 7, generator=generator)},
            batch_size=[ROWS],
        )
        t.actions = torch.randn(ROWS, ACTIONS, generator=generator)
        t.rewards = torch.randn(ROWS, generator=generator)
        t.dones = torch.zeros(ROWS)
        t.values = torch.randn(ROWS, 1, generator=generator)
        t.actions_log_prob = torch.randn(ROWS, generator=generator)
        t.distribution_params = (torch.randn(ROWS, ACTIONS, generator=generator), torch.rand(ROWS, ACTIONS, generator=generator))
        storage.add_transition(t)
    storage.returns.copy_(torch.randn(storage.returns.shape, generator=generator))
    storage.advantages.copy_(torch.randn(storage.advantages.shape, generator=generator))
    return storage


@pytest.mark.parametrize("mini_batches", [1, 4, 7])
def test_mini_batches_are_rsl_rls_rows_from_the_same_permutation(mini_batches):
    storage = filled_storage()
    fast = RowGatherStorage.sharing(storage)
    assert fast.observations is storage.observations  # shared, not copied
    torch.manual_seed(3)
    expected = list(storage.mini_batch_generator(mini_batches, num_epochs=2))
    torch.manual_seed(3)
    got = list(fast.mini_batch_generator(mini_batches, num_epochs=2))
    assert len(got) == len(expected) == 2 * mini_batches
    sizes = [b.actions.shape[0] for b in got]
    assert sum(sizes) == 2 * ROWS * STEPS
    for a, b in zip(got, expected):
        assert a.observations.batch_size == b.observations.batch_size
        for group in ("policy", "critic"):
            assert torch.equal(a.observations[group], b.observations[group])
        for field in ("actions", "values", "advantages", "returns", "old_actions_log_prob"):
            assert torch.equal(getattr(a, field), getattr(b, field))
        assert all(torch.equal(p, q) for p, q in zip(a.old_distribution_params, b.old_distribution_params))


def test_mini_batch_count_out_of_range_is_refused():
    fast = RowGatherStorage.sharing(filled_storage())
    with pytest.raises(ValueError, match="num_mini_batches"):
        next(fast.mini_batch_generator(0))
