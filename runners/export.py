"""``multipick export CHECKPOINT``: the policy as TorchScript (``policy.pt``) and ONNX (``policy.onnx``)."""

from __future__ import annotations

import argparse
from pathlib import Path

from multipick.training.checkpoint import Policy, resolve_checkpoint
from multipick.training.export import export_policy


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The command's options."""
    parser.add_argument("checkpoint", metavar="CHECKPOINT", help="a model_<N>.pt file or a run folder (its latest)")
    parser.add_argument("--out", metavar="DIR", help="output folder (default: <run folder>/export)")


def run(args: argparse.Namespace) -> int:
    """Exports and prints the written files."""
    path = resolve_checkpoint(args.checkpoint)
    policy = Policy.load(path)
    out = Path(args.out) if args.out else path.parent / "export"
    for kind, written in export_policy(policy, out).items():
        print(f"{kind:<12} {written}")
    return 0
