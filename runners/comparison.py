"""The trained policy, RRT-Connect and the potential field on the same held-out scenes.

Every method drives the same batched environment on the same scenes (episode ``i`` is world
``seed + i``'s first episode), with the same collision model, the same 2° step limit and the same
success definition: the environment decides every outcome. RRT-Connect plans each scene's path
before the episode (its planning time is its decision time) and a :class:`PathFollower` plays it;
the potential field and the policy choose every step. ``policy+shield`` is the policy behind a
:class:`SafetyShield`: a move that would touch something is replaced by the closest safe one.
``policy+shield+rrt`` adds a :class:`PlannerFallback` behind the shield: an arm whose policy
stops getting closer to its target follows an RRT-Connect path from there (in any task).
"""

from __future__ import annotations

import statistics
import time
from dataclasses import replace

import torch

import multipick
from multipick.env.episodes import EpisodeResults, run_episodes
from multipick.env.observations import PHASES
from multipick.env.vec_env import VecEnv
from multipick.planners.configuration_space import ArmSpace
from multipick.planners.fallback import FallbackConfig, PlannerFallback
from multipick.planners.follower import PathFollower
from multipick.planners.potential_field import PotentialField, PotentialFieldConfig
from multipick.planners.rrt_connect import RRTConnect, RRTConnectConfig
from multipick.planners.shield import SafetyShield, ShieldConfig

METHODS = ("policy", "policy+shield", "policy+shield+rrt", "rrt-connect", "apf")
"""What ``multipick evaluate --planner`` runs."""
POLICY_METHODS = ("policy", "policy+shield", "policy+shield+rrt")
"""Methods that drive a trained policy (they need a checkpoint and solve any task)."""
FALLBACK_METHODS = ("policy+shield+rrt",)
"""Policy methods that fall back on RRT-Connect where the policy stalls (an arm at a time, to its current target)."""
PLANNER_TASKS = ("pick",)
"""Tasks the planners solve: one arm to one target."""
# Worlds stepped at once; more episodes run in several batches.
BATCH = 1024
# Timed calls of a single-world decision.
LATENCY_CALLS = 30


class JointPath:
    """Sums each world's joint-space path of one arm while episodes run (an ``on_step`` callback)."""

    def __init__(self, env: VecEnv, arm_index: int = 0):
        self.arm_index = arm_index
        self.previous = env.world.q[:, arm_index].clone()
        self.length = torch.zeros(env.num_envs, dtype=torch.float64, device=env.device)  # (B,) rad

    def __call__(self, env: VecEnv, actions, rewards, infos, finished) -> None:
        here = env.world.q[:, self.arm_index]
        self.length += torch.where(finished, 0.0, (here - self.previous).norm(dim=-1).to(torch.float64))
        self.previous = here.clone()


class CollisionCauses:
    """Counts what each episode that ended in a collision touched (an ``on_step`` callback).

    A cause is an agent and a kind of :meth:`World.contact_kinds`, e.g. ``picker–obstacle``; an
    episode counts once under every cause of its final step. ``phases`` counts the same contacts by
    the touching agent's phase at that step (``observations.PHASES``), e.g. ``picker reach``: the
    picker on its way to a stem, the collector carrying a bunch, an arm holding at its meeting point.
    """

    def __init__(self):
        self.counts: dict[str, int] = {}
        self.phases: dict[str, int] = {}

    def __call__(self, env: VecEnv, actions, rewards, infos, finished) -> None:
        episode = infos[env.agents[0]].get("episode")
        if episode is None:
            return
        crashed = episode["done"] & episode["collided"] & ~finished  # (B,)
        if not bool(crashed.any()):
            return
        kinds = env.world.contact_kinds()  # kind -> (B, A) bool
        phase = env.task.phase(env.world)  # (B, A) index into PHASES
        for a, agent in enumerate(env.agents):
            touching = torch.zeros_like(crashed)
            for kind, touched in kinds.items():
                count = int((touched[:, a] & crashed).sum())
                if count:
                    _count(self.counts, f"{agent}–{kind}", count)
                touching |= touched[:, a]
            for p, name in enumerate(PHASES):
                count = int((touching & crashed & (phase[:, a] == p)).sum())
                if count:
                    _count(self.phases, f"{agent} {name}", count)

    def shares(self, episodes: int) -> dict[str, float]:
        """Each cause's share of all the episodes, most common first."""
        return _shares(self.counts, episodes)

    def phase_shares(self, episodes: int) -> dict[str, float]:
        """The share of all the episodes that ended with each agent touching in each phase, most common first."""
        return _shares(self.phases, episodes)


