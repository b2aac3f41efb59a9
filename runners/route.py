"""``multipick route``: the platform's order of visiting its picking points, by five methods side by side.

On random instances (or the points of a CSV file) it runs the paper's genetic algorithm, nearest
neighbour + 2-opt/Or-opt, the learned constructive policy alone, ours (the policy's tours refined
by 2-opt/Or-opt and an iterated local search) and the reference (a proven optimum from an integer
program), prints a table of lengths, navigation times, gaps and solve times, draws the routes of
the first instance and writes everything as JSON.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from multipick.planners.route.constructive import PolicyConfig, load_policy, save_policy
from multipick.planners.route.exact import ExactConfig, solve_exact
from multipick.planners.route.genetic import GeneticConfig, genetic_algorithm
from multipick.planners.route.instances import (
    distance_matrix,
    navigation_time,
    random_instances,
    read_picking_points,
    route_from_tour,
    tour_length,
)
from multipick.planners.route.solver import (
    PlannerConfig,
    nearest_neighbour_route,
    plan_route,
)
from multipick.planners.route.training import TrainingConfig, train_policy
from runners.bench import write_json

# Methods in the order of the table: (key, label).
METHODS = (
    ("genetic", "GA (paper settings)"),
    ("nearest", "nearest neighbour + 2-opt/Or-opt"),
    ("policy", "policy alone"),
    ("refined", "policy + 2-opt/Or-opt"),
    ("ours", "ours (policy + local search)"),
    ("reference", "reference (integer program)"),
)
# Generations at which the GA's mean best length is reported, besides its last one.
GA_CHECKPOINTS = (100, 500, 1000, 2000, 5000, 10000, 20000)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The command's options."""
    add = parser.add_argument
    add("--instances", type=int, default=100, help="random instances (default: 100)")
    add("--points", type=int, default=49, help="picking points per random instance (default: 49)")
    add("--seed", type=int, default=0, help="seed of the instances, the GA, the searches and the training (default: 0)")
    add("--csv", metavar="FILE", help="solve the picking points of FILE (x,y per line, optional header) instead "
        "of random instances; --instances, --points, --low and --high are then unused")
    add("--low", type=float, default=100.0, help="lower bound of the random points' coordinates (default: 100)")
    add("--high", type=float, default=700.0, help="upper bound of the random points' coordinates (default: 700)")
    add("--open", action="store_true", help="open routes: the platform stays at its last point (default: closed tours)")
    add("--speed", type=float, default=3.28, help="platform speed in length units per second (default: 3.28)")
    add("--pick-time", type=float, default=0.0, help="seconds spent at each picking point (default: 0)")
    add("--ga-generations", type=int, default=GeneticConfig.generations,
        help=f"generations of the GA (default: {GeneticConfig.generations})")  # fmt: skip
    add("--kicks", type=int, default=PlannerConfig.kicks,
        help=f"double-bridge kicks of our final iterated local search (default: {PlannerConfig.kicks})")  # fmt: skip
    add("--reference-seconds", type=float, default=ExactConfig.time_limit,
        help=f"time limit of the integer program per instance (default: {ExactConfig.time_limit:g})")  # fmt: skip
    add("--policy", metavar="PATH", help="a trained constructive policy (default: train one and save it in --out)")
    add("--train-minutes", type=float, default=TrainingConfig.minutes,
        help=f"minutes of training when no --policy is given (default: {TrainingConfig.minutes:g})")  # fmt: skip
    add("--train-only", action="store_true", help="train and save the policy, then stop")
    add("--out", metavar="DIR", default="logs/route", help="output folder: policy, pictures, JSON (default: logs/route)")
    add("--json", metavar="PATH", help="where to write the JSON (default: DIR/route.json)")
    add("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")


