"""``multipick train``: PPO on a task with ``--workers`` rollout processes, logs under ``logs/<run>/``.

With ``--workers 1`` (the default) training runs in this process. With more, this process becomes
``torch.distributed.run``'s launcher (the ``torchrun`` machinery) and starts one worker per rank;
each worker runs this same command. For several machines, run the command on each with
``--nnodes``, ``--node-rank``, ``--master-addr`` and ``--master-port``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import signal
import sys
from pathlib import Path

from multipick.configuration import coerce_field
from multipick.files import atomic_write_text
from multipick.training.config import POLICIES, TrainConfig
from runners.play import parse_overrides

DEFAULTS = TrainConfig()
WORKER_SHUTDOWN_SECONDS = 300
"""How long the launcher waits, after Ctrl-C, for the workers to save before it kills them."""
WORKER_RESTARTS = 3
"""Default times the launcher restarts the workers after one fails (elastic restarts)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The command's options."""
    parser.add_argument("--task", default=None, help=f"task to train (default: {DEFAULTS.task})")
    parser.add_argument("--workers", type=int, default=1, help="rollout worker processes on this machine (default: 1)")
    parser.add_argument(
        "--envs-per-worker", type=int, default=None, help="worlds per worker (default: the task's: 4096 worlds of pick, 512 of dual)"
    )
    parser.add_argument("--iterations", type=int, default=None, help="PPO iterations (default: until --minutes)")
    parser.add_argument(
        "--minutes", type=float, default=None, help=f"wall-clock budget in minutes (default: {DEFAULTS.minutes:g})"
    )
    parser.add_argument("--seed", type=int, default=None, help=f"run seed (default: {DEFAULTS.seed})")
    parser.add_argument("--device", default=None, help="torch device of worlds and networks (default: cpu)")
    parser.add_argument("--policy", choices=POLICIES, default=None, help="one shared policy, or one per role (default: shared)")
    parser.add_argument("--run", metavar="NAME", default=None, help="run folder name under --log-root (default: task and time)")
    parser.add_argument("--log-root", default=None, help=f"folder of the run folders (default: {DEFAULTS.log_root})")
    parser.add_argument(
        "--resume", nargs="?", const="latest", default=None, metavar="RUN",
        help="continue a run (a folder, or a name under --log-root) from its latest checkpoint; alone: the newest run",
    )  # fmt: skip
    parser.add_argument(
        "--set", action="append", default=[], metavar="FIELD=VALUE", help="override a task field, e.g. --set num_obstacles=4"
    )
    parser.add_argument(
        "--train", action="append", default=[], metavar="FIELD=VALUE",
        help="override a training field, e.g. --train steps_per_env=24 (fields: see TrainConfig)",
    )  # fmt: skip
    parser.add_argument(
        "--record-every", type=int, default=None, metavar="K",
        help=f"record episodes into <run>/recordings/ every K iterations, 0 for none (default: {DEFAULTS.record_every})",
    )  # fmt: skip
    parser.add_argument(
        "--record-worlds", type=int, default=None, metavar="W",
        help=f"worlds of each worker recorded then (default: {DEFAULTS.record_worlds})",
    )  # fmt: skip
    parser.add_argument("--eager", action="store_true", help="step the worlds without torch.compile")
    parser.add_argument("--quiet", action="store_true", help="no progress line")
    parser.add_argument(
        "--max-restarts", type=int, default=WORKER_RESTARTS, metavar="N",
        help="with --workers: restart the workers up to N times after one fails; they resume from the run's latest "
        f"checkpoint (default: {WORKER_RESTARTS})",
    )  # fmt: skip
    parser.add_argument("--worker-launch", default=None, help=argparse.SUPPRESS)  # set by the launcher for its workers
    group = parser.add_argument_group("several machines (passed to the torch.distributed.run launcher)")
    group.add_argument("--nnodes", type=int, default=1, help="machines in the run (default: 1)")
    group.add_argument("--node-rank", type=int, default=0, help="this machine's rank (default: 0)")
    group.add_argument("--master-addr", default=None, help="address of the rank-0 machine")
    group.add_argument("--master-port", type=int, default=29500, help="port on the rank-0 machine (default: 29500)")


