"""``multipick train``, ``evaluate``, ``play --checkpoint`` and ``export`` end to end on a tiny budget."""

import json

import pytest

from runners.cli import main
from runners.train import report

TINY = ["--eager", "--envs-per-worker", "8", "--train", "steps_per_env=4", "--train", "hidden_dims=(16,16)",
        "--train", "validation_episodes=8"]  # fmt: skip


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("logs")
    assert main(["train", "--task", "pick", "--iterations", "2", "--log-root", str(root), "--run", "tiny", *TINY]) == 0
    return root / "tiny"


def test_train_prints_where_the_policy_is_and_how_to_use_it(trained_run, capsys):
    assert (trained_run / "model_2.pt").is_file()
    config = json.loads((trained_run / "config.json").read_text())
    assert config["task"] == "pick" and config["envs_per_worker"] == 8 and config["steps_per_env"] == 4


def test_evaluate_prints_a_table_and_writes_json(trained_run, tmp_path, capsys):
    out_file = tmp_path / "eval.json"
    assert main(["evaluate", "--checkpoint", str(trained_run), "--episodes", "6", "--seed", "3", "--json", str(out_file)]) == 0
    out = capsys.readouterr().out
    assert "success" in out and "picker" in out
    result = json.loads(out_file.read_text())
    assert result["episodes"] == 6 and result["iterations"] == 2
    assert abs(result["success_rate"] + result["collision_rate"] + result["timeout_rate"] - 1) < 1e-9
    terms = result["agents"]["picker"]["terms"]
    assert set(terms) == {"goal", "obstacle", "time", "collision", "team"}
    assert result["decision_ms_per_step"] > 0 and result["agents"]["picker"]["path_length_m"] >= 0


def test_evaluate_compares_the_policy_alone_and_behind_the_shield(trained_run, tmp_path, capsys):
    out_file = tmp_path / "compare.json"
    argv = ["evaluate", "--checkpoint", str(trained_run), "--planner", "policy,policy+shield,policy+shield+rrt",
            "--episodes", "6", "--shield", "candidates=8", "--fallback", "stall_steps=10", "--rounds", "2",
            "--json", str(out_file)]  # fmt: skip
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "moves replaced per episode" in out and "RRT-Connect took over" in out
    alone, shielded, fallback = json.loads(out_file.read_text())["methods"]
    assert (alone["method"], shielded["method"], fallback["method"]) == ("policy", "policy+shield", "policy+shield+rrt")
    assert fallback["collision_rate"] == 0.0 and fallback["fallback_episode_rate"] > 0  # a 2-iteration policy stalls
    assert fallback["decision_ms_per_target"] >= fallback["fallback_planning_ms_per_target"] > 0
    assert len(fallback["decision_ms_per_target_rounds"]) == 2  # the second round played the same episodes
    assert shielded["collision_rate"] == 0.0  # standing still is safe in pick's still scenes
    assert shielded["success_rate"] >= alone["success_rate"]  # the shield only changes moves that would collide
    assert "shielded_steps_per_episode" in shielded and "shielded_steps_per_episode" not in alone
    assert shielded["checkpoint"] == alone["checkpoint"] and shielded["decision_ms_per_target"] > 0


