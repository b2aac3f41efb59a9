"""The ``multipick`` command: one subcommand per runner, one clear line on bad input."""

from __future__ import annotations

import argparse
import sys

from runners import ablate, bench, evaluate, export, library, play, replay, route, train

COMMANDS = {
    "train": (train, "train the agents with PPO (rsl-rl), in one process or several rollout workers"),
    "play": (play, "run episodes and print their outcome and reward breakdown"),
    "evaluate": (evaluate, "evaluate a trained policy on held-out scenes: success, collisions, steps, path, reward terms"),
    "replay": (replay, "open recordings in the Rerun viewer, or summarise or verify them"),
    "export": (export, "export a trained policy to TorchScript and ONNX for a robot computer"),
    "bench": (bench, "measure env-steps/s of the batched world and the PettingZoo loop"),
    "library": (library, "plan the collection path library once and measure the planning time it saves"),
    "route": (route, "order the platform's picking points: GA, policy, optimum"),
    "ablate": (ablate, "train and evaluate variants of pick: obstacle reward, observation sets"),
}


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand."""
    parser = argparse.ArgumentParser(prog="multipick", description="Cooperating grape-picking arms trained with deep RL.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        module.add_arguments(sub.add_parser(name, help=help_text, description=help_text))
    return parser


def main(argv: list[str] | None = None) -> int:
    """Runs a subcommand; bad input ends with one line on stderr and exit status 2."""
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    if args.command is None:
        parser.print_help()
        return 2
    module, _ = COMMANDS[args.command]
    try:
        return module.run(args)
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
