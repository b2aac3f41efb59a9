"""multipick: cooperating grape-picking arms, batched worlds in torch, PPO training, Rerun recordings."""

from __future__ import annotations

import torch

from multipick.robot.arm import Arm

__all__ = ["Arm", "make_env", "make_vec_env"]
__version__ = "0.1.0"


def make_env(task: str = "dual", *, seed: int | None = None, **overrides):
    """A PettingZoo ``ParallelEnv`` of one world of ``task``.

    Args:
        task: Task name (see ``tasks.TASKS``).
        seed: Seed of the world's stream (random when None).
        **overrides: Task config fields by name, e.g. ``num_obstacles=4``, ``obstacle_reward="apf"``.

    Raises:
        ValueError: for an unknown task, an unknown field or a bad value (the message names it and
            what is allowed).
    """
    from multipick.env.parallel_env import MultiPickParallelEnv
    from tasks import make_task

    _check_seed(seed)
    return MultiPickParallelEnv(make_task(task, **overrides), seed=seed)


def make_vec_env(
    task: str = "dual",
    num_envs: int = 1024,
    *,
    device: str = "cpu",
    seed: int | None = None,
    compile: bool = False,
    **overrides,
):
    """The batched environment: ``num_envs`` worlds of ``task`` as torch tensors on ``device``.

    World ``i`` has seed ``seed + i`` (``seed`` defaults to 0), so it reproduces ``make_env(task,
    seed=seed + i)``. With ``compile=True`` the step's hot path is fused by ``torch.compile``
    (several times faster for thousands of worlds, after a first step that compiles it).

    Raises:
        ValueError: as :func:`make_env`, and for ``num_envs < 1``.
    """
    from multipick.env.vec_env import VecEnv
    from tasks import make_task

    if not isinstance(num_envs, int) or isinstance(num_envs, bool) or num_envs < 1:
        raise ValueError(f"num_envs={num_envs!r} must be an integer >= 1")
    _check_seed(seed)
    _check_device(device)
    return VecEnv(
        make_task(task, **overrides), num_envs=num_envs, device=device, seed=0 if seed is None else seed, compile=compile
    )


def _check_seed(seed) -> None:
    """Raises a one-line ``ValueError`` unless ``seed`` is None or a non-negative integer."""
    if seed is not None and (not isinstance(seed, int) or isinstance(seed, bool) or seed < 0):
        raise ValueError(f"seed={seed!r} must be None or an integer >= 0")


def _check_device(device) -> None:
    """Raises a one-line ``ValueError`` unless ``device`` names a torch device available here."""
    try:
        parsed = torch.device(device)
    except (RuntimeError, TypeError):
        raise ValueError(f"device={device!r} is not a torch device; use e.g. 'cpu' or 'cuda'") from None
    if parsed.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device={device!r} is not available on this machine; allowed: 'cpu'")
