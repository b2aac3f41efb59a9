"""Rollout workers through torch.distributed on CPU (gloo): replicas stay identical, the launcher works."""

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from multipick.training.checkpoint import read_checkpoint

pytestmark = pytest.mark.long


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("imitation", [False, True])
def test_two_gloo_workers_hold_identical_parameters_after_updates(tmp_path, imitation):
    # Two processes as torchrun would start them; each saves the networks it ends with. With shield
    # imitation, rank 0 also labels every row of its rollout (rank 1 only its touching mean moves,
    # likely none): the workers fit different numbers of labels and must still agree.
    script = """
import os, sys, torch
from multipick.training.config import TrainConfig
from multipick.training.run import run_training
from multipick.training import runner

captured = {}
original = runner.MultipickRunner.train

def train_and_keep(self, *args, **kwargs):
    result = original(self, *args, **kwargs)
    captured["actor"] = {k: v.clone() for k, v in self.alg.actor.state_dict().items()}
    captured["critic"] = {k: v.clone() for k, v in self.alg.critic.state_dict().items()}
    captured["first_world_seed"] = int(self.env.env.world.world_seed[0])
    captured["return_scale"] = self.return_scale.state()
    return result

runner.MultipickRunner.train = train_and_keep
imitation = sys.argv[2] == "True"
if imitation and os.environ["RANK"] == "0":
    from multipick.training.shield_imitation import ShieldImitation
    label = ShieldImitation.label

    def label_all(self, obs, mean):
        label(self, obs, mean)
        self._keep(obs, torch.zeros_like(mean))

    ShieldImitation.label = label_all
config = TrainConfig(imitate_shield=1.0 if imitation else 0.0, scale_rewards=True, advantages_per_role=True, task="dual", envs_per_worker=6, iterations=2, minutes=None, steps_per_env=6, hidden_dims=(16, 16),
                     learning_epochs=2, mini_batches=2, compile_env=False, compile_networks=False, log_root=sys.argv[1], run_name="ranks",
                     validation_episodes=8)
run_training(config, quiet=True)
torch.save(captured, os.path.join(sys.argv[1], f"rank{os.environ['RANK']}.pt"))
"""
    port = str(free_port())
    processes = []
    for rank in range(2):
        env = dict(os.environ, WORLD_SIZE="2", RANK=str(rank), LOCAL_RANK=str(rank), LOCAL_WORLD_SIZE="2",
                   MASTER_ADDR="127.0.0.1", MASTER_PORT=port, OMP_NUM_THREADS="1")  # fmt: skip
        processes.append(subprocess.Popen([sys.executable, "-c", script, str(tmp_path), str(imitation)], env=env))
    assert [p.wait(timeout=300) for p in processes] == [0, 0]
    rank0, rank1 = (torch.load(tmp_path / f"rank{r}.pt", weights_only=True) for r in range(2))
    assert rank0["first_world_seed"] != rank1["first_world_seed"]  # each worker steps its own worlds
    for model in ("actor", "critic"):
        for key, value in rank0[model].items():
            assert torch.equal(value, rank1[model][key]), f"{model}.{key} differs between the ranks"
    # The normaliser saw both workers' data, and training moved the networks away from the start
    assert int(rank0["actor"]["obs_normalizer.count"]) == 2 * 2 * 6 * 6 * 2
    # The reward factor too: both workers' returns (two rollouts of 6 steps of 12 rows each), the same on both ranks
    assert int(rank0["return_scale"]["count"]) == 2 * 2 * 6 * 12
    assert all(torch.equal(value, rank1["return_scale"][name]) for name, value in rank0["return_scale"].items())
    checkpoint = read_checkpoint(tmp_path / "ranks" / "model_2.pt")
    assert checkpoint["infos"]["workers"] == 2 and checkpoint["infos"]["workers_identical"]


def test_train_command_launches_two_workers(tmp_path):
    argv = [sys.executable, "-m", "runners.cli", "train", "--task", "pick", "--workers", "2", "--envs-per-worker", "8",
            "--iterations", "2", "--eager", "--train", "steps_per_env=6", "--train", "hidden_dims=(16,16)",
            "--train", "validation_episodes=8", "--train", "late_world_factor=2",
            "--log-root", str(tmp_path), "--run", "launched"]  # fmt: skip
    done = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "policy: " in done.stdout and done.stdout.count("training done") == 1
    assert "from iteration 1: 16 worlds per worker" in done.stdout  # both workers went on to the late phase together
    summary = json.loads((tmp_path / "launched" / "summary.json").read_text())
    assert summary["iterations"] == 2
    assert Path(summary["checkpoint"]).name == "model_2.pt"


def test_ctrl_c_stops_every_worker_after_its_iteration_with_a_checkpoint(tmp_path):
    import signal
    import time

    argv = [sys.executable, "-m", "runners.cli", "train", "--task", "pick", "--workers", "2", "--envs-per-worker", "8",
            "--minutes", "5", "--eager", "--train", "steps_per_env=4", "--train", "hidden_dims=(16,16)",
            "--train", "validation_episodes=8", "--log-root", str(tmp_path), "--run", "interrupted"]  # fmt: skip
    # A terminal's Ctrl-C goes to the whole process group: the launcher and both workers
    process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    log = tmp_path / "interrupted" / "train.log"
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline and not (log.is_file() and "Learning iteration" in log.read_text()):
        time.sleep(0.2)
    os.killpg(process.pid, signal.SIGINT)
    out, err = process.communicate(timeout=180)
    assert process.returncode == 0, err[-2000:]
    assert "stopped early" in out
    summary = json.loads((tmp_path / "interrupted" / "summary.json").read_text())
    assert summary["stopped"] is True and Path(summary["checkpoint"]).is_file()
    assert read_checkpoint(summary["checkpoint"])["infos"]["workers_identical"]


def test_a_killed_worker_makes_the_launcher_restart_the_group_from_the_last_checkpoint(tmp_path):
    import signal
    import time

    argv = [sys.executable, "-m", "runners.cli", "train", "--task", "pick", "--workers", "2", "--envs-per-worker", "8",
            "--iterations", "15", "--eager", "--max-restarts", "1", "--train", "steps_per_env=4",
            "--train", "hidden_dims=(16,16)", "--train", "validation_episodes=4", "--train", "save_interval=3",
            "--log-root", str(tmp_path), "--run", "restarted", "--quiet"]  # fmt: skip
    err_file = open(tmp_path / "stderr.txt", "w")  # noqa: SIM115 - read back after the launcher exits
    process = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=err_file, text=True, start_new_session=True)
    run_dir = tmp_path / "restarted"
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline and not (run_dir / "model_6.pt").is_file():
        time.sleep(0.1)
    launch = str(run_dir / "launch.json")  # on the workers' command lines (not on the launcher's): this run's workers only
    workers = subprocess.run(["pgrep", "-f", "--", launch], capture_output=True, text=True).stdout.split()
    assert len(workers) == 2, workers
    os.kill(int(workers[-1]), signal.SIGKILL)  # one worker dies mid-run
    try:
        process.wait(timeout=240)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
        err_file.close()
    err = (tmp_path / "stderr.txt").read_text()
    assert process.returncode == 0, err[-3000:]
    assert "workers restarted (1): resuming" in err
    restarted_from = int(err.split("resuming")[1].split("from iteration")[1].split()[0])
    assert restarted_from >= 6  # at most one checkpoint interval lost
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["iterations"] == 15 and Path(summary["checkpoint"]).name == "model_15.pt"
    assert read_checkpoint(run_dir / "model_15.pt")["infos"]["workers_identical"]
