"""Training behaviour on tiny budgets: the loss moves, checkpoints round-trip, resume counts on, ranks agree."""

import json

import pytest
import torch

import multipick
from multipick.training.checkpoint import (
    Policy,
    checkpoints,
    read_checkpoint,
    resolve_checkpoint,
)
from multipick.training.return_scale import ReturnScale
from multipick.training.run import run_training
from multipick.training.runner import fuse_adam
from multipick.training.validation import Validation


def test_training_changes_the_policy_and_reports_losses(tiny_config):
    summary = run_training(tiny_config(iterations=3), quiet=True)
    losses = [record["losses"] for record in summary["history"]]
    assert len(losses) == 3
    assert all(torch.isfinite(torch.tensor(list(loss.values()))).all() for loss in losses)
    assert losses[0]["surrogate"] != losses[1]["surrogate"] or losses[0]["value"] != losses[1]["value"]
    first, last = (read_checkpoint(path)["actor_state_dict"] for _, path in checkpoints(summary["run_dir"])[::2])
    assert any(not torch.equal(first[key], last[key]) for key in first)


def test_run_folder_has_config_checkpoints_tensorboard_and_progress(tiny_config):
    summary = run_training(tiny_config(), quiet=True)
    run_dir = summary["run_dir"]
    from pathlib import Path

    files = {p.name for p in Path(run_dir).iterdir()}
    assert {"config.json", "train.log", "progress.json", "summary.json", "model_1.pt", "model_2.pt"} <= files
    assert any(name.startswith("events.out.tfevents") for name in files)
    assert json.loads((Path(run_dir) / "config.json").read_text())["task"] == "pick"
    assert not [name for name in files if name.endswith(".tmp")]  # no half-written checkpoint left behind


def test_checkpoint_round_trips_networks_and_normaliser(tiny_config):
    summary = run_training(tiny_config(), quiet=True)
    payload = read_checkpoint(summary["checkpoint"])
    normaliser = payload["actor_state_dict"]["obs_normalizer._mean"]
    assert payload["actor_state_dict"]["obs_normalizer.count"] > 0 and normaliser.abs().sum() > 0
    policy = Policy.load(summary["checkpoint"])
    assert torch.equal(policy.actor.state_dict()["obs_normalizer._mean"], normaliser)
    assert policy.iterations == 2 and policy.task == "pick"
    env = multipick.make_vec_env("pick", num_envs=5, seed=3)
    actions = policy(env.observations())
    assert actions["picker"].shape == (5, 4) and actions["picker"].abs().max() <= 1.0
    assert torch.equal(actions["picker"], policy(env.observations())["picker"])  # deterministic


def test_resume_continues_the_iteration_count(tiny_config):
    config = tiny_config()
    first = run_training(config, quiet=True)
    config = tiny_config(iterations=2)
    resumed = run_training(config, resume=first["run_dir"], quiet=True)
    assert resumed["iterations"] == 4
    assert [n for n, _ in checkpoints(first["run_dir"])] == [1, 2, 3, 4]
    history = json.loads(open(f"{first['run_dir']}/progress.json").read())
    assert [record["iteration"] for record in history] == [1, 2, 3, 4]
    before = read_checkpoint(f"{first['run_dir']}/model_2.pt")["optimizer_state_dict"]["state"]
    assert before  # the optimiser state travels with the checkpoint


def test_late_worlds_continue_the_run_with_more_worlds_per_worker(tiny_config, capsys):
    config = tiny_config(iterations=4, late_world_factor=2, late_share=0.5, validation_episodes=0)
    summary = run_training(config, quiet=True)
    assert summary["iterations"] == 4
    assert [n for n, _ in checkpoints(summary["run_dir"])] == [1, 2, 3, 4]
    history = json.loads(open(f"{summary['run_dir']}/progress.json").read())
    assert [record["iteration"] for record in history] == [1, 2, 3, 4]
    assert [record["iteration"] for record in summary["history"]] == [1, 2, 3, 4]
    late = read_checkpoint(f"{summary['run_dir']}/model_4.pt")["infos"]["train_config"]
    first = read_checkpoint(f"{summary['run_dir']}/model_2.pt")["infos"]["train_config"]
    assert (first["envs_per_worker"], late["envs_per_worker"]) == (16, 32)
    saved = json.loads(open(f"{summary['run_dir']}/config.json").read())
    assert (saved["envs_per_worker"], saved["late_world_factor"]) == (32, 1)  # a resume goes on with the late worlds