def check_arguments(args: argparse.Namespace) -> None:
    """Raises a one-line ``ValueError`` naming the option for bad input."""
    for option, low in (("instances", 1), ("points", 3), ("ga_generations", 0), ("kicks", 0)):
        value = getattr(args, option)
        if value < low:
            raise ValueError(f"--{option.replace('_', '-')}={value} must be >= {low}")
    if args.threads is not None and args.threads < 1:
        raise ValueError(f"--threads={args.threads} must be >= 1")
    if args.seed < 0:
        raise ValueError(f"--seed={args.seed} must be >= 0")
    if not (np.isfinite(args.low) and np.isfinite(args.high) and args.low < args.high):
        raise ValueError(f"--low={args.low:g} and --high={args.high:g}: allowed: finite numbers with --low < --high")
    for option, value, strict in (
        ("speed", args.speed, True),
        ("pick-time", args.pick_time, False),
        ("train-minutes", args.train_minutes, True),
        ("reference-seconds", args.reference_seconds, True),
    ):
        if not np.isfinite(value) or (value <= 0 if strict else value < 0):
            raise ValueError(f"--{option}={value:g} must be {'> 0' if strict else '>= 0'}")
    for option in ("csv", "policy"):
        path = getattr(args, option)
        if path is not None and not Path(path).is_file():
            what = "is a folder" if Path(path).is_dir() else "no such file"
            raise ValueError(f"--{option}={path!r}: {what}; allowed: an existing file")
    if Path(args.out).exists() and not Path(args.out).is_dir():
        raise ValueError(f"--out={args.out!r} is a file; allowed: a folder")
    if args.json is not None and (Path(args.json).is_dir() or args.json.endswith("/")):
        raise ValueError(f"--json={args.json!r} is a folder; allowed: a file path")


def run(args: argparse.Namespace) -> int:
    """Trains (or loads) the policy, solves every instance with every method, prints the table, writes outputs."""
    check_arguments(args)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    began = time.perf_counter()
    out = Path(args.out)

    # Instances: the CSV's points, or random ones
    if args.csv is not None:
        try:
            instances = [read_picking_points(args.csv)]
        except ValueError as error:
            raise ValueError(f"--csv: {error}") from None
        source = f"{args.csv} ({len(instances[0])} picking points)"
    else:
        instances = random_instances(args.instances, args.points, args.seed, args.low, args.high)
        source = f"{args.instances} random instances of {args.points} picking points in [{args.low:g}, {args.high:g}]²"
    n = len(instances[0])

    # The policy: loaded, or trained now and saved in the output folder
    policy, training = _policy(args, n, out)
    if args.train_only:
        return 0
    kind = "open routes" if args.open else "closed tours"
    print(f"{source}, {kind}; platform speed {args.speed:g} units/s, {args.pick_time:g} s per picking point")

    # Every method on every instance
    rows = []
    for k, points in enumerate(instances):
        rows.append(_solve_instance(k, points, policy, args))
        if (k + 1) % 10 == 0 or k + 1 == len(instances):
            print(f"  solved {k + 1}/{len(instances)} instances ({time.perf_counter() - began:.0f} s)", flush=True)

    # Summary per method, the table, the pictures, the JSON
    summary = summarise(rows, n, args.speed, args.pick_time)
    print_table(summary, len(rows))
    ga_curve = _ga_curve(rows, args.ga_generations)
    print("GA mean best length by generation: " + ", ".join(f"{g}: {v:.1f}" for g, v in ga_curve.items()))
    out.mkdir(parents=True, exist_ok=True)
    picture = draw_routes(instances[0], rows[0], args.open, out / "route-instance-0.png")
    print(f"wrote {picture}")
    result = {
        "settings": {
            key: getattr(args, key)
            for key in ("instances", "points", "seed", "csv", "low", "high", "open", "speed", "pick_time",
                        "ga_generations", "kicks", "reference_seconds", "policy", "train_minutes", "threads")
        },  # fmt: skip
        "picking_points": n,
        "instance_count": len(rows),
        "torch_threads": torch.get_num_threads(),
        "genetic": {**GeneticConfig(generations=args.ga_generations).__dict__, "mean_best_by_generation": ga_curve},
        "planner": PlannerConfig(kicks=args.kicks).__dict__,
        "training": training,
        "summary": summary,
        "instances_detail": [{key: value for key, value in row.items() if key not in ("tours", "ga_curve")} for row in rows],
        "wall_s": time.perf_counter() - began,
    }
    write_json(args.json or str(out / "route.json"), result)
    return 0


