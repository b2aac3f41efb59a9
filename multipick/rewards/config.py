"""Reward constants (SPEC §4): every weight and threshold of every term."""

from __future__ import annotations

from dataclasses import dataclass

from multipick.configuration import check_choice, check_range

OBSTACLE_REWARDS = ("directional", "apf", "closing")
GUIDANCE_REWARDS = ("best", "progress")
COLLISION_PAYERS = ("team", "contact")


@dataclass
class RewardConfig:
    """Weights and thresholds of the reward terms; the terms sum to the reward."""

    tol: float = 0.01
    """Distance at which a target counts as reached (m)."""
    k1: float = 10.0
    """Guidance weight per metre of progress against the best distance so far."""
    k2: float = 10.0
    """Guidance reward for reaching the target."""
    k_hold: float = 0.0
    """Weight per metre of a step's own progress toward the target while the tool stays within ``tol`` (``hold_pull``: a waiting arm kept centred); 0: nothing within ``tol`` once ``k2`` is paid (SPEC). 20 on ``dual`` (seed 1, 30 minutes): 78.3 % alone against 82.9 %, as many arms parked just outside ``tol``."""
    guidance: str = "best"
    """Guidance term: 'best' (SPEC: ``k1`` × the gap to the best distance so far, every step) or 'progress' (``k1`` × the step's own progress: a potential, so a detour pays back)."""
    obstacle_reward: str = "directional"
    """Obstacle term: 'directional' (the paper's), 'apf' (classic potential field, the ablation) or 'closing' (``k_close`` × the share of each gap within ``rho`` that a step closes)."""
    k_r: float = 0.002
    """Obstacle repulsion weight."""
    rho: float = 0.05
    """Influence range of the obstacle repulsion (m)."""
    k_close: float = 0.1
    """Weight of the closing repulsion (``obstacle_reward="closing"``): a step that closes a gap ``d`` by ``δ`` pays ``k_close · δ / d``."""
    eps: float = 0.005
    """Smallest gap used in 1/d, so the penalty stays finite (m)."""
    obstacle_clip: float = 0.1
    """Largest obstacle penalty in one step (small, so that a long detour never costs more than a collision)."""
    k_obs: float = -50.0
    """Collision reward (negative) for touching a rigid obstacle, the other arm or the ground; it must outweigh any detour, or crashing early pays."""
    collision_paid_by: str = "team"
    """Who pays ``k_obs`` when an arm touches: 'team' (every agent) or 'contact' (only the arm in contact); either way the episode ends for all."""
    k_flex: float = -20.0
    """Flexible-contact reward per metre of penetration (negative), flexible mode only."""
    k_t: float = -0.001
    """Time weight: every step pays k_t / D_s0 (negative)."""
    time_floor: float = 0.001
    """Smallest ``D_s0`` in ``k_t / D_s0`` (m): a target handed within it of the tool (``dual``'s parked picker) pays ``k_t / time_floor`` a step."""
    k_cut: float = 5.0
    """Team reward when a bunch is cut while held (dual task)."""
    k_place: float = 5.0
    """Team reward when a bunch is placed in its cell (dual task)."""
    k_drop: float = -5.0
    """Team reward when a bunch is cut without being held (dual task)."""

    def validate(self) -> None:
        """Raises ``ValueError`` naming the first bad field."""
        check_choice("obstacle_reward", self.obstacle_reward, OBSTACLE_REWARDS)
        check_choice("guidance", self.guidance, GUIDANCE_REWARDS)
        check_choice("collision_paid_by", self.collision_paid_by, COLLISION_PAYERS)
        check_range("tol", self.tol, 0.0, open_low=True)
        check_range("rho", self.rho, 0.0, open_low=True)
        check_range("eps", self.eps, 0.0, open_low=True)
        check_range("obstacle_clip", self.obstacle_clip, 0.0)
        check_range("k_r", self.k_r, 0.0)
        check_range("k_hold", self.k_hold, 0.0)
        check_range("k_close", self.k_close, 0.0)
        check_range("k_obs", self.k_obs, high=0.0)
        check_range("k_flex", self.k_flex, high=0.0)
        check_range("k_t", self.k_t, high=0.0)
        check_range("time_floor", self.time_floor, 0.0, open_low=True)
