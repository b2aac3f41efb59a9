"""Reward terms with hand-computed values."""

import pytest
import torch

from multipick.rewards import terms


def _t(*values):
    return torch.tensor([list(values)])


# ---------------------------------------------------------------------- guidance
def _not_yet(n=2):
    return torch.zeros(1, n, dtype=torch.bool)


def test_beating_the_best_distance_rewards_and_falling_behind_penalises():
    reward, best, reached = terms.guidance(_t(0.15, 0.25), _t(0.2, 0.2), _not_yet(), tol=0.01, k1=10.0, k2=7.0)
    assert reward.tolist()[0] == pytest.approx([0.5, -0.5])
    assert best.tolist()[0] == pytest.approx([0.15, 0.2])
    assert not reached.any()


def test_reaching_within_tol_pays_k2():
    reward, best, reached = terms.guidance(_t(0.009, 0.011), _t(0.02, 0.02), _not_yet(), tol=0.01, k1=10.0, k2=7.0)
    assert reward.tolist()[0] == pytest.approx([7.0, 0.09])
    assert reached.tolist() == [[True, False]]


def test_k2_is_paid_once_per_target_and_drifting_out_costs():
    already = torch.tensor([[True, True]])
    # Waiting in tolerance earns nothing more; drifting out pays k1 times the distance lost
    reward, best, within = terms.guidance(_t(0.004, 0.012), _t(0.003, 0.003), already, tol=0.01, k1=10.0, k2=7.0)
    assert reward.tolist()[0] == pytest.approx([0.0, -0.09])
    assert within.tolist() == [[True, False]] and best.tolist()[0] == pytest.approx([0.003, 0.003])


def test_progress_guidance_pays_each_step_its_own_progress_so_a_detour_pays_back():
    # A way out and back: 0.2 → 0.25 → 0.2 → 0.1 m; the best form keeps charging while behind 0.2 m
    way = [0.2, 0.25, 0.22, 0.2, 0.1]
    paid_progress = paid_best = 0.0
    best = _t(0.2)
    for before, after in zip(way, way[1:]):
        reward, _, within = terms.guidance(_t(after), _t(before), _not_yet(1), tol=0.01, k1=10.0, k2=7.0)  # the progress form
        paid_progress += reward.item()
        reward, best, _ = terms.guidance(_t(after), best, _not_yet(1), tol=0.01, k1=10.0, k2=7.0)
        paid_best += reward.item()
    assert paid_progress == pytest.approx(10.0 * (0.2 - 0.1))  # the distance gained, whatever the way
    assert paid_best == pytest.approx(10.0 * (0.1 - 0.05 - 0.02 - 0.0))
    reward, _, within = terms.guidance(_t(0.009, 0.009), _t(0.02, 0.02), torch.tensor([[False, True]]), 0.01, 10.0, 7.0)
    assert reward.tolist()[0] == pytest.approx([7.0, 0.0]) and within.all()


def test_the_hold_pull_pays_a_wait_within_tolerance_its_progress_toward_the_centre():
    # Within tolerance before and after: k_hold times the step's progress, back or forth
    pull = terms.hold_pull(_t(0.004, 0.008, 0.012, 0.002), _t(0.008, 0.004, 0.008, 0.03), tol=0.01, k_hold=10.0)
    assert pull.tolist()[0] == pytest.approx([0.04, -0.04, 0.0, 0.0])  # leaving and arriving are the guidance's
    # Over a wait that wanders and comes back, the terms sum to nothing: standing still is not paid
    way = [0.006, 0.009, 0.003, 0.006]
    assert sum(terms.hold_pull(_t(b), _t(a), 0.01, 10.0).item() for a, b in zip(way, way[1:])) == pytest.approx(0.0, abs=1e-7)


# ---------------------------------------------------------------------- obstacles
def _link_and_box(box_centre, move):
    """One link along x from (0,0,0) to (0.1,0,0), radius 0.02; an axis-aligned box of half-width 0.02."""
    before = torch.tensor([0.05, 0.0, 0.0]).view(1, 1, 1, 1, 3)  # closest point, mid-link
    after = before + torch.tensor(move).view(1, 1, 1, 1, 3)
    return dict(
        closest_before=before,
        closest_after=after,
        link_centre=torch.tensor([0.05, 0.0, 0.0]).view(1, 1, 1, 3),
        link_half_axis=torch.tensor([0.05, 0.0, 0.0]).view(1, 1, 1, 3),
        link_radius=torch.tensor([0.02]),
        obstacle_centre=torch.tensor(box_centre).view(1, 1, 3),
        obstacle_support=torch.full((1, 1, 3), 0.02),
    )


def _directional(geometry, k_r=0.01, rho=0.1, eps=0.005, clip=10.0):
    return terms.obstacle_directional(**geometry, k_r=k_r, rho=rho, eps=eps, clip=clip).item()


def test_moving_toward_an_obstacle_in_its_corridor_is_penalised():
    # Gap along z: 0.1 − 0.02 (box) − 0.02 (link radius) = 0.06 → −k_r / 0.06
    assert _directional(_link_and_box([0.05, 0.0, 0.1], [0.0, 0.0, 0.002])) == pytest.approx(-0.01 / 0.06, rel=1e-5)


