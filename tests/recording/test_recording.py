"""Recordings: what is written, what reads back, re-simulation, and files that survive damage."""

import subprocess
import sys
import warnings

import numpy as np
import pytest
import torch

import multipick
from multipick.env.episodes import run_episodes
from multipick.env.vec_env import REWARD_TERMS
from multipick.recording.episode_file import EpisodeFile
from multipick.recording.episodes import EpisodeRecorder
from multipick.recording.layout import HARMLESS_COLOUR, RIGID_COLOUR, obstacle_styles
from multipick.recording.reader import (
    complete_prefix_length,
    read_episodes,
    recording_files,
)
from multipick.recording.verify import verify_episodes
from multipick.recording.writer import RecordingWriter


def make_env(task, num_envs, compiled, **overrides):
    return multipick.make_vec_env(task, num_envs=num_envs, compile=compiled, **overrides)


def random_actor(env, seed=0):
    generator = torch.Generator().manual_seed(seed)
    return lambda obs: {agent: torch.rand(env.num_envs, env.action_dim, generator=generator) * 2 - 1 for agent in env.agents}


def record_dual(path, episodes=3, seed=4, max_steps=40):
    """Plays random dual episodes into ``path``; returns the environment's per-episode statistics."""
    env = multipick.make_vec_env("dual", num_envs=episodes, seed=seed, max_steps=max_steps)
    env.autoreset = False
    recording = EpisodeFile(path, {"kind": "play", "task": "dual", "overrides": {"max_steps": max_steps}})
    recording.watch(env)
    results = run_episodes(env, random_actor(env))
    recording.close()
    return env, results


# ---------------------------------------------------------------------- what is written
def test_a_recording_holds_the_scene_the_arms_and_every_reward_term_of_both_agents(tmp_path):
    import rerun.chunk as rrc

    path = tmp_path / "dual.rrd"
    record_dual(path)
    table = rrc.RrdReader(path).stream().collect().reader(index="step").to_pandas()
    columns = set(table.columns)
    for entity in ("/scene/deck:Boxes3D:centers", "/scene/box:Boxes3D:half_sizes", "/scene/cells:Points3D:positions",
                   "/scene/obstacles:Boxes3D:quaternions", "/scene/obstacles:Boxes3D:colors", "/scene/bunches:Capsules3D:translations",
                   "/scene/stems:Points3D:positions", "/episode/outcome:TextLog:text", "/episode:world_seed"):  # fmt: skip
        assert entity in columns, entity
    for agent in ("picker", "collector"):
        for part in ("links:LineStrips3D:strips", "capsules:Capsules3D:lengths", "target:Points3D:positions",
                     "trail:LineStrips3D:strips"):  # fmt: skip
            assert f"/arms/{agent}/{part}" in columns
        for term in (*REWARD_TERMS, "total"):
            assert f"/reward/{agent}/{term}:Scalars:scalars" in columns
        assert f"/action/{agent}:Scalars:scalars" in columns
    recordings = rrc.RrdReader(path).recordings()
    assert len(recordings) == 1 and recordings[0].application_id == "multipick"


def test_summed_recorded_terms_equal_the_environments_episode_sums(tmp_path):
    path = tmp_path / "dual.rrd"
    env, results = record_dual(path)
    episodes = read_episodes([path])
    assert len(episodes) == 3
    for episode in episodes:
        i = episode.world
        assert episode.steps == int(results.stats["picker"]["steps"][i])
        assert episode.result["outcome"] == results.outcomes()[i]
        for a, agent in enumerate(env.agents):
            for t, term in enumerate(REWARD_TERMS):
                summed = episode.reward_terms[:, a, t].sum()
                assert summed == pytest.approx(results.stats[agent][term][i].item(), rel=1e-5, abs=1e-4)
                assert episode.result[f"{agent}.{term}"] == pytest.approx(results.stats[agent][term][i].item(), abs=1e-6)