def _policy(args: argparse.Namespace, n: int, out: Path):
    """The policy given by ``--policy``, or one trained for ``--train-minutes`` and saved in ``out``."""
    if args.policy is not None and not args.train_only:
        policy, training = load_policy(args.policy)
        if policy.config.open != args.open:
            trained = "open routes" if policy.config.open else "closed tours"
            raise ValueError(f"--policy={args.policy!r} was trained for {trained}; allowed: a policy trained "
                             f"{'with' if args.open else 'without'} --open")  # fmt: skip
        print(f"policy {args.policy}: trained on {policy.config.points} picking points for "
              f"{training.get('seconds', 0) / 60:.1f} min ({training.get('steps', '?')} steps)")  # fmt: skip
        return policy, {"path": args.policy, **training}
    config = TrainingConfig(minutes=args.train_minutes, seed=args.seed)
    policy_config = PolicyConfig(points=n, open=args.open)
    print(f"training the policy on random instances of {n} picking points for {args.train_minutes:g} min "
          f"({torch.get_num_threads()} CPU thread{'s' if torch.get_num_threads() != 1 else ''})", flush=True)  # fmt: skip

    def progress(step: int, seconds: float, info: dict) -> None:
        if step % 200 == 0:
            print(f"  step {step}, {seconds:.0f} s: validation mean length {info['validation']:.4f} (unit square)",
                  flush=True)  # fmt: skip

    policy, info = train_policy(policy_config, config, progress=progress)
    training = {key: value for key, value in info.items() if key not in ("loss", "mean_length")}
    path = save_policy(policy, out / ("policy-open.pt" if args.open else "policy.pt"), training)
    print(f"trained {info['steps']} steps in {info['seconds'] / 60:.1f} min; saved the policy to {path} "
          f"(pass --policy {path} to reuse it)")  # fmt: skip
    return policy, {"path": str(path), **training}


def _solve_instance(k: int, points: np.ndarray, policy, args: argparse.Namespace) -> dict:
    """Lengths, seconds and tours of every method on instance ``k``."""
    n, open = len(points), args.open
    dist = distance_matrix(points, open)
    seed = int(np.random.SeedSequence([args.seed, k]).generate_state(1)[0])
    row: dict = {"instance": k, "tours": {}}

    def record(method: str, tour: np.ndarray, seconds: float) -> None:
        row["tours"][method] = route_from_tour(tour, n, open)
        row[f"{method}_length"] = tour_length(tour, dist)
        row[f"{method}_s"] = seconds

    # The GA, nearest neighbour + local search, ours (its stages recorded on the way)
    tour, info = genetic_algorithm(dist, GeneticConfig(generations=args.ga_generations, seed=seed))
    record("genetic", tour, info["seconds"])
    row["ga_curve"] = info["best_by_generation"]
    nearest, info = nearest_neighbour_route(points, open)
    record("nearest", nearest, info["seconds"])
    row["nearest_alone_length"] = info["nearest_length"]  # before its local search
    tour, info = plan_route(policy, points, PlannerConfig(kicks=args.kicks, seed=seed))
    record("policy", info["policy_tour"], info["policy_seconds"])
    record("refined", info["refined_tour"], info["policy_seconds"] + info["refined_seconds"])
    record("ours", tour, info["seconds"])

    # The reference: proven optimum, or best known when the time limit is hit
    exact = solve_exact(dist, ExactConfig(time_limit=args.reference_seconds, seed=seed), start_tour=nearest)
    record("reference", exact.tour, exact.seconds)
    row.update(proven=exact.proven, lower_bound=exact.lower_bound, cut_rounds=exact.rounds, cuts=exact.cuts)
    shortest = min(row[f"{m}_length"] for m, _ in METHODS)
    if exact.proven and shortest < exact.length * (1 - 1e-9):
        print(f"  warning: instance {k}: a method found {shortest:.6f} < the proven optimum {exact.length:.6f}")
    return row


