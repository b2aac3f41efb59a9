"""``multipick replay``: open recordings in the Rerun viewer, summarise them, or verify them by re-simulation.

``PATH`` is an ``.rrd`` file or a run folder (its ``recordings/*.rrd``, which the viewer merges into
one run). ``--summary`` reads the files back and prints, per episode and agent, the summed reward
terms, steps and outcome; ``--verify`` re-simulates every recorded episode from its seed and
actions and checks each step's reward terms against the recording, exiting 1 on a mismatch.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import time
import warnings

from multipick.env.vec_env import REWARD_TERMS

# Rows printed before the totals (the JSON has every episode).
SHOWN_EPISODES = 50


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The command's options."""
    parser.add_argument("paths", nargs="+", metavar="PATH", help="an .rrd file or a run folder (its recordings/)")
    action = parser.add_mutually_exclusive_group()
    action.add_argument("--summary", action="store_true", help="print each episode's summed reward terms, steps and outcome")
    action.add_argument("--verify", action="store_true", help="re-simulate every episode and check its reward terms; exit 1 on a mismatch")
    action.add_argument("--web", action="store_true", help="serve the web viewer instead of opening the native one")
    parser.add_argument("--web-port", type=int, default=9090, help="port of the web viewer (default: 9090)")
    parser.add_argument("--eager", action="store_true", help="--verify without torch.compile even for compiled recordings (then pass --atol)")
    parser.add_argument("--atol", type=float, default=0.0, help="--verify: largest difference allowed per reward term (default: 0, exact)")
    parser.add_argument("--json", metavar="PATH", help="--summary or --verify: also write the result as JSON to PATH")


def run(args: argparse.Namespace) -> int:
    """Opens, summarises or verifies the recordings."""
    from multipick.recording.reader import recording_files

    files = [file for path in args.paths for file in recording_files(path)]
    if args.atol < 0:
        raise ValueError(f"--atol={args.atol} must be >= 0")
    if args.json and not (args.summary or args.verify):
        raise ValueError("--json goes with --summary or --verify")
    if args.summary or args.verify:
        from multipick.recording.reader import read_episodes

        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            episodes = read_episodes(files)
        for warning in caught:
            print(f"multipick replay: warning: {warning.message}", file=sys.stderr)
        if args.summary:
            result = summarise(episodes)
            print(format_summary(result))
        else:
            result = verify(episodes, args.eager, args.atol)
            print(format_verification(result))
        if args.json:
            from runners.bench import write_json

            write_json(args.json, result)
        return 0 if not args.verify or result["passed"] else 1
    return open_viewer(files, args.web, args.web_port)


# ---------------------------------------------------------------------- summary
def summarise(episodes) -> dict:
    """Per episode and agent: the summed reward terms of the recorded steps, steps and outcome."""
    rows = []
    for episode in episodes:
        sums = episode.reward_terms.sum(axis=0)  # (A, T)
        rows.append({
            "file": str(episode.file), "root": episode.root or "/", "episode": episode.number,
            "world_seed": episode.world_seed, "stream_episode": episode.stream_episode, "iteration": episode.iteration,
            "steps": episode.steps, "outcome": episode.result.get("outcome", "?"),
            "bunches_placed": episode.result.get("bunches_placed"),
            "agents": {
                agent: {**{term: float(sums[a, t]) for t, term in enumerate(REWARD_TERMS)}, "total": float(sums[a].sum())}
                for a, agent in enumerate(episode.agents)
            },
        })  # fmt: skip
    outcomes = [row["outcome"] for row in rows]
    return {
        "files": sorted({row["file"] for row in rows}),
        "episodes": rows,
        "counts": {name: outcomes.count(name) for name in ("success", "collision", "timeout")},
    }


def format_summary(result: dict) -> str:
    """The summary as printed: one row per episode and agent, then the outcome counts."""
    header = f"{'root':<20}{'ep':>4} {'agent':<10}{'outcome':<11}{'steps':>6}{'placed':>7}"
    lines = [header + "".join(f"{t:>10}" for t in REWARD_TERMS) + f"{'total':>10}"]
    for row in result["episodes"][:SHOWN_EPISODES]:
        placed = "" if row["bunches_placed"] is None else row["bunches_placed"]
        for agent, sums in row["agents"].items():
            lines.append(
                f"{row['root']:<20}{row['episode']:>4} {agent:<10}{row['outcome']:<11}{row['steps']:>6}{placed!s:>7}"
                + "".join(f"{sums[t]:>10.3f}" for t in REWARD_TERMS) + f"{sums['total']:>10.3f}"
            )  # fmt: skip
    total = len(result["episodes"])
    if total > SHOWN_EPISODES:
        lines.append(f"(rows of the first {SHOWN_EPISODES} of {total} episodes; --json has them all)")
    counts = ", ".join(f"{name} {count}" for name, count in result["counts"].items())
    lines.append(f"{total} episodes in {len(result['files'])} file(s): {counts}")
    return "\n".join(lines)


# ---------------------------------------------------------------------- verification
def verify(episodes, eager: bool, atol: float) -> dict:
    """Re-simulates the episodes and lists the mismatches."""
    import multipick
    from multipick.recording.verify import verify_episodes

    def make_env(task, num_envs, compiled, **overrides):
        return multipick.make_vec_env(task, num_envs=num_envs, compile=compiled, **overrides)

    started = time.perf_counter()
    mismatches = verify_episodes(episodes, make_env, compile=False if eager else None, atol=atol)
    return {
        "episodes": len(episodes),
        "steps": sum(e.steps for e in episodes),
        "mismatches": [str(m) for m in mismatches],
        "passed": not mismatches,
        "atol": atol,
        "seconds": time.perf_counter() - started,
    }


def format_verification(result: dict) -> str:
    """The verification as printed."""
    lines = [f"mismatch: {line}" for line in result["mismatches"]]
    tolerance = "exactly" if result["atol"] == 0 else f"within {result['atol']:g}"
    if result["passed"]:
        lines.append(
            f"verified {result['episodes']} episodes ({result['steps']} steps): every reward term matches the recording "
            f"{tolerance} ({result['seconds']:.1f} s)"
        )
    else:
        lines.append(f"{len(result['mismatches'])} of {result['episodes']} episodes do not match the recording {tolerance}")
    return "\n".join(lines)


# ---------------------------------------------------------------------- viewer
def viewer_command(files, web: bool, port: int) -> list[str]:
    """The ``rerun`` command that shows the files (natively, or in the browser with ``web``)."""
    executable = shutil.which("rerun")
    command = [executable] if executable else [sys.executable, "-m", "rerun"]
    command += [str(f) for f in files]
    if web:
        command += ["--web-viewer", "--web-viewer-port", str(port)]
    return command


def open_viewer(files, web: bool, port: int) -> int:
    """Runs the Rerun viewer on the files until it is closed (or, with ``web``, until Ctrl-C)."""
    for file in files:
        with open(file, "rb") as handle:
            if handle.read(4) != b"RRF2":
                raise ValueError(f"{file} is not a Rerun recording (.rrd)")
    if not web and sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise ValueError("no display to open the viewer on; pass --web to serve the web viewer, or --summary")
    command = viewer_command(files, web, port)
    if web:
        print(f"serving the web viewer on http://localhost:{port} (Ctrl-C stops it)", flush=True)
    try:
        return subprocess.call(command)
    except KeyboardInterrupt:
        return 0