def _count(counts: dict[str, int], key: str, count: int) -> None:
    counts[key] = counts.get(key, 0) + count


def _shares(counts: dict[str, int], episodes: int) -> dict[str, float]:
    return {key: count / episodes for key, count in sorted(counts.items(), key=lambda item: -item[1])}


def outcomes_by(values: torch.Tensor, outcomes: list[str]) -> dict[int, dict[str, int]]:
    """How the episodes ended, grouped by one integer per episode (its scene's obstacles, its bunches placed).

    Args:
        values: One integer per episode, ``(E,)``.
        outcomes: ``success``, ``collision`` or ``timeout`` per episode.

    Returns:
        For each value, lowest first: ``episodes`` and the counts of ``success``, ``collision`` and ``timeout``.
    """
    groups: dict[int, dict[str, int]] = {}
    for value, outcome in zip(values.tolist(), outcomes):
        group = groups.setdefault(int(value), {"episodes": 0, "success": 0, "collision": 0, "timeout": 0})
        group["episodes"] += 1
        group[outcome] += 1
    return dict(sorted(groups.items()))


def evaluate_method(
    method: str,
    task: str,
    episodes: int,
    seed: int,
    overrides: dict | None = None,
    device: str = "cpu",
    policy=None,
    recording=None,
    rrt: RRTConnectConfig | None = None,
    apf: PotentialFieldConfig | None = None,
    shield: ShieldConfig | None = None,
    fallback: FallbackConfig | None = None,
) -> dict:
    """One method on ``episodes`` scenes from ``seed``: the ``evaluate`` figures plus path and timing detail.

    Args:
        method: One of :data:`METHODS`.
        task: The task (planners: :data:`PLANNER_TASKS`).
        policy: The trained ``Policy`` (method ``policy``).
        recording: An ``EpisodeFile`` that records the first episodes, or None.
        rrt: RRT-Connect settings (default ones when None).
        apf: Potential-field settings (default ones when None).
        shield: Safety-shield settings of ``policy+shield`` (default ones when None).
        fallback: When ``policy+shield+rrt`` falls back on RRT-Connect (default settings when None).

    Returns:
        The summary of :meth:`EpisodeResults.summary`, with ``method``, ``tool_path_m_success``
        and ``joint_path_rad_success`` (means over successful episodes), ``planning_ms_per_target``,
        ``decision_ms_per_target`` (all time spent choosing motions, per episode; the policy
        decides only for the worlds whose episode still runs), ``shielded_steps_per_episode`` and
        ``shielded_episode_rate`` (``policy+shield``: moves replaced, and the share of episodes
        with one at least),
        ``first_move_ms`` (single-world time before the first move; but for RRT-Connect's,
        measured before the episodes, which then start warm), ``no_path`` (RRT-Connect
        queries that found none), ``collision_causes`` (the share of episodes ending in each kind
        of contact, see :class:`CollisionCauses`), ``collision_phases`` (the same by the touching
        agent's phase), ``by_obstacles`` (the outcomes grouped by the
        obstacles in each scene, see :func:`outcomes_by`), ``by_bunches_placed`` and ``by_bunches_cut``
        (the same grouped by the bunches placed, and cut, before the episode ended; tasks with a
        collector) and ``per_episode``
        lists for comparisons on common scenes.
    """
    check_method(method, task, policy)
    overrides = dict(overrides or {})
    # A method that decides step by step takes its single-world steps first: besides the first
    # move, they run everything the timed episodes call for the first time (a network's first runs,
    # which TorchScript profiles, the compiled contact test), untimed. RRT-Connect's first move is
    # its median plan.
    first_move = (None if method == "rrt-connect"
                  else first_move_latency(method, task, seed, overrides, device, policy, apf, shield, fallback))  # fmt: skip
    parts, joint_paths, plan_times, no_path, causes, shielded = [], [], [], 0, CollisionCauses(), []
    fallbacks, blocked_fallbacks, fallback_seconds, fallback_plans, compile_seconds = [], [], 0.0, 0, 0.0
    obstacle_counts = []  # (count,) per batch: the obstacles of each scene
    for first in range(0, episodes, BATCH):
        count = min(BATCH, episodes - first)
        env = multipick.make_vec_env(task, num_envs=count, seed=seed + first, device=device, **overrides)
        env.autoreset = False
        obstacle_counts.append(env.world.obstacles.present.sum(dim=-1).cpu())
        if policy is not None and method in POLICY_METHODS:
            policy.check_env(env)
        if recording is not None:
            recording.watch(env)
        act, plans = method_actor(method, env, policy, rrt, apf, shield=shield, fallback=fallback)
        plan_times += [plan.seconds for plan in plans]
        no_path += sum(plan.waypoints is None for plan in plans)
        joint = JointPath(env)
        on_step = lambda *step: (joint(*step), causes(*step))  # noqa: E731
        parts.append(run_episodes(env, act, on_step, act_on_running=method in POLICY_METHODS))
        joint_paths.append(joint.length.cpu())
        if isinstance(act, SafetyShield):
            shielded.append(act.interventions.cpu())
            compile_seconds += act.compile_seconds
        if isinstance(act, SafetyShield) and isinstance(act.act, PlannerFallback):
            fallbacks.append(act.act.fallbacks.cpu())
            blocked_fallbacks.append(act.act.blocked_fallbacks.cpu())
            fallback_seconds += act.act.planning_seconds
            fallback_plans += len(act.act.plans)
    results = EpisodeResults.concatenate(parts)
    agents = tuple(results.stats)
    summary = results.summary(agents)
    success = results.stats[agents[0]]["success"].bool()
    tool_path = results.stats[agents[0]]["path_length"]
    joint_path = torch.cat(joint_paths)
    planning = sum(plan_times)
    outcomes = results.outcomes()
    if "collector" in agents:
        summary["by_bunches_placed"] = outcomes_by(results.stats[agents[0]]["bunches_placed"].round().long(), outcomes)
        summary["by_bunches_cut"] = outcomes_by(results.stats[agents[0]]["bunches_cut"].round().long(), outcomes)
    summary.update(
        method=method,
        task=task,
        seed=seed,
        overrides=overrides,
        tool_path_m_success=_mean(tool_path[success]),
        joint_path_rad_success=_mean(joint_path[success]),
        planning_ms_per_target=1e3 * planning / episodes,
        decision_ms_per_target=1e3 * (planning + results.decision_seconds) / episodes,
        first_move_ms=first_move if first_move is not None else 1e3 * statistics.median(plan_times),
        no_path=no_path,
        collision_causes=causes.shares(episodes),
        collision_phases=causes.phase_shares(episodes),
        by_obstacles=outcomes_by(torch.cat(obstacle_counts), outcomes),
        **shield_figures(torch.cat(shielded) if shielded else None, compile_seconds),
        **fallback_figures(*((torch.cat(fallbacks), torch.cat(blocked_fallbacks)) if fallbacks else (None, None)),
                           fallback_seconds, fallback_plans),  # fmt: skip
        per_episode={"success": success.tolist(), "tool_path_m": tool_path.tolist(), "joint_path_rad": joint_path.tolist()},
    )
    return summary


