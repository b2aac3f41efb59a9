"""``multipick library``: plan the collection path library once and measure the time it saves per placement."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

import multipick
from multipick.env.vec_env import VecEnv
from multipick.planners.library import (
    CollectionPathLibrary,
    LibraryController,
    plan_placement,
)
from multipick.planners.scripted import ScriptedController
from runners.bench import write_json
from runners.comparison import format_number


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The command's options."""
    parser.add_argument("--episodes", type=int, default=1000, help="collect episodes per controller (default: 1000)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the scenes (default: 0)")
    parser.add_argument("--save", metavar="PATH", help="also write the library to PATH (a torch file)")
    parser.add_argument("--load", metavar="PATH", help="replay a library written by --save instead of planning one")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    parser.add_argument("--json", metavar="PATH", help="also write the results as JSON to PATH")


def run(args: argparse.Namespace) -> int:
    """Plans (or loads) the library, measures both controllers on scenes without obstacles, prints a table."""
    if args.episodes < 1:
        raise ValueError(f"--episodes={args.episodes} must be >= 1")
    if args.seed < 0:
        raise ValueError(f"--seed={args.seed} must be >= 0")
    if args.threads is not None and args.threads < 1:
        raise ValueError(f"--threads={args.threads} must be >= 1")
    for option in ("save", "json"):
        path = getattr(args, option)
        if path is not None and Path(path).is_dir():
            raise ValueError(f"--{option}={path!r} is a folder; allowed: a file path")
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    library = CollectionPathLibrary.load(args.load) if args.load else None
    result = measure_library(args.episodes, args.seed, library, save=args.save)

    # Table: the one-off planning, the per-placement decision times, then the episodes of both controllers
    lib, scripted, replayed = result["library"], result["scripted"], result["library_controller"]
    source = f"loaded from {args.load}, planned" if args.load else "planned once"
    print(
        f"library: {lib['cells']} cells {source} in {1e3 * lib['plan_s']:.1f} ms ({1e3 * lib['plan_s_per_cell']:.1f} ms "
        f"per cell), {lib['clear_cells']} of {lib['cells']} clear, {lib['via_cells']} through a pose above the cell"
    )
    print(
        f"{result['placements_timed']} placements of {args.episodes} collect episodes without obstacles, timed one at a "
        f"time ({result['threads']} CPU thread{'s' if result['threads'] != 1 else ''}):"
    )
    print(f"  {'planned from scratch':<34}{format_number(result['scratch_ms'], '9.2f')} ms per placement")
    print(f"  {'library (lookup + checked move)':<34}{format_number(result['library_ms'], '9.2f')} ms per placement")
    print(
        f"  {'speed-up':<34}{format_number(result['speedup'], '9.1f')} x (the one-off planning pays off after "
        f"{format_number(result['break_even_placements'], '.1f')} placements)"
    )
    print(f"{'controller':<22}{'success':>9}{'collision':>11}{'mean steps':>12}{'wall s':>9}")
    for name, row in (("scripted (plans each)", scripted), ("library (replays)", replayed)):
        print(
            f"{name:<22}{row['success_rate']:>9.1%}{row['collision_rate']:>11.1%}{format_number(row['mean_steps'], '12.1f')}"
            f"{row['wall_s']:>9.1f}"
        )
    if args.save:
        print(f"wrote {args.save}")
    if args.json:
        write_json(args.json, result)
    return 0


