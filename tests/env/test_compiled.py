"""The compiled hot path computes what the eager one does."""

import pytest
import torch

import multipick
from multipick.compiling import compiled
from multipick.env.observations import _nearest_first
from multipick.training.agent_rows import AgentRowsEnv

pytestmark = pytest.mark.long


def test_compiled_step_matches_eager_step():
    B = 32
    eager = multipick.make_vec_env("dual", num_envs=B, seed=5)
    fused = multipick.make_vec_env("dual", num_envs=B, seed=5, compile=True)
    generator = torch.Generator().manual_seed(1)
    resets = 0
    for _ in range(40):
        action = {agent: torch.rand(B, 4, generator=generator) * 2 - 1 for agent in eager.agents}
        a = eager.step(action)
        b = fused.step(action)
        for agent in eager.agents:
            assert torch.allclose(a[0][agent], b[0][agent], atol=1e-4)
            assert torch.allclose(a[1][agent], b[1][agent], atol=1e-4)
            assert torch.equal(a[2][agent], b[2][agent]) and torch.equal(a[3][agent], b[3][agent])
        assert torch.allclose(eager.critic_state(), fused.critic_state(), atol=1e-4)
        resets += int(a[2]["picker"].sum() + a[3]["picker"].sum())
    assert resets > 0  # compiled resets were exercised too
    assert torch.allclose(eager.world.stem_point, fused.world.stem_point, atol=1e-5)

    # The training rows (written by one compiled kernel for compiled worlds)
    rows_eager, rows_fused = AgentRowsEnv(eager).get_observations(), AgentRowsEnv(fused).get_observations()
    for group in ("policy", "critic"):
        assert rows_fused[group].shape == rows_eager[group].shape
        assert torch.allclose(rows_eager[group], rows_fused[group], atol=1e-4)

    # The geometry stays laid out worlds last, as the compiled kernels leave it, so that later steps
    # and resets compile nothing new
    world = fused.world
    for tensor in (world.joint_points, world.link_capsules, world.obstacle_gap, world.obstacles.centre, world.obstacles.rotation):
        assert tensor.stride(0) == 1
    graphs = torch._dynamo.utils.counters["stats"]["unique_graphs"]
    for _ in range(20):
        fused.step({agent: torch.rand(B, 4, generator=generator) * 2 - 1 for agent in fused.agents})
    assert torch._dynamo.utils.counters["stats"]["unique_graphs"] == graphs


@pytest.mark.parametrize("count", [4, 6])
def test_compiled_nearest_obstacles_are_listed_in_the_eager_order(count):
    # The compiled trace counts ranks where the eager code calls topk: the same slots in the same
    # order, the empty slots (infinite scores, tied) after the present ones
    generator = torch.Generator().manual_seed(3)
    score = torch.rand(64, 2, 6, generator=generator)
    score[torch.rand(64, 2, 6, generator=generator) < 0.3] = float("inf")
    eager = _nearest_first(score, count)
    compiled = torch.compile(_nearest_first, dynamic=False, fullgraph=True)(score, count)
    assert compiled.shape == (64, 2, count)
    assert torch.equal(score.gather(-1, compiled), score.gather(-1, eager))  # nearest first, ties aside
    present = torch.isfinite(score.gather(-1, eager))
    assert torch.equal(compiled[present], eager[present])  # the present obstacles: the very same slots
    listed = compiled.sort(-1).values
    assert bool((listed[..., 1:] > listed[..., :-1]).all())  # every slot listed once at most


@pytest.mark.parametrize("done_target", ["home", "stay"])
def test_compiled_task_events_match_eager_events(done_target):
    # Random "within tolerance" flags cut, hold, drop and place bunches far more often than random
    # moves do: the compiled state machine must count and reward them as the eager one does
    B = 64
    eager = multipick.make_vec_env("dual", num_envs=B, seed=2, done_target=done_target)
    fused = multipick.make_vec_env("dual", num_envs=B, seed=2, done_target=done_target, compile=True)
    generator = torch.Generator().manual_seed(4)
    advance = compiled(fused.task.advance, "cpu")  # as the step's first kernel traces it
    events = 0
    for _ in range(12):
        within = torch.rand(B, 2, generator=generator) < 0.6
        a = eager.task.advance(eager.world, within)
        b = advance(fused.world, within)
        for field in ("success", "failed", "team"):
            assert torch.equal(getattr(a, field), getattr(b, field)), field
        for name in ("bunches_cut", "bunches_placed", "bunches_dropped", "carried_bunch"):
            assert torch.equal(getattr(eager.task, name), getattr(fused.task, name)), name
        assert torch.allclose(eager.task.rest_point, fused.task.rest_point, atol=1e-6)  # tool points of compiled kinematics
        assert torch.equal(eager.world.carrying, fused.world.carrying)
        events += int(a.team.ne(0).sum())
    assert events > 0 and int(eager.task.bunches_placed.sum()) > 0  # cuts and places were exercised
    # The retargeting kernel reads the new targets as the eager code does
    restarted = torch.zeros(B, 2, dtype=torch.bool)
    before = eager.targets.clone()
    eager._retarget(restarted, before=before)
    fused._retarget(restarted, before=before)
    assert torch.allclose(eager.targets, fused.targets, atol=1e-6)
    assert torch.allclose(eager.best_distance, fused.best_distance, atol=1e-6)
    assert torch.equal(eager.target_reached, fused.target_reached)
