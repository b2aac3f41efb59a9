"""End-to-end training throughput: ``multipick bench --training``.

Each measurement is a real ``multipick train`` run in its own process (one rollout worker, or two
through ``torch.distributed`` with the worlds split between them), on the task's own training
defaults (or the ``--train`` fields given), without validation or recording. Its ``progress.json`` gives every iteration's collect
and update time; the first ``SKIPPED_ITERATIONS`` are left out (they compile the worlds' kernels).

Beside each run's rates stands the arithmetic of its networks, read from the run's last checkpoint:
the floating-point operations of the dense layers per agent-step (the rollout's policy and value
passes and the update's passes forward and back) and the rate the update achieved. The floor of a
task's iteration on this machine is then timed from the same matrix products alone
(``network_floor``): the time an iteration would take if the worlds, the optimiser, PPO's
bookkeeping and the activations cost nothing, and so the most agent-steps/s its networks allow.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from multipick.training.checkpoint import read_checkpoint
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
        layers = network_layers(read_checkpoint(summary["checkpoint"]))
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
        "layers": layers,
        "network_flop_per_agent_step": network_flop_per_row(layers, config["learning_epochs"]),
        "update_gflops": update_flop_per_row(layers, config["learning_epochs"]) * rows_per_iteration(config, agents, workers)
        / update / 1e9,
    }  # fmt: skip


# ------------------------------------------------------------------ the networks' arithmetic
def network_layers(checkpoint: dict) -> dict[str, list[tuple[int, int]]]:
    """``(inputs, outputs)`` of every dense layer of a checkpoint's actor and critic, in order
    (a per-role model lists each role's network: every row runs through all of them)."""
    layers = {}
    for model in ("actor", "critic"):
        state = checkpoint[f"{model}_state_dict"]
        layers[model] = [
            (int(w.shape[1]), int(w.shape[0]))
            for name, w in state.items()
            if name.endswith(".weight") and w.dim() == 2 and "normalizer" not in name
        ]
    return layers


def forward_flop_per_row(layers: dict[str, list[tuple[int, int]]]) -> int:
    """Operations of one row's forward pass through the actor and the critic (a multiply-add is two)."""
    return sum(2 * i * o for model in layers.values() for i, o in model)


def update_flop_per_row(layers: dict[str, list[tuple[int, int]]], learning_epochs: int) -> int:
    """Operations of the update per agent-step: per pass, each layer's forward product, its weights'
    gradient and (past the first layer, whose input needs none) its input's gradient."""
    per_pass = sum(2 * i * o * (3 if k else 2) for model in layers.values() for k, (i, o) in enumerate(model))
    return learning_epochs * per_pass


def network_flop_per_row(layers: dict[str, list[tuple[int, int]]], learning_epochs: int) -> int:
    """Operations per agent-step of training: the rollout's policy and value passes and the update's."""
    return forward_flop_per_row(layers) + update_flop_per_row(layers, learning_epochs)


def rows_per_iteration(config: dict, agents: int, workers: int) -> int:
    """Agent-steps collected in one iteration by all the workers of a run (its ``config.json``)."""
    return config["envs_per_worker"] * workers * agents * config["steps_per_env"]


def network_floor(row: dict, device: str = "cpu", seconds: float = 0.05) -> dict:
    """The dense matrix products of one iteration of the row's worker alone, timed on ``device`` in
    the run's precisions: the rollout's forward products (one step's rows at a time) and each
    mini-batch's products forward and back. Returns the seconds of one iteration, the agent-steps/s
    they allow and the GFLOP/s of the products. ``seconds``: time spent on each product shape."""
    rows = row["envs_per_worker"] * row["agents"]
    batch = rows * row["steps_per_env"] // row["mini_batches"]
    update = torch.bfloat16 if row["mixed_precision"] else torch.float32
    rollout = torch.bfloat16 if row.get("rollout_bfloat16") else torch.float32
    timed: dict[tuple, float] = {}  # each shape and precision timed once (the two hidden layers share theirs)

    def product(m: int, k: int, n: int, dtype: torch.dtype) -> float:
        if (m, k, n, dtype) not in timed:
            timed[(m, k, n, dtype)] = _product_seconds(m, k, n, dtype, device, seconds)
        return timed[(m, k, n, dtype)]

    spent = 0.0
    for model in row["layers"].values():
        for k, (i, o) in enumerate(model):
            spent += row["steps_per_env"] * product(rows, i, o, rollout)  # the rollout's forward
            per_pass = product(batch, i, o, update) + product(o, batch, i, update)  # forward, the weights' gradient
            if k:  # the input's gradient, which the first layer does not need
                per_pass += product(batch, o, i, update)
            spent += row["learning_epochs"] * row["mini_batches"] * per_pass
    agent_steps = rows_per_iteration(row, row["agents"], workers=1)  # this worker's
    return {
        "seconds": spent, "agent_steps_per_s": agent_steps / spent,
        "gflops": network_flop_per_row(row["layers"], row["learning_epochs"]) * agent_steps / spent / 1e9,
    }  # fmt: skip


def _product_seconds(m: int, k: int, n: int, dtype: torch.dtype, device: str, seconds: float) -> float:
    """Seconds of one ``(m, k) @ (k, n)`` matrix product in ``dtype`` on ``device``, timed for ``seconds`` at least."""
    generator = torch.Generator().manual_seed(0)
    a = torch.randn(m, k, generator=generator).to(device, dtype)
    b = torch.randn(k, n, generator=generator).to(device, dtype)
    out = torch.empty(m, n, dtype=dtype, device=device)
    sync = torch.cuda.synchronize if torch.device(device).type == "cuda" else (lambda: None)
    torch.mm(a, b, out=out)  # warm-up
    sync()
    calls, start = 0, time.perf_counter()
    while True:
        torch.mm(a, b, out=out)
        calls += 1
        sync()
        elapsed = time.perf_counter() - start
        if elapsed >= seconds and calls >= 3:
            return elapsed / calls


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
    rows, floors = [], {}
    for (task, workers), measured in runs.items():
        ranked = sorted(measured, key=lambda r: r["agent_steps_per_s"])
        row = {**ranked[len(ranked) // 2], "runs": [r["agent_steps_per_s"] for r in measured]}
        if task not in floors:  # the first worker count's run: every row of a task shares its networks and rows
            floors[task] = network_floor(row, device)
        rows.append({**row, "network_floor": floors[task]})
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
    for task, floor in floors.items():
        row = next(r for r in rows if r["task"] == task)
        print(
            f"{task}: {row['network_flop_per_agent_step'] / 1e6:.2f} MFLOP of dense layers per agent-step; the update ran at "
            f"{row['update_gflops']:.0f} GFLOP/s. Their matrix products alone: {floor['seconds']:.2f} s an iteration of "
            f"{row['envs_per_worker'] * row['workers']} worlds ({floor['gflops']:.0f} GFLOP/s), at most "
            f"{floor['agent_steps_per_s']:,.0f} agent-steps/s however fast the worlds"
        )
    return rows
