"""``multipick bench``: steps per second of the batched world and of the single-world PettingZoo loop."""

from __future__ import annotations

import argparse
import json
import multiprocessing
import time

import numpy as np
import torch

import multipick

DEFAULT_WORLDS = (1, 64, 1024, 4096)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The command's options."""
    parser.add_argument("--task", default="dual,pick", help="comma-separated tasks to step (default: dual,pick)")
    parser.add_argument(
        "--worlds", default=",".join(map(str, DEFAULT_WORLDS)), help="comma-separated batch sizes (default: 1,64,1024,4096)"
    )
    parser.add_argument("--obstacles", type=int, default=6, help="obstacle slots per world (default: 6)")
    parser.add_argument("--seconds", type=float, default=3.0, help="timed seconds per measurement (default: 3)")
    parser.add_argument("--device", default="cpu", help="torch device (default: cpu)")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    parser.add_argument(
        "--eager", action="store_true", help="step the batched world without torch.compile (compiled by default)"
    )
    parser.add_argument("--json", metavar="PATH", help="also write the results as JSON to PATH")


def run(args: argparse.Namespace) -> int:
    """Measures every configuration and prints a table."""
    try:
        worlds = [int(w) for w in args.worlds.split(",") if w.strip()]
    except ValueError:
        raise ValueError(f"--worlds={args.worlds!r} must be comma-separated integers, e.g. 1,64,1024") from None
    if not worlds or min(worlds) < 1:
        raise ValueError(f"--worlds={args.worlds!r} must list batch sizes >= 1")
    if args.seconds <= 0:
        raise ValueError(f"--seconds={args.seconds} must be > 0")
    if args.threads is not None and args.threads < 1:
        raise ValueError(f"--threads={args.threads} must be >= 1")
    tasks = [t.strip() for t in args.task.split(",") if t.strip()]
    if not tasks:
        raise ValueError(f"--task={args.task!r} must name at least one task")
    # Check the tasks, device and obstacle count here, before any worker process starts
    for task in tasks:
        multipick.make_vec_env(task, num_envs=1, device=args.device, num_obstacles=args.obstacles)
    # Each configuration runs in a fresh process, as a training run would: compiled kernels and
    # memory of one measurement do not weigh on the next.
    context = multiprocessing.get_context("spawn")
    rows = []
    with context.Pool(1, maxtasksperchild=1) as pool:
        for task in tasks:
            single = pool.apply(measure_single, (task, args.obstacles, args.seconds, args.threads))
            batched = [
                pool.apply(measure_batched, (task, count, args.obstacles, args.seconds, args.device, not args.eager, args.threads))
                for count in worlds
            ]
            for row in [single, *batched]:
                row["task"] = task
                row["speedup_vs_single"] = row["agent_steps_per_s"] / single["agent_steps_per_s"]
                rows.append(row)
    print(f"{'task':<9}{'mode':<12}{'worlds':>8}{'agents':>8}{'env-steps/s':>14}{'agent-steps/s':>15}{'x single':>10}")
    for row in rows:
        print(
            f"{row['task']:<9}{row['mode']:<12}{row['worlds']:>8}{row['agents']:>8}{row['env_steps_per_s']:>14,.0f}"
            f"{row['agent_steps_per_s']:>15,.0f}{row['speedup_vs_single']:>10.1f}"
        )
    result = {
        "tasks": tasks,
        "obstacles": args.obstacles,
        "device": args.device,
        "threads": args.threads if args.threads is not None else torch.get_num_threads(),
        "compiled": not args.eager,
        "seconds_per_measurement": args.seconds,
        "rows": rows,
    }
    if args.json:
        write_json(args.json, result)
    return 0


def measure_batched(
    task: str, worlds: int, obstacles: int, seconds: float, device: str, compile: bool, threads: int | None = None
) -> dict:
    """Random-action steps of ``worlds`` batched worlds (finished worlds reset in place, as in training)."""
    if threads is not None:
        torch.set_num_threads(threads)
    env = multipick.make_vec_env(task, num_envs=worlds, device=device, seed=0, compile=compile, num_obstacles=obstacles)
    generator = torch.Generator(device="cpu").manual_seed(0)
    pool = [
        {agent: (torch.rand(worlds, env.action_dim, generator=generator) * 2 - 1).to(device) for agent in env.agents}
        for _ in range(16)
    ]
    env.reset()
    for i in range(30):  # warm-up: compiles the step and the reset for the shapes they meet
        env.step(pool[i % len(pool)])
    steps, start = 0, time.perf_counter()
    while True:
        env.step(pool[steps % len(pool)])
        steps += 1
        elapsed = time.perf_counter() - start
        if elapsed >= seconds and steps >= 3:
            break
    rate = steps * worlds / elapsed
    return {
        "mode": "compiled" if compile else "batched",
        "worlds": worlds,
        "agents": len(env.agents),
        "env_steps_per_s": rate,
        "agent_steps_per_s": rate * len(env.agents),
    }


def measure_single(task: str, obstacles: int, seconds: float, threads: int | None = None) -> dict:
    """The single-world PettingZoo loop with numpy actions, resetting after each episode."""
    if threads is not None:
        torch.set_num_threads(threads)
    env = multipick.make_env(task, seed=0, num_obstacles=obstacles)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    steps, start = 0, time.perf_counter()
    while True:
        actions = {agent: rng.uniform(-1, 1, env.action_space(agent).shape).astype(np.float32) for agent in env.agents}
        env.step(actions)
        steps += 1
        if not env.agents:
            env.reset()
        elapsed = time.perf_counter() - start
        if elapsed >= seconds and steps >= 3:
            break
    rate = steps / elapsed
    agents = len(env.possible_agents)
    return {"mode": "pettingzoo", "worlds": 1, "agents": agents, "env_steps_per_s": rate, "agent_steps_per_s": rate * agents}


def write_json(path: str, result: dict) -> None:
    """Writes JSON atomically (a temporary file renamed over the target)."""
    from pathlib import Path

    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    temporary = target.with_suffix(target.suffix + ".tmp")
    temporary.write_text(json.dumps(result, indent=2) + "\n")
    temporary.replace(target)
    print(f"wrote {target}")