def test_late_worlds_after_a_time_run_the_iterations_left(tiny_config):
    config = tiny_config(iterations=3, late_world_factor=2, late_after_minutes=1e-5, validation_episodes=0)
    summary = run_training(config, quiet=True)  # the first phase's time is up after its first iteration
    assert summary["iterations"] == 3
    assert [record["iteration"] for record in summary["history"]] == [1, 2, 3]
    first = read_checkpoint(f"{summary['run_dir']}/model_1.pt")["infos"]["train_config"]
    late = read_checkpoint(f"{summary['run_dir']}/model_3.pt")["infos"]["train_config"]
    assert (first["envs_per_worker"], late["envs_per_worker"]) == (16, 32)
    saved = json.loads(open(f"{summary['run_dir']}/config.json").read())
    assert (saved["iterations"], saved["late_world_factor"], saved["late_after_minutes"]) == (2, 1, None)  # what a resume continues
    done = run_training(tiny_config(iterations=2, late_world_factor=2, late_after_minutes=10.0, run_name="early"), quiet=True)
    assert done["iterations"] == 2 and len(done["history"]) == 2  # the iterations ran out before the time: no late phase
    assert read_checkpoint(done["checkpoint"])["infos"]["train_config"]["envs_per_worker"] == 16


def test_the_budget_splits_at_the_late_share():
    from multipick.training.config import TrainConfig

    first, late = TrainConfig(minutes=30.0, iterations=None, envs_per_worker=512, late_world_factor=4, late_share=0.4).phases(2)
    assert (first.minutes, late.minutes) == (12.0, 18.0) and (first.envs_per_worker, late.envs_per_worker) == (512, 2048)
    only = TrainConfig(minutes=None, iterations=1, late_world_factor=4).phases(2)
    assert len(only) == 1 and only[0].iterations == 1 and only[0].envs_per_worker == 2048  # no late iteration left
    timed = TrainConfig(minutes=None, iterations=100, envs_per_worker=512, late_world_factor=4, late_after_minutes=15.0)
    first, late = timed.phases(2)
    assert (first.minutes, first.iterations, late.minutes, late.iterations) == (15.0, 100, None, 100)  # the late one: what is left
    assert (late.envs_per_worker, late.late_world_factor, late.late_after_minutes) == (2048, 1, None)
    timed.minutes = 40.0
    assert [phase.minutes for phase in timed.phases(2)] == [15.0, 25.0]
    timed.minutes = 15.0
    assert [phase.envs_per_worker for phase in timed.phases(2)] == [512]  # no time left for the late worlds
    with pytest.raises(ValueError, match="late_after_minutes=0.0 is out of range"):
        TrainConfig(late_after_minutes=0.0).validate()
    with pytest.raises(ValueError, match="late_share=1.0 is out of range"):
        TrainConfig(late_share=1.0).validate()
    with pytest.raises(ValueError, match="late_world_factor=0"):
        TrainConfig(late_world_factor=0).validate()


def test_per_role_policy_trains_a_network_per_role(tiny_config):
    summary = run_training(tiny_config(task="dual", policy="per-role", iterations=1), quiet=True)
    policy = Policy.load(summary["checkpoint"])
    assert len(policy.actor.mlp.networks) == 2
    env = multipick.make_vec_env("dual", num_envs=2, seed=3)
    actions = policy(env.observations())
    assert set(actions) == {"picker", "collector"}


def test_a_shared_policy_trains_beside_a_critic_per_role(tiny_config):
    summary = run_training(tiny_config(task="dual", critic="per-role", iterations=1, validation_episodes=0), quiet=True)
    payload = read_checkpoint(summary["checkpoint"])
    assert {key.split(".")[2] for key in payload["critic_state_dict"] if key.startswith("mlp.networks.")} == {"0", "1"}
    assert not any(key.startswith("mlp.networks.") for key in payload["actor_state_dict"])
    actions = Policy.load(summary["checkpoint"])(multipick.make_vec_env("dual", num_envs=2, seed=3).observations())
    assert set(actions) == {"picker", "collector"}


