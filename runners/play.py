"""``multipick play``: run a few episodes and print each one's outcome and reward breakdown."""

from __future__ import annotations

import argparse

import numpy as np

import multipick
from multipick.env.vec_env import REWARD_TERMS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The command's options."""
    parser.add_argument("--task", default="pick", help="task to play (default: pick)")
    policy = parser.add_mutually_exclusive_group()
    policy.add_argument("--random", action="store_true", help="act uniformly at random")
    policy.add_argument(
        "--scripted", action="store_true", help="move straight in joint space to the inverse-kinematics pose (ignores obstacles)"
    )
    parser.add_argument("--episodes", type=int, default=5, help="number of episodes (default: 5)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the scenes and of the random actions (default: 0)")
    parser.add_argument(
        "--set", action="append", default=[], metavar="FIELD=VALUE", help="override a task field, e.g. --set num_obstacles=4"
    )
    parser.add_argument("--svg", metavar="PATH", help="write a side view of the last episode as an SVG picture")


def run(args: argparse.Namespace) -> int:
    """Plays the episodes and prints one line per episode and agent."""
    if not (args.random or args.scripted):
        raise ValueError("play needs a policy: pass --random or --scripted")
    if args.episodes < 1:
        raise ValueError(f"--episodes={args.episodes} must be >= 1")
    env = multipick.make_env(args.task, seed=args.seed, **parse_overrides(args.set))
    rng = np.random.default_rng(args.seed)
    header = f"{'episode':>7} {'agent':<10}{'outcome':<11}{'steps':>6}{'path m':>8}" + "".join(f"{t:>10}" for t in REWARD_TERMS)
    print(header + f"{'total':>10}")
    outcomes = []
    for episode in range(args.episodes):
        env.reset(seed=args.seed) if episode == 0 else env.reset()
        infos: dict = {}
        start_points = env.world.joint_points[0].clone()
        trail = [env.world.tool_point[0].clone()]
        while env.agents:
            if args.scripted:
                actions = scripted_actions(env)
            else:
                actions = {a: rng.uniform(-1, 1, env.action_space(a).shape).astype(np.float32) for a in env.agents}
            _, _, _, _, infos = env.step(actions)
            trail.append(env.world.tool_point[0].clone())
        for agent, info in infos.items():
            stats = info["episode"]
            outcome = "success" if stats["success"] else ("collision" if stats["collided"] else "timeout")
            outcomes.append((outcome, stats["steps"]))
            values = [stats[t] for t in REWARD_TERMS]
            print(
                f"{episode:>7} {agent:<10}{outcome:<11}{stats['steps']:>6}{stats['path_length']:>8.3f}"
                + "".join(f"{v:>10.3f}" for v in values)
                + f"{sum(values):>10.3f}"
            )
    count = len(outcomes)
    share = {name: sum(o == name for o, _ in outcomes) / count for name in ("success", "collision", "timeout")}
    print(
        f"{count} agent-episodes: success {share['success']:.1%}, collision {share['collision']:.1%}, "
        f"timeout {share['timeout']:.1%}, mean steps {sum(s for _, s in outcomes) / count:.1f}"
    )
    if args.svg:
        from runners.picture import side_view_svg, write_svg

        policy = "scripted" if args.scripted else "random"
        title = f"{args.task}: {policy} policy, episode {args.episodes - 1}, {outcome} after {stats['steps']} steps"
        write_svg(args.svg, side_view_svg(env.world, 0, start_points, trail, title))
        print(f"wrote {args.svg}")
    return 0


def scripted_actions(env) -> dict[str, np.ndarray]:
    """Joint-space steps straight toward the inverse-kinematics pose of the stem (no obstacle avoidance)."""
    world = env.world
    step = world.action_step
    action = ((world.goal_q[0] - world.q[0, 0]) / step).clamp(-1.0, 1.0)
    return {agent: action.numpy().astype(np.float32) for agent in env.agents}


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
