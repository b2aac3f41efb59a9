"""``multipick bench``: steps per second of the batched world and of the single-world PettingZoo loop."""

from __future__ import annotations

import argparse
import contextlib
import json
import multiprocessing
import os
import platform
import time
from pathlib import Path
from typing import Callable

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
    parser.add_argument(
        "--obstacles", default="6", help="comma-separated obstacle slots per world, e.g. 0,6,12 (default: 6)"
    )
    parser.add_argument("--plot", metavar="PATH.png", help="also draw ms per step against worlds (one line per task and slots)")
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
        "--training", action="store_true",
        help="instead: end-to-end training agent-steps/s (collect + update) of --task, one worker and two",
    )  # fmt: skip
    parser.add_argument(
        "--iterations", type=int, default=20,
        help="--recording, --training: training iterations per measurement (default: 20)",
    )  # fmt: skip
    parser.add_argument(
        "--repeats", type=int, default=2, help="--recording, --training: measurements of each setting (default: 2)"
    )
    parser.add_argument(
        "--train", action="append", default=[], metavar="FIELD=VALUE",
        help="--training: a training field of the measured runs, e.g. --train learning_epochs=4 (default: the task's own)",
    )  # fmt: skip
    parser.add_argument("--json", metavar="PATH", help="also write the results as JSON to PATH")


def machine_description(device: str) -> dict:
    """What the figures were measured on: the processor (or CUDA card), its cores and whether it
    computes bfloat16 natively (the training update runs in bfloat16 only where it does)."""
    from multipick.training.config import native_bfloat16

    if torch.device(device).type == "cuda":
        name = torch.cuda.get_device_name(torch.device(device))
    else:
        name = platform.processor() or platform.machine()
        with contextlib.suppress(OSError):
            for line in Path("/proc/cpuinfo").read_text().splitlines():
                if line.startswith("model name"):
                    name = line.split(":", 1)[1].strip()
                    break
    return {"device": device, "processor": name, "cpu_cores": os.cpu_count(), "native_bfloat16": native_bfloat16(device)}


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
    try:
        obstacle_counts = [int(k) for k in str(args.obstacles).split(",") if k.strip()]
    except ValueError:
        raise ValueError(f"--obstacles={args.obstacles!r} must be comma-separated integers, e.g. 0,6,12") from None
    if not obstacle_counts:
        raise ValueError(f"--obstacles={args.obstacles!r} must list obstacle slot counts")
    tasks = [t.strip() for t in args.task.split(",") if t.strip()]
    if not tasks:
        raise ValueError(f"--task={args.task!r} must name at least one task")
    # Check the tasks, device and obstacle count here, before any worker process starts
    for task in tasks:
        for count in obstacle_counts:
            multipick.make_vec_env(task, num_envs=1, device=args.device, **obstacle_fields(count))
    modes = [name for name in ("recording", "stages", "training") if getattr(args, name)]
    if len(modes) > 1:
        raise ValueError(f"--{' and --'.join(modes)} are different measurements; pass one")
    if args.train and not args.training:
        raise ValueError(f"--train {args.train[0]} sets a field of the runs --training measures; it needs --training")
    if modes and len(obstacle_counts) > 1:
        raise ValueError(f"--{modes[0]} takes one --obstacles count")
    args.obstacles = obstacle_counts[0] if modes else obstacle_counts
    machine = machine_description(args.device)
    print(f"measured on {machine['processor']} ({machine['cpu_cores']} cores), bfloat16 "
          f"{'native' if machine['native_bfloat16'] else 'emulated'}")  # fmt: skip
    if args.recording:
        return bench_recording(args, tasks)
    if args.training:
        return bench_training_table(args, tasks)
    if args.stages:
        return bench_stages(args, tasks, worlds)
    # Each configuration runs in a fresh process, as a training run would: compiled kernels and
    # memory of one measurement do not weigh on the next.
    rows = []
    with fresh_processes("runners.bench") as pool:
        for task in tasks:
            for slots in obstacle_counts:
                single = pool.apply(measure_single, (task, slots, args.seconds, args.threads))
                batched = [
                    pool.apply(measure_batched, (task, count, slots, args.seconds, args.device, not args.eager, args.threads))
                    for count in worlds
                ]
                for row in [single, *batched]:
                    row.update(task=task, obstacles=slots)
                    row["speedup_vs_single"] = row["agent_steps_per_s"] / single["agent_steps_per_s"]
                    rows.append(row)
    print(
        f"{'task':<9}{'mode':<12}{'slots':>6}{'worlds':>8}{'agents':>8}{'env-steps/s':>14}{'agent-steps/s':>15}"
        f"{'x single':>10}{'ms/step':>9}{'peak MiB':>10}"
    )
    for row in rows:
        print(
            f"{row['task']:<9}{row['mode']:<12}{row['obstacles']:>6}{row['worlds']:>8}{row['agents']:>8}"
            f"{row['env_steps_per_s']:>14,.0f}{row['agent_steps_per_s']:>15,.0f}{row['speedup_vs_single']:>10.1f}"
            f"{1e3 * row['worlds'] / row['env_steps_per_s']:>9.2f}{row['peak_mib']:>10,.0f}"
        )
    memory = memory_limit(rows)
    for task, estimate in memory.items():
        if estimate["worlds_in_24_gib"] is None:
            print(f"{task}: peak memory did not grow between the smallest and largest batch; no limit estimated")
            continue
        print(
            f"{task}: about {estimate['mib_per_1000_worlds']:,.0f} MiB per 1000 worlds above {estimate['base_mib']:,.0f} MiB; "
            f"about {estimate['worlds_in_24_gib']:,} worlds fit in 24 GiB ({estimate['slots']} obstacle slots)"
        )
    if args.plot:
        plot_scaling(rows, args.plot)
    result = {
        "tasks": tasks,
        "obstacles": obstacle_counts,
        "device": args.device,
        "threads": args.threads if args.threads is not None else torch.get_num_threads(),
        "memory": memory,
        "compiled": not args.eager,
        "seconds_per_measurement": args.seconds,
        "rows": rows,
    }
    if args.json:
        write_json(args.json, result)
    return 0


