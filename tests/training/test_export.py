"""Exported policies (TorchScript, ONNX) give the same actions as the checkpoint."""

import json

import numpy as np
import onnx
import torch
from onnx.reference import ReferenceEvaluator

import multipick
from multipick.training.checkpoint import Policy
from multipick.training.export import export_policy
from multipick.training.run import run_training


def test_torchscript_and_onnx_match_the_checkpoint(tiny_config, tmp_path):
    summary = run_training(tiny_config(task="dual", policy="shared", iterations=1), quiet=True)
    policy = Policy.load(summary["checkpoint"])
    paths = export_policy(policy, tmp_path / "export")
    env = multipick.make_vec_env("dual", num_envs=4, seed=5)
    obs = env.observations()
    rows = torch.cat([obs["picker"], obs["collector"]])
    expected = torch.cat(list(policy(obs).values()))

    scripted = torch.jit.load(str(paths["torchscript"]))
    assert torch.allclose(scripted(rows).clamp(-1, 1), expected, atol=1e-6)

    model = onnx.load(str(paths["onnx"]))
    onnx.checker.check_model(model)
    (onnx_actions,) = ReferenceEvaluator(model).run(None, {"obs": rows.numpy()})
    assert np.allclose(np.clip(onnx_actions, -1, 1), expected.numpy(), atol=1e-5)

    metadata = json.loads(paths["metadata"].read_text())
    assert metadata["agents"] == ["picker", "collector"] and metadata["observation_dim"] == rows.shape[1]


def test_per_role_policy_exports_too(tiny_config, tmp_path):
    summary = run_training(tiny_config(task="dual", policy="per-role", iterations=1), quiet=True)
    policy = Policy.load(summary["checkpoint"])
    paths = export_policy(policy, tmp_path / "export")
    env = multipick.make_vec_env("dual", num_envs=3, seed=6)
    obs = env.observations()
    rows = torch.cat([obs["picker"], obs["collector"]])
    expected = torch.cat(list(policy(obs).values()))
    assert torch.allclose(torch.jit.load(str(paths["torchscript"]))(rows).clamp(-1, 1), expected, atol=1e-6)
    (onnx_actions,) = ReferenceEvaluator(onnx.load(str(paths["onnx"]))).run(None, {"obs": rows.numpy()})
    assert np.allclose(np.clip(onnx_actions, -1, 1), expected.numpy(), atol=1e-5)
