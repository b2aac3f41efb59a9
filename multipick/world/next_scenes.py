"""Scenes drawn ahead: each world's next scene, drawn in full batches before the world needs it.

A world's scene depends only on its stream key (world seed and episode index), so it can be drawn
at any time, together with any other worlds' scenes. Training resets a few worlds per step; drawing
their scenes one small batch at a time costs more per world than full batches, and a batch padded to
its compiled size wastes the padding. The world therefore keeps, for every world, the scene of its
next episode once drawn, and tops these up in full batches.
"""

from __future__ import annotations

import torch

# Key of a world whose next scene is not drawn (stream keys are 32-bit, never negative)
NO_SCENE = -1


class NextScenes:
    """The scene of every world's next episode, where one is drawn.

    Args:
        num_worlds: ``B``.
        device: Torch device.
    """

    def __init__(self, num_worlds: int, device: torch.device):
        self.key = torch.full((num_worlds,), NO_SCENE, dtype=torch.int64, device=device)  # (B,) stream key held
        self.fields: list[torch.Tensor] | None = None  # each (B, ...): a scene field per world

    def ready(self, env_ids: torch.Tensor, keys: torch.Tensor) -> torch.Tensor:
        """Which of the worlds ``env_ids`` ``(m,)`` hold the scene of stream key ``keys`` ``(m,)``, ``(m,)`` bool."""
        return self.key[env_ids] == keys

    def waiting(self, next_keys: torch.Tensor) -> torch.Tensor:
        """Worlds whose next scene (stream key ``next_keys`` ``(B,)``) is not drawn yet, ``(w,)`` int64."""
        return (self.key != next_keys).nonzero(as_tuple=True)[0]

    def take(self, env_ids: torch.Tensor) -> list[torch.Tensor]:
        """Copies of the held scene fields of the worlds ``env_ids``, each ``(m, ...)`` (after a :meth:`store`)."""
        return [field[env_ids] for field in self.fields]

    def store(self, env_ids: torch.Tensor, keys: torch.Tensor, fields: list[torch.Tensor]) -> None:
        """Holds the scenes ``fields`` (each ``(m, ...)``) of stream keys ``keys`` ``(m,)`` for the worlds ``env_ids``."""
        if env_ids.numel() == 0:
            return
        if self.fields is None:
            B = self.key.shape[0]
            self.fields = [field.new_zeros((B, *field.shape[1:])) for field in fields]
        for held, field in zip(self.fields, fields):
            held[env_ids] = field
        self.key[env_ids] = keys
