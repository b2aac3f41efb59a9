"""The compiled hot path computes what the eager one does."""

import torch

import multipick


def test_compiled_step_matches_eager_step():
    B = 32
    eager = multipick.make_vec_env("pick", num_envs=B, seed=5)
    fused = multipick.make_vec_env("pick", num_envs=B, seed=5, compile=True)
    generator = torch.Generator().manual_seed(1)
    resets = 0
    for _ in range(40):
        action = {"picker": torch.rand(B, 4, generator=generator) * 2 - 1}
        a = eager.step(action)
        b = fused.step(action)
        assert torch.allclose(a[0]["picker"], b[0]["picker"], atol=1e-4)
        assert torch.allclose(a[1]["picker"], b[1]["picker"], atol=1e-4)
        assert torch.equal(a[2]["picker"], b[2]["picker"]) and torch.equal(a[3]["picker"], b[3]["picker"])
        resets += int(a[2]["picker"].sum() + a[3]["picker"].sum())
    assert resets > 0  # compiled resets were exercised too
    assert torch.allclose(eager.world.stem_point, fused.world.stem_point, atol=1e-5)
