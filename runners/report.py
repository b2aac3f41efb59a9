"""The evaluation report: a Markdown file with tables and PNG plots, written by ``multipick evaluate --report``.

Sections, each present when its results are: the methods compared on the same held-out scenes
(success rate and path length per method, plotted), the paper's pipeline (targets per stage),
the run's learning curve (training and validation success against wall time), the ablations
(from a ``multipick ablate --json`` file) and the traversal order (from a ``multipick route
--json`` file, with its route pictures).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from multipick.files import atomic_write_text
from runners.comparison import format_number


def write_report(
    folder: Path,
    comparison: dict | None = None,
    pipelines: list[dict | Path] = (),
    run_dir: Path | None = None,
    ablation: Path | None = None,
    route: Path | None = None,
) -> Path:
    """Writes ``report.md`` and its plots into ``folder``; returns the Markdown file's path.

    Args:
        folder: Where the report goes.
        comparison: ``evaluate`` results of one or more methods on the same scenes.
        pipelines: Pipeline results, or ``evaluate --pipeline --json`` files.
        run_dir: A training run whose learning curve is drawn.
        ablation: A ``multipick ablate --json`` file.
        route: A ``multipick route --json`` file (its PNG pictures are copied beside the report).
    """
    import matplotlib

    matplotlib.use("Agg")
    folder.mkdir(parents=True, exist_ok=True)
    sections = ["# multipick evaluation report"]
    if comparison is not None:
        sections.append(_comparison_section(comparison, folder))
    for pipeline in pipelines:
        if isinstance(pipeline, Path):
            pipeline = _read_json(pipeline, "--report-pipeline")
        if "stages" not in pipeline:
            raise ValueError("--report-pipeline: not a multipick evaluate --pipeline --json file (no stages)")
        sections.append(_pipeline_section(pipeline))
    if run_dir is not None and (run_dir / "progress.json").is_file():
        sections.append(_curve_section(run_dir, folder))
    if ablation is not None:
        sections.append(_ablation_section(_read_json(ablation, "--report-ablation")))
    if route is not None:
        sections.append(_route_section(_read_json(route, "--report-route"), route, folder))
    path = folder / "report.md"
    atomic_write_text("\n\n".join(sections) + "\n", path)
    return path


def _read_json(path: Path, option: str) -> dict:
    """A results file, or a one-line error naming the option."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise ValueError(f"{option} {path}: not a readable JSON results file ({error.__class__.__name__})") from None


