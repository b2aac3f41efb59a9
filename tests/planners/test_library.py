"""The collection path library: clear paths into every cell, files that round-trip, replay that places bunches."""


import pytest
import torch

import multipick
from multipick.planners.library import CollectionPathLibrary, LibraryController
from multipick.planners.paths import straight_path_clear
from runners.library import measure_library


def collect_env(num_envs: int, seed: int = 0, autoreset: bool = False):
    env = multipick.make_vec_env("collect", num_envs=num_envs, seed=seed, num_obstacles=0, min_obstacles=0)
    env.autoreset = autoreset
    return env


@pytest.fixture(scope="module")
def env():
    return collect_env(8)


@pytest.fixture(scope="module")
def library(env):
    return CollectionPathLibrary.plan(env.world)


def check_paths(env, library):
    """Every cell's path: inside the joint limits, clear segment by segment, ending at its cell."""
    world, tol = env.world, env.config.rewards.tol
    arm = world.arms[world.collector]
    assert library.waypoints.shape[0] == world.num_cells
    for cell in range(world.num_cells):
        path = library.waypoints[cell, : library.counts[cell]]
        assert path.shape[0] >= 2
        assert torch.equal(path[0], library.ready_q)
        assert bool(arm.within_limits(path).all())
        clear = straight_path_clear(world, world.collector, path[:-1], path[1:].unsqueeze(1))
        assert bool(clear.all()), f"cell {cell}: a segment of its path is not clear"
        gripper = arm.joint_positions(path[-1])[..., -1, :]
        assert float((gripper - world.cell_point[cell]).norm()) <= tol


def test_every_cell_gets_a_clear_path_from_home_to_its_placement_point(env, library):
    world = env.world
    assert torch.equal(library.ready_q, world.start_q[world.collector])
    assert bool(library.clear.all())
    assert bool((library.plan_seconds > 0).all()) and library.plan_seconds_total >= float(library.plan_seconds.sum()) * 0.99
    check_paths(env, library)


def test_blocked_cells_go_through_a_pose_above_them(env):
    # From a low ready pose beside the box the hanging bunch would sweep through the rim of the far cells
    world = env.world
    arm = world.arms[world.collector]
    ready, reachable = arm.inverse(torch.tensor([0.1, -0.52, -0.21]))
    assert bool(reachable)
    library = CollectionPathLibrary.plan(world, ready_q=ready)
    via = (library.counts == 3).nonzero(as_tuple=True)[0]
    assert via.numel() >= 3 and bool(library.clear[via].all())
    check_paths(env, library)
    above = arm.joint_positions(library.waypoints[via, 1])[..., -1, :]
    lifted = world.cell_point[via] + torch.tensor([0.0, 0.0, library.lift])
    assert torch.allclose(above, lifted, atol=1e-4)


def test_a_ready_pose_that_cannot_hold_the_bunch_is_refused(env):
    world = env.world
    low, _ = world.arms[world.collector].inverse(torch.tensor([0.1, -0.70, -0.25]))  # the bunch inside the box
    with pytest.raises(ValueError, match="ready_q touches"):
        CollectionPathLibrary.plan(world, ready_q=low)
    with pytest.raises(ValueError, match="ready_q has shape"):
        CollectionPathLibrary.plan(world, ready_q=torch.zeros(3))


def test_save_and_load_round_trip(library, tmp_path):
    path = library.save(tmp_path / "paths" / "library.pt")
    assert sorted(p.name for p in path.parent.iterdir()) == ["library.pt"]  # no temporary file left
    loaded = CollectionPathLibrary.load(path)
    for name in ("ready_q", "cell_point", "waypoints", "counts", "clear", "plan_seconds"):
        assert torch.equal(getattr(loaded, name), getattr(library, name)), name
    assert loaded.plan_seconds_total == library.plan_seconds_total and loaded.lift == library.lift