def fresh_processes(*preload: str):
    """A pool that runs each measurement in a new process of its own (one at a time).

    The processes fork from a server that has imported the modules ``preload`` and nothing else
    (``forkserver``): no compiled kernel or memory of one measurement weighs on the next, and none
    spends seconds importing torch again. Where there is no forkserver, each process is spawned.
    """
    if "forkserver" in multiprocessing.get_all_start_methods():
        context = multiprocessing.get_context("forkserver")
        context.set_forkserver_preload(list(preload))
    else:
        context = multiprocessing.get_context("spawn")
    return context.Pool(1, maxtasksperchild=1)


def bench_stages(args: argparse.Namespace, tasks: list[str], worlds: list[int]) -> int:
    """The stage breakdown of every (task, worlds), each in a fresh process."""
    from runners.bench_stages import format_stages, measure_stages

    with fresh_processes("runners.bench_stages") as pool:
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


def bench_training_table(args: argparse.Namespace, tasks: list[str]) -> int:
    """End-to-end training throughput of every task on one and two workers (``bench_training``)."""
    from runners.bench_training import bench_training

    if args.iterations < 1 or args.repeats < 1:
        raise ValueError(f"--iterations={args.iterations} and --repeats={args.repeats} must be >= 1")
    if args.obstacles != 6:
        raise ValueError(f"--training runs the tasks' own worlds; --obstacles={args.obstacles} is not taken")
    rows = bench_training(tasks, args.iterations, args.repeats, args.device, not args.eager, args.train)
    if args.json:
        write_json(args.json, {"iterations": args.iterations, "repeats": args.repeats, "device": args.device,
                               "compiled": not args.eager, "train": args.train, "rows": rows})  # fmt: skip
    return 0


def bench_recording(args: argparse.Namespace, tasks: list[str]) -> int:
    """Training throughput with recording on (its default rate) and off, measured alternately, and
    the share of the recorded runs' wall time the recorder itself took (timed inside it)."""
    from multipick.training.config import TrainConfig

    if args.iterations < 2 or args.repeats < 1:
        raise ValueError(f"--iterations={args.iterations} must be >= 2 and --repeats={args.repeats} >= 1")
    every = TrainConfig().record_every
    rows = []
    with fresh_processes("runners.bench", "multipick.training.run") as pool:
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
    """Random-action steps of ``worlds`` batched worlds (finished worlds reset in place, as in training).

    Every step draws fresh uniform actions on the device, inside the timed loop, as the PettingZoo
    loop of :func:`measure_single` draws its own: the same work for both.
    """
    if threads is not None:
        torch.set_num_threads(threads)
    env = multipick.make_vec_env(task, num_envs=worlds, device=device, seed=0, compile=compile, **obstacle_fields(obstacles))
    random_actions = random_action_source(env)
    env.reset()
    env.world.draw_next_scenes()  # as training's first reset does: the timed resets then draw ahead in full batches
    for _ in range(30):  # warm-up: compiles the step and the reset for the shapes they meet
        env.step(random_actions())
    steps, start = 0, time.perf_counter()
    while True:
        env.step(random_actions())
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
        "peak_mib": peak_memory_mib(env.device),
    }


