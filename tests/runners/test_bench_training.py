"""multipick bench --training: a real (tiny) training run per worker count, timed from its progress."""

import json
import os

import pytest

from multipick.training.config import native_bfloat16
from runners.bench_training import (
    SKIPPED_ITERATIONS,
    default_training_worlds,
    measure_training_run,
)
from runners.cli import main

pytestmark = pytest.mark.long


def test_one_worker_run_reports_collect_update_and_agent_steps():
    row = measure_training_run("pick", workers=1, iterations=1, device="cpu", compile=False, train=["learning_epochs=1"], rows=512)
    assert row["envs_per_worker"] == 512  # pick: one row per world
    assert (row["learning_epochs"], row["mini_batches"]) == (1, 4)  # the --train field reached the run
    assert row["compile_networks"] is False  # compile=False is an eager run, networks included
    assert row["mixed_precision"] is native_bfloat16("cpu")  # the default, as resolved on this machine
    assert row["iterations_timed"] == 1 and row["workers"] == 1 and row["agents"] == 1
    assert row["collect_seconds"] > 0 and row["update_seconds"] > 0
    assert row["agent_steps_per_s"] == row["env_steps_per_s"] > 0
    worlds = row["envs_per_worker"] * row["steps_per_env"]
    expected = worlds / (row["collect_seconds"] + row["update_seconds"])
    assert abs(row["agent_steps_per_s"] - expected) < 0.05 * expected  # one iteration: its own rate
    assert 0 < row["update_share"] < 1 and SKIPPED_ITERATIONS >= 1


def test_a_plain_measurement_steps_the_worlds_of_a_plain_multipick_train(tmp_path):
    import argparse

    from runners.train import add_arguments, build_config

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    for task, agents in (("pick", 1), ("dual", 2)):
        config = build_config(parser.parse_args(["--task", task, "--log-root", str(tmp_path)]))[0]
        assert default_training_worlds(task) == config.worlds_per_worker(agents)
    assert default_training_worlds("pick") == 4096


def test_bench_training_table_and_json(tmp_path, capsys, monkeypatch):
    measured = []

    def fake_run(task, workers, iterations, device, compile, train):
        measured.append((task, workers))
        assert train == ["learning_epochs=3"]
        rate = 1000.0 * workers + len(measured)
        return {"task": task, "workers": workers, "envs_per_worker": 8 // workers, "agents": 2, "steps_per_env": 4,
                "iterations_timed": iterations, "collect_seconds": 0.1, "update_seconds": 0.3,
                "env_steps_per_s": rate / 2, "agent_steps_per_s": rate, "update_share": 0.75, "mixed_precision": True}

    monkeypatch.setattr("runners.bench_training.measure_training_run", fake_run)
    report = tmp_path / "training.json"
    command = ["bench", "--training", "--task", "dual", "--repeats", "3", "--iterations", "2", "--train", "learning_epochs=3"]
    assert main([*command, "--json", str(report)]) == 0
    assert measured == [("dual", 1), ("dual", 2)] * 3
    rows = json.loads(report.read_text())["rows"]
    assert [(r["workers"], r["runs"]) for r in rows] == [(1, [1001, 1003, 1005]), (2, [2002, 2004, 2006])]
    assert [r["agent_steps_per_s"] for r in rows] == [1003, 2004]  # the median run of each
    out = capsys.readouterr().out
    assert "end-to-end training" in out and "1,003" in out and "75%" in out and "--train learning_epochs=3" in out
    assert json.loads(report.read_text())["train"] == ["learning_epochs=3"]
    machine = json.loads(report.read_text())["machine"]  # what the figures were measured on
    assert machine["cpu_cores"] == os.cpu_count() and machine["processor"] and machine["native_bfloat16"] is native_bfloat16("cpu")
    assert f"measured on {machine['processor']}" in out