def test_a_run_starts_its_training_episodes_mid_task_and_validates_from_the_start(tiny_config, monkeypatch):
    seen, validations = {}, []
    run_validation = Validation.run

    def watched_run(self, actor, agents):
        summary = run_validation(self, actor, agents)
        validations.append(self._env.mid_task_share)
        return summary

    monkeypatch.setattr(Validation, "run", watched_run)
    watch = lambda config, vec, rank, run_dir, first: SettingWatcher(vec, "episode_start_cuts", seen)  # noqa: E731
    config = tiny_config(task="dual", envs_per_worker=16, mid_task_starts=1.0, iterations=1, overrides={"max_steps": 6})
    run_training(config, quiet=True, observer_factory=watch)
    assert bool((seen["train"] > 0).all())  # every training episode after the first (6 steps) started after a cut
    assert validations == [0.0]  # the validation scenes are played whole


def test_a_damaged_checkpoint_is_a_clear_error(tmp_path):
    path = tmp_path / "model_3.pt"
    path.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a readable checkpoint"):
        read_checkpoint(path)
    with pytest.raises(ValueError, match="holds no checkpoint"):
        read_checkpoint(tmp_path / "..")


def test_ctrl_c_saves_a_checkpoint_and_exits_cleanly(tmp_path):
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    argv = [sys.executable, "-m", "runners.cli", "train", "--task", "pick", "--envs-per-worker", "8", "--minutes", "5",
            "--eager", "--train", "steps_per_env=4", "--train", "hidden_dims=(16,16)", "--train", "validation_episodes=8",
            "--log-root", str(tmp_path),
            "--run", "interrupted"]  # fmt: skip
    process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    log = Path(tmp_path) / "interrupted" / "train.log"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (log.is_file() and "Learning iteration" in log.read_text()):
        time.sleep(0.2)
    process.send_signal(signal.SIGINT)
    out, err = process.communicate(timeout=120)
    assert process.returncode == 0, err[-2000:]
    assert "stopped early" in out
    saved = checkpoints(tmp_path / "interrupted")
    assert saved and saved[-1][0] >= 1
    assert read_checkpoint(saved[-1][1])["iter"] == saved[-1][0]
    assert json.loads((tmp_path / "interrupted" / "summary.json").read_text())["stopped"] is True


def test_validation_keeps_the_best_checkpoint_and_a_run_folder_resolves_to_it(tiny_config):
    summary = run_training(tiny_config(iterations=3), quiet=True)
    validations = summary["validation"]
    assert [v["iteration"] for v in validations] == [1, 2, 3] and all(v["episodes"] == 8 for v in validations)
    best = max(validations, key=lambda v: v["success_rate"])
    assert resolve_checkpoint(summary["run_dir"]).name == "model_best.pt"
    payload = read_checkpoint(summary["run_dir"])
    assert payload["infos"]["validation"]["success_rate"] == best["success_rate"]
    assert payload["iter"] == min(v["iteration"] for v in validations if v["success_rate"] == best["success_rate"])


def test_a_resumed_run_that_does_not_beat_the_kept_best_reports_the_kept_best(tiny_config):
    first = run_training(tiny_config(iterations=2), quiet=True)
    kept = read_checkpoint(first["run_dir"])  # model_best.pt
    resumed = run_training(tiny_config(iterations=2), resume=first["run_dir"], quiet=True)
    beaten = [v for v in resumed["validation"] if v["success_rate"] > kept["infos"]["validation"]["success_rate"]]
    best = read_checkpoint(resumed["run_dir"])
    assert resumed["best"]["iteration"] == best["iter"] and resumed["best"]["success_rate"] == best["infos"]["validation"]["success_rate"]
    assert not beaten  # the untrained picker fails every validation scene: the first run's best stays
    assert best["iter"] == kept["iter"] <= 2


def test_a_failed_checkpoint_write_leaves_the_previous_file_whole(tmp_path, monkeypatch):
    from multipick import files as checkpoint

    path = tmp_path / "model_1.pt"
    checkpoint.atomic_save({"weights": torch.ones(3)}, path)

    def disk_full(payload, stream):
        stream.write(b"half a checkpoint")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(checkpoint.torch, "save", disk_full)
    with pytest.raises(OSError, match="No space left"):
        checkpoint.atomic_save({"weights": torch.zeros(3)}, path)
    monkeypatch.undo()
    assert torch.equal(torch.load(path, weights_only=True)["weights"], torch.ones(3))
    assert [p.name for p in tmp_path.iterdir()] == ["model_1.pt"]  # no temporary file left behind


