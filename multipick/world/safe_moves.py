"""The closest move that touches nothing: candidates drawn around a proposed move, tested with the
world's own contact test (what the safety shield puts in place of a move that would touch, and what
training's shield imitation teaches the policy)."""

from __future__ import annotations

import torch

from multipick.world.world import World


def closest_safe_moves(
    world: World,
    action: torch.Tensor,
    env_ids: torch.Tensor,
    candidates: int,
    spread: float,
    generator: torch.Generator,
    compiled: bool = False,
    varied: torch.Tensor | None = None,
    shrink: tuple[float, ...] = (),
) -> tuple[torch.Tensor, torch.Tensor]:
    """The closest move to ``action`` that touches nothing, among ``candidates`` moves drawn around it,
    the move shrunk by each factor of ``shrink``, and standing still.

    Standing still is safe wherever the scene holds still (the arms stand where they stood a step
    ago, which touched nothing), so in ``pick`` and ``dual`` a safe move is always found.

    Args:
        world: The batched world (read, never moved).
        action: The proposed moves of every arm of the worlds ``env_ids``, ``(m, A, n)`` in [-1, 1].
        env_ids: The worlds, ``(m,)``.
        candidates: Moves drawn around each proposed one (0: standing still only).
        spread: Standard deviation of the candidates around the proposed move (action units).
        generator: The random stream of the candidates.
        compiled: Test through the world's kernel compiled ahead of time (see
            :meth:`World.contact_if_moved`).
        varied: Which arms' moves the candidates and the shrinking change, ``(m, A)`` bool; the
            other arms keep their proposed move (default: every arm). Standing still is always
            every arm's.
        shrink: Factors of the varied arms' proposed moves tried as candidates too.

    Returns:
        The chosen moves ``(m, A, n)`` (the proposed one where every candidate touches), and whether
        each world had a safe one ``(m,)`` bool.
    """
    m, A = action.shape[:2]
    if varied is None:
        varied = torch.ones(m, A, dtype=torch.bool, device=action.device)
    varied_arms = varied[:, None, :, None].to(action.dtype)  # (m, 1, A, 1)
    noise = torch.randn((m, candidates, *action.shape[1:]), generator=generator, device=action.device) * varied_arms
    factor = torch.tensor(shrink, dtype=action.dtype, device=action.device)[None, :, None, None]  # (1, S, 1, 1)
    moves = torch.cat(
        (
            (action.unsqueeze(1) + spread * noise).clamp(-1.0, 1.0),  # (m, C, A, n) drawn around the move
            action.unsqueeze(1) * (1.0 - (1.0 - factor) * varied_arms),  # (m, S, A, n) the move shrunk
            torch.zeros_like(action).unsqueeze(1),  # standing still
        ),
        dim=1,
    )  # (m, C + S + 1, A, n)
    safe = ~world.contact_if_moved(moves, env_ids, compiled).any(dim=-1)  # (m, C + S + 1)
    distance = (moves - action.unsqueeze(1)).flatten(2).norm(dim=-1).masked_fill(~safe, float("inf"))
    best = distance.argmin(dim=1)  # (m,)
    chosen = moves[torch.arange(m, device=action.device), best]
    found = safe.any(dim=1)
    return torch.where(found[:, None, None], chosen, action), found
