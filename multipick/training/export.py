"""Export a trained policy to TorchScript and ONNX, for a robot computer without the training stack."""

from __future__ import annotations

import contextlib
import inspect
import io
import json
import logging
import warnings
from pathlib import Path

import torch

import multipick
from multipick.files import atomic_write_text
from multipick.training.checkpoint import Policy

ONNX_OPSET = 18
"""ONNX operator set of the exported graph."""


def export_policy(policy: Policy, out_dir: str | Path) -> dict[str, Path]:
    """Writes ``policy.pt`` (TorchScript), ``policy.onnx`` and ``policy.json`` (what the inputs mean).

    Both networks map a raw observation ``(N, D)`` (one row per agent, the layout in
    ``policy.json``) to deterministic actions ``(N, n_joints)``; clip them to [-1, 1] and scale by
    the step limit (2° per joint by default) to get joint increments.

    Returns:
        The written paths by kind (``torchscript``, ``onnx``, ``metadata``).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    actor = policy.actor.cpu()
    paths = {"torchscript": out_dir / "policy.pt", "onnx": out_dir / "policy.onnx", "metadata": out_dir / "policy.json"}

    with warnings.catch_warnings():  # both exporters warn about their own future, not about this model
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.simplefilter("ignore", FutureWarning)
        scripted = torch.jit.script(actor.as_jit().cpu().eval())
        temporary = paths["torchscript"].with_suffix(".pt.tmp")
        scripted.save(str(temporary))
        temporary.replace(paths["torchscript"])

        # rsl-rl's models took a ``verbose`` flag here up to 5.5.1, and take none from 5.5.2 on
        takes_verbose = "verbose" in inspect.signature(actor.as_onnx).parameters
        onnx_model = (actor.as_onnx(verbose=False) if takes_verbose else actor.as_onnx()).cpu().eval()
        temporary = paths["onnx"].with_suffix(".onnx.tmp")
        _export_onnx(onnx_model, temporary)
        temporary.replace(paths["onnx"])

    env = multipick.make_vec_env(policy.task, num_envs=1, seed=0, **policy.overrides)
    metadata = {
        "task": policy.task,
        "agents": list(policy.agents),
        "iterations": policy.iterations,
        "observation_layout": [list(entry) for entry in env.observer.agent_layout()],
        "observation_dim": env.observation_dim,
        "action_dim": env.action_dim,
        "action_step_deg": env.config.scene.action_step_deg,
        "checkpoint": policy.path,
    }
    atomic_write_text(json.dumps(metadata, indent=2) + "\n", paths["metadata"])
    return paths


def _export_onnx(model: torch.nn.Module, path: Path) -> None:
    """The ONNX graph of ``model`` with a free number of rows, written to ``path``."""
    registration = logging.getLogger("torch.onnx._internal.exporter._registration")
    level = registration.level
    registration.setLevel(logging.ERROR)  # it lists the torchvision operators it skips
    with contextlib.redirect_stdout(io.StringIO()):  # the exporter reports its passes on stdout
        torch.onnx.export(
            model, model.get_dummy_inputs(), str(path), export_params=True, opset_version=ONNX_OPSET,
            input_names=model.input_names, output_names=model.output_names,
            dynamic_shapes=({0: torch.export.Dim("rows")},), dynamo=True, verbose=False, external_data=False,
        )  # fmt: skip
    registration.setLevel(level)