def test_max_std_bounds_the_action_noise(tiny_config):
    with pytest.raises(ValueError, match="max_std"):
        tiny_config(max_std=0.5).validate()  # below init_std 1.0
    summary = run_training(tiny_config(max_std=1.0, entropy_coef=1.0, iterations=3), quiet=True)  # entropy pushes it up
    assert [record["max_std"] for record in summary["history"]] == [1.0, 1.0, 1.0]
    distribution = Policy.load(summary["run_dir"]).actor.distribution
    distribution.update(torch.zeros(2, distribution.output_dim))
    assert float(distribution.std.detach().max()) <= 1.0 + 1e-6  # the noise actually drawn stays inside it


def test_annealed_bound_brings_the_noise_down(tiny_config):
    with pytest.raises(ValueError, match="final_std needs max_std"):
        tiny_config(final_std=0.5).validate()
    with pytest.raises(ValueError, match="final_std"):
        tiny_config(max_std=1.0, final_std=1.5).validate()
    config = tiny_config(max_std=1.0, final_std=0.25, std_decay_iterations=2, entropy_coef=1.0, iterations=4)
    summary = run_training(config, quiet=True)
    assert [record["max_std"] for record in summary["history"]] == [1.0, 0.625, 0.25, 0.25]
    distribution = Policy.load(checkpoints(summary["run_dir"])[-1][1]).actor.distribution  # the last, not the best
    distribution.update(torch.zeros(2, distribution.output_dim))
    assert float(distribution.std.detach().max()) <= 0.25 + 1e-6


def test_obstacle_curriculum_starts_empty_rises_with_success_and_resumes(tiny_config, monkeypatch):
    import multipick.training.runner as runner_module

    def always_succeeding(*args, **kwargs):  # every episode a success: the limit rises at every hold
        return {**iteration_stats(*args, **kwargs), "success_rate": 1.0}

    iteration_stats = runner_module.iteration_stats
    monkeypatch.setattr(runner_module, "iteration_stats", always_succeeding)
    seen = []

    class LimitWatcher:  # what the training worlds hold after each iteration
        def __init__(self, vec):
            self.vec = vec

        def on_iteration(self, record):
            world = self.vec.world
            solid = 0 if world.solid is None else int(world.solid.sum(1).max())  # None: nothing limited yet
            seen.append((world.obstacle_limit, solid, solid))

        def close(self):
            pass

    watch = lambda config, vec, rank, run_dir, first: LimitWatcher(vec)  # noqa: E731
    config = tiny_config(iterations=3, curriculum_obstacles=0, curriculum_success=0.5, overrides={"max_steps": 8})
    summary = run_training(config, quiet=True, observer_factory=watch)
    assert [record["obstacle_limit"] for record in summary["history"]] == [0, 1, 2]  # an 8-step episode holds 1 iteration
    assert [(limit, started) for limit, started, _ in seen] == [(1, 0), (2, 1), (3, 2)]  # episodes start under the last
    assert [solid for _, _, solid in seen] == [0, 1, 2]  # no solid obstacle at first, one slot more each time
    assert read_checkpoint(summary["checkpoint"])["infos"]["curriculum"] == {"limit": 3, "since": 0}
    resumed = run_training(tiny_config(iterations=2, curriculum_obstacles=0, curriculum_success=0.5, overrides={"max_steps": 8}),
                           resume=summary["run_dir"], quiet=True)  # fmt: skip
    assert [record["obstacle_limit"] for record in resumed["history"]] == [3, 4]
    with pytest.raises(ValueError, match="curriculum_obstacles=9 is out of range"):
        run_training(tiny_config(curriculum_obstacles=9, run_name="too-many"), quiet=True)


def test_a_run_replays_the_scenes_its_worlds_fail(tiny_config):
    streams = {}

    class StreamWatcher:  # where every world's stream of scenes stands, before training and after it
        def __init__(self, vec):
            self.vec = vec
            streams["before"] = vec.world.episode.clone()

        def on_iteration(self, record):
            streams["after"], streams["replay_failed"] = self.vec.world.episode.clone(), self.vec.replay_failed

        def close(self):
            pass

    watch = lambda config, vec, rank, run_dir, first: StreamWatcher(vec)  # noqa: E731
    config = tiny_config(iterations=3, replay_failed=2, overrides={"max_steps": 8})
    summary = run_training(config, quiet=True, observer_factory=watch)
    episodes = sum(record["episodes"] for record in summary["history"])
    advanced = int((streams["after"] - streams["before"]).sum())
    # The untrained picker fails every 8-step episode, so a world's stream advances once in three episodes
    assert streams["replay_failed"] == 2 and summary["history"][-1]["success_rate"] == 0.0
    assert 3 * advanced <= episodes < 3 * (advanced + config.envs_per_worker) and advanced > 0