def summarise(rows: list[dict], n: int, platform_speed: float, pick_time: float) -> dict:
    """Per method: mean length, navigation time, gap to the reference and change against the GA (%), seconds."""
    summary = {}
    reference = np.array([row["reference_length"] for row in rows])
    genetic = np.array([row["genetic_length"] for row in rows])
    for method, label in METHODS:
        lengths = np.array([row[f"{method}_length"] for row in rows])
        summary[method] = {
            "label": label,
            "mean_length": float(lengths.mean()),
            "mean_navigation_s": float(np.mean([navigation_time(x, n, platform_speed, pick_time) for x in lengths])),
            "mean_gap_pct": float(100 * (lengths / reference - 1).mean()),
            "max_gap_pct": float(100 * (lengths / reference - 1).max()),
            "mean_change_vs_ga_pct": float(100 * (lengths / genetic - 1).mean()),
            "mean_s": float(np.mean([row[f"{method}_s"] for row in rows])),
        }
    summary["reference"]["proven"] = int(sum(row["proven"] for row in rows))
    return summary


def print_table(summary: dict, count: int) -> None:
    """The table over the instances, one row per method."""
    print(f"{'method':<34}{'length':>9}{'nav s':>9}{'gap %':>8}{'vs GA %':>9}{'proven':>8}{'s/inst':>8}")
    for method, _ in METHODS:
        row = summary[method]
        proven = f"{row['proven']}/{count}" if "proven" in row else ""
        print(
            f"{row['label']:<34}{row['mean_length']:>9.1f}{row['mean_navigation_s']:>9.1f}{row['mean_gap_pct']:>8.2f}"
            f"{row['mean_change_vs_ga_pct']:>+9.2f}{proven:>8}{row['mean_s']:>8.2f}"
        )


def _ga_curve(rows: list[dict], generations: int) -> dict[int, float]:
    """The GA's mean best length over the instances after some generations and after its last."""
    marks = sorted({g for g in GA_CHECKPOINTS if g < generations} | {generations})
    return {g: float(np.mean([row["ga_curve"][g] for row in rows])) for g in marks}


def draw_routes(points: np.ndarray, row: dict, open: bool, path: Path) -> Path:
    """One panel per method with the instance's route, written as a PNG (matplotlib, Agg backend)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(2, 3, figsize=(15, 10))
    for axis, (method, label) in zip(axes.flat, METHODS):
        route = row["tours"][method]
        drawn = points[route if open else np.append(route, route[0])]  # (n or n + 1, 2) in visiting order
        axis.plot(drawn[:, 0], drawn[:, 1], "-", color="tab:blue", linewidth=1.2)
        axis.scatter(points[:, 0], points[:, 1], s=14, color="tab:green", zorder=3)
        axis.scatter(drawn[:1, 0], drawn[:1, 1], s=40, color="tab:red", zorder=4)
        axis.set_title(f"{label}\nlength {row[f'{method}_length']:.1f}", fontsize=10)
        axis.set_aspect("equal")
    figure.suptitle(f"instance 0: {len(points)} picking points, {'open routes' if open else 'closed tours'}")
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_suffix(".tmp.png")
    figure.savefig(temporary, dpi=90)
    plt.close(figure)
    temporary.replace(path)
    return path