def random_action_source(env, seed: int = 0) -> Callable[[], dict[str, torch.Tensor]]:
    """A function that draws fresh uniform actions in [-1, 1], ``(B, n_joints)`` per agent of the
    batched ``env``, on its device, from a generator seeded ``seed``."""
    generator = torch.Generator(device=env.device).manual_seed(seed)

    def random_actions() -> dict[str, torch.Tensor]:
        shape = (env.num_envs, env.action_dim)
        return {agent: torch.rand(shape, generator=generator, device=env.device) * 2 - 1 for agent in env.agents}

    return random_actions


def obstacle_fields(slots: int) -> dict:
    """Task fields for ``slots`` obstacle slots (each world draws between min(3, slots) and ``slots``)."""
    return {"num_obstacles": slots, "min_obstacles": min(3, max(slots, 0))}


def peak_memory_mib(device: torch.device) -> float:
    """Peak memory of this process (MiB): resident on the CPU, allocated on CUDA."""
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**20
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def memory_limit(rows: list[dict], budget_gib: float = 24.0) -> dict:
    """Per task, memory per world fitted on its batched rows (largest obstacle count) and how many worlds fit."""
    estimates = {}
    for task in dict.fromkeys(row["task"] for row in rows):
        batched = [r for r in rows if r["task"] == task and r["mode"] != "pettingzoo"]
        if len(batched) < 2:
            continue
        slots = max(r["obstacles"] for r in batched)
        batched = sorted((r for r in batched if r["obstacles"] == slots), key=lambda r: r["worlds"])
        small, large = batched[0], batched[-1]
        if large["worlds"] == small["worlds"]:
            continue
        per_world = max(large["peak_mib"] - small["peak_mib"], 0.0) / (large["worlds"] - small["worlds"])
        base = small["peak_mib"] - per_world * small["worlds"]
        fit = int((budget_gib * 1024 - base) / per_world) if per_world > 0 else None
        estimates[task] = {"slots": slots, "mib_per_1000_worlds": 1000 * per_world, "base_mib": base, "worlds_in_24_gib": fit}
    return estimates


def plot_scaling(rows: list[dict], path: str) -> None:
    """Milliseconds per batched step against worlds, log-log, one line per task and obstacle count."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, ax = plt.subplots(figsize=(6.5, 4))
    for task in dict.fromkeys(r["task"] for r in rows):
        for slots in dict.fromkeys(r["obstacles"] for r in rows):
            line = sorted((r for r in rows if r["task"] == task and r["obstacles"] == slots and r["mode"] != "pettingzoo"),
                          key=lambda r: r["worlds"])  # fmt: skip
            if line:
                ax.loglog([r["worlds"] for r in line], [1e3 * r["worlds"] / r["env_steps_per_s"] for r in line], "o-",
                          label=f"{task}, {slots} obstacle slots")  # fmt: skip
    ax.set_xlabel("worlds stepped at once")
    ax.set_ylabel("ms per batched step")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    figure.tight_layout()
    from pathlib import Path

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=110)
    plt.close(figure)
    print(f"wrote {path}")


def measure_single(task: str, obstacles: int, seconds: float, threads: int | None = None) -> dict:
    """The single-world PettingZoo loop with numpy actions, resetting after each episode."""
    if threads is not None:
        torch.set_num_threads(threads)
    env = multipick.make_env(task, seed=0, **obstacle_fields(obstacles))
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
    return {"mode": "pettingzoo", "worlds": 1, "agents": agents, "env_steps_per_s": rate, "agent_steps_per_s": rate * agents,
            "peak_mib": peak_memory_mib(torch.device("cpu"))}  # fmt: skip


def write_json(path: str, result: dict) -> None:
    """Writes JSON atomically (see :mod:`multipick.files`), with the machine it was measured on, and says where."""
    from multipick.files import atomic_write_text

    result = {"machine": machine_description(result.get("device", "cpu")), **result}
    atomic_write_text(json.dumps(result, indent=2) + "\n", path)
    print(f"wrote {Path(path)}")