def test_replays_of_failed_scenes_start_once_the_training_succeeds_and_resume_started(tiny_config, monkeypatch):
    import multipick.training.runner as runner_module

    rates = iter([0.1, 0.6, 0.2, 0.0, 0.0])  # the training success rate of each iteration

    def scripted(*args, **kwargs):
        return {**iteration_stats(*args, **kwargs), "success_rate": next(rates)}

    iteration_stats = runner_module.iteration_stats
    monkeypatch.setattr(runner_module, "iteration_stats", scripted)
    seen = []

    class ReplayWatcher:  # the replays the training worlds hold after each iteration
        def __init__(self, vec):
            self.vec = vec
            seen.append(("start", vec.replay_failed))

        def on_iteration(self, record):
            seen.append((record["replay_failed"], self.vec.replay_failed))

        def close(self):
            pass

    watch = lambda config, vec, rank, run_dir, first: ReplayWatcher(vec)  # noqa: E731
    config = tiny_config(iterations=3, replay_failed=2, replay_failed_from_success=0.5, overrides={"max_steps": 8})
    summary = run_training(config, quiet=True, observer_factory=watch)
    # off until an iteration reaches 0.5, then on for good, though the rate falls again
    assert seen == [("start", 0), (0, 0), (0, 2), (2, 2)]
    assert read_checkpoint(summary["checkpoint"])["infos"]["replay_schedule"] == {"started": True}
    seen.clear()
    resumed = run_training(tiny_config(iterations=2, replay_failed=2, replay_failed_from_success=0.5,
                                       overrides={"max_steps": 8}), resume=summary["run_dir"], quiet=True,
                           observer_factory=watch)  # fmt: skip
    assert [record["replay_failed"] for record in resumed["history"]] == [2, 2] and seen[1:] == [(2, 2), (2, 2)]
    with pytest.raises(ValueError, match="replay_failed_from_success needs replay_failed"):
        run_training(tiny_config(replay_failed=0, replay_failed_from_success=0.5, run_name="no-replays"), quiet=True)
    with pytest.raises(ValueError, match="replay_failed_from_success=1.5 is out of range"):
        run_training(tiny_config(replay_failed=2, replay_failed_from_success=1.5, run_name="too-high"), quiet=True)



@pytest.mark.parametrize("bfloat16", [True, False])
def test_the_rollout_runs_its_network_passes_in_the_precision_asked_for(tiny_config, monkeypatch, bfloat16):
    from rsl_rl.algorithms import PPO

    seen = []
    original = PPO.act

    def act(self, obs):
        actions = original(self, obs)
        seen.append((torch.is_autocast_enabled("cpu"), self.transition.values.dtype, self.storage.values.dtype))
        return actions

    monkeypatch.setattr(PPO, "act", act)
    summary = run_training(tiny_config(rollout_bfloat16=bfloat16), quiet=True)
    expected = torch.bfloat16 if bfloat16 else torch.float32
    assert len(seen) == 2 * 8  # two iterations of eight steps
    assert all(enabled == bfloat16 and values == expected and stored == torch.float32 for enabled, values, stored in seen)
    assert all(torch.isfinite(torch.tensor(list(record["losses"].values()))).all() for record in summary["history"])


class SettingWatcher:
    """A training observer that notes one setting of the training worlds after every iteration."""

    def __init__(self, vec, setting: str, seen: dict):
        self.vec, self.setting, self.seen = vec, setting, seen

    def on_iteration(self, record):
        self.seen["train"] = getattr(self.vec, self.setting)

    def close(self):
        pass


def test_a_run_forgives_the_training_contacts_it_is_told_to(tiny_config):
    seen = {}
    watch = lambda config, vec, rank, run_dir, first: SettingWatcher(vec, "contacts_forgiven", seen)  # noqa: E731
    config = tiny_config(iterations=2, forgive_contacts=3)
    summary = run_training(config, quiet=True, observer_factory=watch)
    assert seen["train"] == 3 and summary["history"][-1]["iteration"] == 2
    with pytest.raises(ValueError, match="forgive_contacts=-2 is out of range"):
        run_training(tiny_config(forgive_contacts=-2, run_name="negative"), quiet=True)


