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
    parser.add_argument(
        "--recording", action="store_true",
        help="instead: training env-steps/s of --task with and without recording at its default rate",
    )  # fmt: skip
    parser.add_argument(
        "--stages", action="store_true",
        help="instead: where a batched step's time goes (kinematics, distances, contacts, rewards, observations, resets)",
    )  # fmt: skip
    parser.add_argument(
        "--iterations", type=int, default=20, help="--recording: training iterations per measurement (default: 20)"
    )
    parser.add_argument("--repeats", type=int, default=2, help="--recording: measurements of each setting (default: 2)")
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
    if args.recording and args.stages:
        raise ValueError("--recording and --stages are two different measurements; pass one")
    if args.recording:
        return bench_recording(args, tasks)
    if args.stages:
        return bench_stages(args, tasks, worlds)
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


def bench_stages(args: argparse.Namespace, tasks: list[str], worlds: list[int]) -> int:
    """The stage breakdown of every (task, worlds), each in a fresh process."""
    from runners.bench_stages import format_stages, measure_stages

    context = multiprocessing.get_context("spawn")
    with context.Pool(1, maxtasksperchild=1) as pool:
        rows = [
            pool.apply(measure_stages, (task, count, args.obstacles, args.seconds, not args.eager, args.device))
            for task in tasks
            for count in worlds
        ]
    mode = "eager" if args.eager else "compiled"
    print(f"ms per step and share of it, {mode}, {args.obstacles} obstacle slots, random actions:")
    print(format_stages(rows))
    if args.json:
        write_json(args.json, {"tasks": tasks, "obstacles": args.obstacles, "device": args.device, "compiled": not args.eager,
                               "rows": rows})  # fmt: skip
    return 0


def bench_recording(args: argparse.Namespace, tasks: list[str]) -> int:
    """Training throughput with recording on (its default rate) and off, measured alternately, and
    the share of the recorded runs' wall time the recorder itself took (timed inside it)."""
    from multipick.training.config import TrainConfig

    if args.iterations < 2 or args.repeats < 1:
        raise ValueError(f"--iterations={args.iterations} must be >= 2 and --repeats={args.repeats} >= 1")
    every = TrainConfig().record_every
    context = multiprocessing.get_context("spawn")
    rows = []
    with context.Pool(1, maxtasksperchild=1) as pool:
        for task in tasks:
            runs: dict[int, list[dict]] = {every: [], 0: []}
            for _ in range(args.repeats):
                for record_every in (0, every):
                    runs[record_every].append(
                        pool.apply(measure_training, (task, record_every, args.iterations, not args.eager, args.threads))
                    )
            off = float(np.median([r["env_steps_per_s"] for r in runs[0]]))
            on = float(np.median([r["env_steps_per_s"] for r in runs[every]]))
            share = sum(r["recording_seconds"] for r in runs[every]) / sum(r["seconds"] for r in runs[every])
            rows.append({
                "task": task, "record_every": every, "env_steps_per_s_off": off, "env_steps_per_s_on": on,
                "slowdown": 1.0 - on / off, "recording_share": share,
                "episodes_recorded": sum(r["episodes_recorded"] for r in runs[every]), "runs_off": runs[0], "runs_on": runs[every],
            })  # fmt: skip
    print(f"training env-steps/s, median of {args.repeats} runs of {args.iterations} iterations each")
    print(f"{'task':<9}{'no recording':>14}{f'every {every} its':>16}{'slowdown':>10}{'recorder time':>15}{'episodes':>10}")
    for row in rows:
        print(
            f"{row['task']:<9}{row['env_steps_per_s_off']:>14,.0f}{row['env_steps_per_s_on']:>16,.0f}{row['slowdown']:>10.1%}"
            f"{row['recording_share']:>15.2%}{row['episodes_recorded']:>10}"
        )
    if args.json:
        write_json(args.json, {"iterations": args.iterations, "repeats": args.repeats, "compiled": not args.eager, "rows": rows})
    return 0


def measure_training(task: str, record_every: int, iterations: int, compile: bool, threads: int | None = None) -> dict:
    """A training run on its defaults, recording every ``record_every`` iterations (0: never):
    env-steps/s, wall seconds, and the seconds spent recording."""
    import tempfile

    from multipick.recording.training import training_recorder
    from multipick.training.config import TrainConfig
    from multipick.training.run import run_training

    if threads is not None:
        torch.set_num_threads(threads)
    recorders = []

    def keep(*args):
        recorder = training_recorder(*args)
        recorders.append(recorder)
        return recorder

    with tempfile.TemporaryDirectory() as root:
        config = TrainConfig(
            task=task, iterations=iterations, minutes=None, compile_env=compile, record_every=record_every,
            validation_episodes=0, save_interval=10 * iterations, log_root=root, run_name="bench",
        )  # fmt: skip
        summary = run_training(config, quiet=True, observer_factory=keep)
    recorder = recorders[0]
    return {
        "env_steps_per_s": summary["env_steps_per_second"],
        "seconds": summary["seconds"],
        "recording_seconds": 0.0 if recorder is None else recorder.seconds,
        "episodes_recorded": 0 if recorder is None else recorder.episodes_written,
    }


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
