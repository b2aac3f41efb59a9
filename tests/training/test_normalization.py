"""FusedNormalization against rsl-rl's EmpiricalNormalization."""

import torch
from rsl_rl.modules import EmpiricalNormalization

from multipick.training.normalization import FusedNormalization


def observations(rows: int, seed: int) -> torch.Tensor:
    """Columns of very different scale and offset, like positions next to flags ``(rows, 5)``."""
    g = torch.Generator().manual_seed(seed)
    offsets = torch.tensor([0.0, 100.0, -3.0, 1e3, 0.5])
    scales = torch.tensor([1.0, 0.01, 5.0, 2.0, 1e-3])
    return offsets + scales * torch.randn(rows, 5, generator=g)


def test_learns_the_statistics_as_precisely_as_rsl_rl():
    fused, reference = FusedNormalization(5), EmpiricalNormalization(5)
    exact = EmpiricalNormalization(5).double()  # the same rule in float64: the truth both are held to
    for seed, rows in ((0, 4096), (1, 1000), (2, 77)):
        batch = observations(rows, seed)
        fused.update(batch)
        reference.update(batch)
        exact.update(batch.double())
    assert fused.count == reference.count == exact.count
    std = exact._std.float()
    for name in ("_mean", "_std"):  # errors in units of each column's spread
        ours = ((getattr(fused, name) - getattr(exact, name).float()) / std).abs().max()
        theirs = ((getattr(reference, name) - getattr(exact, name).float()) / std).abs().max()
        assert ours < max(2 * theirs, 1e-5), (name, ours, theirs)
    x = observations(300, 3)
    truth = exact(x.double()).float()
    assert (fused(x) - truth).abs().max() < max(2 * (reference(x) - truth).abs().max(), 1e-4)


def test_state_dicts_are_interchangeable():
    fused = FusedNormalization(5)
    fused.update(observations(512, 4))
    reference = EmpiricalNormalization(5)
    reference.load_state_dict(fused.state_dict())
    x = observations(64, 5)
    torch.testing.assert_close(fused(x), reference(x), rtol=1e-4, atol=1e-4)


def test_learns_nothing_in_eval_mode_or_past_until():
    frozen = FusedNormalization(5).eval()
    frozen.update(observations(100, 6))
    assert frozen.count == 0 and torch.all(frozen._mean == 0)
    capped = FusedNormalization(5, until=100)
    capped.update(observations(100, 7))
    mean = capped._mean.clone()
    capped.update(observations(100, 8))
    assert capped.count == 100 and torch.equal(capped._mean, mean)


def test_the_compiled_statistics_are_the_eager_ones():
    eager, compiled = FusedNormalization(5), FusedNormalization(5)
    compiled.compile_moments()
    for seed in (4, 5):
        batch = observations(2048, seed)
        eager.update(batch)
        compiled.update(batch)
    spread = eager._std
    assert ((compiled._mean - eager._mean) / spread).abs().max() < 1e-5
    assert ((compiled._std - eager._std) / spread).abs().max() < 1e-4