def test_a_run_blocks_the_training_and_validation_contacts_it_is_told_to(tiny_config, monkeypatch):
    seen = {}
    validations = []
    run_validation = Validation.run

    def watched_run(self, actor, agents):  # the validation worlds block contacts as training does
        summary = run_validation(self, actor, agents)
        validations.append(self._env.blocked_move_cost)
        return summary

    monkeypatch.setattr(Validation, "run", watched_run)
    watch = lambda config, vec, rank, run_dir, first: SettingWatcher(vec, "blocked_move_cost", seen)  # noqa: E731
    summary = run_training(tiny_config(block_contacts=-0.5), quiet=True, observer_factory=watch)
    assert seen["train"] == -0.5 and summary["history"][-1]["iteration"] == 2
    assert validations and set(validations) == {-0.5}
    for record in summary["history"]:  # the blocked moves the episodes counted are the ones they paid for
        terms = record["reward_terms"]["picker"]
        assert record["blocked_moves"] == pytest.approx(terms["collision"] / -0.5, nan_ok=True)
        assert record["collision_rate"] == 0.0 or record["episodes"] == 0
    with pytest.raises(ValueError, match="block_contacts=1.0 is out of range"):
        run_training(tiny_config(block_contacts=1.0, run_name="positive"), quiet=True)
    with pytest.raises(ValueError, match="exclude each other"):
        run_training(tiny_config(block_contacts=-1.0, forgive_contacts=2, run_name="both"), quiet=True)


def test_a_run_blocks_inside_its_margin_in_training_only(tiny_config, monkeypatch):
    seen, validations = {}, []
    run_validation = Validation.run

    def watched_run(self, actor, agents):  # validation counts contacts alone
        summary = run_validation(self, actor, agents)
        validations.append(self._env.blocked_move_margin)
        return summary

    monkeypatch.setattr(Validation, "run", watched_run)
    watch = lambda config, vec, rank, run_dir, first: SettingWatcher(vec, "blocked_move_margin", seen)  # noqa: E731
    summary = run_training(tiny_config(block_contacts=-0.5, block_margin=0.01), quiet=True, observer_factory=watch)
    assert seen["train"] == 0.01 and summary["history"][-1]["iteration"] == 2
    assert validations and set(validations) == {0.0}
    with pytest.raises(ValueError, match="block_margin=0.01 needs block_contacts"):
        run_training(tiny_config(block_margin=0.01, run_name="alone"), quiet=True)
    with pytest.raises(ValueError, match="block_margin=0.5 is out of range"):
        run_training(tiny_config(block_contacts=-0.5, block_margin=0.5, run_name="wide"), quiet=True)


def test_a_run_ramps_what_a_training_contact_costs(tiny_config):
    shares = []

    class ShareWatcher:  # the share of k_obs the training worlds paid in each iteration
        def __init__(self, vec):
            self.vec = vec

        def on_iteration(self, record):
            shares.append((record["collision_share"], self.vec.collision_share))

        def close(self):
            pass

    watch = lambda config, vec, rank, run_dir, first: ShareWatcher(vec)  # noqa: E731
    config = tiny_config(iterations=3, collision_ramp_iterations=2, collision_ramp_start=0.2)
    run_training(config, quiet=True, observer_factory=watch)
    assert [recorded for recorded, _ in shares] == pytest.approx([0.2, 0.6, 1.0])
    assert [paid for _, paid in shares] == pytest.approx([0.2, 0.6, 1.0])
    with pytest.raises(ValueError, match="collision_ramp_start=1.5 is out of range"):
        run_training(tiny_config(collision_ramp_iterations=5, collision_ramp_start=1.5, run_name="too-much"), quiet=True)


def test_a_run_compiles_its_networks_for_the_rollout_and_the_mini_batches(tiny_config, monkeypatch):
    from multipick.training.models import MultipickMLPModel

    compiled = []
    monkeypatch.setattr(MultipickMLPModel, "compile_network", lambda model, rows: compiled.append(rows))
    run_training(tiny_config(iterations=1, compile_networks=True), quiet=True)
    # 16 pick worlds are 16 rows; 8 steps of them in 2 mini-batches are 64 rows each; actor and critic
    assert compiled == [(16, 64), (16, 64)]
    compiled.clear()
    run_training(tiny_config(iterations=1, run_name="eager"), quiet=True)
    assert compiled == []


def test_the_networks_meet_inference_tensors_from_the_first_step(tiny_config, monkeypatch):
    # One kind of tensor in every pass without gradients, the first step's included: a compiled network compiles once per shape
    from multipick.training.models import MultipickMLPModel

    kinds, network_output = [], MultipickMLPModel.network_output

    def watched(model, obs):
        if not torch.is_grad_enabled():
            kinds.append(torch.is_inference(model.model_input(obs)))
        return network_output(model, obs)

    monkeypatch.setattr(MultipickMLPModel, "network_output", watched)
    run_training(tiny_config(iterations=2), quiet=True)
    assert len(kinds) > 2 and all(kinds)