def test_recorded_steps_and_actions_are_exact(tmp_path):
    env = multipick.make_vec_env("pick", num_envs=2, seed=9, max_steps=25)
    env.autoreset = False
    written = []
    writer = RecordingWriter(tmp_path / "p.rrd", "test", {"kind": "play", "task": "pick", "overrides": {"max_steps": 25}},
                             env.world, env.agents)  # fmt: skip
    recorder = EpisodeRecorder(env, lambda e: (written.append(e), writer.write_episode(e, sequential=True)))
    recorder.arm([0, 1])
    run_episodes(env, random_actor(env, 3))
    writer.close()
    back = {e.world: e for e in read_episodes([tmp_path / "p.rrd"])}
    for episode in written:
        assert np.array_equal(back[episode.world].reward_terms, episode.reward_terms.astype(np.float64))
        assert np.array_equal(back[episode.world].actions, episode.actions.astype(np.float64))
        assert episode.joint_points.shape == (episode.steps + 1, 1, 5, 3)


# ---------------------------------------------------------------------- re-simulation
def test_verify_passes_on_a_real_recording_and_names_the_first_tampered_step(tmp_path):
    path = tmp_path / "dual.rrd"
    record_dual(path)
    episodes = read_episodes([path])
    assert verify_episodes(episodes, make_env) == []
    episodes[1].reward_terms[5, 1, 0] += 1e-6  # one term of one step, off by a millionth
    mismatches = verify_episodes(episodes, make_env)
    assert len(mismatches) == 1 and mismatches[0].step == 6 and "collector goal" in str(mismatches[0])
    episodes = read_episodes([path])
    episodes[0].actions[3, 0, 2] = -episodes[0].actions[3, 0, 2] + 0.5  # other actions: other rewards
    assert verify_episodes(episodes, make_env)


def test_an_episode_recorded_under_an_obstacle_limit_re_simulates_under_it(tmp_path):
    path = tmp_path / "limited.rrd"
    env = multipick.make_vec_env("dual", num_envs=8, seed=4, max_steps=80)
    env.world.limit_obstacles(0)  # as a training curriculum does
    env.reset()
    env.autoreset = False
    recording = EpisodeFile(path, {"kind": "play", "task": "dual", "overrides": {"max_steps": 80}})
    recording.watch(env)
    run_episodes(env, random_actor(env, 5))
    recording.close()
    episodes = read_episodes([path])
    assert [episode.obstacle_limit for episode in episodes] == [0] * 8
    assert verify_episodes(episodes, make_env) == []
    for episode in episodes:  # re-simulated with every obstacle solid, they differ
        episode.obstacle_limit = None
    assert verify_episodes(episodes, make_env)


def record_pushing_episodes(path, env, max_steps: int) -> list:
    """Records one episode per world of ``env`` (16 ``pick`` worlds), each pushing one way, and reads them back."""
    env.autoreset = False
    direction = torch.rand(16, env.action_dim, generator=torch.Generator().manual_seed(0)) * 2 - 1
    recording = EpisodeFile(path, {"kind": "play", "task": "pick", "overrides": {"max_steps": max_steps}})
    recording.watch(env)
    run_episodes(env, lambda observations: {"picker": direction})
    recording.close()
    return read_episodes([path])


def test_an_episode_recorded_with_forgiven_and_cheaper_contacts_re_simulates_with_them(tmp_path):
    env = multipick.make_vec_env("pick", num_envs=16, seed=5, max_steps=120)
    env.forgive_contacts(2)  # as a training run with forgive_contacts and a collision ramp does
    env.scale_collisions(0.5, restart=True)
    episodes = record_pushing_episodes(tmp_path / "forgiving.rrd", env, 120)
    assert [(episode.contacts_forgiven, episode.collision_share) for episode in episodes] == [(2, 0.5)] * 16
    assert sum(int((episode.reward_terms[:, 0, 3] < 0).sum()) for episode in episodes) > 16  # contacts forgiven
    assert verify_episodes(episodes, make_env) == []
    for episode in episodes:  # re-simulated with the first contact ending it, they differ
        episode.contacts_forgiven, episode.collision_share = 0, 1.0
    assert verify_episodes(episodes, make_env)


def test_an_episode_recorded_with_blocked_moves_re_simulates_with_them(tmp_path):
    env = multipick.make_vec_env("pick", num_envs=16, seed=5, max_steps=80)
    env.block_contacts(-0.5)  # as a training run with block_contacts does
    episodes = record_pushing_episodes(tmp_path / "blocking.rrd", env, 80)
    assert [episode.blocked_move_cost for episode in episodes] == [-0.5] * 16
    assert sum(int((episode.reward_terms[:, 0, 3] == -0.5).sum()) for episode in episodes) > 16  # moves blocked
    assert verify_episodes(episodes, make_env) == []
    for episode in episodes:  # re-simulated with the first contact ending it, they differ
        episode.blocked_move_cost = None
    assert verify_episodes(episodes, make_env)


