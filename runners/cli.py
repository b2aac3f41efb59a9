"""The ``multipick`` command: one subcommand per runner, one clear line on bad input."""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from runners.heap import keep_freed_memory
from runners.shared_cores import own_processes, running_processes, share_busy_cores

# Each subcommand's module and help line; a module is imported only when its subcommand runs (or
# for the full help), so a command starts without loading what only the others need.
COMMANDS = {
    "train": ("runners.train", "train the agents with PPO (rsl-rl), in one process or several rollout workers"),
    "play": ("runners.play", "run episodes and print their outcome and reward breakdown"),
    "evaluate": ("runners.evaluate", "evaluate a trained policy on held-out scenes: success, collisions, steps, path, reward terms"),
    "replay": ("runners.replay", "open recordings in the Rerun viewer, or summarise or verify them"),
    "export": ("runners.export", "export a trained policy to TorchScript and ONNX for a robot computer"),
    "bench": ("runners.bench", "measure env-steps/s of the batched world and the PettingZoo loop"),
    "library": ("runners.library", "plan the collection path library once and measure the planning time it saves"),
    "route": ("runners.route", "order the platform's picking points: GA, policy, optimum"),
    "ablate": ("runners.ablate", "train and evaluate variants of pick: obstacle reward, observation sets"),
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The argument parser: every subcommand, with the options of ``command`` (of all when None)."""
    parser = argparse.ArgumentParser(prog="multipick", description="Cooperating grape-picking arms trained with deep RL.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        subparser = sub.add_parser(name, help=help_text, description=help_text)
        if command in (None, name):
            importlib.import_module(module).add_arguments(subparser)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Runs a subcommand; bad input ends with one line on stderr and exit status 2."""
    if argv is None:  # the command itself, torch not imported yet: see runners/shared_cores.py
        notice = share_busy_cores(running_processes(), own_processes(), os.environ)
        if notice:
            print(notice, file=sys.stderr, flush=True)
        keep_freed_memory()  # see runners/heap.py: no fresh pages faulted in at every step
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv[0] if argv and argv[0] in COMMANDS else None)
    args = parser.parse_args(argv)
    args.argv = argv
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return importlib.import_module(COMMANDS[args.command][0]).run(args)
    except ValueError as error:
        print(f"multipick {args.command}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"multipick {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the output went to a pipe that closed early (``| head``)
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