def test_a_run_can_start_its_worlds_at_random_steps_of_their_first_episode(tiny_config, monkeypatch):
    from multipick.training.runner import MultipickRunner

    steps_after = []
    original = MultipickRunner.train

    def train(self, *args, **kwargs):
        summary = original(self, *args, **kwargs)
        steps_after.append(self.env.env.steps.clone())
        return summary

    monkeypatch.setattr(MultipickRunner, "train", train)
    long_episodes = {"max_steps": 400}
    run_training(tiny_config(iterations=1, overrides=long_episodes), quiet=True)
    run_training(tiny_config(iterations=1, overrides=long_episodes, random_episode_start=True, run_name="spread"), quiet=True)
    together, spread = steps_after
    assert together.max() <= 8  # one iteration of 8 steps from step 0
    assert (spread > 8).sum() >= 8 and len(set(spread.tolist())) >= 8  # started all over their first episode



def test_a_run_validates_keeps_and_resumes_the_average_of_its_actor(tiny_config, monkeypatch):
    played = []
    run_validation = Validation.run

    def watched_run(self, actor, agents):  # what validation plays: the averaged actor, not the trained one
        played.append({name: value.clone() for name, value in actor.state_dict().items()})
        return run_validation(self, actor, agents)

    monkeypatch.setattr(Validation, "run", watched_run)
    first = run_training(tiny_config(average_decay=0.5), quiet=True)
    payload = read_checkpoint(f"{first['run_dir']}/model_2.pt")
    average, actor = payload["actor_average_state_dict"], payload["actor_state_dict"]
    assert any(not torch.equal(average[name], actor[name]) for name in actor if name.startswith("mlp."))
    assert torch.equal(average["obs_normalizer._mean"], actor["obs_normalizer._mean"])  # the actor's statistics
    assert all(torch.equal(played[-1][name], average[name]) for name in average)
    policy = Policy.load(f"{first['run_dir']}/model_2.pt")  # the policy a checkpoint hands on is the average
    assert all(torch.equal(policy.actor.state_dict()[name], average[name]) for name in average)
    run_training(tiny_config(average_decay=0.5, iterations=1), resume=first["run_dir"], quiet=True)
    after = read_checkpoint(f"{first['run_dir']}/model_3.pt")
    for name, value in after["actor_state_dict"].items():  # resumed: the saved average moved half-way to the actor
        if name.startswith("mlp."):
            assert torch.allclose(after["actor_average_state_dict"][name], average[name].lerp(value, 0.5))
    with pytest.raises(ValueError, match="average_decay=1.0 is out of range"):
        run_training(tiny_config(average_decay=1.0, run_name="never"), quiet=True)


