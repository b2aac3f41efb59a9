"""``multipick evaluate``: a trained policy on ``--episodes`` scenes drawn from ``--seed``, deterministic actions.

Episode ``i`` is the first episode of world ``seed + i``, the same scene ``multipick.make_env(task,
seed=seed + i)`` shows. Training validates on the worlds from seed 900,000,000 and trains on those
from 1,000,000,000 up, so every evaluation (seeds below 900,000,000) is on scenes training never saw.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from multipick.env.vec_env import REWARD_TERMS
from multipick.planners.fallback import FallbackConfig
from multipick.planners.potential_field import PotentialFieldConfig
from multipick.planners.rrt_connect import RRTConnectConfig
from multipick.planners.shield import ShieldConfig
from multipick.training.checkpoint import Policy, checkpoints
from multipick.training.validation import VALIDATION_SEED_BASE
from runners.comparison import (
    METHODS,
    POLICY_METHODS,
    add_round,
    common_paths,
    evaluate_method,
    format_comparison,
    outcome_lines,
)
from runners.pipeline import format_pipeline, run_pipeline
from runners.play import parse_overrides

# Episodes --record keeps by default.
RECORDED_EPISODES = 20


def field_names(config: type) -> str:
    """The fields of a settings dataclass, as ``--rrt``, ``--apf``, ``--shield`` and ``--fallback`` take them."""
    return ", ".join(field.name for field in dataclasses.fields(config))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The command's options."""
    parser.add_argument(
        "--checkpoint", metavar="PATH", help="a model_<N>.pt file or a run folder (its best, else its latest checkpoint)"
    )
    parser.add_argument(
        "--planner", default="policy", metavar="METHODS",
        help=f"what drives the arm, or several side by side, comma-separated: {', '.join(METHODS)} (default: policy)",
    )  # fmt: skip
    parser.add_argument("--task", default=None, help="task of the planners without a checkpoint (default: pick)")
    parser.add_argument(
        "--rrt", action="append", default=[], metavar="FIELD=VALUE",
        help=f"an RRT-Connect setting, e.g. --rrt step_deg=5 (fields: {field_names(RRTConnectConfig)})",
    )  # fmt: skip
    parser.add_argument(
        "--apf", action="append", default=[], metavar="FIELD=VALUE",
        help=f"a potential-field setting, e.g. --apf repulsion=1e-5 (fields: {field_names(PotentialFieldConfig)})",
    )  # fmt: skip
    parser.add_argument(
        "--shield", action="append", default=[], metavar="FIELD=VALUE",
        help=f"a safety-shield setting of --planner policy+shield, e.g. --shield compiled=true (fields: {field_names(ShieldConfig)})",
    )  # fmt: skip
    parser.add_argument(
        "--fallback", action="append", default=[], metavar="FIELD=VALUE",
        help="when --planner policy+shield+rrt hands a stalled episode to RRT-Connect, e.g. --fallback stall_steps=20 "
        f"(fields: {field_names(FallbackConfig)})",
    )  # fmt: skip
    parser.add_argument(
        "--pipeline", action="store_true",
        help="the paper's pipeline on scenes with flexible obstacles: rigid avoidance, else flexible, else shift the platform",
    )  # fmt: skip
    parser.add_argument(
        "--rounds", type=int, default=1, metavar="R",
        help="time a comparison's methods R times in turn on the same scenes, the order reversed every other round, and "
        "report each one's median decision time (the machine's speed drifts between one run and the next; default: 1)",
    )  # fmt: skip
    parser.add_argument("--episodes", type=int, default=1000, help="scenes to evaluate on (default: 1000)")
    parser.add_argument("--seed", type=int, default=7, help="seed of the scenes (default: 7)")
    parser.add_argument(
        "--set", action="append", default=[], metavar="FIELD=VALUE", help="override a task field of the checkpoint's task"
    )
    parser.add_argument("--device", default="cpu", help="torch device (default: cpu)")
    parser.add_argument(
        "--curve", action="store_true",
        help="evaluate every checkpoint of the run folder: success rate against training wall time",
    )  # fmt: skip
    parser.add_argument("--json", metavar="PATH", help="also write the results as JSON to PATH")
    parser.add_argument(
        "--report", nargs="?", const="", default=None, metavar="FOLDER",
        help="write a Markdown report with PNG plots (default folder: <run>/report, or logs/report without a checkpoint)",
    )  # fmt: skip
    parser.add_argument("--report-ablation", metavar="PATH", help="a multipick ablate --json file for the report")
    parser.add_argument("--report-route", metavar="PATH", help="a multipick route --json file for the report")
    parser.add_argument(
        "--report-pipeline", action="append", default=[], metavar="PATH",
        help="an evaluate --pipeline --json file for the report (repeatable)",
    )  # fmt: skip
    parser.add_argument("--record", metavar="FILE.rrd", help="record episodes into a Rerun file (see multipick replay)")
    parser.add_argument(
        "--record-episodes", type=int, default=RECORDED_EPISODES, metavar="N",
        help=f"how many of the episodes --record keeps, the first ones (default: {RECORDED_EPISODES})",
    )  # fmt: skip