def test_evaluate_curve_covers_every_checkpoint(trained_run, capsys):
    assert main(["evaluate", "--checkpoint", str(trained_run), "--curve", "--episodes", "3"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 2 + 1  # header lines and the one checkpoint (save interval 25 > 2 iterations)


def test_evaluation_is_reproducible_from_the_seed(trained_run, tmp_path):
    results = []
    for name in ("a", "b"):
        assert main(["evaluate", "--checkpoint", str(trained_run), "--episodes", "4", "--seed", "9", "--json", str(tmp_path / name)]) == 0
        results.append(json.loads((tmp_path / name).read_text()))
    for key in ("success_rate", "mean_steps", "agents"):
        assert results[0][key] == results[1][key]


def test_play_runs_a_checkpoint(trained_run, capsys):
    assert main(["play", "--checkpoint", str(trained_run / "model_2.pt"), "--episodes", "2"]) == 0
    assert "2 episodes of pick" in capsys.readouterr().out


def test_export_writes_torchscript_and_onnx(trained_run, tmp_path, capsys):
    assert main(["export", str(trained_run), "--out", str(tmp_path / "exported")]) == 0
    assert {p.name for p in (tmp_path / "exported").iterdir()} == {"policy.pt", "policy.onnx", "policy.json"}


def test_resume_with_no_runs_is_a_clear_error(tmp_path, capsys):
    assert main(["train", "--resume", "--log-root", str(tmp_path)]) == 2
    assert "no run to resume" in capsys.readouterr().err


def test_a_policy_meets_an_environment_it_was_not_trained_for(trained_run, capsys):
    argv = ["evaluate", "--checkpoint", str(trained_run), "--episodes", "2", "--set", "observations=minimal"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "observation values" in err


def test_the_launcher_notices_a_signal_whatever_handler_is_installed():
    import os
    import signal

    from runners.train import _received_signals

    read_end, write_end = os.pipe()
    os.set_blocking(read_end, False)
    os.set_blocking(write_end, False)
    previous_wakeup = signal.set_wakeup_fd(write_end)
    previous_handler = signal.signal(signal.SIGUSR1, lambda *args: None)  # a handler that tells nobody
    try:
        assert _received_signals(read_end) == set()
        os.kill(os.getpid(), signal.SIGUSR1)
        assert _received_signals(read_end) == {signal.SIGUSR1}
    finally:
        signal.signal(signal.SIGUSR1, previous_handler)
        signal.set_wakeup_fd(previous_wakeup)
        os.close(read_end)
        os.close(write_end)


def test_a_task_trains_on_its_own_defaults_unless_told_otherwise(tmp_path):
    import argparse

    from runners.train import add_arguments, build_config

    parser = argparse.ArgumentParser()
    add_arguments(parser)

    def config(*options):
        return build_config(parser.parse_args(["--log-root", str(tmp_path), *options]))[0]

    dual, pick = config("--task", "dual"), config("--task", "pick")
    assert (dual.entropy_coef, dual.max_std, dual.final_std, dual.learning_epochs) == (0.0, 1.0, None, 2)
    assert config().max_std == dual.max_std  # dual is the default task
    assert (pick.entropy_coef, pick.max_std, pick.final_std, pick.std_decay_iterations) == (0.005, 1.0, 0.4, 200)
    assert (pick.replay_failed, dual.replay_failed) == (3, 0)
    assert (pick.block_contacts, dual.block_contacts) == (None, -20.0)
    assert (pick.collision_ramp_iterations, dual.collision_ramp_iterations) == (0, 480)
    assert (pick.average_decay, dual.average_decay) == (0.0, 0.995)
    assert (pick.worlds_per_worker(1), dual.worlds_per_worker(2)) == (4096, 512)
    assert (pick.save_interval, dual.save_interval) == (10, 40)
    assert (pick.late_world_factor, dual.late_world_factor, pick.late_after_minutes, dual.late_after_minutes) == (1, 4, None, 15.0)
    assert [phase.envs_per_worker for phase in dual.phases(2)] == [512]  # the 15-minute main job: no late phase
    longer = config("--task", "dual", "--minutes", "30").phases(2)
    assert [(phase.envs_per_worker, phase.minutes) for phase in longer] == [(512, 15.0), (2048, 15.0)]
    assert config("--task", "dual", "--envs-per-worker", "256").envs_per_worker == 256  # the option wins
    assert pick.learning_epochs == 4  # the project-wide default
    changed = config("--task", "dual", "--train", "final_std=0.5", "--train", "entropy_coef=0.001", "--train", "learning_epochs=3")
    assert (changed.final_std, changed.entropy_coef, changed.max_std, changed.learning_epochs) == (0.5, 0.001, 1.0, 3)


def test_a_resumed_run_reads_back_the_config_it_wrote(tmp_path):
    import argparse

    from runners.train import add_arguments, build_config, config_from_dict

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    options = ["--log-root", str(tmp_path), "--train", "hidden_dims=(64,32)", "--train", "critic_hidden_dims=(256,128)"]
    config = build_config(parser.parse_args(options))[0]
    assert (config.hidden_dims, config.critic_hidden_dims) == ((64, 32), (256, 128))
    assert config_from_dict(json.loads(json.dumps(config.as_dict()))) == config  # as config.json holds it
    default = build_config(parser.parse_args(["--log-root", str(tmp_path)]))[0]
    assert config_from_dict(json.loads(json.dumps(default.as_dict()))) == default


def test_a_policy_trained_with_blocked_contacts_is_pointed_to_the_shield(tmp_path, capsys):
    root = tmp_path / "logs"
    argv = ["train", "--task", "pick", "--iterations", "1", "--log-root", str(root), "--run", "blocked", *TINY,
            "--train", "block_contacts=-5", "--record-every", "0"]  # fmt: skip
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "--planner policy,policy+shield --episodes 1000" in out
    assert main(["evaluate", "--checkpoint", str(root / "blocked"), "--episodes", "4"]) == 0
    assert "made to run behind the shield" in capsys.readouterr().out
    assert main(["train", "--task", "pick", "--iterations", "1", "--log-root", str(root), "--run", "bad", *TINY,
                 "--train", "block_contacts=2"]) == 2  # fmt: skip
    assert "block_contacts=2" in capsys.readouterr().err


def test_a_run_in_which_no_training_episode_ended_says_so(tmp_path, capsys):
    summary = {"iterations": 3, "seconds": 60.0, "success_rate": float("nan"), "env_steps_per_second": 1000.0,
               "checkpoint": str(tmp_path / "model_3.pt"), "run_dir": str(tmp_path)}  # fmt: skip
    report(summary)
    out = capsys.readouterr().out
    assert "no training episode ended" in out and "nan" not in out
    report({**summary, "success_rate": 0.25})
    assert "last success rate 25.0%" in capsys.readouterr().out