def measure_library(
    episodes: int = 1000, seed: int = 0, library: CollectionPathLibrary | None = None, save: str | Path | None = None
) -> dict:
    """Measures the library against planning every placement, on ``collect`` scenes without obstacles.

    Wall-clock times (``time.perf_counter``, torch on the CPU, one untimed warm-up call first):

    * the one-off planning of the library (per cell and in total), unless ``library`` is given;
    * per placement, one placement at a time as a robot decides them, from the pose each
      :class:`LibraryController` episode chose its way from (the bunch lowered): planning it from
      scratch (:func:`plan_placement`, the planner calls the library is planned with) against the
      library's decision (:meth:`CollectionPathLibrary.route`: the lookup and the checked move to
      the ready pose); the two alternate, so both meet the same machine load.

    It also drives ``episodes`` episodes with :class:`ScriptedController` (plans every placement)
    and with :class:`LibraryController` on the same scenes. Obstacles are left out because the
    library covers only the platform's fixed parts.

    Args:
        episodes: Episodes per controller (one per world).
        seed: Run seed of the scenes.
        library: A library to replay (planned here when None).
        save: Where to write the library (planned or given) with :meth:`CollectionPathLibrary.save`, or None.

    Returns:
        A dict of plain numbers: ``library`` (planning times, clear and via cells), per-placement
        milliseconds ``scratch_ms`` and ``library_ms``, ``speedup``, ``break_even_placements``,
        and per controller (``scripted``, ``library_controller``) success and collision rates, mean
        steps of the successful episodes and the wall seconds of the episodes. A number that does not
        exist (no placement timed, no success, no time saved) is None.

    Raises:
        ValueError: for ``episodes < 1`` or a bad seed.
    """
    if not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes={episodes!r} must be an integer >= 1")

    def collect_env() -> VecEnv:
        env = multipick.make_vec_env("collect", num_envs=episodes, seed=seed, num_obstacles=0, min_obstacles=0)
        env.autoreset = False  # one episode per world
        return env

    env = collect_env()
    world = env.world

    # Warm-up, then the one-off planning
    q_home, first_cell = world.start_q[world.collector][None], world.cell_point[:1]
    plan_placement(world, q_home, first_cell)
    if library is None:
        library = CollectionPathLibrary.plan(world)
    if save is not None:
        library.save(save)
    library = library.to(world.device)
    library.route(world, q_home, torch.zeros(1, dtype=torch.int64, device=world.device))

    # Episodes, each controller on the same scenes
    controller = LibraryController(env, library)
    replayed = _run_episodes(env, controller)
    scripted_env = collect_env()
    scripted = _run_episodes(scripted_env, ScriptedController(scripted_env))

    # Per-placement decisions, one at a time, from the poses the library controller decided in
    decided = controller.decided.nonzero(as_tuple=True)[0].tolist()
    cells = world.bunch_cell[:, 0]
    scratch_s, library_s, scratch_via = 0.0, 0.0, 0
    for i in decided:
        q, cell = controller.decision_q[i : i + 1], cells[i : i + 1]
        began = time.perf_counter()
        _, counts, _ = plan_placement(world, q, world.cell_point[cell], library.lift)
        middle = time.perf_counter()
        library.route(world, q, cell)
        library_s += time.perf_counter() - middle
        scratch_s += middle - began
        scratch_via += int(counts[0] == 3)
    timed = len(decided)
    scratch_ms = 1e3 * scratch_s / timed if timed else None
    library_ms = 1e3 * library_s / timed if timed else None
    saved_ms = scratch_ms - library_ms if timed else 0.0
    return {
        "episodes": episodes,
        "seed": seed,
        "obstacles": 0,
        "threads": torch.get_num_threads(),
        "library": {
            "cells": int(library.counts.shape[0]),
            "plan_s": library.plan_seconds_total,
            "plan_s_per_cell": float(library.plan_seconds.mean()),
            "clear_cells": int(library.clear.sum()),
            "via_cells": int((library.counts == 3).sum()),
        },
        "placements_timed": timed,
        "scratch_ms": scratch_ms,
        "library_ms": library_ms,
        "speedup": scratch_ms / library_ms if timed else None,
        "break_even_placements": 1e3 * library.plan_seconds_total / saved_ms if saved_ms > 0 else None,
        "scratch_via_share": scratch_via / timed if timed else None,
        "library_planned_share": float(controller.planned[decided].double().mean()) if timed else None,
        "scripted": scripted,
        "library_controller": replayed,
    }


def _run_episodes(env: VecEnv, controller) -> dict:
    """Drives one episode per world with ``controller``; its success and collision rates, mean steps, wall seconds."""
    B, agent = env.num_envs, env.agents[0]
    finished = torch.zeros(B, dtype=torch.bool, device=env.device)
    success, collided = torch.zeros_like(finished), torch.zeros_like(finished)
    steps = torch.zeros(B, dtype=torch.int64, device=env.device)
    began = time.perf_counter()
    while not bool(finished.all()):
        actions = {name: torch.where(finished.unsqueeze(-1), 0.0, act) for name, act in controller.actions().items()}
        _, _, _, _, infos = env.step(actions)
        episode = infos[agent].get("episode")
        if episode is None:
            continue
        ending = episode["done"] & ~finished
        success = torch.where(ending, episode["success"], success)
        collided = torch.where(ending, episode["collided"], collided)
        steps = torch.where(ending, episode["steps"], steps)
        finished |= ending
    wall = time.perf_counter() - began
    return {
        "success_rate": float(success.double().mean()),
        "collision_rate": float(collided.double().mean()),
        "mean_steps": float(steps[success].float().mean()) if bool(success.any()) else None,
        "wall_s": wall,
    }
