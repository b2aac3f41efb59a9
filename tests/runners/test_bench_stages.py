"""``multipick bench --stages``: every stage is timed and the shares add up to the step."""

import pytest

from runners.bench_stages import STAGES, measure_stages
from runners.cli import main


@pytest.mark.parametrize("task", ["pick", "dual"])
def test_stages_add_up_to_the_step(task):
    row = measure_stages(task, 8, 6, 0.2, compile=False)
    assert set(row["stages_ms"]) == set(STAGES) and row["steps"] >= 1
    assert sum(row["stages_ms"].values()) == pytest.approx(row["step_ms"], rel=1e-6) or row["stages_ms"]["other"] == 0.0
    assert sum(row["share"].values()) == pytest.approx(1.0, abs=1e-6) or row["stages_ms"]["other"] == 0.0
    timed = [name for name in STAGES if row["stages_ms"][name] > 0]
    assert {"kinematics", "obstacle distances", "rewards and task", "observations"} <= set(timed)
    assert (row["stages_ms"]["bunch contacts"] > 0) == (task == "dual")


def test_stages_and_recording_are_two_measurements(capsys):
    assert main(["bench", "--stages", "--recording"]) == 2
    assert "--recording and --stages are different measurements" in capsys.readouterr().err