def test_a_run_scales_the_rewards_it_learns_from_and_resumes_its_factor(tiny_config, monkeypatch):
    from rsl_rl.algorithms import PPO
    from rsl_rl.utils.logger import Logger

    logged, learned = [], []
    log_step, learn_step = Logger.process_env_step, PPO.process_env_step

    def log_watched(self, rewards, *args):  # what the run logs: the task's units
        logged.append(rewards.clone())
        return log_step(self, rewards, *args)

    def learn_watched(self, obs, rewards, *args):  # what PPO learns from
        learned.append(rewards.clone())
        return learn_step(self, obs, rewards, *args)

    monkeypatch.setattr(Logger, "process_env_step", log_watched)
    monkeypatch.setattr(PPO, "process_env_step", learn_watched)
    steps, rows = 8, 16
    plain = run_training(tiny_config(run_name="plain"), quiet=True)
    assert "reward_factor" not in plain["history"][0] and all(map(torch.equal, logged, learned))
    logged.clear(), learned.clear()
    first = run_training(tiny_config(scale_rewards=True), quiet=True)
    factors = [record["reward_factor"] for record in first["history"]]
    assert factors[0] == 1.0 and factors[1] != 1.0  # the first rollout in the task's units, then scaled
    for step, (raw, scaled) in enumerate(zip(logged, learned)):
        assert torch.allclose(scaled, raw * factors[step // steps])
    saved = read_checkpoint(f"{first['run_dir']}/model_2.pt")["infos"]["return_scale"]
    assert int(saved["count"]) == 2 * steps * rows  # two rollouts counted
    kept = ReturnScale(rows, 0.99, "cpu")
    kept.restore(saved)
    resumed = run_training(tiny_config(scale_rewards=True, iterations=1), resume=first["run_dir"], quiet=True)
    assert resumed["history"][0]["reward_factor"] == kept.factor  # the resumed run goes on with its factor


def test_advantages_per_role_reach_the_update_standardised_for_each_arm(tiny_config, monkeypatch):
    from multipick.training.ppo import MultipickPPO as PPO  # the class a run uses

    seen = []
    update = PPO.update

    def update_watched(self):
        seen.append(self.storage.advantages.clone())
        return update(self)

    monkeypatch.setattr(PPO, "update", update_watched)
    run_training(tiny_config(task="dual", envs_per_worker=8, advantages_per_role=True, validation_episodes=0), quiet=True)
    assert len(seen) == 2
    for advantages in seen:  # (T, B * A, 1), row w * A + a
        for arm in range(2):
            rows = advantages[:, arm::2]
            assert abs(rows.mean().item()) < 1e-4 and abs(rows.std().item() - 1.0) < 1e-4


def test_the_target_kl_anneals_with_the_iterations_and_a_resumed_run_goes_on_with_it(tiny_config):
    config = tiny_config(iterations=2, final_desired_kl=0.002, kl_decay_iterations=4, desired_kl=0.01)
    first = run_training(config, quiet=True)
    assert [record["desired_kl"] for record in first["history"]] == pytest.approx([0.01, 0.008])
    config.iterations = 3
    resumed = run_training(config, resume=first["run_dir"], quiet=True)
    assert [record["desired_kl"] for record in resumed["history"]] == pytest.approx([0.006, 0.004, 0.002])
    with pytest.raises(ValueError, match="final_desired_kl=0.02 is out of range"):
        run_training(tiny_config(final_desired_kl=0.02, run_name="rising"), quiet=True)


def test_the_runner_steps_rsl_rl_s_adam_fused_with_the_same_arithmetic():
    torch.manual_seed(0)
    plain = [torch.nn.Parameter(torch.randn(*shape)) for shape in ((16, 9), (16,), (4, 16))]
    fused = [torch.nn.Parameter(p.detach().clone()) for p in plain]
    reference = torch.optim.Adam(plain, lr=1e-3)  # as rsl-rl's PPO builds it
    optimizer = torch.optim.Adam(fused, lr=1e-3)
    fuse_adam(optimizer)
    assert optimizer.defaults["fused"] and optimizer.param_groups[0]["fused"] and optimizer.param_groups[0]["lr"] == 1e-3
    for _ in range(20):
        grads = [torch.randn_like(p) for p in plain]
        for params, opt in ((plain, reference), (fused, optimizer)):
            for p, g in zip(params, grads):
                p.grad = g.clone()
            opt.step()
    for a, b in zip(plain, fused):
        assert torch.allclose(a, b, atol=1e-6)
    # another optimizer stays as it is
    sgd = torch.optim.SGD(plain, lr=0.1)
    fuse_adam(sgd)
    assert not sgd.param_groups[0]["fused"]


def test_a_run_checkpoints_its_fused_adam_and_a_resumed_run_steps_on_from_it(tiny_config):
    config = tiny_config()
    first = run_training(config, quiet=True)
    saved = read_checkpoint(first["checkpoint"])["optimizer_state_dict"]
    assert saved["param_groups"][0]["fused"] and saved["state"]
    resumed = run_training(tiny_config(iterations=1), resume=first["run_dir"], quiet=True)
    after = read_checkpoint(resumed["checkpoint"])["optimizer_state_dict"]
    assert after["param_groups"][0]["fused"]
    assert all(after["state"][k]["step"] > saved["state"][k]["step"] for k in saved["state"])


def test_a_run_resumed_from_a_checkpoint_of_the_unfused_adam_steps_fused(tiny_config):
    first = run_training(tiny_config(), quiet=True)
    payload = read_checkpoint(first["checkpoint"])
    for group in payload["optimizer_state_dict"]["param_groups"]:
        group["fused"] = None  # as checkpoints were written before the runner fused Adam
    torch.save(payload, first["checkpoint"])
    resumed = run_training(tiny_config(iterations=1), resume=first["run_dir"], quiet=True)
    assert read_checkpoint(resumed["checkpoint"])["optimizer_state_dict"]["param_groups"][0]["fused"]
