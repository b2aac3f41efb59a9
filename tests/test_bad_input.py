"""The README's bad-input table, row by row: each is one clear line, a ``ValueError`` in the library and
exit status 2 on the command line."""

import numpy as np
import pytest
import torch

import multipick
from multipick import Arm
from runners.cli import main

TREE_URDF = """<robot name="tree"><link name="base"/><link name="upper"/><link name="side"/>
<joint name="shoulder" type="revolute"><parent link="base"/><child link="upper"/><axis xyz="0 0 1"/>
<limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
<joint name="side_joint" type="revolute"><parent link="base"/><child link="side"/><axis xyz="0 0 1"/>
<limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>"""


# ---------------------------------------------------------------------- the library
@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: multipick.make_env("harvest"), "unknown task 'harvest'"),
        (lambda: multipick.make_env("pick", num_obstacle=3), "unknown task field 'num_obstacle'"),
        (lambda: multipick.make_env("pick", action_step_deg=-1), "action_step_deg=-1.0 is out of range"),
        (lambda: multipick.make_env("pick", tol=0), "tol=0.0 is out of range; allowed: > 0.0"),
        (lambda: multipick.make_env("pick", num_obstacles=65), "num_obstacles=65 is out of range; allowed: >= 0 and <= 64"),
        (lambda: multipick.make_env("dual", grid_rows=0), "grid_rows=0 is out of range"),
        (lambda: multipick.make_env("dual", num_bunches=10), "num_bunches=10 needs as many free cells"),
        (lambda: multipick.make_env("pick", target_radius=(2.0, 3.0)), "no reachable bunch found"),
        (lambda: multipick.make_env("dual", box_centre=(1.5, -1.5)), "out of the collector's reach"),
        (lambda: multipick.make_env("pick", tol="near"), "tol='near' must be a number"),
    ],
)  # fmt: skip
def test_a_bad_task_configuration_is_a_value_error(make, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        make()


def test_a_urdf_that_does_not_parse_or_is_not_a_serial_chain(tmp_path):
    (tmp_path / "broken.urdf").write_text("<robot name='x'><link name='a'></robot")
    with pytest.raises(ValueError, match="cannot build a serial chain to tool link 'a'"):
        Arm.from_urdf(tmp_path / "broken.urdf", tool_link="a")
    (tmp_path / "tree.urdf").write_text(TREE_URDF)
    with pytest.raises(ValueError, match=r"not a serial chain to 'upper': moving joints \['side_joint'\]"):
        Arm.from_urdf(tmp_path / "tree.urdf", tool_link="upper")
    with pytest.raises(ValueError, match="URDF file not found"):
        Arm.from_urdf(tmp_path / "missing.urdf", tool_link="a")


@pytest.mark.parametrize(
    "action, message",
    [(torch.zeros(3, 4), r"has shape \(3, 4\); expected \(2, 4\)"), (torch.zeros(2, 5), r"expected \(2, 4\)"),
     (torch.full((2, 4), float("nan")), "NaN or infinite"), (torch.full((2, 4), float("inf")), "NaN or infinite")],
)  # fmt: skip
def test_malformed_actions_are_rejected(action, message):
    env = multipick.make_vec_env("pick", num_envs=2, seed=0)
    q = env.world.q.clone()
    with pytest.raises(ValueError, match=message):
        env.step({"picker": action})
    assert torch.equal(env.world.q, q)  # nothing moved
    with pytest.raises(ValueError, match="actions lack agents"):
        multipick.make_vec_env("dual", num_envs=2).step({"picker": torch.zeros(2, 4)})
    single = multipick.make_env("pick", seed=0)
    single.reset()
    with pytest.raises(ValueError, match="NaN or infinite"):
        single.step({"picker": np.full(4, np.nan, dtype=np.float32)})


def test_out_of_range_actions_are_clipped():
    env = multipick.make_vec_env("pick", num_envs=2, seed=0, num_obstacles=0, min_obstacles=0)
    clipped = multipick.make_vec_env("pick", num_envs=2, seed=0, num_obstacles=0, min_obstacles=0)
    action = torch.tensor([[5.0, -7.0, 0.5, 1e6], [-2.0, 0.0, 3.0, -1.5]])
    env.step({"picker": action})
    clipped.step({"picker": action.clamp(-1.0, 1.0)})
    assert torch.equal(env.world.q, clipped.world.q)


# ---------------------------------------------------------------------- the command line
@pytest.mark.parametrize(
    "argv, message",
    [
        (["train", "--task", "harvest"], "unknown task 'harvest'"),
        (["train", "--set", "tol=0"], "tol=0.0 is out of range"),
        (["train", "--train", "mixed_precision=false"], "mixed_precision='false' must be True or False"),
        (["train", "--train", "final_std=low"], "final_std='low' must be a number"),
        (["train", "--task", "pick", "--train", "block_margin=0.01"], "block_margin=0.01 needs block_contacts"),
        (["train", "--train", "block_margin=0.2"], "block_margin=0.2 is out of range"),
        (["train", "--train", "action_distribution=beta"], "max_std=1.0 bounds a Gaussian's std and action_distribution=beta has none"),
        (["train", "--train", "action_distribution=laplace"], "action_distribution='laplace' is not allowed; allowed values: 'gaussian'"),
        (["train", "--set", "done_target=park"], "done_target='park' is not allowed; allowed values: 'home', 'stay'"),
        (["train", "--workers", "0"], "--workers=0 must be >= 1"),
        (["evaluate", "--checkpoint", "nowhere.pt"], "checkpoint 'nowhere.pt' does not exist"),
        (["replay", "nowhere.rrd", "--summary"], "no recording at nowhere.rrd"),
    ],
)  # fmt: skip
def test_bad_command_line_input_is_one_line_and_exit_status_2(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err and "Traceback" not in err


def test_damaged_foreign_or_mismatched_checkpoints_are_one_line(tmp_path, capsys):
    (tmp_path / "cut.pt").write_bytes(b"PK\x03\x04 half a checkpoint")
    torch.save({"weights": torch.zeros(3)}, tmp_path / "foreign.pt")
    for name, message in (("cut.pt", "is not a readable checkpoint: truncated, damaged or not a torch file"),
                          ("foreign.pt", "is not a multipick checkpoint")):  # fmt: skip
        assert main(["evaluate", "--checkpoint", str(tmp_path / name)]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and "\n" not in err


def test_foreign_and_truncated_recordings_are_one_line(tmp_path, capsys):
    (tmp_path / "foreign.rrd").write_bytes(b"GIF89a not a recording")
    (tmp_path / "cut.rrd").write_bytes(b"RRF2\x00\x29\x00\x00\x01\x02\x00\x00\x02\x00")
    for name, message in (("foreign.rrd", "is not a Rerun recording"), ("cut.rrd", "cut.rrd")):
        assert main(["replay", str(tmp_path / name), "--verify"]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and "\n" not in err