def test_an_episode_recorded_with_a_blocking_margin_re_simulates_with_it(tmp_path):
    env = multipick.make_vec_env("pick", num_envs=16, seed=5, max_steps=80)
    env.block_contacts(-0.5, 0.02)  # as a training run with block_margin does
    episodes = record_pushing_episodes(tmp_path / "margin.rrd", env, 80)
    assert [(episode.blocked_move_cost, episode.blocked_move_margin) for episode in episodes] == [(-0.5, 0.02)] * 16
    assert verify_episodes(episodes, make_env) == []
    for episode in episodes:  # re-simulated without the margin, they differ
        episode.blocked_move_margin = 0.0
    assert verify_episodes(episodes, make_env)


def test_an_episode_started_mid_task_is_drawn_from_its_start_and_re_simulates(tmp_path):
    env = multipick.make_vec_env("dual", num_envs=8, seed=4, max_steps=40)
    env.start_mid_task(0.5)  # as a training run with mid_task_starts does
    env.reset()
    env.autoreset = False
    mid = env.episode_start_cuts > 0
    assert 0 < int(mid.sum()) < 8
    path, recorded = tmp_path / "mid.rrd", []
    recording = EpisodeFile(path, {"kind": "play", "task": "dual", "overrides": {"max_steps": 40}})
    recording.watch(env)
    EpisodeRecorder(env, recorded.append).arm(range(8))
    start_tools = env.world.tool_point.clone()
    run_episodes(env, random_actor(env))
    recording.close()
    for episode in recorded:  # frame 0: the arms at the cut's poses, that bunch held
        cut = int(env.episode_start_cuts[episode.world])
        assert (episode.bunches_cut[0], episode.bunches_placed[0]) == (cut, max(cut - 1, 0))
        assert bool(episode.carrying[0]) is (cut > 0)
        assert np.allclose(episode.joint_points[0, :, -1], start_tools[episode.world].numpy(), atol=1e-5)
    episodes = read_episodes([path])
    assert [episode.mid_task_share for episode in episodes] == [0.5] * 8
    assert verify_episodes(episodes, make_env) == []
    for episode in episodes:  # re-simulated from the start pose, the mid-task ones differ
        episode.mid_task_share = 0.0
    assert len(verify_episodes(episodes, make_env)) == int(mid.sum())


@pytest.mark.parametrize("limit", [None, 1])
def test_the_harmless_obstacles_of_a_curriculum_episode_are_drawn_apart(limit):
    env = multipick.make_vec_env("dual", num_envs=4, seed=4, max_steps=20)
    if limit is not None:
        env.world.limit_obstacles(limit)
    env.reset()
    env.autoreset = False
    episodes = []
    EpisodeRecorder(env, episodes.append).arm(range(4))
    run_episodes(env, random_actor(env, 3))
    assert len(episodes) == 4
    for episode in episodes:
        slots = env.world.obstacles.present[episode.world].nonzero().flatten()  # the slots of the obstacles present
        solid = (slots < (limit if limit is not None else 6)).numpy()
        if limit is None:
            assert episode.obstacle_solid is None
        else:
            assert np.array_equal(episode.obstacle_solid, solid) and not solid.all()
        colours, labels = obstacle_styles(episode.obstacle_flexible, episode.obstacle_solid)
        assert labels == ["rigid" if s else "harmless" for s in solid]
        assert colours == [RIGID_COLOUR if s else HARMLESS_COLOUR for s in solid]


def test_a_world_resets_to_any_episode_of_its_stream():
    env = multipick.make_vec_env("dual", num_envs=3, seed=50)
    first = env.world.stem_point.clone()
    env.reset()  # every world's second episode
    second = env.world.stem_point.clone()
    again = multipick.make_vec_env("dual", num_envs=2, seed=0)
    again.reset_to_episodes(torch.tensor([52, 51]), torch.tensor([1, 0]))
    assert torch.equal(again.world.stem_point[0], second[2]) and torch.equal(again.world.stem_point[1], first[1])


