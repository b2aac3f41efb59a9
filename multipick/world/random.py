"""Counter-based random streams: world ``i`` of a run draws from its own seeded stream.

A draw is a pure hash of ``(world seed, episode index, draw index)``, so every world can be reset
alone, in any order, on any device, and still see exactly the numbers it would see in a run of one
world. No generator state is kept, and nothing loops over worlds in Python.
"""

from __future__ import annotations

import torch

_MASK32 = 0xFFFFFFFF


def _mix32(x: torch.Tensor) -> torch.Tensor:
    """The ``lowbias32`` integer hash on values in ``[0, 2**32)`` stored as int64."""
    x = x & _MASK32
    x = x ^ (x >> 16)
    x = (x * 0x7FEB352D) & _MASK32
    x = x ^ (x >> 15)
    x = (x * 0x846CA68B) & _MASK32
    return x ^ (x >> 16)


def stream_keys(world_seed: torch.Tensor, episode: torch.Tensor) -> torch.Tensor:
    """One 32-bit key per (world seed, episode) pair, both int64 tensors of the same shape."""
    low = world_seed & _MASK32
    high = (world_seed >> 32) & _MASK32
    key = _mix32(low ^ _mix32(high + 0x68E31DA4))
    return _mix32(key ^ _mix32(episode + 0x1B56C4E9))


def uniform(keys: torch.Tensor, first_draw: int | torch.Tensor, count: int) -> torch.Tensor:
    """Uniform numbers in ``[0, 1)``, float32, shape ``(*keys.shape, count)``.

    Args:
        keys: Stream keys from :func:`stream_keys`, int64, any shape.
        first_draw: Index of the first draw in each stream (lets callers give each use its own range);
            an int or a 0-d int64 tensor.
        count: Number of draws.
    """
    draws = torch.arange(count, device=keys.device, dtype=torch.int64) + first_draw
    bits = _mix32(keys.unsqueeze(-1) ^ _mix32(draws * 0x9E3779B9 + 0x2545F491))
    return (bits >> 8).to(torch.float32) * (1.0 / (1 << 24))


def world_seeds(seed: int, num_worlds: int, device: torch.device | str = "cpu") -> torch.Tensor:
    """The seeds of the worlds of a run: world ``i`` of a run seeded ``seed`` has seed ``seed + i``."""
    return torch.arange(num_worlds, dtype=torch.int64, device=device) + int(seed)