def test_moving_away_or_parallel_costs_nothing_under_the_directional_term():
    assert _directional(_link_and_box([0.05, 0.0, 0.1], [0.0, 0.0, -0.002])) == 0.0  # away
    assert _directional(_link_and_box([0.05, 0.0, 0.1], [0.002, 0.0, 0.0])) == 0.0  # parallel, along x
    assert _directional(_link_and_box([0.05, 0.0, 0.1], [0.0, 0.002, 0.0])) == 0.0  # parallel, along y


def test_the_same_moves_cost_under_classic_apf():
    # Capsule–box distance 0.06 < rho = 0.1: k_r (1/0.06 − 1/0.1), whatever the motion.
    penalty = terms.obstacle_apf(torch.full((1, 1, 1, 1), 0.06), k_r=0.01, rho=0.1, eps=0.005, clip=10.0).item()
    assert penalty == pytest.approx(-0.01 * (1 / 0.06 - 1 / 0.1), rel=1e-5)
    assert terms.obstacle_apf(torch.full((1, 1, 1, 1), 0.2), k_r=0.01, rho=0.1, eps=0.005, clip=10.0).item() == 0.0


def _closing(before, after, k_close=0.1, rho=0.05, eps=0.005, clip=10.0, solid=None):
    gap = lambda d: torch.tensor(d).view(1, 1, -1, 1)  # noqa: E731 one arm, its links, one obstacle
    return terms.obstacle_closing(gap(before), gap(after), k_close, rho, eps, clip, solid).item()


def test_the_closing_term_pays_the_share_of_the_gap_a_step_closes():
    # 0.04 → 0.02: half of what is left closed, 0.02 / 0.02 = 1 → −k_close
    assert _closing([0.04], [0.02]) == pytest.approx(-0.1, rel=1e-5)
    # the same gap reached in one quick step from 0.05 pays more than a slow step from 0.025
    assert _closing([0.05], [0.02]) < _closing([0.025], [0.02]) < 0
    # two links add up; below eps the gap counts as eps: 0.01 / 0.005 = 2
    assert _closing([0.04, 0.012], [0.02, 0.002]) == pytest.approx(-0.1 * (1 + 2), rel=1e-5)
    assert _closing([0.04], [0.002], clip=0.25) == pytest.approx(-0.25)


def test_the_closing_term_spares_still_or_receding_links_and_far_or_harmless_obstacles():
    assert _closing([0.02], [0.02]) == 0.0  # standing still (a blocked move)
    assert _closing([0.02], [0.03]) == 0.0  # moving away
    assert _closing([0.2], [0.1]) == 0.0  # still beyond rho after the step
    assert _closing([0.04], [0.02], solid=torch.tensor([[False]])) == 0.0
    assert _closing([0.04], [0.02], solid=torch.tensor([[True]])) < 0.0


def test_an_obstacle_outside_the_corridor_or_beyond_rho_costs_nothing():
    assert _directional(_link_and_box([0.3, 0.0, 0.1], [0.0, 0.0, 0.002])) == 0.0  # beside the corridor
    assert _directional(_link_and_box([0.05, 0.0, 0.3], [0.0, 0.0, 0.002])) == 0.0  # gap 0.26 > rho


def test_directional_penalty_is_clipped_and_uses_eps():
    # Gap along z: 0.042 − 0.04 = 0.002 < eps → 1 / eps = 200; k_r 200 → 40 000, clipped to 3
    touching = _link_and_box([0.05, 0.0, 0.042], [0.0, 0.0, 0.002])
    assert _directional(touching, k_r=0.01) == pytest.approx(-2.0, rel=1e-5)
    assert _directional(touching, k_r=200.0, clip=3.0) == pytest.approx(-3.0)


# ---------------------------------------------------------------------- collisions and time
def test_collision_pays_k_obs_and_flexible_contact_is_proportional():
    reward = terms.collision(torch.tensor([[True, False]]), torch.tensor([[0.0, 0.01]]), k_obs=-10.0, k_flex=-20.0)
    assert reward.tolist()[0] == pytest.approx([-10.0, -0.2])


def test_time_penalty_scales_with_the_start_distance():
    assert terms.time_penalty(_t(0.2, 0.4), k_t=-0.001).tolist()[0] == pytest.approx([-0.005, -0.0025])


def test_time_penalty_divides_by_at_least_its_floor():
    assert terms.time_penalty(_t(0.0, 0.0005), k_t=-0.001).tolist()[0] == pytest.approx([-1.0, -1.0])  # 1 mm
    assert terms.time_penalty(_t(0.0, 0.2), k_t=-0.01, floor=0.05).tolist()[0] == pytest.approx([-0.2, -0.05])


def test_an_obstacle_that_is_not_solid_repels_under_neither_term():
    geometry = _link_and_box([0.05, 0.0, 0.1], [0.0, 0.0, 0.002])
    assert terms.obstacle_directional(**geometry, k_r=0.01, rho=0.1, eps=0.005, clip=10.0, solid=torch.tensor([[True]])) < 0
    assert terms.obstacle_directional(**geometry, k_r=0.01, rho=0.1, eps=0.005, clip=10.0, solid=torch.tensor([[False]])) == 0
    near = torch.full((1, 1, 1, 1), 0.06)
    assert terms.obstacle_apf(near, k_r=0.01, rho=0.1, eps=0.005, clip=10.0, solid=torch.tensor([[True]])) < 0
    assert terms.obstacle_apf(near, k_r=0.01, rho=0.1, eps=0.005, clip=10.0, solid=torch.tensor([[False]])) == 0
