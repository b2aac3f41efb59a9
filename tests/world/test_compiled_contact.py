"""The compiled contact test of moves gives the eager test's contacts, for any number of moves (one arm)."""

import pytest
import torch

import multipick
from multipick.planners.shield import SafetyShield, ShieldConfig
from multipick.world.ahead_of_time import CACHE_VARIABLE

pytestmark = pytest.mark.long  # compiles the contact test


@pytest.fixture(scope="module")
def kernel_cache(tmp_path_factory):
    """An empty cache folder, so that the kernel is compiled here, not taken from an earlier run."""
    with pytest.MonkeyPatch.context() as patch:
        folder = tmp_path_factory.mktemp("cache")
        patch.setenv(CACHE_VARIABLE, str(folder))
        yield folder


def test_the_compiled_contact_test_of_one_arm_is_the_eager_one(kernel_cache):
    env = multipick.make_vec_env("pick", num_envs=24, seed=5)
    world = env.world
    world.compile_contact_test()
    assert not world.contact_kernel.cached
    generator = torch.Generator().manual_seed(2)
    contacts = 0
    for step in range(40):
        speed = torch.rand(world.num_worlds, 3, 1, 1, generator=generator)
        candidates = torch.randn(world.num_worlds, 3, world.num_arms, world.n_joints, generator=generator).sign() * speed
        eager = world.contact_if_moved(candidates)  # (B, 3, A)
        with torch.inference_mode(step % 2 == 0):  # as the shield calls it, and outside inference mode
            assert torch.equal(world.contact_if_moved(candidates, compiled=True), eager)
            one = torch.tensor([step % world.num_worlds])  # a single world, a single move
            assert torch.equal(world.contact_if_moved(candidates[one, :1], one, compiled=True), eager[one, :1])
        world.move(candidates[:, 1])
        contacts += int(eager.sum())
    assert contacts > 0


def test_another_world_of_the_same_task_loads_the_compiled_kernel(kernel_cache):
    env = multipick.make_vec_env("pick", num_envs=3, seed=11)
    shield = SafetyShield(env, lambda obs, ids: {}, ShieldConfig(compiled=True))
    assert env.world.contact_kernel.cached
    assert shield.compile_seconds == env.world.contact_kernel.seconds
    moves = torch.randn(3, 5, 1, env.action_dim, generator=torch.Generator().manual_seed(0))
    assert torch.equal(env.world.contact_if_moved(moves, compiled=True), env.world.contact_if_moved(moves))


def test_a_compiled_shield_is_refused_for_two_arms():
    env = multipick.make_vec_env("dual", num_envs=2, seed=5)
    with pytest.raises(ValueError, match="compiles the contact test of one arm"):
        SafetyShield(env, lambda obs, ids: {}, ShieldConfig(compiled=True))
