"""``torch.compile`` as the step, the rollout and the update use it: one shape per kernel, and on the
CPU a C++ wrapper around the fused loops.

Inductor's default wrapper is generated Python. Every call runs it to allocate the kernel's
buffers and views (two or three dozen for a world-step kernel) before the C++ loops start. The C++
wrapper does the same work in the compiled library. The loops are the same, so the values are the
same bit for bit (200 `dual` steps of 512 worlds compared). The step took 4.77 against 5.30 ms at
512 worlds and 12.76 against 13.58 ms at 4096, alternated in one process on two CPU cores. A cold
compile cache takes a few seconds longer per kernel. CUDA keeps inductor's default wrapper: it is
not measured there.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

RECOMPILE_LIMIT = 32
"""Shapes (and grad modes) one compiled function may meet before it runs eager. A training run meets
many: the actor and the critic share one network function, each compiled for the rollout's rows and
the update's mini-batches, and a late phase adds its own, as do the validation worlds beside the
training ones. Dynamo's default of 8 left a late phase's networks eager."""


def compiled(function: Callable, device: torch.device | str, enabled: bool = True) -> Callable:
    """``function`` compiled by ``torch.compile`` for fixed shapes (``dynamic=False``: a new shape
    compiles again), with inductor's C++ wrapper when ``device`` is the CPU.

    Args:
        function: What to compile: a function, a bound method or a module.
        device: The device of the tensors it runs on.
        enabled: False: ``function`` itself, eager (an environment built with ``compile=False``).
    """
    if not enabled:
        return function
    torch._dynamo.config.recompile_limit = max(torch._dynamo.config.recompile_limit, RECOMPILE_LIMIT)
    options = {"cpp_wrapper": True} if torch.device(device).type == "cpu" else None
    return torch.compile(function, dynamic=False, options=options)