# The figures of evaluate_method that time decisions, which add_round collects over rounds.
TIMED_FIGURES = ("decision_ms_per_target", "planning_ms_per_target", "fallback_planning_ms_per_target")


def add_round(result: dict, again: dict) -> None:
    """Adds a later round's timing of the same episodes to ``result`` (see ``evaluate --rounds``).

    Each timed figure becomes the median of the rounds, with every round's value under
    ``<figure>_rounds``.

    Raises:
        RuntimeError: when the later round played other episodes (a method that is not deterministic).
    """
    if again["per_episode"] != result["per_episode"]:
        raise RuntimeError(f"a later round of {result['method']} played other episodes than the first; rounds time the same episodes")
    for figure in TIMED_FIGURES:
        if figure in result:
            rounds = result.setdefault(f"{figure}_rounds", [result[figure]])
            rounds.append(again[figure])
            result[figure] = statistics.median(rounds)


def check_method(method: str, task: str, policy=None) -> None:
    """Raises a one-line ``ValueError`` unless ``method`` can drive ``task`` (the policy needs a checkpoint)."""
    if method not in METHODS:
        raise ValueError(f"--planner {method!r} is not a method; allowed: {', '.join(METHODS)}")
    if method not in POLICY_METHODS and task not in PLANNER_TASKS:
        raise ValueError(f"--planner {method} plans for one arm and one target; allowed tasks: {', '.join(PLANNER_TASKS)}")
    if method in POLICY_METHODS and policy is None:
        raise ValueError(f"--planner {method} needs --checkpoint PATH")


