"""Reward terms (SPEC §4) as small pure functions of tensors.

Shapes: ``B`` worlds, ``A`` agents, ``L`` link capsules per arm, ``K`` obstacle slots.
Each function returns one value per agent, ``(B, A)``; the environment reports each under its own
name and their sum is the reward.
"""

from __future__ import annotations

import torch


# ---------------------------------------------------------------------- guidance
def guidance(
    distance: torch.Tensor,
    best_distance: torch.Tensor,
    reached_before: torch.Tensor,
    tol: float,
    k1: float,
    k2: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Target attraction: progress against the best distance so far, ``k2`` on reaching the target.

    ``k2`` is paid once per target: an agent that waits in tolerance (for the other arm) earns
    nothing more there, and one that drifts out pays ``k1`` times the distance it lost. Given the
    distance before the step as ``best_distance`` instead, the term is the step's own progress
    (``guidance="progress"``): a potential, whose terms over a way to the target sum to ``k1`` times
    the distance gained whatever the way, so a detour costs only the steps it takes.

    Args:
        distance: ``D_t``, tool-to-target distance after the step, ``(B, A)``.
        best_distance: ``D_min,t−1``, best distance since the target was assigned (or ``D_t−1``), ``(B, A)``.
        reached_before: Whether ``k2`` was already paid for this target, ``(B, A)`` bool.
        tol: Reach tolerance (m).
        k1: Weight of the progress term (per m).
        k2: Reward for reaching.

    Returns:
        ``(reward, new_best_distance, within)``, each ``(B, A)``; ``within`` is ``D_t ≤ tol``.
    """
    within = distance <= tol
    progress = k1 * (best_distance - distance)
    reached = torch.where(reached_before, torch.zeros_like(distance), torch.full_like(distance, k2))
    reward = torch.where(within, reached, progress)
    return reward, torch.minimum(best_distance, distance), within


def hold_pull(distance: torch.Tensor, distance_before: torch.Tensor, tol: float, k_hold: float) -> torch.Tensor:
    """``k_hold`` times a step's own progress toward the target while the tool stays within ``tol``.

    The guidance pays nothing inside the tolerance once ``k2`` is paid, so an arm that waits there
    for the other arm is free to wander to its edge and out. This term is a potential inside the
    tolerance (its terms over a wait sum to ``k_hold`` times the distance gained): it keeps the
    waiting arm centred without paying for standing still.

    Args:
        distance: ``D_t``, tool-to-target distance after the step, ``(B, A)``.
        distance_before: ``D_t−1``, the same before the step, ``(B, A)``.
        tol: Reach tolerance (m).
        k_hold: Weight per metre.
    """
    inside = (distance <= tol) & (distance_before <= tol)
    return torch.where(inside, k_hold * (distance_before - distance), 0.0)


# ---------------------------------------------------------------------- obstacles
def obstacle_directional(
    closest_before: torch.Tensor,
    closest_after: torch.Tensor,
    link_centre: torch.Tensor,
    link_half_axis: torch.Tensor,
    link_radius: torch.Tensor,
    obstacle_centre: torch.Tensor,
    obstacle_support: torch.Tensor,
    k_r: float,
    rho: float,
    eps: float,
    clip: float,
    solid: torch.Tensor | None = None,
) -> torch.Tensor:
    """The paper's directional repulsion: only a move that could hit an obstacle is penalised.

    For link ``i``, obstacle ``j`` and world axis ``e``, ``k_eij = 1`` when (1) the link's point
    closest to the obstacle moves toward it along ``e`` (the step's displacement ``v·e`` and
    ``(o_j − c_ij)·e`` have the same nonzero sign); (2) the obstacle lies in the corridor the link
    sweeps along ``e``: on both other axes the link's extent (radius plus projected half-length)
    and the obstacle's support half-width overlap; (3) the gap along ``e`` between those extents
    is at most ``rho``. ``R = −k_r Σ k_eij / max(d_eij, eps)``, clipped at ``−clip``.

    Args:
        closest_before: ``c_ij`` before the step, ``(B, A, L, K, 3)``.
        closest_after: The same point of the link (same segment parameter) after the step, ``(B, A, L, K, 3)``.
        link_centre: Capsule segment mid-points before the step, ``(B, A, L, 3)``.
        link_half_axis: Half of each capsule's segment vector before the step, ``(B, A, L, 3)``.
        link_radius: Capsule radii, ``(L,)`` or ``(A, L)``.
        obstacle_centre: ``(B, K, 3)``.
        obstacle_support: Obstacle half-widths along the world axes, ``(B, K, 3)``.
        k_r, rho, eps, clip: Weight, influence range, smallest gap and per-step clip.
        solid: The obstacles that repel, ``(B, K)`` bool (None: all; a curriculum makes some harmless).

    Returns:
        ``(B, A)`` penalty (≤ 0).
    """
    centre = obstacle_centre[:, None, None]  # (B, 1, 1, K, 3)
    moving_toward = (closest_after - closest_before) * (centre - closest_before) > 0  # (B, A, L, K, 3)
    link_extent = link_radius.unsqueeze(-1) + link_half_axis.abs()  # (B, A, L, 3)
    gap = (centre - link_centre.unsqueeze(-2)).abs() - obstacle_support[:, None, None] - link_extent.unsqueeze(-2)
    overlap = gap <= 0  # (B, A, L, K, 3)
    corridor = (overlap.sum(dim=-1, keepdim=True) - overlap.to(torch.int64)) == 2
    active = moving_toward & corridor & (gap <= rho)
    if solid is not None:
        active = active & solid[:, None, None, :, None]
    penalty = torch.where(active, 1.0 / gap.clamp_min(eps), torch.zeros_like(gap)).sum(dim=(-1, -2, -3))
    return -(k_r * penalty).clamp_max(clip)


def obstacle_apf(
    distance: torch.Tensor, k_r: float, rho: float, eps: float, clip: float, solid: torch.Tensor | None = None
) -> torch.Tensor:
    """Classic potential-field repulsion, whatever the direction of motion (the ablation baseline).

    ``R = −k_r Σ_i Σ_j [d_ij ≤ rho] (1/d_ij − 1/rho)`` with ``d_ij`` clamped to ``eps``, clipped at ``−clip``.

    Args:
        distance: Capsule–obstacle distances after the step, ``(B, A, L, K)``.
        solid: The obstacles that repel, ``(B, K)`` bool (None: all).

    Returns:
        ``(B, A)`` penalty (≤ 0).
    """
    return _gap_repulsion(distance, 1.0 / distance.clamp_min(eps) - 1.0 / rho, k_r, rho, clip, solid)


def obstacle_closing(
    gap_before: torch.Tensor,
    gap_after: torch.Tensor,
    k_close: float,
    rho: float,
    eps: float,
    clip: float,
    solid: torch.Tensor | None = None,
) -> torch.Tensor:
    """Repulsion by how fast a gap closes: a step that takes a link nearer an obstacle pays the share
    of the remaining gap it closed, so a quick approach pays more than a slow one to the same gap.

    ``R = −k_close Σ_i Σ_j [d'_ij ≤ rho] max(0, d_ij − d'_ij) / max(d'_ij, eps)``, clipped at ``−clip``,
    with ``d`` and ``d'`` the gaps before and after the step. Over a slow approach from ``rho`` to ``d``
    the terms add up to about ``k_close · ln(rho / d)``; a step that stands still or moves away pays nothing.

    Args:
        gap_before: Capsule–obstacle distances before the step, ``(B, A, L, K)``.
        gap_after: Capsule–obstacle distances after the step, ``(B, A, L, K)``.
        solid: The obstacles that repel, ``(B, K)`` bool (None: all).

    Returns:
        ``(B, A)`` penalty (≤ 0).
    """
    share = (gap_before - gap_after).clamp_min(0.0) / gap_after.clamp_min(eps)
    return _gap_repulsion(gap_after, share, k_close, rho, clip, solid)


def _gap_repulsion(
    gap: torch.Tensor, field: torch.Tensor, weight: float, rho: float, clip: float, solid: torch.Tensor | None
) -> torch.Tensor:
    """``−weight Σ_i Σ_j field_ij`` over the link–obstacle pairs whose ``gap`` is within ``rho`` and
    whose obstacle is solid, clipped at ``−clip``: the sum the gap-based obstacle terms share.

    Args:
        gap: Capsule–obstacle distances after the step, ``(B, A, L, K)``.
        field: Each pair's penalty before the weight, ``(B, A, L, K)``.
        solid: The obstacles that repel, ``(B, K)`` bool (None: all).
    """
    inside = gap <= rho
    if solid is not None:
        inside = inside & solid[:, None, None, :]
    return -(weight * torch.where(inside, field, torch.zeros_like(field)).sum(dim=(-1, -2))).clamp_max(clip)


# ---------------------------------------------------------------------- collisions
def collision(
    collided: torch.Tensor, flexible_penetration: torch.Tensor, k_obs: float | torch.Tensor, k_flex: float
) -> torch.Tensor:
    """``k_obs`` on a terminal contact, plus ``k_flex ·`` penetration into flexible obstacles.

    Args:
        collided: Terminal contact this step (rigid obstacle, other arm, ground), ``(B, A)`` bool.
        flexible_penetration: Summed penetration depth into flexible obstacles (m), ``(B, A)``.
        k_obs: One value, or one per world ``(B, 1)`` (a training ramp).
    """
    k_obs = torch.as_tensor(k_obs, dtype=flexible_penetration.dtype, device=flexible_penetration.device)
    return torch.where(collided, k_obs, 0.0) + k_flex * flexible_penetration


# ---------------------------------------------------------------------- time
def time_penalty(start_distance: torch.Tensor, k_t: float, floor: float = 1e-3) -> torch.Tensor:
    """``k_t / D_s0`` every step: a far target is not punished more per step than a near one.

    Args:
        start_distance: ``D_s0``, the distance when the current target was assigned, ``(B, A)``.
        floor: Smallest ``D_s0`` divided by (m), so that a target handed at the tool costs a bounded amount.
    """
    return k_t / start_distance.clamp_min(floor)