def run(args: argparse.Namespace) -> int:
    """Evaluates and prints the table."""
    if args.episodes < 1:
        raise ValueError(f"--episodes={args.episodes} must be >= 1")
    if not 0 <= args.seed or args.seed + args.episodes > VALIDATION_SEED_BASE:
        raise ValueError(
            f"--seed={args.seed} must be >= 0 with seed + episodes <= {VALIDATION_SEED_BASE:,} (validation and training seeds lie above)"
        )
    if args.record and args.curve:
        raise ValueError("--record records one evaluation; it does not combine with --curve")
    if args.record_episodes < 1:
        raise ValueError(f"--record-episodes={args.record_episodes} must be >= 1")
    if args.rounds < 1:
        raise ValueError(f"--rounds={args.rounds} must be >= 1")
    if args.rounds > 1 and (args.curve or args.pipeline):
        raise ValueError("--rounds times the methods of one comparison; it does not combine with --curve or --pipeline")
    methods = parse_methods(args.planner)
    if args.report is not None and args.curve:
        raise ValueError("--report describes one evaluation; it does not combine with --curve")
    if args.report is None and (args.report_ablation or args.report_route or args.report_pipeline):
        raise ValueError("--report-ablation, --report-route and --report-pipeline go into a report; add --report")
    if args.pipeline:
        if len(methods) != 1 or args.curve or args.record:
            raise ValueError("--pipeline takes one --planner method and no --curve or --record")
        if methods[0] in POLICY_METHODS and methods[0] != "policy":
            raise ValueError("--pipeline takes --planner policy, rrt-connect or apf (the shield has no rigid and flexible modes)")
        result = pipeline(methods[0], args)
        print(format_pipeline(result))
    elif methods != ["policy"] or args.report is not None or args.rounds > 1:
        if args.curve or (args.record and len(methods) > 1):
            raise ValueError("--curve and --record take one method; several --planner methods make a comparison table")
        result = compare(methods, args)
        print(format_comparison(result["methods"], result["common"]))
    elif args.checkpoint is None:
        raise ValueError("evaluate needs --checkpoint PATH for the policy (or --planner rrt-connect,apf without one)")
    elif args.curve:
        result = learning_curve(Path(args.checkpoint), args.episodes, args.seed, parse_overrides(args.set), args.device)
        print(format_curve(result))
    else:
        policy = Policy.load(args.checkpoint, device=args.device)
        recording = None
        if args.record:
            from multipick.recording.episode_file import EpisodeFile

            source = {"kind": "evaluate", "task": policy.task, "overrides": {**policy.overrides, **parse_overrides(args.set)},
                      "policy": str(policy.path), "seed": args.seed}  # fmt: skip
            recording = EpisodeFile(args.record, source, limit=args.record_episodes)
        try:
            result = evaluate(policy, args.episodes, args.seed, parse_overrides(args.set), args.device, recording)
        finally:
            if recording is not None:
                recording.close()
        print(format_table(result))
        if policy.train_config.get("block_contacts") is not None:
            print("this policy trained with its contacts blocked (block_contacts): it is made to run behind the shield, "
                  "--planner policy,policy+shield")  # fmt: skip
        if recording is not None:
            print(f"recorded {recording.episodes} episodes: {args.record} (multipick replay {args.record})")
    if args.report is not None:
        report_folder(args, result)
    if args.json:
        from runners.bench import write_json

        write_json(args.json, result)
    return 0


