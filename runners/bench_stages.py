"""Where a batched step's time goes: ``multipick bench --stages``.

The environment's parts are timed from outside, by wrapping the callables a step goes through on
one environment instance: the world's four move kernels (the action applied with the kinematics,
capsule–obstacle distances, arm contacts, carried-bunch contacts), the reward terms with the task's
state machine (one kernel), the observations and the resets of finished worlds (scene draws; the
move kernels that a scene draw calls count as the reset's). What is left of the step's wall time is
``other`` (the episodes' ends, bookkeeping, episode statistics, Python). On CUDA every
timer synchronises the device, which removes the overlap of queued kernels, so the shares are a
guide there, not a total.
"""

from __future__ import annotations

import time
from collections import defaultdict

import torch

import multipick
from runners.bench import obstacle_fields, random_action_source

STAGES = (
    "kinematics", "obstacle distances", "arm contacts", "bunch contacts", "rewards and task", "observations", "resets",
    "other",
)  # fmt: skip
"""The stages, in the order of a step."""
WARMUP_STEPS = 5
"""Steps run (and compiled) before the timers start."""


def measure_stages(
    task: str, worlds: int, obstacles: int, seconds: float, compile: bool = True, device: str = "cpu"
) -> dict:
    """Mean milliseconds per step of every stage of ``task`` at ``worlds`` worlds, random actions.

    Returns:
        ``task``, ``worlds``, ``steps``, ``step_ms`` and ``stages_ms`` / ``share`` per :data:`STAGES`.
    """
    env = multipick.make_vec_env(task, num_envs=worlds, seed=0, device=device, compile=compile, **obstacle_fields(obstacles))
    spent: dict[str, float] = defaultdict(float)
    synchronize = torch.cuda.synchronize if env.device.type == "cuda" else (lambda: None)

    running: list[str] = []  # the stage being timed: a kernel that a reset's scene draw calls counts as the reset's

    def timed(name, function):
        def wrapper(*args, **kwargs):
            if running:
                return function(*args, **kwargs)
            running.append(name)
            synchronize()
            tic = time.perf_counter()
            try:
                return function(*args, **kwargs)
            finally:
                synchronize()
                spent[name] += time.perf_counter() - tic
                running.pop()

        return wrapper

    world = env.world
    world._move_kinematics = timed("kinematics", world._move_kinematics)  # the action applied and the kinematics
    world._kernels = tuple(timed(name, kernel) for name, kernel in zip(STAGES[:4], world._kernels))
    env._settle = timed("rewards and task", env._settle)
    env.observations = timed("observations", env.observations)
    env._reset_finished = timed("resets", env._reset_finished)

    world.draw_next_scenes()  # as training's first reset does: the timed resets then draw ahead in full batches
    random_actions = random_action_source(env)

    for _ in range(WARMUP_STEPS):
        env.step(random_actions())
    spent.clear()
    steps, total = 0, 0.0
    while total < seconds:
        actions = random_actions()
        synchronize()
        tic = time.perf_counter()
        env.step(actions)
        synchronize()
        total += time.perf_counter() - tic
        steps += 1
    stages = {name: 1e3 * spent[name] / steps for name in STAGES[:-1]}
    step_ms = 1e3 * total / steps
    stages["other"] = max(0.0, step_ms - sum(stages.values()))
    return {
        "task": task, "worlds": worlds, "obstacles": obstacles, "compiled": compile, "device": str(env.device),
        "steps": steps, "step_ms": step_ms, "stages_ms": stages,
        "share": {name: value / step_ms for name, value in stages.items()},
    }  # fmt: skip


def format_stages(rows: list[dict]) -> str:
    """The breakdown as printed: one row per (task, worlds), ms per step and share of each stage."""
    lines = [f"  {'task':<8}{'worlds':>7}{'step ms':>9}  " + "  ".join(f"{name:>10.10}" for name in STAGES)]
    for row in rows:
        cells = "  ".join(f"{row['stages_ms'][name]:>5.2f} {row['share'][name]:>4.0%}" for name in STAGES)
        lines.append(f"  {row['task']:<8}{row['worlds']:>7}{row['step_ms']:>9.2f}  {cells}")
    return "\n".join(lines)
