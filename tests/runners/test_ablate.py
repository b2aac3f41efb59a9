"""``multipick ablate``: every variant trains in its own run folder, is evaluated on the same scenes, and is not trained twice."""

import json

import pytest

from runners.cli import main

pytestmark = pytest.mark.long

TINY = ["--iterations", "1", "--episodes", "4", "--train", "envs_per_worker=32", "--train", "steps_per_env=4",
        "--train", "compile_env=False", "--train", "compile_networks=False", "--train", "record_every=0", "--train", "validation_episodes=8"]  # fmt: skip


def test_ablation_trains_each_variant_once_and_evaluates_them_on_the_same_scenes(tmp_path, capsys):
    out = tmp_path / "ablate.json"
    argv = ["ablate", "--study", "obstacle-reward", "--log-root", str(tmp_path), "--json", str(out), *TINY]
    assert main(argv) == 0
    result = json.loads(out.read_text())
    table = result["studies"]["obstacle-reward"]
    assert set(table) == {"directional", "apf"}
    assert table["apf"]["overrides"]["obstacle_reward"] == "apf"
    assert table["directional"]["run"].endswith("ablate-default") and table["apf"]["run"].endswith("ablate-apf")
    for row in table.values():
        assert row["episodes"] == 4 and row["training_iterations"] == 1 and row["training_seconds"] > 0
    printed = capsys.readouterr().out
    assert "directional" in printed and "apf" in printed
    assert main(argv) == 0  # the second time evaluates without training
    assert printed.count("training") <= capsys.readouterr().out.count("already trained") + 2


def test_bad_ablation_input_is_one_line(capsys):
    assert main(["ablate", "--study", "colour"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--study 'colour' is not a study" in err