# ---------------------------------------------------------------------- files that survive
def test_a_file_cut_inside_a_message_reads_up_to_its_last_complete_episode(tmp_path):
    path = tmp_path / "dual.rrd"
    record_dual(path, episodes=4)
    data = path.read_bytes()
    whole = read_episodes([path])
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(data[: int(len(data) * 0.7)])
    assert complete_prefix_length(cut) < cut.stat().st_size
    with pytest.warns(UserWarning, match="ends inside a message"):
        survived = read_episodes([cut])
    assert 0 < len(survived) < len(whole)
    by_world = {e.world: e for e in whole}
    for episode in survived:
        assert np.array_equal(episode.reward_terms, by_world[episode.world].reward_terms)


def test_a_killed_writer_leaves_every_flushed_episode_readable(tmp_path):
    # A process that writes two episodes and dies without closing the file (no footer)
    script = f"""
import os, torch, multipick
from multipick.env.episodes import run_episodes
from multipick.recording.episode_file import EpisodeFile
env = multipick.make_vec_env("pick", num_envs=2, seed=1, max_steps=20)
env.autoreset = False
recording = EpisodeFile({str(tmp_path / "killed.rrd")!r}, {{"kind": "play", "task": "pick", "overrides": {{"max_steps": 20}}}})
recording.watch(env)
run_episodes(env, lambda obs: {{"picker": torch.zeros(2, 4)}})
os._exit(9)
"""
    assert subprocess.run([sys.executable, "-c", script], timeout=120).returncode == 9
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        episodes = read_episodes([tmp_path / "killed.rrd"])
    assert sorted(e.world for e in episodes) == [0, 1]
    assert verify_episodes(episodes, make_env) == []


@pytest.mark.parametrize(
    "content, message",
    [(b"", "is not a Rerun recording"), (b"PK\x03\x04 a zip file", "is not a Rerun recording"),
     (b"RRF2\x00", "cannot be read as a Rerun recording")],  # fmt: skip
)
def test_a_foreign_or_empty_file_is_a_clear_error(tmp_path, content, message):
    path = tmp_path / "bad.rrd"
    path.write_bytes(content)
    with pytest.raises(ValueError, match=message):
        read_episodes([path])


def test_a_run_folder_lists_its_workers_recordings(tmp_path):
    (tmp_path / "run" / "recordings").mkdir(parents=True)
    for rank in (1, 0):
        (tmp_path / "run" / "recordings" / f"worker-{rank}.rrd").write_bytes(b"RRF2")
    assert [p.name for p in recording_files(tmp_path / "run")] == ["worker-0.rrd", "worker-1.rrd"]
    with pytest.raises(ValueError, match="holds no .rrd recording"):
        recording_files(tmp_path)
    with pytest.raises(ValueError, match="no recording at"):
        recording_files(tmp_path / "missing.rrd")


def test_training_records_the_next_episode_of_its_sampled_worlds_every_k_iterations(tmp_path):
    from multipick.recording.training import TrainingRecorder

    env = multipick.make_vec_env("pick", num_envs=6, seed=2, max_steps=5)
    recorder = TrainingRecorder(env, tmp_path / "w.rrd", "run", {"task": "pick", "overrides": {"max_steps": 5}}, rank=1,
                                worlds=2, every=3, first_iteration=4, steps_per_iteration=5)  # fmt: skip
    assert not recorder.recorder.busy  # iteration 4 is not a multiple of 3
    zero = {"picker": torch.zeros(6, 4)}
    for iteration in (5, 6):
        for _ in range(5):
            env.step(zero)
        recorder.on_iteration({"iteration": iteration, "success_rate": 0.0})
    assert recorder.recorder.armed == {0, 1} and recorder.episodes_written == 0
    for _ in range(10):  # the armed worlds wait for their next episode, then record all of it
        env.step(zero)
    recorder.close()
    episodes = read_episodes([tmp_path / "w.rrd"])
    assert sorted(e.root for e in episodes) == ["/worker-1/world-0", "/worker-1/world-1"]
    assert all(e.steps == 5 and e.iteration == 6 and e.first_step == 4 * 5 + 10 for e in episodes)
    assert verify_episodes(episodes, make_env) == []
