"""multipick bench --training: a real (tiny) training run per worker count, timed from its progress."""

import json
import os

import pytest

from multipick.training.config import native_bfloat16
from runners.bench_training import (
    SKIPPED_ITERATIONS,
    default_training_worlds,
    measure_training_run,
    network_floor,
    network_layers,
    update_flop_per_row,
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
    # The networks as the run's checkpoint holds them: 128 x 128 hidden layers, 4 joint actions, one value
    actor, critic = row["layers"]["actor"], row["layers"]["critic"]
    assert [o for _, o in actor] == [128, 128, 4] and [o for _, o in critic] == [128, 128, 1]
    assert actor[1][0] == critic[1][0] == 128 and critic[0][0] > actor[0][0]  # the critic reads the global state too
    per_row = update_flop_per_row(row["layers"], 1)
    assert row["update_gflops"] == pytest.approx(per_row * 512 * row["steps_per_env"] / row["update_seconds"] / 1e9)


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
                "env_steps_per_s": rate / 2, "agent_steps_per_s": rate, "update_share": 0.75, "mixed_precision": False,
                "learning_epochs": 3, "mini_batches": 2, "layers": {"actor": [(10, 8), (8, 2)], "critic": [(12, 8), (8, 1)]},
                "network_flop_per_agent_step": 2.5e6, "update_gflops": 7.0}

    monkeypatch.setattr("runners.bench_training.measure_training_run", fake_run)
    report = tmp_path / "training.json"
    command = ["bench", "--training", "--task", "dual", "--repeats", "3", "--iterations", "2", "--train", "learning_epochs=3"]
    assert main([*command, "--json", str(report)]) == 0
    assert measured == [("dual", 1), ("dual", 2)] * 3
    rows = json.loads(report.read_text())["rows"]
    assert [(r["workers"], r["runs"]) for r in rows] == [(1, [1001, 1003, 1005]), (2, [2002, 2004, 2006])]
    assert [r["agent_steps_per_s"] for r in rows] == [1003, 2004]  # the median run of each
    floor = rows[0]["network_floor"]  # timed once per task, from its first row's networks and rows
    assert rows[1]["network_floor"] == floor and floor["seconds"] > 0
    assert floor["agent_steps_per_s"] == pytest.approx(8 * 2 * 4 / floor["seconds"])
    out = capsys.readouterr().out
    assert "end-to-end training" in out and "1,003" in out and "75%" in out and "--train learning_epochs=3" in out
    assert "dual: 2.50 MFLOP of dense layers per agent-step; the update ran at 7 GFLOP/s" in out
    assert f"at most {floor['agent_steps_per_s']:,.0f} agent-steps/s" in out
    assert json.loads(report.read_text())["train"] == ["learning_epochs=3"]
    machine = json.loads(report.read_text())["machine"]  # what the figures were measured on
    assert machine["cpu_cores"] == os.cpu_count() and machine["processor"] and machine["native_bfloat16"] is native_bfloat16("cpu")
    assert f"measured on {machine['processor']}" in out


def test_the_networks_arithmetic_counts_every_dense_product():
    import torch

    checkpoint = {
        "actor_state_dict": {"obs_normalizer._mean": torch.zeros(1, 5), "mlp.0.weight": torch.zeros(7, 5),
                             "mlp.0.bias": torch.zeros(7), "mlp.2.weight": torch.zeros(3, 7), "distribution.std_param": torch.zeros(3)},
        "critic_state_dict": {"mlp.0.weight": torch.zeros(4, 9), "mlp.2.weight": torch.zeros(1, 4)},
    }  # fmt: skip
    layers = network_layers(checkpoint)
    assert layers == {"actor": [(5, 7), (7, 3)], "critic": [(9, 4), (4, 1)]}
    # Per pass: forward and weight gradient of every layer, the input's gradient past the first
    assert update_flop_per_row(layers, 2) == 2 * (2 * 2 * 35 + 3 * 2 * 21 + 2 * 2 * 36 + 3 * 2 * 4)
    row = {"envs_per_worker": 16, "agents": 2, "steps_per_env": 4, "mini_batches": 2, "learning_epochs": 2,
           "mixed_precision": False, "layers": layers}  # fmt: skip
    floor = network_floor(row, seconds=0.001)  # on the CPU
    assert floor["seconds"] > 0 and floor["agent_steps_per_s"] == pytest.approx(128 / floor["seconds"])