def method_actor(
    method: str, env: VecEnv, policy=None, rrt=None, apf=None, avoid_flexible: bool | None = None, shield=None,
    fallback=None,
):
    """What drives ``env``'s worlds for ``method``, and the RRT-Connect plans it follows (none for the others).

    Args:
        avoid_flexible: Whether the planners treat flexible obstacles as obstacles; None keeps the
            potential field's own setting and plans RRT-Connect around every obstacle.
        shield: :class:`ShieldConfig` of ``policy+shield`` (default settings when None).
        fallback: :class:`FallbackConfig` of ``policy+shield+rrt`` (default settings when None).

    Returns:
        ``(act, plans)``: an actor for :func:`run_episodes` (the policy methods' decide for the
        worlds still running, ``act(observations, env_ids)``) and a list of :class:`PlannedPath`.
    """
    if method in FALLBACK_METHODS:
        return SafetyShield(env, PlannerFallback(env, policy, fallback, rrt), shield), []
    if method in POLICY_METHODS:
        return (policy if method == "policy" else SafetyShield(env, policy, shield)), []
    if method == "apf":
        config = apf or PotentialFieldConfig()
        if avoid_flexible is not None:
            config = replace(config, avoid_flexible=avoid_flexible)
        field = PotentialField(env, config)
        return (lambda obs: field.actions()), []
    plans = plan_paths(env, rrt, avoid_flexible=True if avoid_flexible is None else avoid_flexible)
    follower = PathFollower(env, [plan.waypoints for plan in plans], env.agents[0])
    return (lambda obs: follower.actions()), plans


def plan_paths(env: VecEnv, config: RRTConnectConfig | None, avoid_flexible: bool = True) -> list:
    """An RRT-Connect path for every world of ``env`` from its start pose to its first target.

    World ``i``'s planner is seeded with the world's own seed, so every plan is reproducible alone.
    ``avoid_flexible`` False plans through flexible obstacles (flexible avoidance).
    """
    world, plans = env.world, []
    targets = env.task.targets(world)  # (B, A, 3)
    for i in range(env.num_envs):
        space = ArmSpace(world, i, 0, avoid_flexible=avoid_flexible)
        planner = RRTConnect(space, config, seed=int(world.world_seed[i]))
        plans.append(planner.plan_to_point(world.q[i, 0], targets[i, 0]))
    return plans


def first_move_latency(method, task, seed, overrides, device, policy=None, apf=None, shield=None, fallback=None) -> float:
    """Median wall time of one decision for a single world (ms): what a robot waits before each move."""
    env = multipick.make_vec_env(task, num_envs=1, seed=seed, device=device, **overrides)
    env.autoreset = False
    if method in POLICY_METHODS:
        policy.check_env(env)
        obs = env.observations()
        act, _ = method_actor(method, env, policy, shield=shield, fallback=fallback)
        decide = lambda: act(obs)  # noqa: E731
    else:
        field = PotentialField(env, apf)
        decide = field.actions
    decide()  # warm-up
    times = []
    for _ in range(LATENCY_CALLS):
        tic = time.perf_counter()
        decide()
        times.append(time.perf_counter() - tic)
    return 1e3 * statistics.median(times)


