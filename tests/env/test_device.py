"""The batched environment on a CUDA device computes what it computes on the CPU (run where a GPU exists)."""

import pytest
import torch

import multipick

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


def test_cuda_step_matches_cpu_step():
    B = 64
    cpu = multipick.make_vec_env("dual", num_envs=B, seed=9)
    gpu = multipick.make_vec_env("dual", num_envs=B, seed=9, device="cuda")
    assert torch.allclose(cpu.world.stem_point, gpu.world.stem_point.cpu(), atol=1e-5)
    generator = torch.Generator().manual_seed(0)
    for _ in range(30):
        action = {agent: torch.rand(B, 4, generator=generator) * 2 - 1 for agent in cpu.agents}
        a = cpu.step(action)
        b = gpu.step({agent: value.cuda() for agent, value in action.items()})
        for agent in cpu.agents:
            assert b[0][agent].device.type == "cuda"
            assert torch.allclose(a[1][agent], b[1][agent].cpu(), atol=1e-4)
            assert torch.equal(a[2][agent], b[2][agent].cpu())
