"""Exported policies (TorchScript, ONNX) give the same actions as the checkpoint."""

import json

import numpy as np
import onnx
import pytest
import torch
from onnx.reference import ReferenceEvaluator

import multipick
from multipick.training.checkpoint import Policy
from multipick.training.export import export_policy
from multipick.training.run import run_training
from multipick.training.validation import deterministic_actions


def exported_and_expected(tiny_config, tmp_path, policy_kind: str, seed: int, distribution: str = "gaussian"):
    """Trains a tiny dual policy, exports it, and returns the paths, observation rows and checkpoint actions."""
    config = tiny_config(task="dual", policy=policy_kind, iterations=1, action_distribution=distribution)
    summary = run_training(config, quiet=True)
    policy = Policy.load(summary["checkpoint"])
    paths = export_policy(policy, tmp_path / "export")
    obs = multipick.make_vec_env("dual", num_envs=4, seed=seed).observations()
    rows = torch.cat([obs["picker"], obs["collector"]])
    actions = torch.cat(list(policy(obs).values()))
    # The policy's inference network gives the very actions of the actor's own forward pass
    with torch.inference_mode():
        assert torch.equal(actions, torch.cat(list(deterministic_actions(policy.actor, policy.agents, obs).values())))
    return paths, rows, actions


@pytest.mark.parametrize(
    "policy_kind, distribution", [("shared", "gaussian"), ("per-role", "gaussian"), ("shared", "beta"), ("per-role", "gaussian-per-state")]
)
def test_torchscript_and_onnx_match_the_checkpoint(tiny_config, tmp_path, policy_kind, distribution):
    paths, rows, expected = exported_and_expected(tiny_config, tmp_path, policy_kind, seed=5, distribution=distribution)

    scripted = torch.jit.load(str(paths["torchscript"]))
    assert torch.allclose(scripted(rows).clamp(-1, 1), expected, atol=1e-6)

    model = onnx.load(str(paths["onnx"]))
    onnx.checker.check_model(model)
    (onnx_actions,) = ReferenceEvaluator(model).run(None, {"obs": rows.numpy()})
    assert np.allclose(np.clip(onnx_actions, -1, 1), expected.numpy(), atol=1e-5)

    metadata = json.loads(paths["metadata"].read_text())
    assert metadata["agents"] == ["picker", "collector"] and metadata["observation_dim"] == rows.shape[1]
    assert sorted(p.name for p in paths["onnx"].parent.iterdir()) == ["policy.json", "policy.onnx", "policy.pt"]