# ------------------------------------------------------------------ methods
def comparison_table(comparison: dict) -> str:
    """The headline table: one row per method (Markdown)."""
    rows = [
        "| method | success | collision | timeout | mean steps | tool path (m) | joint path (rad) | decision ms per target | ms before the first move |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in comparison["methods"]:
        rows.append(
            f"| {r['method']} | {r['success_rate']:.1%} | {r['collision_rate']:.1%} | {r['timeout_rate']:.1%} | "
            f"{r['mean_steps']:.1f} | {format_number(r['tool_path_m_success'], '.3f')} | "
            f"{format_number(r['joint_path_rad_success'], '.3f')} | {r['decision_ms_per_target']:.3f} | "
            f"{r['first_move_ms']:.3f} |"
        )
    return "\n".join(rows)


def _comparison_section(comparison: dict, folder: Path) -> str:
    """Methods side by side, with the plot of success and path length."""
    import matplotlib.pyplot as plt

    methods = comparison["methods"]
    names = [r["method"] for r in methods]
    common = comparison["common"]
    figure, axes = plt.subplots(1, 3, figsize=(12, 3.6))
    axes[0].bar(names, [100 * r["success_rate"] for r in methods], color="#4c9a2a")
    axes[0].set_ylabel("success (%)")
    axes[0].set_ylim(0, 100)
    for ax, key, label in ((axes[1], "tool_path_m", "tool path (m)"), (axes[2], "joint_path_rad", "joint path (rad)")):
        ax.bar(names, [common[name][key] or 0.0 for name in names], color="#7b4f9d")
        ax.set_ylabel(label)
        ax.set_title(f"on the {common['episodes']} scenes all solved", fontsize=9)
    figure.suptitle(f"{comparison['task']}: {comparison['episodes']} held-out scenes from seed {comparison['seed']}")
    figure.tight_layout()
    figure.savefig(folder / "methods.png", dpi=110)
    plt.close(figure)
    common_rows = ["| method | tool path (m) | joint path (rad) |", "|---|---:|---:|"]
    for name in names:
        common_rows.append(
            f"| {name} | {format_number(common[name]['tool_path_m'], '.3f')} | "
            f"{format_number(common[name]['joint_path_rad'], '.3f')} |"
        )
    blocks = [
        "## Policy and planners on the same scenes",
        f"`{comparison['task']}`, {comparison['episodes']} held-out scenes from seed {comparison['seed']}; the same "
        "collision model, step limit (2° per joint) and success test for every method. Paths are means over each "
        "method's successful episodes.",
        comparison_table(comparison),
        f"On the {common['episodes']} scenes every method solved:",
        "\n".join(common_rows),
        "![success rate and path length per method](methods.png)",
    ]
    return "\n\n".join(blocks)


# ------------------------------------------------------------------ pipeline
def _pipeline_section(pipeline: dict) -> str:
    """Targets per stage of the paper's pipeline."""
    n = pipeline["episodes"]
    rows = ["| stage | targets | share |", "|---|---:|---:|"]
    for stage, count in pipeline["stages"].items():
        rows.append(f"| {stage} | {count} | {count / n:.1%} |")
    return (
        f"## The paper's pipeline ({pipeline['method']})\n\n{n} `{pipeline['task']}` scenes from seed "
        f"{pipeline['seed']} with flexible obstacles: rigid avoidance first, then flexible, then a platform shift. "
        f"Success {pipeline['success_rate']:.1%}.\n\n" + "\n".join(rows)
    )


# ------------------------------------------------------------------ learning curve
def _curve_section(run_dir: Path, folder: Path) -> str:
    """Training success (and validation success, where recorded) against wall time."""
    import matplotlib.pyplot as plt

    progress = json.loads((run_dir / "progress.json").read_text())
    minutes = {record["iteration"]: record["seconds"] / 60 for record in progress}
    figure, ax = plt.subplots(figsize=(6, 3.6))
    ax.plot([minutes[r["iteration"]] for r in progress], [100 * r["success_rate"] for r in progress], label="training episodes")
    summary_file = run_dir / "summary.json"
    validation = json.loads(summary_file.read_text()).get("validation", []) if summary_file.is_file() else []
    points = [(minutes[v["iteration"]], 100 * v["success_rate"]) for v in validation if v["iteration"] in minutes]
    if points:
        ax.plot(*zip(*points), "o-", label="held-out validation scenes")
    ax.set_xlabel("training wall time (min)")
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(run_dir.name)
    figure.tight_layout()
    figure.savefig(folder / "learning_curve.png", dpi=110)
    plt.close(figure)
    last = progress[-1]
    return (
        f"## Learning curve of `{run_dir.name}`\n\n{last['iteration']} iterations in {last['seconds'] / 60:.1f} min; "
        f"last training success {last['success_rate']:.1%}.\n\n![success rate against wall time](learning_curve.png)"
    )


# ------------------------------------------------------------------ ablations
def _ablation_section(ablation: dict) -> str:
    """One table per study."""
    parts = [f"## Ablations\n\nEach variant's best checkpoint on {ablation['episodes']} held-out scenes from seed {ablation['seed']}."]
    for study, table in ablation["studies"].items():
        rows = [f"### {study}", "",
                "| variant | success | collision | timeout | tool path (m) | joint path (rad) | training (min) | iterations |",
                "|---|---:|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
        for variant, r in table.items():
            rows.append(
                f"| {variant} | {r['success_rate']:.1%} | {r['collision_rate']:.1%} | {r['timeout_rate']:.1%} | "
                f"{format_number(r['tool_path_m_success'], '.3f')} | {format_number(r['joint_path_rad_success'], '.3f')} | "
                f"{r['training_seconds'] / 60:.1f} | {r['training_iterations']} |"
            )
        parts.append("\n".join(rows))
    return "\n\n".join(parts)


# ------------------------------------------------------------------ traversal order
def _route_section(route: dict, route_file: Path, folder: Path) -> str:
    """The traversal-order table of a ``multipick route --json`` file and its pictures."""
    try:
        summary, settings = route["summary"], route["settings"]
    except (KeyError, TypeError):
        raise ValueError(f"--report-route {route_file}: not a multipick route --json file (no summary)") from None
    rows = [
        "| method | mean length | mean navigation (s) | above the optimum | vs the genetic algorithm | s per instance |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for row in summary.values():
        rows.append(
            f"| {row['label']} | {row['mean_length']:.1f} | {row['mean_navigation_s']:.1f} | {row['mean_gap_pct']:+.2f} % | "
            f"{row['mean_change_vs_ga_pct']:+.2f} % | {row['mean_s']:.3f} |"
        )
    pictures = []
    for picture in sorted(route_file.parent.glob("*.png")):
        shutil.copyfile(picture, folder / picture.name)
        pictures.append(f"![{picture.stem}]({picture.name})")
    proven = summary.get("reference", {}).get("proven")
    header = (
        f"## Traversal order\n\n{settings['instances']} instances of {settings['points']} picking points in "
        f"[{settings['low']:g}, {settings['high']:g}]², {'open paths' if settings['open'] else 'closed tours'}, platform "
        f"speed {settings['speed']:g} per s; the reference proved {proven} optima."
    )
    return "\n\n".join([header, "\n".join(rows), *pictures])
