"""End-to-end training throughput: ``multipick bench --training``.

Each measurement is a real ``multipick train`` run in its own process (one rollout worker, or two
through ``torch.distributed`` with the worlds split between them), on the task's own training
defaults (or the ``--train`` fields given), without validation or recording. Its ``progress.json`` gives every iteration's collect
and update time; the first ``SKIPPED_ITERATIONS`` are left out (they compile the worlds' kernels).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from multipick.training.config import TrainConfig
from runners.train import apply_task_defaults, training_fields
from tasks import make_task

SKIPPED_ITERATIONS = 2
"""Iterations at the start of a run that are not timed (kernel compilation, first scene draws)."""
WORKER_COUNTS = (1, 2)
"""Rollout worker counts measured, every one with the same worlds in all."""
BENCH_FIELDS = {
    "task", "envs_per_worker", "iterations", "minutes", "device", "compile_env", "validation_episodes",
    "save_interval", "record_every", "log_root", "run_name",
}  # fmt: skip
"""Training fields the measurement sets itself, which ``--train`` may not change."""


def default_training_worlds(task: str) -> int:
    """The worlds one worker of a plain ``multipick train --task TASK`` steps (its task's training defaults)."""
    agents = len(make_task(task).config.agents)
    return apply_task_defaults(TrainConfig(task=task)).worlds_per_worker(agents)


def measure_training_run(
    task: str, workers: int, iterations: int, device: str, compile: bool, train: list[str] = (),
    rows: int | None = None,
) -> dict:
    """One ``multipick train`` run of ``iterations`` (besides the skipped ones) on ``workers`` workers
    sharing ``rows`` training rows (None: those of one worker on the task's defaults): medians per
    iteration and agent-steps/s. ``train``: ``FIELD=VALUE`` training fields of the run, checked by
    ``check_train_fields``."""
    agents = len(make_task(task).config.agents)
    worlds = default_training_worlds(task) if rows is None else max(1, rows // agents)
    with tempfile.TemporaryDirectory() as root:
        command = [
            sys.executable, "-m", "runners.cli", "train", "--task", task, "--workers", str(workers),
            "--envs-per-worker", str(max(1, worlds // workers)), "--iterations", str(iterations + SKIPPED_ITERATIONS),
            "--device", device, "--log-root", root, "--run", "bench", "--record-every", "0", "--quiet",
            *[option for field in train for option in ("--train", field)],
            "--train", "validation_episodes=0", "--train", f"save_interval={10 * (iterations + SKIPPED_ITERATIONS)}",
        ]  # fmt: skip
        if not compile:
            command.append("--eager")
        done = subprocess.run(command, capture_output=True, text=True)
        if done.returncode != 0:
            tail = (done.stderr or done.stdout).strip().splitlines()[-1:] or ["no output"]
            raise RuntimeError(f"multipick train --workers {workers} failed: {tail[0]}")
        history = json.loads((Path(root) / "bench" / "progress.json").read_text())
        config = json.loads((Path(root) / "bench" / "config.json").read_text())
        summary = json.loads((Path(root) / "bench" / "summary.json").read_text())
    timed = history[SKIPPED_ITERATIONS:] or history
    collect = float(np.median([r["collect_seconds"] for r in timed]))
    update = float(np.median([r["update_seconds"] for r in timed]))
    env_steps = float(np.median([r["env_steps_per_second"] for r in timed]))
    return {
        "task": task, "workers": workers, "envs_per_worker": config["envs_per_worker"], "agents": agents,
        "steps_per_env": config["steps_per_env"], "iterations_timed": len(timed),
        "collect_seconds": collect, "update_seconds": update, "env_steps_per_s": env_steps,
        "agent_steps_per_s": env_steps * agents, "update_share": update / (collect + update),
        "mixed_precision": summary["update_bfloat16"], "rollout_bfloat16": config.get("rollout_bfloat16", False),
        "compile_networks": config.get("compile_networks", False),
        "learning_epochs": config["learning_epochs"],
        "mini_batches": config["mini_batches"],
    }  # fmt: skip


def check_train_fields(train: list[str]) -> None:
    """Raises ``ValueError`` for a ``FIELD=VALUE`` that is no training field, has the wrong type, or is
    one the measurement fixes itself (its budget, worlds, device and the switched-off validation and
    checkpoints)."""
    fixed = sorted(set(training_fields(list(train))) & BENCH_FIELDS)
    if fixed:
        raise ValueError(f"--train {fixed[0]}=... is set by the measurement itself; allowed: the other training fields")


def bench_training(
    tasks: list[str], iterations: int, repeats: int, device: str, compile: bool, train: list[str] = ()
) -> list[dict]:
    """Every task on every worker count, ``repeats`` runs each (alternating); a row per task and
    worker count with the median run's figures (by agent-steps/s) and every run's. ``train``: training
    fields of every run (``FIELD=VALUE``), checked once before the first run."""
    check_train_fields(train)
    runs: dict[tuple[str, int], list[dict]] = {}
    for _ in range(repeats):
        for task in tasks:
            for workers in WORKER_COUNTS:
                runs.setdefault((task, workers), []).append(measure_training_run(task, workers, iterations, device, compile, train))
    rows = []
    for (task, workers), measured in runs.items():
        ranked = sorted(measured, key=lambda r: r["agent_steps_per_s"])
        rows.append({**ranked[len(ranked) // 2], "runs": [r["agent_steps_per_s"] for r in measured]})
    settings = f", --train {' '.join(train)}" if train else ""
    print(f"end-to-end training (collect + update), median of {repeats} runs of {iterations} timed iterations{settings}")
    print(
        f"{'task':<9}{'workers':>8}{'worlds/worker':>15}{'env-steps/s':>13}{'agent-steps/s':>15}"
        f"{'collect s':>11}{'update s':>10}{'update share':>14}"
    )
    for row in rows:
        print(
            f"{row['task']:<9}{row['workers']:>8}{row['envs_per_worker']:>15}{row['env_steps_per_s']:>13,.0f}"
            f"{row['agent_steps_per_s']:>15,.0f}{row['collect_seconds']:>11.2f}{row['update_seconds']:>10.2f}"
            f"{row['update_share']:>14.0%}"
        )
    return rows
