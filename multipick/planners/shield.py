"""A safety shield around a policy: every move is tested against the world's collision model first.

A learned policy fails mostly by touching an obstacle. Before each step the shield tests every
world's proposed move (all arms at once) with :meth:`World.contact_if_moved`, the environment's
own contact test. A world whose move would touch something gets the closest safe alternative
instead: ``candidates`` moves drawn around the policy's action, and standing still. Standing still
is safe wherever the scene itself holds still (the arm stands where it stood a step ago, which
touched nothing), so in ``pick`` and ``dual`` the shield rules out every collision; its cost is a time-out
where the policy keeps pushing the same way. The nudge off the blocked direction often lets the
policy find its way round (the next observation differs), as a robot's safety controller would.

A shielded actor that plans some worlds' moves itself on the same collision model (such as
:class:`~multipick.planners.fallback.PlannerFallback` following an RRT-Connect path checked with
a margin) says which with a ``checked_moves(env_ids)`` method; the shield does not test those again.
An actor with a ``replaced_moves(env_ids)`` method is told which worlds' moves the shield replaced
(the fallback hands a world the shield keeps blocking to its planner).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from multipick.configuration import check_range
from multipick.env.vec_env import VecEnv
from multipick.world.safe_moves import closest_safe_moves


@dataclass
class ShieldConfig:
    """Settings of the safety shield."""

    candidates: int = 64
    """Alternative moves tried for a world whose own move would touch something (0: standing still only, as ``--train block_contacts`` trains)."""
    spread: float = 0.7
    """Standard deviation of the alternatives around the policy's action (in action units, ±1 a full step)."""
    seed: int = 0
    """Seed of the alternatives."""
    compiled: bool = False
    """Test moves through one kernel compiled ahead of time, for one-arm tasks (before the first step: ~1 min on two CPU cores the first time, then ~8 s from the cache folder; about 3× cheaper tests, the same contacts)."""

    def validate(self) -> None:
        """Raises ``ValueError`` naming the first bad field."""
        check_range("candidates", self.candidates, 0)
        check_range("spread", self.spread, 0.0, open_low=True)


class SafetyShield:
    """An actor that passes ``act``'s actions on, replacing each move that would touch something.

    Args:
        env: The batched environment the actions are for (its world is read, never moved).
        act: The shielded actor, ``act(observations, env_ids)``: the observation rows per agent
            ``(m, D)`` of the worlds ``env_ids`` ``(m,)`` → their actions ``(m, n)``. If it has a
            ``checked_moves(env_ids)`` method, the ``(m,)`` bool it returns after the call marks the
            moves already checked against the environment's collision model, which pass untested.
            If it has a ``replaced_moves(env_ids)`` method, it is called with the worlds ``(j,)``
            whose moves were replaced, whenever there are any.
        config: Shield settings.

    Attributes:
        interventions: Steps at which each world's move was replaced, ``(B,)``.
        compile_seconds: Wall time of compiling the contact test, or of exporting it and loading
            the kernel compiled before from the cache folder (``compiled``; 0 when eager).
    """

    def __init__(self, env: VecEnv, act: Callable, config: ShieldConfig | None = None):
        self.env = env
        self.act = act
        self.config = config or ShieldConfig()
        self.config.validate()
        self.generator = torch.Generator(device=env.device).manual_seed(self.config.seed)
        self.interventions = torch.zeros(env.num_envs, dtype=torch.int64, device=env.device)
        if self.config.compiled and env.world.num_arms != 1:
            # two arms and a carried bunch make a kernel that takes minutes to compile
            raise ValueError(f"--shield compiled=true compiles the contact test of one arm (task pick); this task has "
                             f"{env.world.num_arms} arms: leave compiled off")  # fmt: skip
        self.compile_seconds = env.world.compile_contact_test() if self.config.compiled else 0.0

    def __call__(self, observations: dict[str, torch.Tensor], env_ids: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """This step's actions: the policy's, or the safe alternative closest to them.

        Args:
            observations: Per agent, the observation rows of the worlds ``env_ids``, ``(m, D)``.
            env_ids: The worlds deciding now, ``(m,)`` (default: all of them, in order).
        """
        env, world, c = self.env, self.env.world, self.config
        ids = torch.arange(env.num_envs, device=env.device) if env_ids is None else env_ids.to(env.device)
        proposed = self.act(observations, ids)
        checked_moves = getattr(self.act, "checked_moves", None)
        replaced_moves = getattr(self.act, "replaced_moves", None)
        with torch.inference_mode():  # no autograd bookkeeping: the test launches many small operations
            action = torch.stack([proposed[agent].to(env.device) for agent in env.agents], dim=1).clamp(-1.0, 1.0)  # (m, A, n)
            tested = torch.arange(ids.shape[0], device=env.device)  # (t,) the rows whose move is tested
            if checked_moves is not None:
                tested = (~checked_moves(ids)).nonzero().squeeze(-1)
            if tested.numel() > 0:
                moves = action[tested].unsqueeze(1)  # (t, 1, A, n)
                contact = world.contact_if_moved(moves, ids[tested], c.compiled).any(dim=-1).squeeze(1)  # (t,)
                blocked = tested[contact]  # (j,)
                if blocked.numel() > 0:
                    blocked_worlds = ids[blocked]  # (j,)
                    action[blocked] = self.safe_alternatives(action[blocked], blocked_worlds)
                    self.interventions[blocked_worlds] += 1
                    if replaced_moves is not None:
                        replaced_moves(blocked_worlds)
        return {agent: action[:, a] for a, agent in enumerate(env.agents)}

    def safe_alternatives(self, action: torch.Tensor, env_ids: torch.Tensor) -> torch.Tensor:
        """The closest move to ``action`` ``(m, A, n)`` that touches nothing, among the candidates and
        standing still; the policy's own move where every one of them touches something."""
        c = self.config
        chosen, _ = closest_safe_moves(self.env.world, action, env_ids, c.candidates, c.spread, self.generator, c.compiled)
        return chosen