def run(args: argparse.Namespace) -> int:
    """Validates the run, then trains here or launches the workers."""
    worker = "LOCAL_RANK" in os.environ  # started by torch.distributed.run
    if args.worker_launch:
        launch = json.loads(Path(args.worker_launch).read_text())
        config, resume = config_from_dict(launch["config"]), launch["resume"]
        args.quiet = launch["quiet"]
        restart = int(os.environ.get("TORCHELASTIC_RESTART_COUNT", "0"))
        if restart > 0:
            resume = restarted(config, launch, restart)
            if resume is None:
                return 0  # the run had already finished when a worker failed
    else:
        config, resume = build_config(args)
    if not worker and (args.workers > 1 or args.nnodes > 1):
        launch_workers(args, config, resume)
        summary_path = Path(resume or Path(config.log_root) / config.run_name) / "summary.json"
        summary = json.loads(summary_path.read_text()) if summary_path.is_file() else None
    else:
        from multipick.recording.training import training_recorder
        from multipick.training.run import run_training

        summary = run_training(config, resume=resume, quiet=args.quiet, observer_factory=training_recorder)
        if worker and (args.worker_launch or int(os.environ.get("RANK", "0")) != 0):
            return 0  # the launcher reports
    if summary is not None:
        report(summary, shielded=config.block_contacts is not None)
    return 0


def build_config(args: argparse.Namespace) -> tuple[TrainConfig, Path | None]:
    """The run's configuration from the options (and from the run being resumed).

    Raises:
        ValueError: for a bad option, an unknown field or a bad value.
    """
    if args.workers < 1:
        raise ValueError(f"--workers={args.workers} must be >= 1")
    if args.max_restarts < 0:
        raise ValueError(f"--max-restarts={args.max_restarts} must be >= 0")
    if args.nnodes < 1 or not 0 <= args.node_rank < args.nnodes:
        raise ValueError(f"--nnodes={args.nnodes} and --node-rank={args.node_rank} need 0 <= node-rank < nnodes")
    if args.nnodes > 1 and not args.master_addr:
        raise ValueError("--nnodes > 1 needs --master-addr, the address of the rank-0 machine")
    resume = None
    if args.resume is not None:
        resume = find_run(args.resume, args.log_root or DEFAULTS.log_root)
        config = config_from_dict(json.loads((resume / "config.json").read_text()))
        config.iterations = args.iterations
        if args.minutes is not None or args.iterations is not None:
            config.minutes = args.minutes  # a budget given now replaces the saved one
        config.run_name = resume.name
    else:
        config = TrainConfig(task=args.task or DEFAULTS.task)
        config = apply_task_defaults(config)
        for name, value in (
            ("task", args.task), ("envs_per_worker", args.envs_per_worker), ("seed", args.seed),
            ("device", args.device), ("policy", args.policy), ("run_name", args.run), ("log_root", args.log_root),
            ("record_every", args.record_every), ("record_worlds", args.record_worlds),
        ):  # fmt: skip
            if value is not None:
                setattr(config, name, value)
        if args.iterations is not None:
            config.iterations = args.iterations
            config.minutes = args.minutes  # an iteration count alone is the whole budget
        elif args.minutes is not None:
            config.minutes = args.minutes
        config.overrides = parse_overrides(args.set)
        config.compile_env = not args.eager
        if args.eager:
            config.compile_networks = False
        for name, value in training_fields(args.train).items():
            setattr(config, name, value)
        if config.run_name is None:
            from multipick.training.run import default_run_name

            config.run_name = default_run_name(config)
        from multipick.recording.training import new_recording_id

        config.recording_id = new_recording_id(config.run_name)
    config.validate()
    from tasks import make_task

    make_task(config.task, **config.overrides)  # a bad task or field fails here, before any worker starts
    from multipick import _check_device

    _check_device(config.device)
    return config, resume


