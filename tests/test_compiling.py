"""The compiled kernels' wrapper choice and values."""

import torch

import multipick.compiling as compiling
from multipick.compiling import compiled


def _ramp(x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    gap = torch.linalg.vector_norm(x - y, dim=-1)
    return gap.clamp(min=0.1), (gap < 0.5) & (x[..., 0] > 0)


def test_a_cpu_kernel_gives_the_eager_values_for_each_shape():
    generator = torch.Generator().manual_seed(0)
    kernel = compiled(_ramp, "cpu")
    for rows in (8, 33):  # a second shape compiles again
        x, y = torch.randn(2, rows, 3, generator=generator)
        gap, near = kernel(x, y)
        want_gap, want_near = _ramp(x, y)
        torch.testing.assert_close(gap, want_gap)  # fused, the norm may round differently
        assert torch.equal(near, want_near)


def test_the_cpp_wrapper_is_asked_for_on_the_cpu_only(monkeypatch):
    asked = []
    monkeypatch.setattr(compiling.torch, "compile", lambda function, **kwargs: asked.append(kwargs) or function)
    compiled(_ramp, "cpu")
    compiled(_ramp, torch.device("cuda"))
    assert asked == [{"dynamic": False, "options": {"cpp_wrapper": True}}, {"dynamic": False, "options": None}]
    assert compiled(_ramp, "cpu", enabled=False) is _ramp  # eager: the function itself, nothing compiled
    assert len(asked) == 2


def test_a_compiled_function_may_meet_more_shapes_than_dynamos_default(monkeypatch):
    # A training run's late phase compiles the shared network function for new rows: past the 8 of dynamo's default
    monkeypatch.setattr(compiling.torch, "compile", lambda function, **kwargs: function)
    with torch._dynamo.config.patch(recompile_limit=8):  # restored after, as dynamo's own tests set it
        compiled(_ramp, "cpu", enabled=False)
        assert torch._dynamo.config.recompile_limit == 8  # eager: nothing to compile, nothing changed
        compiled(_ramp, "cpu")
        assert torch._dynamo.config.recompile_limit == compiling.RECOMPILE_LIMIT > 8
