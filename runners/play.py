"""``multipick play``: run episodes and print each one's outcome and reward breakdown.

Episode ``i`` is the first episode of world ``i`` of a batch seeded ``--seed``, which is exactly
the first episode of ``multipick.make_env(task, seed=seed + i)``; all episodes run side by side.
"""

from __future__ import annotations

import argparse

import torch

import multipick
from multipick.env.episodes import run_episodes
from multipick.env.vec_env import REWARD_TERMS
from multipick.planners.scripted import ScriptedController
from multipick.planners.shield import SafetyShield

# Rows printed per agent before the summary (the summary covers every episode).
SHOWN_EPISODES = 20


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The command's options."""
    parser.add_argument("--task", default=None, help="task to play (default: the checkpoint's task, else dual)")
    policy = parser.add_mutually_exclusive_group()
    policy.add_argument("--checkpoint", metavar="PATH", help="a trained policy: a model_<N>.pt file or a run folder")
    policy.add_argument("--random", action="store_true", help="act uniformly at random")
    policy.add_argument(
        "--scripted",
        action="store_true",
        help="inverse kinematics and straight moves, the arms taking turns (ignores obstacles)",
    )
    parser.add_argument(
        "--shield", action="store_true",
        help="put the actions behind the safety shield: a move that would collide becomes the closest safe one",
    )  # fmt: skip
    parser.add_argument("--episodes", type=int, default=5, help="number of episodes (default: 5)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the scenes and of the random actions (default: 0)")
    parser.add_argument(
        "--set", action="append", default=[], metavar="FIELD=VALUE", help="override a task field, e.g. --set num_obstacles=4"
    )
    parser.add_argument("--record", metavar="FILE.rrd", help="record every episode into a Rerun file (see multipick replay)")
    parser.add_argument(
        "--svg", metavar="PATH", help="write a picture of episode 0's end as SVG (from the side; from above with two arms)"
    )


def run(args: argparse.Namespace) -> int:
    """Plays the episodes and prints one line per episode and agent, then a summary."""
    if not (args.random or args.scripted or args.checkpoint):
        raise ValueError("play needs a policy: pass --checkpoint PATH, --random or --scripted")
    if args.episodes < 1:
        raise ValueError(f"--episodes={args.episodes} must be >= 1")
    B = args.episodes
    task, overrides = args.task, parse_overrides(args.set)
    policy = None
    if args.checkpoint:
        from multipick.training.checkpoint import Policy

        policy = Policy.load(args.checkpoint)
        task = policy.task if args.task is None else args.task
        overrides = {**policy.overrides, **overrides}
    task = task or "dual"
    env = multipick.make_vec_env(task, num_envs=B, seed=args.seed, **overrides)
    env.autoreset = False  # each world plays one episode; finished worlds then stand still
    # Each actor decides for the observation rows it is given (the worlds env_ids; None: all)
    if policy is not None:
        policy.check_env(env)
        act = policy
    elif args.scripted:
        controller = ScriptedController(env)
        act = lambda obs, env_ids=None: {  # noqa: E731
            agent: a if env_ids is None else a[env_ids] for agent, a in controller.actions().items()
        }
    else:
        generator = torch.Generator().manual_seed(args.seed)
        act = lambda obs, env_ids=None: {  # noqa: E731
            agent: torch.rand(len(obs[agent]), env.action_dim, generator=generator) * 2 - 1 for agent in env.agents
        }
    if args.shield:
        act = SafetyShield(env, act)
    start_points = env.world.joint_points[0].clone()
    recording = None
    if args.record:
        from multipick.recording.episode_file import EpisodeFile

        name = "trained" if policy is not None else ("scripted" if args.scripted else "random")
        source = {"kind": "play", "task": task, "overrides": overrides, "policy": str(policy.path) if policy else name,
                  "seed": args.seed, "shield": args.shield}  # fmt: skip
        recording = EpisodeFile(args.record, source)
        recording.watch(env)
    try:
        results = run_episodes(env, act, act_on_running=args.shield)  # the shield tests running worlds only
    finally:
        if recording is not None:
            recording.close()
    stats, outcome = results.stats, results.outcomes()

    # Table: one row per shown episode and agent, then the summary over all episodes
    header = f"{'episode':>7} {'agent':<10}{'outcome':<11}{'steps':>6}{'placed':>7}{'path m':>8}"
    print(header + "".join(f"{t:>10}" for t in REWARD_TERMS) + f"{'total':>10}")
    for i in range(min(B, SHOWN_EPISODES)):
        for agent in env.agents:
            row = stats[agent]
            values = [row[t][i].item() for t in REWARD_TERMS]
            print(
                f"{i:>7} {agent:<10}{outcome[i]:<11}{int(row['steps'][i]):>6}{int(row['bunches_placed'][i]):>7}"
                f"{row['path_length'][i].item():>8.3f}" + "".join(f"{v:>10.3f}" for v in values) + f"{sum(values):>10.3f}"
            )
    if B > SHOWN_EPISODES:
        print(f"(rows of the first {SHOWN_EPISODES} of {B} episodes)")
    share = {name: outcome.count(name) / B for name in ("success", "collision", "timeout")}
    first = stats[env.agents[0]]
    summary = (
        f"{B} episodes of {task}: success {share['success']:.1%}, collision {share['collision']:.1%}, "
        f"timeout {share['timeout']:.1%}, mean steps {first['steps'].mean().item():.1f}"
    )
    if env.world.collector is not None:
        summary += f", bunches placed {first['bunches_placed'].mean().item():.2f} of {env.world.num_bunches}"
    if args.shield:
        summary += f", the shield replaced {int(act.interventions.sum())} moves in {int((act.interventions > 0).sum())} episodes"
    print(summary)
    if args.svg:
        from runners.picture import side_view_svg, write_svg

        name = "trained" if policy is not None else ("scripted" if args.scripted else "random")
        title = f"{task}: {name} policy, episode 0, {outcome[0]} after {int(first['steps'][0])} steps"
        from_above = env.world.num_arms > 1  # two arms side by side read best from above
        write_svg(args.svg, side_view_svg(env.world, 0, start_points, results.trail, title, from_above=from_above))
        print(f"wrote {args.svg}")
    if recording is not None:
        print(f"recorded {recording.episodes} episodes: {args.record} (multipick replay {args.record})")
    return 0


def parse_overrides(items: list[str]) -> dict:
    """``FIELD=VALUE`` strings to a dict; values are read as Python literals where they parse."""
    import ast

    overrides = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--set {item!r} must look like FIELD=VALUE")
        name, text = item.split("=", 1)
        try:
            value = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            value = text
        overrides[name.strip()] = value
    return overrides
