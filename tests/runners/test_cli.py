"""The ``multipick`` command: subcommands run, and bad input ends with one clear line."""

import json

import pytest

import multipick
from multipick.planners.library import CollectionPathLibrary
from runners.cli import main


def test_help_lists_the_commands(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    assert "play" in out and "bench" in out


@pytest.mark.parametrize(
    "argv, message",
    [
        (["play"], "pass --checkpoint PATH, --random or --scripted"),
        (["play", "--checkpoint", "nowhere.pt"], "checkpoint 'nowhere.pt' does not exist"),
        (["evaluate", "--checkpoint", "nowhere"], "checkpoint 'nowhere' does not exist"),
        (["evaluate", "--checkpoint", "x.pt", "--episodes", "0"], "--episodes=0"),
        (["export", "nowhere"], "checkpoint 'nowhere' does not exist"),
        (["train", "--workers", "0"], "--workers=0"),
        (["train", "--task", "harvest"], "unknown task 'harvest'"),
        (["train", "--set", "num_obstacle=3"], "unknown task field 'num_obstacle'"),
        (["train", "--train", "steps=3"], "unknown training field 'steps'"),
        (["train", "--train", "learning_rate=-1"], "learning_rate=-1"),
        (["train", "--policy", "per-role", "--minutes", "0"], "minutes=0"),
        (["train", "--train", "curriculum_success=0"], "curriculum_success=0.0 is out of range"),
        (["train", "--task", "pick", "--envs-per-worker", "4", "--train", "curriculum_obstacles=9"],
         "curriculum_obstacles=9 is out of range; allowed: >= 0 and <= 6"),
        (["train", "--train", "replay_failed=-1"], "replay_failed=-1 is out of range"),
        (["train", "--train", "mid_task_starts=2"], "mid_task_starts=2.0 is out of range"),
        (["train", "--task", "pick", "--train", "mid_task_starts=0.5"], "mid_task_starts=0.5 needs a picker, a collector"),
        (["train", "--nnodes", "2"], "--nnodes > 1 needs --master-addr"),
        (["train", "--resume", "no-such-run"], "no run 'no-such-run' to resume"),
        (["play", "--random", "--set", "num_obstacle=3"], "unknown task field 'num_obstacle'"),
        (["play", "--random", "--task", "harvest"], "unknown task 'harvest'"),
        (["play", "--random", "--episodes", "0"], "--episodes=0"),
        (["bench", "--worlds", "many"], "--worlds='many'"),
        (["bench", "--seconds", "0"], "--seconds=0"),
        (["bench", "--obstacles", "-1"], "num_obstacles=-1"),
        (["bench", "--obstacles", "six"], "--obstacles='six' must be comma-separated integers"),
        (["bench", "--stages", "--obstacles", "0,6"], "--stages takes one --obstacles count"),
        (["bench", "--stages", "--training"], "--stages and --training are different measurements"),
        (["bench", "--training", "--obstacles", "4"], "--obstacles=4 is not taken"),
        (["bench", "--training", "--iterations", "0"], "--iterations=0"),
        (["bench", "--train", "learning_epochs=2"], "--train learning_epochs=2 sets a field of the runs --training measures"),
        (["bench", "--training", "--train", "epochs=2"], "unknown training field 'epochs'"),
        (["bench", "--training", "--train", "iterations=3"], "--train iterations=... is set by the measurement itself"),
        (["bench", "--training", "--train", "learning_epochs=two"], "learning_epochs='two' must be"),
        (["bench", "--device", "abacus"], "device='abacus'"),
        (["bench", "--task", "pick,harvest"], "unknown task 'harvest'"),
        (["library", "--episodes", "0"], "--episodes=0"),
        (["library", "--seed", "-1"], "--seed=-1"),
        (["library", "--threads", "0"], "--threads=0"),
        (["library", "--load", "nowhere.pt"], "no such collection path library"),
    ],
)
def test_bad_input_is_one_line_and_exit_status_2(capsys, argv, message):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err and "Traceback" not in err


def test_play_prints_one_row_per_episode_and_draws_a_picture(capsys, tmp_path):
    picture = tmp_path / "episode.svg"
    assert main(["play", "--scripted", "--episodes", "2", "--seed", "36", "--svg", str(picture)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].split()[:3] == ["episode", "agent", "outcome"]
    assert len([line for line in lines if " picker " in line]) == 2
    assert len([line for line in lines if " collector " in line]) == 2
    assert lines[-2].startswith("2 episodes of dual: success")
    assert picture.read_text().startswith("<svg")


def test_bench_writes_json(tmp_path, capsys):
    report = tmp_path / "bench.json"
    assert main(["bench", "--worlds", "2", "--seconds", "0.2", "--eager", "--json", str(report)]) == 0
    rows = json.loads(report.read_text())["rows"]
    assert [(row["task"], row["mode"]) for row in rows] == [
        ("dual", "pettingzoo"), ("dual", "batched"), ("pick", "pettingzoo"), ("pick", "batched")
    ]
    assert [row["agents"] for row in rows] == [2, 2, 1, 1]
    assert all(row["agent_steps_per_s"] > 0 for row in rows)


def test_library_command_replays_a_saved_library_and_writes_json(tmp_path, capsys):
    world = multipick.make_vec_env("collect", num_envs=2, seed=0, num_obstacles=0, min_obstacles=0).world
    saved, report = CollectionPathLibrary.plan(world).save(tmp_path / "library.pt"), tmp_path / "library.json"
    assert main(["library", "--episodes", "3", "--seed", "2", "--load", str(saved), "--json", str(report)]) == 0
    out = capsys.readouterr().out
    assert f"loaded from {saved}" in out and "planned from scratch" in out and "library (replays)" in out
    result = json.loads(report.read_text())
    assert result["episodes"] == 3 and result["scratch_ms"] > 0 and result["library_ms"] > 0


def test_bench_scales_over_obstacle_counts_and_draws_the_plot(tmp_path):
    report, picture = tmp_path / "bench.json", tmp_path / "scaling.png"
    argv = ["bench", "--task", "pick", "--worlds", "2,8", "--obstacles", "0,3", "--seconds", "0.1", "--eager",
            "--plot", str(picture), "--json", str(report)]  # fmt: skip
    assert main(argv) == 0
    result = json.loads(report.read_text())
    assert sorted({(row["obstacles"], row["worlds"]) for row in result["rows"]}) == [(0, 1), (0, 2), (0, 8), (3, 1), (3, 2), (3, 8)]
    assert all(row["peak_mib"] > 0 for row in result["rows"]) and "pick" in result["memory"]
    assert picture.read_bytes()[:4] == b"\x89PNG"
