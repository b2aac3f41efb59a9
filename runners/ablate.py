"""``multipick ablate``: train and evaluate variants of the ``pick`` task side by side.

Studies:

* ``obstacle-reward``: the paper's directional obstacle penalty against the classic APF one
  (``obstacle_reward=directional|apf``).
* ``observations``: the observation sets ``minimal``, ``paper``, ``default`` and ``full``.

Every variant trains with ``multipick train --task pick`` on the same budget (``--minutes`` or
``--iterations``) and seed, in its own run folder ``<log-root>/ablate-<variant>``, then its best
checkpoint is evaluated on the same held-out scenes. The default variant (directional, default
observations) is shared by both studies. A variant whose run already finished is not trained
again and an interrupted one resumes, so an interrupted ablation continues where it stopped
(delete a variant's run folder to train it afresh).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from multipick.training.checkpoint import Policy, resolve_checkpoint
from runners.bench import write_json
from runners.comparison import format_number
from runners.evaluate import evaluate

STUDIES = {
    "obstacle-reward": {"directional": {}, "apf": {"obstacle_reward": "apf"}},
    "observations": {
        "minimal": {"observations": "minimal"},
        "paper": {"observations": "paper"},
        "default": {},
        "full": {"observations": "full"},
    },
}
"""Each study's variants: the task fields a variant changes from the defaults."""
# Variants with the same fields are one run
RUN_NAMES = {"directional": "default"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The command's options."""
    parser.add_argument(
        "--study", default="all", help=f"which study: {', '.join(STUDIES)} or all (default: all)"
    )
    budget = parser.add_mutually_exclusive_group()
    budget.add_argument("--minutes", type=float, default=None, help="training wall time per variant (default: train's 15)")
    budget.add_argument("--iterations", type=int, default=None, help="PPO iterations per variant instead of minutes")
    parser.add_argument("--episodes", type=int, default=1000, help="held-out scenes per variant (default: 1000)")
    parser.add_argument("--seed", type=int, default=7, help="seed of the held-out scenes (default: 7)")
    parser.add_argument("--train-seed", type=int, default=None, help="run seed of every variant (default: train's)")
    parser.add_argument("--log-root", default="logs", help="folder of the variants' run folders (default: logs)")
    parser.add_argument("--train", action="append", default=[], metavar="FIELD=VALUE", help="a training field for every variant")
    parser.add_argument("--json", metavar="PATH", help="also write the results as JSON to PATH")


def run(args: argparse.Namespace) -> int:
    """Trains what is missing, evaluates every variant, prints the tables."""
    studies = list(STUDIES) if args.study == "all" else [args.study]
    if any(study not in STUDIES for study in studies):
        raise ValueError(f"--study {args.study!r} is not a study; allowed: {', '.join(STUDIES)}, all")
    if args.minutes is not None and args.minutes <= 0:
        raise ValueError(f"--minutes={args.minutes} must be > 0")
    if args.iterations is not None and args.iterations < 1:
        raise ValueError(f"--iterations={args.iterations} must be >= 1")
    if args.episodes < 1:
        raise ValueError(f"--episodes={args.episodes} must be >= 1")
    log_root = Path(args.log_root)
    rows: dict[str, dict] = {}
    result = {"episodes": args.episodes, "seed": args.seed, "studies": {}}
    for study in studies:
        table = {}
        for variant, fields in STUDIES[study].items():
            name = RUN_NAMES.get(variant, variant)
            if name not in rows:
                run_dir = log_root / f"ablate-{name}"
                train_variant(run_dir, fields, args)
                rows[name] = evaluate_variant(run_dir, fields, args.episodes, args.seed)
            table[variant] = rows[name]
        result["studies"][study] = table
        print(format_study(study, table, args.episodes, args.seed))
    if args.json:
        write_json(args.json, result)
    return 0


def train_variant(run_dir: Path, fields: dict, args: argparse.Namespace) -> None:
    """Trains one variant in a child process, unless its run already finished."""
    summary = run_dir / "summary.json"
    if summary.is_file() and not json.loads(summary.read_text()).get("stopped"):
        print(f"{run_dir.name}: already trained ({summary}); delete the folder to train it afresh")
        return
    budget = []
    if args.minutes is not None:
        budget += ["--minutes", str(args.minutes)]
    if args.iterations is not None:
        budget += ["--iterations", str(args.iterations)]
    train = [sys.executable, "-m", "runners.cli", "train", "--quiet"]
    if run_dir.exists() and any(run_dir.glob("model_*.pt")):
        command = train + ["--resume", str(run_dir)] + budget  # an interrupted run goes on
    else:
        command = train + ["--task", "pick", "--run", run_dir.name, "--log-root", str(run_dir.parent)] + budget
        if args.train_seed is not None:
            command += ["--seed", str(args.train_seed)]
        for field, value in fields.items():
            command += ["--set", f"{field}={value}"]
        for override in args.train:
            command += ["--train", override]
    print(f"{run_dir.name}: training ({' '.join(command[3:])})", flush=True)
    done = subprocess.run(command)
    if done.returncode != 0:
        raise ValueError(f"training {run_dir.name} failed with exit status {done.returncode}; see {run_dir}")


def evaluate_variant(run_dir: Path, fields: dict, episodes: int, seed: int) -> dict:
    """A variant's best checkpoint on the held-out scenes, with its training time."""
    policy = Policy.load(resolve_checkpoint(run_dir))
    result = evaluate(policy, episodes, seed)
    summary = json.loads((run_dir / "summary.json").read_text())
    result.pop("per_episode")
    result.update(run=str(run_dir), fields=fields, training_seconds=summary["seconds"],
                  training_iterations=summary["iterations"])  # fmt: skip
    return result


def format_study(study: str, table: dict, episodes: int, seed: int) -> str:
    """One study as printed."""
    lines = [
        f"{study}: pick, each variant's best checkpoint on {episodes} held-out scenes from seed {seed}",
        f"  {'variant':<13}{'success':>9}{'collision':>11}{'timeout':>9}{'steps':>8}{'tool m':>9}{'joint rad':>11}"
        f"{'train min':>11}{'iterations':>12}",
    ]
    for variant, r in table.items():
        lines.append(
            f"  {variant:<13}{r['success_rate']:>9.1%}{r['collision_rate']:>11.1%}{r['timeout_rate']:>9.1%}"
            f"{r['mean_steps']:>8.1f}{format_number(r['tool_path_m_success'], '9.3f')}"
            f"{format_number(r['joint_path_rad_success'], '11.3f')}{r['training_seconds'] / 60:>11.1f}"
            f"{r['training_iterations']:>12}"
        )
    return "\n".join(lines)
