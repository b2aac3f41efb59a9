"""Checkpoints: finding a run's latest or best one, and loading a policy for inference (written with ``multipick.files``)."""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import torch
from rsl_rl.utils import resolve_class
from tensordict import TensorDict

CHECKPOINT_PATTERN = re.compile(r"^model_(\d+)\.pt$")
"""A run's checkpoints are ``model_<iterations done>.pt``."""
BEST_CHECKPOINT = "model_best.pt"
"""The checkpoint that did best on the held-out validation scenes so far."""
AVERAGE_STATE = "actor_average_state_dict"
"""The key of a checkpoint's averaged actor (``TrainConfig.average_decay``): the policy it hands on."""


def checkpoints(run_dir: str | Path) -> list[tuple[int, Path]]:
    """A run's checkpoints as ``(iterations done, path)``, oldest first."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        return []
    found = []
    for path in run_dir.iterdir():
        match = CHECKPOINT_PATTERN.match(path.name)
        if match:
            found.append((int(match.group(1)), path))
    return sorted(found)


def latest_checkpoint(run_dir: str | Path) -> Path | None:
    """The checkpoint with the most iterations in ``run_dir``, or None."""
    found = checkpoints(run_dir)
    return found[-1][1] if found else None


def resolve_checkpoint(path: str | Path) -> Path:
    """A checkpoint file, or a run folder's best checkpoint (by validation), else its latest.

    Raises:
        ValueError: when there is no such file or the folder holds no checkpoint.
    """
    path = Path(path)
    if path.is_dir() and (path / BEST_CHECKPOINT).is_file():
        return path / BEST_CHECKPOINT
    if path.is_dir():
        latest = latest_checkpoint(path)
        if latest is None:
            raise ValueError(f"{path} holds no checkpoint (model_<N>.pt); pass a checkpoint file or a run folder")
        return latest
    if not path.is_file():
        raise ValueError(f"checkpoint {str(path)!r} does not exist; pass a model_<N>.pt file or a run folder")
    return path


def read_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict:
    """The saved dictionary of a multipick checkpoint.

    Raises:
        ValueError: for a missing, truncated or foreign file.
    """
    path = resolve_checkpoint(path)
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as error:  # torch raises many kinds for a damaged file
        reason = str(error).splitlines()[0] if str(error) else type(error).__name__
        if len(reason) < 12:  # torch's unpickler can say as little as a byte value
            reason = f"{type(error).__name__}: {reason}"
        raise ValueError(
            f"{path} is not a readable checkpoint: truncated, damaged or not a torch file ({reason[:120]})"
        ) from None
    infos = payload.get("infos") if isinstance(payload, dict) else None
    if not isinstance(infos, dict) or "train_config" not in infos or "actor_state_dict" not in payload:
        raise ValueError(f"{path} is not a multipick checkpoint (no training config or actor inside)")
    payload["path"] = str(path)
    return payload


class Policy:
    """A trained actor on plain tensors: per-agent observations in, deterministic actions out.

    The actor is the checkpoint's averaged actor where its run kept one (``average_decay``), else
    the training actor.

    Args:
        payload: A checkpoint as :func:`read_checkpoint` returns it.
        device: Device of the network.
    """

    def __init__(self, payload: dict, device: str | torch.device = "cpu"):
        infos = payload["infos"]
        self.train_config: dict = infos["train_config"]
        self.task: str = self.train_config["task"]
        self.overrides: dict = dict(self.train_config["overrides"])
        self.agents: tuple[str, ...] = tuple(infos["agents"])
        self.iterations: int = int(payload["iter"])
        self.path: str = payload.get("path", "")
        self.device = torch.device(device)
        rsl_cfg = infos["rsl_rl"]
        dims = infos["dims"]
        obs = TensorDict(
            {"policy": torch.zeros(1, dims["policy"]), "critic": torch.zeros(1, dims["critic"])}, batch_size=[1]
        )
        actor_class, actor_cfg = resolve_class(rsl_cfg["actor"])
        self.actor = actor_class(obs, rsl_cfg["obs_groups"], "actor", dims["actions"], **actor_cfg)
        self.actor.load_state_dict(payload.get(AVERAGE_STATE, payload["actor_state_dict"]))  # the run's policy
        self.actor.to(self.device).eval()
        self.network = inference_network(self.actor)

    @classmethod
    def load(cls, path: str | Path, device: str | torch.device = "cpu") -> Policy:
        """The policy of a checkpoint file (or of a run folder's latest checkpoint)."""
        return cls(read_checkpoint(path), device)

    def check_env(self, env) -> None:
        """Raises ``ValueError`` unless ``env`` gives the agents and observation length the policy was trained on."""
        trained = self.actor.obs_dim
        if tuple(env.agents) != self.agents or env.observation_dim != trained:
            raise ValueError(
                f"{self.path} was trained on agents {self.agents} with {trained} observation values; this "
                f"environment has agents {tuple(env.agents)} with {env.observation_dim} (another task, observation "
                "set or multipick version)"
            )

    @torch.inference_mode()
    def __call__(self, observations: dict[str, torch.Tensor], env_ids: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Deterministic actions ``(m, n_joints)`` per agent for observation rows ``(m, D)`` per agent.

        ``env_ids`` ``(m,)``, the worlds the rows belong to (an actor's contract in ``run_episodes``),
        changes nothing: each row's action depends on its own observation only.
        """
        if set(observations) != set(self.agents):
            raise ValueError(f"the policy was trained for agents {self.agents}, got {tuple(observations)}")
        rows = torch.cat([observations[agent].to(self.device) for agent in self.agents], dim=0)  # (A m, D)
        return dict(zip(self.agents, self.network(rows).clamp_(-1.0, 1.0).chunk(len(self.agents), dim=0)))


def inference_network(actor: torch.nn.Module) -> torch.nn.Module:
    """``actor``'s deterministic copy that maps raw observation rows ``(N, D)`` to mean actions
    ``(N, n)``, the network of the exported policy (see :mod:`multipick.training.export`).

    It is frozen as TorchScript where the installed torch still scripts: the same actions as the
    actor's own forward pass, without its TensorDict input and its per-module Python calls (on two
    CPU cores ~0.07 instead of ~0.3 ms for one row, ~1.2 instead of ~1.9 ms for 1000 rows).
    Elsewhere it is the eager copy.
    """
    network = actor.as_jit().eval()
    try:
        with warnings.catch_warnings():  # TorchScript warns about its own future, not about this network
            warnings.simplefilter("ignore", DeprecationWarning)
            return torch.jit.freeze(torch.jit.script(network))
    except (AttributeError, RuntimeError):  # a torch without TorchScript
        return network