def training_fields(items: list[str]) -> dict:
    """``--train FIELD=VALUE`` strings to checked ``TrainConfig`` values; an unknown field or a value of
    the wrong type is a ``ValueError`` naming it."""
    known = {f.name for f in dataclasses.fields(TrainConfig)} - {"overrides"}
    fields = {}
    for name, value in parse_overrides(items).items():
        if name not in known:
            raise ValueError(f"unknown training field {name!r}; known fields: {', '.join(sorted(known))}")
        fields[name] = coerce_field(TrainConfig, name, value)
    return fields


def apply_task_defaults(config: TrainConfig) -> TrainConfig:
    """``config`` with its task's ``training_defaults`` set (an unknown task is left for ``make_task`` to reject)."""
    from tasks import TASKS

    task_class = TASKS.get(config.task)
    for name, value in (task_class.training_defaults if task_class else {}).items():
        setattr(config, name, value)
    return config


def restarted(config: TrainConfig, launch: dict, restart: int) -> Path | None:
    """After an elastic restart: the run folder to resume from its latest checkpoint, with the budget
    that was left (``config`` is changed in place); None when nothing is left to do."""
    import time

    from multipick.training.checkpoint import checkpoints

    run_dir = Path(launch["resume"] or Path(config.log_root) / config.run_name)
    saved = checkpoints(run_dir)
    done = saved[-1][0] if saved else launch["first_iteration"]
    if config.iterations is not None:
        config.iterations = launch["first_iteration"] + config.iterations - done
        if config.iterations <= 0:
            return None
    spent = (time.time() - launch["started"]) / 60.0
    if config.minutes is not None:
        config.minutes = max(config.minutes - spent, 1e-3)
    if config.late_after_minutes is not None:  # the late worlds still start at the same time
        config.late_after_minutes = max(config.late_after_minutes - spent, 1e-3)
    print(f"workers restarted ({restart}): resuming {run_dir} from iteration {done}", file=sys.stderr)
    return run_dir if saved else launch["resume"]


def config_from_dict(values: dict) -> TrainConfig:
    """A training config from its JSON form."""
    values = dict(values)
    values["hidden_dims"] = tuple(values["hidden_dims"])
    if values.get("critic_hidden_dims") is not None:
        values["critic_hidden_dims"] = tuple(values["critic_hidden_dims"])
    return TrainConfig(**values)


def find_run(name: str, log_root: str) -> Path:
    """The run folder to resume: a path, a name under ``log_root``, or ``latest`` (the newest run).

    Raises:
        ValueError: when there is no such run.
    """
    root = Path(log_root)
    if name == "latest":
        runs = [p for p in root.glob("*/config.json")] if root.is_dir() else []
        if not runs:
            raise ValueError(f"no run to resume under {root}/; train one first or pass --resume RUN")
        return max(runs, key=lambda p: p.stat().st_mtime).parent
    for candidate in (Path(name), root / name):
        if (candidate / "config.json").is_file():
            return candidate
    raise ValueError(f"no run {name!r} to resume (looked for {name}/config.json and {root / name}/config.json)")