def report_folder(args: argparse.Namespace, result: dict) -> None:
    """Writes the report of this evaluation (see :mod:`runners.report`) and says where it is."""
    from runners.report import write_report

    run_dir = None
    if args.checkpoint:
        from multipick.training.checkpoint import resolve_checkpoint

        run_dir = resolve_checkpoint(args.checkpoint).parent
    folder = Path(args.report) if args.report else (run_dir / "report" if run_dir else Path("logs") / "report")
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"--report {folder} is a file; allowed: a folder")
    path = write_report(
        folder,
        comparison=result if "methods" in result else None,
        pipelines=([result] if "stages" in result else []) + [Path(p) for p in args.report_pipeline],
        run_dir=run_dir,
        ablation=Path(args.report_ablation) if args.report_ablation else None,
        route=Path(args.report_route) if args.report_route else None,
    )
    print(f"report: {path}")


def planner_settings(config_class, items: list[str], option: str):
    """A planner's settings with ``FIELD=VALUE`` items applied; an unknown field or bad value is a ``ValueError``."""
    known = {f.name: f for f in dataclasses.fields(config_class)}
    values = {}
    for name, value in parse_overrides(items).items():
        if name not in known:
            raise ValueError(f"{option} {name}: unknown field; allowed: {', '.join(known)}")
        values[name] = value
    config = config_class(**values)
    config.validate()
    return config


def parse_methods(text: str) -> list[str]:
    """The comma-separated ``--planner`` value as a list of distinct methods."""
    methods = [part.strip() for part in text.split(",") if part.strip()]
    for method in methods:
        if method not in METHODS:
            raise ValueError(f"--planner {method!r} is not a method; allowed: {', '.join(METHODS)} (comma-separated)")
    if not methods or len(set(methods)) != len(methods):
        raise ValueError(f"--planner={text!r} must name distinct methods from {', '.join(METHODS)}")
    return methods


def scenes_of(args: argparse.Namespace, policy_method: str | None):
    """The policy (or None), the task and the overrides that fix the scenes of an evaluation.

    Args:
        policy_method: The method that needs the policy, if any (a checkpoint is then required).
    """
    policy = Policy.load(args.checkpoint, device=args.device) if args.checkpoint else None
    if policy_method is not None and policy is None:
        raise ValueError(f"--planner {policy_method} needs --checkpoint PATH")
    task = policy.task if policy is not None else (args.task or "pick")
    if policy is not None and args.task not in (None, task):
        raise ValueError(f"--task {args.task} differs from the checkpoint's task {task}; leave --task out")
    overrides = {**(policy.overrides if policy is not None else {}), **parse_overrides(args.set)}
    return policy, task, overrides


def pipeline(method: str, args: argparse.Namespace) -> dict:
    """The paper's pipeline for one method (see :mod:`runners.pipeline`)."""
    policy, task, overrides = scenes_of(args, method if method == "policy" else None)
    return run_pipeline(
        method, task, args.episodes, args.seed, overrides, args.device, policy if method == "policy" else None,
        planner_settings(RRTConnectConfig, args.rrt, "--rrt"), planner_settings(PotentialFieldConfig, args.apf, "--apf"),
    )  # fmt: skip


def compare(methods: list[str], args: argparse.Namespace) -> dict:
    """Each method on the same scenes; the policy's task and overrides fix the scenes when it is given."""
    policy, task, overrides = scenes_of(args, next((method for method in methods if method in POLICY_METHODS), None))
    recording = None
    if args.record:
        from multipick.recording.episode_file import EpisodeFile

        source = {"kind": "evaluate", "task": task, "overrides": overrides, "planner": methods[0], "seed": args.seed}
        recording = EpisodeFile(args.record, source, limit=args.record_episodes)
    rrt = planner_settings(RRTConnectConfig, args.rrt, "--rrt")
    apf = planner_settings(PotentialFieldConfig, args.apf, "--apf")
    shield = planner_settings(ShieldConfig, args.shield, "--shield")
    fallback = planner_settings(FallbackConfig, args.fallback, "--fallback")
    results = []
    try:
        for method in methods:
            results.append(
                evaluate_method(
                    method, task, args.episodes, args.seed, overrides, args.device, policy, recording, rrt, apf, shield,
                    fallback,
                )
            )
    finally:
        if recording is not None:
            recording.close()
    for round_index in range(1, args.rounds):  # the same episodes again, timed only
        order = range(len(methods)) if round_index % 2 == 0 else reversed(range(len(methods)))
        for i in order:
            again = evaluate_method(
                methods[i], task, args.episodes, args.seed, overrides, args.device, policy, None, rrt, apf, shield, fallback
            )
            add_round(results[i], again)
    for result in results:
        if result["method"] in POLICY_METHODS:
            result.update(checkpoint=str(policy.path), iterations=policy.iterations)
    return {"task": task, "episodes": args.episodes, "seed": args.seed, "methods": results, "common": common_paths(results)}