def fallback_figures(fell_back: torch.Tensor | None, blocked: torch.Tensor | None, seconds: float, plans: int = 0) -> dict:
    """The share of episodes that fell back on RRT-Connect, the share that did because the shield
    kept replacing their moves, the plans per episode and the planning time per target, from the
    per-world flags ``(episodes,)`` of both, the planning seconds and the number of plans; nothing
    for a method without a fallback."""
    if fell_back is None:
        return {}
    episodes = max(1, fell_back.numel())
    return {
        "fallback_episode_rate": fell_back.double().mean().item(),
        "fallback_blocked_episode_rate": blocked.double().mean().item(),
        "fallback_plans_per_episode": plans / episodes,
        "fallback_planning_ms_per_target": 1e3 * seconds / episodes,
    }


def shield_figures(interventions: torch.Tensor | None, compile_seconds: float = 0.0) -> dict:
    """The safety shield's moves replaced per episode and the share of episodes with any, from its
    per-world counts ``(episodes,)``, and the wall time of compiling its contact test (before the
    first step, outside the decision time); nothing for a method without a shield."""
    if interventions is None:
        return {}
    return {
        "shielded_steps_per_episode": interventions.double().mean().item(),
        "shielded_episode_rate": (interventions > 0).double().mean().item(),
        "shield_compile_seconds": compile_seconds,
    }


def common_paths(results: list[dict]) -> dict:
    """Mean tool and joint paths of every method on the scenes that all of them solved."""
    solved = None
    for result in results:
        mask = torch.tensor(result["per_episode"]["success"], dtype=torch.bool)
        solved = mask if solved is None else solved & mask
    table = {"episodes": int(solved.sum())}
    for result in results:
        tool = torch.tensor(result["per_episode"]["tool_path_m"], dtype=torch.float64)
        joint = torch.tensor(result["per_episode"]["joint_path_rad"], dtype=torch.float64)
        table[result["method"]] = {"tool_path_m": _mean(tool[solved]), "joint_path_rad": _mean(joint[solved])}
    return table


def outcome_lines(result: dict, indent: str = "  ") -> list[str]:
    """The success rate by the obstacles in the scene, and how the episodes that failed ended by the
    bunches placed before the end (tasks with a collector), as printed."""
    lines = []
    if result.get("by_obstacles"):
        groups = ", ".join(
            f"{count}: {g['success'] / g['episodes']:.1%} of {g['episodes']}" for count, g in result["by_obstacles"].items()
        )
        lines.append(f"{indent}success by obstacles in the scene: {groups}")
    failed = {placed: g for placed, g in result.get("by_bunches_placed", {}).items() if g["collision"] or g["timeout"]}
    if failed:
        groups = "; ".join(f"{placed}: {g['collision']} collided, {g['timeout']} timed out" for placed, g in failed.items())
        lines.append(f"{indent}failed episodes by bunches placed before the end: {groups}")
    stages = collisions_by_stage(result.get("by_bunches_cut", {}))
    if any(collided for collided, _ in stages.values()):
        groups = ", ".join(f"{cut}: {collided / reached:.1%} of {reached}" for cut, (collided, reached) in stages.items())
        lines.append(f"{indent}collisions by bunches cut so far (of the episodes that cut as many): {groups}")
    return lines


def collisions_by_stage(by_cut: dict[int, dict[str, int]]) -> dict[int, tuple[int, int]]:
    """For each count ``k`` of bunches cut, the episodes that collided with ``k`` cut and those that
    cut ``k`` or more, from :func:`outcomes_by` over the bunches cut per episode: a later bunch's
    leg (from a stem among its obstacles, a bunch carried) next to the first one's, each counted
    over the episodes that got that far."""
    stages, reached = {}, 0
    for cut in sorted(by_cut, reverse=True):
        reached += by_cut[cut]["episodes"]
        stages[cut] = (by_cut[cut]["collision"], reached)
    return dict(sorted(stages.items()))