def test_bad_files_are_one_line_value_errors(library, tmp_path):
    good = library.save(tmp_path / "good.pt").read_bytes()
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good[: len(good) // 2])
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    text = tmp_path / "notes.txt"
    text.write_text("not a library\n")
    cases = [(truncated, "not a readable"), (foreign, "not a multipick collection path library"),
             (text, "not a readable"), (tmp_path / "missing.pt", "no such")]  # fmt: skip
    for path, message in cases:
        with pytest.raises(ValueError, match=message) as error:
            CollectionPathLibrary.load(path)
        assert "\n" not in str(error.value)


def run_episodes(env, controller, episodes: int):
    """Success and steps of the first ``episodes`` episodes to end."""
    outcomes = []
    for _ in range(4 * env.config.max_steps):
        _, _, _, _, infos = env.step(controller.actions())
        episode = infos["collector"].get("episode")
        if episode is not None:
            done = episode["done"].nonzero(as_tuple=True)[0]
            outcomes += [(bool(episode["success"][i]), int(episode["steps"][i])) for i in done]
        if len(outcomes) >= episodes:
            break
    return outcomes[:episodes]


def test_library_controller_places_bunches_via_the_ready_pose(library):
    env = collect_env(32, seed=3)
    controller = LibraryController(env, library)
    ready = library.ready_q
    visited_ready = torch.zeros(32, dtype=torch.bool)
    finished = torch.zeros(32, dtype=torch.bool)
    success = torch.zeros(32, dtype=torch.bool)
    for _ in range(env.config.max_steps):
        _, _, _, _, infos = env.step(controller.actions())
        here = env.world.q[:, env.world.collector]
        visited_ready |= (here - ready).abs().amax(dim=-1) < 1e-3
        episode = infos["collector"].get("episode")
        if episode is not None:
            ending = episode["done"] & ~finished
            success |= ending & episode["success"]
            finished |= ending
        if bool(finished.all()):
            break
    assert bool(finished.all())
    assert success.float().mean() >= 0.9
    replayed = success & ~controller.planned
    assert replayed.sum() >= 0.8 * 32 and bool(visited_ready[replayed].all())
    # The way was chosen with the bunch lowered straight down from its hold point
    world, tol = env.world, env.config.rewards.tol
    gripper = world.arms[world.collector].joint_positions(controller.decision_q[success])[..., -1, :]
    scene = world.scene
    below = world.hold_point[success, 0] - torch.tensor([0.0, 0.0, 0.08])
    below[:, 2] = below[:, 2].clamp_min(scene.ground_z + scene.bunch_length + scene.bunch_radius + 0.02)
    assert bool(((gripper - below).norm(dim=-1) <= tol).all())


def test_library_controller_starts_each_autoreset_episode_afresh(library):
    env = collect_env(16, seed=11, autoreset=True)
    outcomes = run_episodes(env, LibraryController(env, library), episodes=32)
    assert len(outcomes) == 32
    assert sum(ok for ok, _ in outcomes) >= 0.85 * 32


def test_a_library_for_other_cells_is_refused(library):
    env = collect_env(2, seed=0)
    moved = CollectionPathLibrary(**{**library.__dict__, "cell_point": library.cell_point[:4]})
    with pytest.raises(ValueError, match="cells"):
        LibraryController(env, moved)
    shifted = library.to("cpu")
    shifted.waypoints = shifted.waypoints.clone()
    shifted.waypoints[2, :, 0] += 0.2  # cell 2's path now ends elsewhere
    with pytest.raises(ValueError, match="cell 2"):
        LibraryController(env, shifted)


def test_measurement_reports_positive_times_and_both_controllers(library, tmp_path):
    result = measure_library(episodes=8, seed=1, library=library, save=tmp_path / "library.pt")
    assert result["placements_timed"] >= 7
    assert result["scratch_ms"] > 0 and result["library_ms"] > 0 and result["speedup"] > 0
    assert result["library"]["plan_s"] > 0 and result["library"]["cells"] == 9
    for name in ("scripted", "library_controller"):
        row = result[name]
        assert 0.8 <= row["success_rate"] <= 1.0 and row["mean_steps"] > 10 and row["wall_s"] > 0
    assert torch.equal(CollectionPathLibrary.load(tmp_path / "library.pt").waypoints, library.waypoints)
    with pytest.raises(ValueError, match="episodes=0"):
        measure_library(episodes=0)