def evaluate(
    policy: Policy, episodes: int, seed: int, overrides: dict | None = None, device: str = "cpu", recording=None
) -> dict:
    """The policy's success rate, collision rate, mean steps, path length, reward terms and decision time.

    Args:
        policy: The trained policy.
        episodes: Scenes to play.
        seed: Episode ``i`` is world ``seed + i``'s first episode.
        overrides: Task fields changed from the checkpoint's.
        device: Torch device of the worlds.
        recording: An ``EpisodeFile`` that records the first episodes, or None.
    """
    overrides = {**policy.overrides, **(overrides or {})}
    result = evaluate_method("policy", policy.task, episodes, seed, overrides, device, policy, recording)
    result.update(checkpoint=policy.path, iterations=policy.iterations, task=policy.task, seed=seed, overrides=overrides)
    return result


def learning_curve(run_dir: Path, episodes: int, seed: int, overrides: dict, device: str) -> dict:
    """Every checkpoint of a run evaluated on the same scenes, with the training time it had reached.

    Raises:
        ValueError: when ``run_dir`` is not a run folder with checkpoints.
    """
    found = checkpoints(run_dir)
    if not found:
        raise ValueError(f"--curve needs a run folder with checkpoints; {run_dir} has none")
    progress_file = run_dir / "progress.json"
    seconds = {}
    if progress_file.is_file():
        seconds = {record["iteration"]: record["seconds"] for record in json.loads(progress_file.read_text())}
    points = []
    for iterations, path in found:
        result = evaluate(Policy.load(path, device=device), episodes, seed, overrides, device)
        result.pop("per_episode")
        points.append({"iterations": iterations, "training_seconds": seconds.get(iterations), **result})
    return {"run": str(run_dir), "episodes": episodes, "seed": seed, "points": points}


def format_curve(curve: dict) -> str:
    """The curve as printed: one row per checkpoint."""
    lines = [f"{curve['run']}: every checkpoint on {curve['episodes']} scenes from seed {curve['seed']}",
             f"  {'iterations':>10} {'minutes':>8} {'success':>8} {'collision':>10} {'timeout':>8} {'steps':>7}"]  # fmt: skip
    for point in curve["points"]:
        minutes = "?" if point["training_seconds"] is None else f"{point['training_seconds'] / 60:.1f}"
        lines.append(
            f"  {point['iterations']:>10} {minutes:>8} {point['success_rate']:>8.1%} {point['collision_rate']:>10.1%} "
            f"{point['timeout_rate']:>8.1%} {point['mean_steps']:>7.1f}"
        )
    return "\n".join(lines)


def format_table(result: dict) -> str:
    """The evaluation as printed: the outcome rates, then one row per agent of its mean summed terms."""
    lines = [
        f"{result['task']} policy {Path(result['checkpoint']).name} ({result['iterations']} iterations) on "
        f"{result['episodes']} scenes from seed {result['seed']}",
        f"  success {result['success_rate']:.1%}   collision {result['collision_rate']:.1%}   "
        f"timeout {result['timeout_rate']:.1%}   mean steps {result['mean_steps']:.1f}   "
        f"decision {result['decision_ms_per_step']:.3f} ms/step",
    ]
    if "collector" in result["agents"]:
        lines[-1] += f"   bunches placed {result['bunches_placed']:.2f}"
    if result.get("collision_causes"):
        causes = ", ".join(f"{cause} {share:.1%}" for cause, share in result["collision_causes"].items())
        lines.append(f"  collisions by what touched (share of episodes): {causes}")
    if result.get("collision_phases"):
        phases = ", ".join(f"{phase} {share:.1%}" for phase, share in result["collision_phases"].items())
        lines.append(f"  collisions by the touching arm's phase: {phases}")
    lines += outcome_lines(result)
    header = f"  {'agent':<10}{'path m':>8}" + "".join(f"{t:>10}" for t in REWARD_TERMS) + f"{'total':>10}"
    lines.append(header)
    for agent, row in result["agents"].items():
        values = [row["terms"][t] for t in REWARD_TERMS]
        lines.append(
            f"  {agent:<10}{row['path_length_m']:>8.3f}" + "".join(f"{v:>10.3f}" for v in values) + f"{row['reward']:>10.3f}"
        )
    return "\n".join(lines)

