"""Shield imitation: the policy's deterministic move is tested at every rollout step, and where it
would touch something the closest safe move becomes a supervised target for the policy's mean.

Training samples its actions, but evaluation runs the mean, and a mean that pushes into an obstacle
is what a policy alone fails by. At each rollout step the worlds' mean moves (every arm at once)
are tested with the world's own contact test. For an arm whose mean move would touch, the closest
move that touches nothing becomes the target of its row: candidates that vary only the touching
arms (drawn around their mean move, and that move shrunk to 3/4, 1/2, 1/4 and nothing) while the
other arms make their mean move, or, where none of them is free, every arm standing still. The
arms that touch nothing are not labelled. After PPO's update, PPO's optimiser takes ``steps`` (1)
steps on the squared distance of the mean from targets drawn from the latest ``capacity`` labelled
rows (as DAgger aggregates the expert's labels over the states the learner visits).

Measured on ``dual`` it slowed learning and traded collisions for time-outs (docs/measured.md):
off by default.

With ``from_success`` the imitation waits until the policy's success rate on the validation scenes
(deterministic actions, at a checkpoint) first reaches it, and stays on from then; the workers
start together, and whether it has started travels in the checkpoint.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from tensordict import TensorDict
from torch import nn

from multipick.training.agent_rows import AgentRowsEnv
from multipick.world.safe_moves import closest_safe_moves


class ShieldImitation:
    """Labels the rollout's touching mean moves with safe ones and fits the actor's mean to them.

    Args:
        env: The (world, agent)-row environment the rollout steps.
        weight: Weight of the imitation loss (squared distance, summed over joints, mean over rows).
        candidates: Moves drawn around a touching mean move in search of a safe one.
        spread: Standard deviation of those candidates (action units).
        shrink: Factors of a touching mean move tried as candidates too.
        capacity: Labelled rows kept (the latest); a row is one agent of one world at one step.
        batch_rows: Rows of each gradient step.
        steps: Gradient steps after each update.
        seed: Seed of the candidates and of the drawn batches.
        from_success: Validation success rate from which the imitation runs (0: from the start).

    Attributes:
        started: Whether the imitation runs (labels and fits).
        filled: Labelled rows kept so far (at most ``capacity``).
    """

    def __init__(
        self, env: AgentRowsEnv, weight: float, candidates: int = 32, spread: float = 0.3,
        shrink: tuple[float, ...] = (0.75, 0.5, 0.25, 0.0), capacity: int = 32768,
        batch_rows: int = 4096, steps: int = 1, seed: int = 0, from_success: float = 0.0,
    ):  # fmt: skip
        self.from_success = float(from_success)
        self.started = self.from_success <= 0.0
        self.env, self.weight = env, float(weight)
        self.candidates, self.spread, self.shrink = candidates, spread, tuple(shrink)
        self.capacity, self.batch_rows, self.steps = capacity, batch_rows, steps
        self.generator = torch.Generator(device=env.device).manual_seed(seed)
        with torch.inference_mode(False):  # a buffer the update's autograd can read, as rsl-rl's storage
            self.observations: TensorDict = env.get_observations()[:1].expand(capacity).clone()  # (capacity,) rows
        self.targets = torch.zeros(capacity, env.num_actions, device=env.device)  # (capacity, n)
        self.filled, self.cursor = 0, 0
        self._touching, self._tested = 0, 0

    # ------------------------------------------------------------------ labels (rollout)
    def label(self, obs: TensorDict, mean: torch.Tensor) -> None:
        """Tests the mean moves ``mean`` ``(B * A, n)`` of the rows ``obs`` and keeps the rows of the
        arms whose move would touch, each with its share of the closest safe move."""
        if not self.started:
            return
        env = self.env
        world = env.env.world
        B, A, n = env.num_worlds, env.num_agents, env.num_actions
        action = mean.detach().float().reshape(B, A, n).clamp(-1.0, 1.0)
        ids = torch.arange(B, device=env.device)
        touching = world.contact_if_moved(action.unsqueeze(1), ids).squeeze(1)  # (B, A)
        worlds = touching.any(dim=-1).nonzero().squeeze(-1)  # (j,)
        self._tested += B
        self._touching += worlds.numel()
        if worlds.numel() == 0:
            return
        arms = touching[worlds]  # (j, A)
        safe, found = closest_safe_moves(
            world, action[worlds], worlds, self.candidates, self.spread, self.generator, varied=arms, shrink=self.shrink
        )  # (j, A, n), (j,)
        arms = arms & found[:, None]
        rows = (worlds[:, None] * A + torch.arange(A, device=env.device))[arms]  # (r,) the touching arms' rows
        self._keep(obs[rows], safe[arms])

    def _keep(self, obs: TensorDict, targets: torch.Tensor) -> None:
        """Writes labelled rows into the ring of the latest ``capacity``."""
        count = min(obs.batch_size[0], self.capacity)
        obs, targets = obs[-count:], targets[-count:]
        slots = (self.cursor + torch.arange(count, device=targets.device)) % self.capacity
        self.observations[slots] = obs
        self.targets[slots] = targets
        self.cursor = (self.cursor + count) % self.capacity
        self.filled = min(self.filled + count, self.capacity)

    def touching_share(self) -> float:
        """Share of the world-steps since the last call whose mean move would touch; the count restarts."""
        share = self._touching / max(1, self._tested)
        self._touching, self._tested = 0, 0
        return share

    def reached(self, success_rate: float) -> bool:
        """Whether a validation success rate is high enough for the imitation to start (NaN: no validation yet)."""
        return success_rate >= self.from_success

    def start(self) -> None:
        """Starts the imitation: from the next rollout on it labels and fits."""
        self.started = True

    def state(self) -> dict:
        """What a checkpoint keeps."""
        return {"started": self.started}

    def restore(self, state: dict) -> None:
        """Goes on from a checkpoint's :meth:`state`."""
        self.started = bool(state["started"])

    # ------------------------------------------------------------------ fit (after the update)
    def fit(self, alg, anywhere: Callable[[bool], bool] = lambda flag: flag) -> float:
        """Gradient steps of the actor's mean towards the kept targets; their mean loss.

        The steps are taken by PPO's own optimiser (Adam, with the moments and the learning rate
        its update left), so ``weight`` sets the imitation's pull against PPO's. The workers step
        together: none steps until one of them has labels (``anywhere`` says whether any has), and
        a worker without labels then adds zero gradients to the average, as in PPO's update.

        Args:
            alg: rsl-rl's PPO (its actor, optimiser and worker set-up).
            anywhere: ``anywhere(flag)`` is True on every worker when ``flag`` is True on any.

        Returns:
            The mean loss of the steps; NaN when none was taken (not started, or no label anywhere).
        """
        if not self.started or not anywhere(self.filled > 0):
            return math.nan
        actor = alg.actor
        total = 0.0
        for _ in range(self.steps):
            with torch.autocast(device_type=torch.device(alg.device).type, enabled=alg.use_mixed_precision, dtype=torch.bfloat16):
                if self.filled > 0:
                    rows = torch.randint(self.filled, (self.batch_rows,), generator=self.generator, device=self.targets.device)
                    mean = actor(self.observations[rows])  # (rows, n) deterministic output
                    loss = self.weight * (mean.float() - self.targets[rows]).pow(2).sum(dim=-1).mean()
                else:  # zero gradients of the same parameters as a worker with labels
                    loss = actor(self.observations[:1]).float().sum() * 0.0
            alg.optimizer.zero_grad()
            loss.backward()
            if alg.is_multi_gpu:
                alg.reduce_parameters()
            nn.utils.clip_grad_norm_(actor.parameters(), alg.max_grad_norm)
            alg.optimizer.step()
            total += float(loss.detach())
        return total / self.steps