def launch_workers(args: argparse.Namespace, config: TrainConfig, resume: Path | None) -> None:
    """Runs ``args.workers`` workers per machine through ``torch.distributed.run``.

    Raises:
        ValueError: when a worker fails (the run's ``train.log`` has the details).
    """
    from torch.distributed import run as torchrun
    from torch.distributed.elastic.multiprocessing.api import SignalException
    from torch.distributed.elastic.multiprocessing.errors import ChildFailedError

    run_dir = resume or Path(config.log_root) / config.run_name
    run_dir.mkdir(parents=True, exist_ok=True)
    import time

    from multipick.training.checkpoint import checkpoints

    saved = checkpoints(resume) if resume is not None else []
    launch = {
        "config": config.as_dict(), "resume": None if resume is None else str(resume), "quiet": args.quiet,
        "first_iteration": saved[-1][0] if saved else 0, "started": time.time(),
    }  # fmt: skip
    launch_file = run_dir / "launch.json"
    atomic_write_text(json.dumps(launch, indent=2) + "\n", launch_file)
    launcher = ["--nproc-per-node", str(args.workers), "--nnodes", str(args.nnodes)]
    if args.nnodes == 1:
        launcher += ["--standalone"]
    else:
        launcher += ["--node-rank", str(args.node_rank), "--master-addr", args.master_addr,
                     "--master-port", str(args.master_port)]  # fmt: skip
    # The workers run in their own sessions: the launcher forwards Ctrl-C (and SIGTERM) to them once
    # and gives them time to finish the iteration, validate and write the checkpoint.
    launcher += ["--shutdown-timeout", str(WORKER_SHUTDOWN_SECONDS), "--max-restarts", str(args.max_restarts)]
    launcher += ["--module", "runners.cli", "train", "--worker-launch", str(launch_file)]
    os.environ.setdefault("OMP_NUM_THREADS", str(max(1, (os.cpu_count() or 1) // args.workers)))
    # Workers keep their own store per restart: a store shared with the rendezvous hands restarted
    # workers the addresses of the ones that died (pytorch/pytorch#135712)
    os.environ.setdefault("TORCH_DISABLE_SHARE_RDZV_TCP_STORE", "1")
    # Every signal this process receives also lands in this pipe, whatever handler torchrun installs:
    # a Ctrl-C can reach the launcher anywhere in torchrun's code, even where it surfaces as another error
    signals_read, signals_written = os.pipe()
    for end in (signals_read, signals_written):
        os.set_blocking(end, False)
    previous_wakeup = signal.set_wakeup_fd(signals_written)
    try:
        torchrun.run(torchrun.parse_args(launcher))
    except SignalException as signalled:  # Ctrl-C or SIGTERM: the workers have stopped and saved
        print(f"\nworkers stopped on {signalled.sigval.name}", file=sys.stderr)
    except ChildFailedError as error:
        failures = ", ".join(f"rank {rank} exit {failure.exitcode}" for rank, failure in error.failures.items())
        raise ValueError(f"a training worker failed ({failures}); see {Path(config.log_root) / config.run_name}/train.log") from None
    except Exception:
        received = _received_signals(signals_read)
        if not received & {signal.SIGINT, signal.SIGTERM}:
            raise
        name = signal.Signals(min(received & {signal.SIGINT, signal.SIGTERM})).name
        print(f"\nworkers stopped on {name}", file=sys.stderr)
    finally:
        signal.set_wakeup_fd(previous_wakeup)
        os.close(signals_read)
        os.close(signals_written)


def _received_signals(read_end: int) -> set[int]:
    """The signal numbers written to a ``signal.set_wakeup_fd`` pipe so far."""
    received = set()
    try:
        while chunk := os.read(read_end, 512):
            received.update(chunk)
    except BlockingIOError:
        pass
    return received


def report(summary: dict, shielded: bool = False) -> None:
    """Where the run's policy is and how to evaluate and replay it (``shielded``: behind the shield too,
    for a policy trained with its contacts blocked)."""
    checkpoint = summary.get("checkpoint")
    state = "stopped early" if summary.get("stopped") else "done"
    success = summary["success_rate"]  # NaN where no training episode has ended yet
    success = "no training episode ended" if math.isnan(success) else f"last success rate {success:.1%}"
    print(
        f"training {state}: {summary['iterations']} iterations in {summary['seconds'] / 60:.1f} min, "
        f"{success}, {summary['env_steps_per_second']:,.0f} env-steps/s"
    )
    best = summary.get("best")
    if best:
        checkpoint = best["checkpoint"]
        alone = f" ({best['alone_success_rate']:.1%} with no move blocked)" if "alone_success_rate" in best else ""
        print(f"best on {best['episodes']} validation scenes: iteration {best['iteration']}, success {best['success_rate']:.1%}{alone}")
    print(f"policy: {checkpoint}")
    planners = " --planner policy,policy+shield" if shielded else ""
    print(f"evaluate it: multipick evaluate --checkpoint {checkpoint}{planners} --episodes 1000 --seed 7")
    print(f"replay it:   multipick play --checkpoint {checkpoint} --episodes 5")
    print(f"continue:    multipick train --resume {summary['run_dir']}")
    if (Path(summary["run_dir"]) / "recordings").is_dir():
        print(f"recordings:  multipick replay {summary['run_dir']} (--web without a display, --summary, --verify)")
