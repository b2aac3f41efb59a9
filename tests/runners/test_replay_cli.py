"""Recordings end to end: training with two workers, evaluate and play ``--record``, and ``multipick replay``."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from multipick.recording.reader import read_episodes, recording_files
from runners.cli import main

pytestmark = pytest.mark.long

# Dual episodes short enough to end inside a tiny run, recorded at every iteration
SHORT_DUAL = ["--task", "dual", "--set", "max_steps=12", "--eager", "--envs-per-worker", "4", "--record-every", "1",
              "--train", "steps_per_env=8", "--train", "hidden_dims=(16,16)", "--train", "validation_episodes=4"]  # fmt: skip


@pytest.fixture(scope="module")
def two_worker_run(tmp_path_factory):
    """A 2-worker gloo run through the launcher, recording both workers."""
    root = tmp_path_factory.mktemp("logs")
    argv = [sys.executable, "-m", "runners.cli", "train", "--workers", "2", "--iterations", "3", *SHORT_DUAL,
            "--log-root", str(root), "--run", "recorded"]  # fmt: skip
    done = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    return root / "recorded"


def test_every_worker_writes_its_own_recording_under_one_recording_id(two_worker_run):
    import rerun.chunk as rrc

    files = recording_files(two_worker_run)
    assert [f.name for f in files] == ["worker-0.rrd", "worker-1.rrd"]
    ids = {rrc.RrdReader(f).recordings()[0].recording_id for f in files}
    assert len(ids) == 1  # the viewer merges them into one run
    episodes = read_episodes(files)
    roots = {e.root for e in episodes}
    assert {"/worker-0/world-0", "/worker-1/world-0"} <= roots
    assert all(e.agents == ("picker", "collector") and e.reward_terms.shape[1:] == (2, 5) for e in episodes)
    assert all(e.source["kind"] == "training" and e.iteration is not None for e in episodes)
    # rank 0 logs the training curves on the iteration timeline
    table = rrc.RrdReader(files[0]).stream().collect().reader(index="iteration").to_pandas()
    assert {"/training/success_rate:Scalars:scalars", "/training/reward/collector/goal:Scalars:scalars",
            "/training/loss/value:Scalars:scalars"} <= set(table.columns)  # fmt: skip


def test_replay_summary_and_verify_on_a_training_run(two_worker_run, tmp_path, capsys):
    assert main(["replay", str(two_worker_run), "--summary", "--json", str(tmp_path / "s.json")]) == 0
    summary = json.loads((tmp_path / "s.json").read_text())
    episodes = read_episodes(recording_files(two_worker_run))
    assert len(summary["episodes"]) == len(episodes)
    for row, episode in zip(summary["episodes"], episodes):
        for agent in episode.agents:  # the summed recorded steps equal the environment's episode sums
            for term in ("goal", "obstacle", "time", "collision", "team"):
                assert row["agents"][agent][term] == pytest.approx(episode.result[f"{agent}.{term}"], rel=1e-5, abs=1e-4)
    assert "episodes in 2 file(s)" in capsys.readouterr().out
    assert main(["replay", str(two_worker_run), "--verify"]) == 0
    assert "every reward term matches the recording exactly" in capsys.readouterr().out


def test_rerun_accepts_the_files(two_worker_run):
    rerun = shutil.which("rerun") or pytest.skip("the rerun executable is not on PATH")
    done = subprocess.run([rerun, "rrd", "verify", *map(str, recording_files(two_worker_run))],
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    assert "2 files verified without error" in done.stdout + done.stderr


def test_resuming_a_run_never_overwrites_its_recordings(tmp_path):
    argv = ["train", "--iterations", "1", *SHORT_DUAL, "--log-root", str(tmp_path), "--run", "again", "--quiet"]
    assert main(argv) == 0
    first = (tmp_path / "again" / "recordings" / "worker-0.rrd").read_bytes()
    assert main(["train", "--resume", str(tmp_path / "again"), "--iterations", "2", "--quiet"]) == 0
    files = [f.name for f in recording_files(tmp_path / "again")]
    assert files == ["worker-0.1.rrd", "worker-0.rrd"]
    assert (tmp_path / "again" / "recordings" / "worker-0.rrd").read_bytes() == first
    later = read_episodes([tmp_path / "again" / "recordings" / "worker-0.1.rrd"])
    assert later and min(e.first_step for e in later) >= 8  # the step timeline counts on after the resume


def test_evaluate_and_play_record_and_replay_verifies_them(tmp_path, capsys):
    assert main(["train", "--iterations", "1", *SHORT_DUAL, "--log-root", str(tmp_path), "--run", "policy", "--quiet"]) == 0
    evaluated = tmp_path / "evaluate.rrd"
    argv = ["evaluate", "--checkpoint", str(tmp_path / "policy"), "--episodes", "6", "--record", str(evaluated),
            "--record-episodes", "4"]  # fmt: skip
    assert main(argv) == 0
    assert "recorded 4 episodes" in capsys.readouterr().out
    played = tmp_path / "play.rrd"
    assert main(["play", "--random", "--task", "pick", "--set", "max_steps=30", "--episodes", "3", "--record", str(played)]) == 0
    assert main(["replay", str(evaluated), str(played), "--verify", "--json", str(tmp_path / "v.json")]) == 0
    result = json.loads((tmp_path / "v.json").read_text())
    assert result["passed"] and result["episodes"] == 7


def test_replay_verify_fails_on_a_tampered_recording(tmp_path, capsys):
    import numpy as np
    import torch

    import multipick
    from multipick.env.episodes import run_episodes
    from multipick.recording.episodes import EpisodeRecorder
    from multipick.recording.writer import RecordingWriter

    env = multipick.make_vec_env("pick", num_envs=2, seed=5, max_steps=20)
    env.autoreset = False
    writer = RecordingWriter(tmp_path / "tampered.rrd", "t", {"kind": "play", "task": "pick", "overrides": {"max_steps": 20}},
                             env.world, env.agents)  # fmt: skip

    def tamper_and_write(episode):
        if episode.world == 1:
            episode.reward_terms[7, 0, 2] = np.float32(episode.reward_terms[7, 0, 2] * 1.001)  # the time term of step 8
        writer.write_episode(episode, sequential=True)

    EpisodeRecorder(env, tamper_and_write).arm([0, 1])
    run_episodes(env, lambda obs: {"picker": torch.full((2, 4), 0.3)})
    writer.close()
    assert main(["replay", str(tmp_path / "tampered.rrd"), "--verify"]) == 1
    out = capsys.readouterr().out
    assert "step 8: picker time recorded" in out and "1 of 2 episodes do not match" in out


def test_ctrl_c_during_training_leaves_a_readable_recording(tmp_path):
    argv = [sys.executable, "-m", "runners.cli", "train", "--minutes", "5", *SHORT_DUAL, "--log-root", str(tmp_path),
            "--run", "stopped"]  # fmt: skip
    process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    log = tmp_path / "stopped" / "train.log"
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline and not (log.is_file() and log.read_text().count("Learning iteration") >= 2):
        time.sleep(0.2)
    os.killpg(process.pid, signal.SIGINT)
    _, err = process.communicate(timeout=180)
    assert process.returncode == 0, err[-2000:]
    episodes = read_episodes(recording_files(tmp_path / "stopped"))
    assert episodes and all(e.result["outcome"] in ("success", "collision", "timeout") for e in episodes)
    import rerun.chunk as rrc  # the file was closed properly: it has its footer

    assert rrc.RrdReader(tmp_path / "stopped" / "recordings" / "worker-0.rrd").recordings()


@pytest.mark.parametrize(
    "content, message",
    [(b"not a recording", "is not a Rerun recording"), (b"RRF2\x00\x29\x00\x00\x01\x02\x00\x00" + b"\x02" + b"\x00" * 20, "")],
)
def test_replay_of_a_foreign_or_truncated_file_is_one_clear_line(tmp_path, capsys, content, message):
    path = tmp_path / "bad.rrd"
    path.write_bytes(content)
    assert main(["replay", str(path), "--summary"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("multipick replay: error: ") and message in err and "\n" not in err


def test_replay_without_a_display_points_to_the_web_viewer(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    path = tmp_path / "x.rrd"
    path.write_bytes(b"RRF2")
    if not sys.platform.startswith("linux"):
        pytest.skip("display detection is Linux-only")
    assert main(["replay", str(path)]) == 2
    assert "pass --web" in capsys.readouterr().err


def test_replay_web_runs_the_rerun_web_viewer():
    from runners.replay import viewer_command

    command = viewer_command([Path("a.rrd"), Path("b.rrd")], web=True, port=9123)
    assert command[-5:] == ["a.rrd", "b.rrd", "--web-viewer", "--web-viewer-port", "9123"]