def format_comparison(results: list[dict], common: dict) -> str:
    """The side-by-side table as printed."""
    first = results[0]
    lines = [
        f"{first['task']} on {first['episodes']} scenes from seed {first['seed']} (same scenes, collision model, "
        "step limit and success test for every method)",
        f"  {'method':<19}{'success':>9}{'collision':>11}{'timeout':>9}{'steps':>8}{'tool m':>9}{'joint rad':>11}"
        f"{'decide ms/target':>18}{'first move ms':>15}",
    ]
    for r in results:
        lines.append(
            f"  {r['method']:<19}{r['success_rate']:>9.1%}{r['collision_rate']:>11.1%}{r['timeout_rate']:>9.1%}"
            f"{r['mean_steps']:>8.1f}{format_number(r['tool_path_m_success'], '9.3f')}{format_number(r['joint_path_rad_success'], '11.3f')}"
            f"{r['decision_ms_per_target']:>18.3f}{r['first_move_ms']:>15.3f}"
        )
    lines.append("  (paths: means over each method's successful episodes)")
    rounds = len(first.get("decision_ms_per_target_rounds", [None]))
    if rounds > 1:
        lines.append(f"  (decision times: the median of {rounds} rounds on the same episodes; per round, in ms per target: "
                     + "; ".join(f"{r['method']} " + ", ".join(f"{v:.3f}" for v in r["decision_ms_per_target_rounds"]) for r in results)
                     + ")")  # fmt: skip
    reference = next((r for r in results if r["method"] == "rrt-connect"), None)
    for r in results:
        if reference is not None and r is not reference and r["decision_ms_per_target"] > 0:
            by_round = zip(reference.get("decision_ms_per_target_rounds", []), r.get("decision_ms_per_target_rounds", []))
            ratios = ", ".join(f"{slow / fast:.0f}×" for slow, fast in by_round)
            lines.append(f"  {r['method']} decides {reference['decision_ms_per_target'] / r['decision_ms_per_target']:.0f}× "
                         f"faster per target than rrt-connect" + (f" (by round: {ratios})" if ratios else ""))  # fmt: skip
    for r in results:
        lines += outcome_lines(r, indent=f"  {r['method']}: ")
        if "shielded_steps_per_episode" in r:
            compiled = (f"; its contact test compiled in {r['shield_compile_seconds']:.1f} s before the first step, "
                        "outside the decision time" if r.get("shield_compile_seconds") else "")  # fmt: skip
            lines.append(f"  {r['method']}: {r['shielded_steps_per_episode']:.2f} moves replaced per episode, "
                         f"in {r['shielded_episode_rate']:.1%} of the episodes{compiled}")  # fmt: skip
        if "fallback_episode_rate" in r:
            lines.append(f"  {r['method']}: RRT-Connect took over in {r['fallback_episode_rate']:.1%} of the episodes "
                         f"({r['fallback_blocked_episode_rate']:.1%} as the shield kept blocking the policy, the others stalled; "
                         f"{r['fallback_plans_per_episode']:.2f} plans per episode, "
                         f"planning {r['fallback_planning_ms_per_target']:.3f} ms per target, inside the decision time)")  # fmt: skip
    if len(results) > 1:
        lines.append(f"  on the {common['episodes']} scenes every method solved:")
        reference = common.get("rrt-connect")
        for r in results:
            row = common[r["method"]]
            ratio = ""
            if reference and reference["tool_path_m"] and r["method"] != "rrt-connect" and row["tool_path_m"] is not None:
                ratio = (f"   vs rrt-connect: tool {row['tool_path_m'] / reference['tool_path_m'] - 1:+.1%}, "
                         f"joint {row['joint_path_rad'] / reference['joint_path_rad'] - 1:+.1%}")  # fmt: skip
            lines.append(
                f"  {r['method']:<19}tool {format_number(row['tool_path_m'], '.3f')} m   joint "
                f"{format_number(row['joint_path_rad'], '.3f')} rad{ratio}"
            )
    return "\n".join(lines)


def _mean(values: torch.Tensor) -> float | None:
    """The mean of ``values``, or None when there are none."""
    return float(values.to(torch.float64).mean()) if values.numel() else None


def format_number(value: float | None, spec: str) -> str:
    """``value`` formatted by ``spec``, or ``n/a`` right-aligned in its width where there is none."""
    if value is None:
        width = spec.split(".")[0]
        return f"{'n/a':>{width}}" if width else "n/a"
    return format(value, spec)
