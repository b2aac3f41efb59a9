"""The paper's picking pipeline as an evaluation mode: rigid avoidance, then flexible, then a platform shift.

On scenes with flexible obstacles (leaves and shoots the arm may push), each target is first tried
with **rigid avoidance** (touching nothing); if that fails, with **flexible avoidance** (pushing
flexible obstacles is allowed and pays ``k_flex`` per metre); if that fails too, the platform is
driven a little (:data:`PLATFORM_SHIFTS`, one after another) and both are tried again from there.
The report counts how often each stage was the one that succeeded.

What an attempt means per method:

* ``rrt-connect``: rigid plans around every obstacle; flexible plans around the rigid ones only.
  A stage with no path found fails without moving.
* ``apf``: rigid repels from every obstacle; flexible only from the rigid ones.
* ``policy``: it has no separate modes, so its episode counts as rigid when it touched nothing and
  as flexible when it succeeded while pushing leaves; it is tried again after each shift.
"""

from __future__ import annotations

import torch

import multipick
from multipick.env.episodes import run_episodes
from multipick.env.vec_env import VecEnv
from multipick.planners.potential_field import PotentialFieldConfig
from multipick.planners.rrt_connect import RRTConnectConfig
from runners.comparison import BATCH, PLANNER_TASKS, check_method, method_actor

STAGES = ("rigid", "flexible", "shifted", "failed")
"""How a target ended: the stage that succeeded, or failed after every shift."""
PLATFORM_SHIFTS = ((0.0, 0.05, 0.0), (0.0, -0.05, 0.0), (-0.05, 0.0, 0.0), (0.0, 0.1, 0.0), (0.0, -0.1, 0.0), (-0.1, 0.0, 0.0))
"""Platform moves tried in turn (m, platform frame): along the row (±y), then back from the vine (−x)."""


def attempt(method: str, env: VecEnv, avoid_flexible: bool, policy=None, rrt=None, apf=None) -> torch.Tensor:
    """One try of every world's target from its restarted episode; which succeeded, ``(B,)`` bool.

    With ``avoid_flexible`` a success counts only if no flexible obstacle was pushed either.
    """
    act, _ = method_actor(method, env, policy, rrt, apf, avoid_flexible)
    stats = run_episodes(env, act).stats[env.agents[0]]
    success = stats["success"].bool()
    if avoid_flexible:
        success &= stats["collision"] == 0  # the flexible penalty was never paid
    return success


def run_pipeline(
    method: str,
    task: str,
    episodes: int,
    seed: int,
    overrides: dict | None = None,
    device: str = "cpu",
    policy=None,
    rrt: RRTConnectConfig | None = None,
    apf: PotentialFieldConfig | None = None,
) -> dict:
    """The pipeline on ``episodes`` scenes from ``seed`` with ``flexible=True``; counts per stage.

    Returns:
        ``stages`` (count per :data:`STAGES`), ``success_rate``, ``shift_used`` (how often each
        platform shift was the one that worked) and ``per_episode`` stages.
    """
    check_method(method, task, policy)
    if task not in PLANNER_TASKS:
        raise ValueError(f"--pipeline picks one target per scene; allowed tasks: {', '.join(PLANNER_TASKS)}")
    overrides = {**(overrides or {}), "flexible": True}
    stage: list[str] = []
    shift_used = [0] * len(PLATFORM_SHIFTS)
    for first in range(0, episodes, BATCH):
        count = min(BATCH, episodes - first)
        seeds = torch.arange(count, dtype=torch.int64) + seed + first  # episode i: world seed + i, first episode
        outcome = ["failed"] * count

        def fresh(worlds: torch.Tensor) -> VecEnv:
            env = multipick.make_vec_env(task, num_envs=worlds.numel(), seed=0, device=device, **overrides)
            env.autoreset = False
            env.reset_to_episodes(seeds[worlds], torch.zeros_like(worlds))
            if policy is not None:
                policy.check_env(env)
            return env

        def try_both(worlds: torch.Tensor, shift: tuple | None) -> torch.Tensor:
            """Rigid, then flexible, on ``worlds`` (after ``shift``); which succeeded, ``(m,)``."""
            done = torch.zeros(worlds.numel(), dtype=torch.bool)
            for avoid_flexible in (True, False):
                left = (~done).nonzero(as_tuple=True)[0]
                if left.numel() == 0:
                    break
                env = fresh(worlds[left])
                reaches = torch.ones(left.numel(), dtype=torch.bool)
                if shift is not None:
                    offset = torch.tensor(shift).expand(left.numel(), 3)
                    reaches = env.shift_platform(torch.arange(left.numel()), offset).cpu()
                won = attempt(method, env, avoid_flexible, policy, rrt, apf).cpu() & reaches
                for j in won.nonzero(as_tuple=True)[0].tolist():
                    if shift is None:
                        outcome[int(worlds[left[j]])] = "rigid" if avoid_flexible else "flexible"
                done[left] |= won
            return done

        remaining = torch.arange(count)
        solved = try_both(remaining, None)
        remaining = remaining[~solved]
        for k, shift in enumerate(PLATFORM_SHIFTS):
            if remaining.numel() == 0:
                break
            solved = try_both(remaining, shift)
            for world in remaining[solved].tolist():
                outcome[world] = "shifted"
            shift_used[k] += int(solved.sum())
            remaining = remaining[~solved]
        stage += outcome
    counts = {name: stage.count(name) for name in STAGES}
    return {
        "method": method, "task": task, "episodes": episodes, "seed": seed, "overrides": overrides,
        "stages": counts, "success_rate": 1.0 - counts["failed"] / episodes,
        "shifts": [list(s) for s in PLATFORM_SHIFTS], "shift_used": shift_used, "per_episode": stage,
    }  # fmt: skip


def format_pipeline(result: dict) -> str:
    """The stage counts as printed."""
    n = result["episodes"]
    lines = [
        f"{result['method']} pipeline on {n} {result['task']} scenes from seed {result['seed']} with flexible obstacles:",
        f"  {'stage':<10}{'targets':>9}{'share':>9}",
    ]
    for name in STAGES:
        lines.append(f"  {name:<10}{result['stages'][name]:>9}{result['stages'][name] / n:>9.1%}")
    lines.append(f"  success {result['success_rate']:.1%} (rigid, flexible or after a platform shift)")
    used = [f"{tuple(s)}: {c}" for s, c in zip(result["shifts"], result["shift_used"]) if c]
    if used:
        lines.append("  shifts that worked (m): " + ", ".join(used))
    return "\n".join(lines)
