"""The batched multi-agent environment: ``B`` worlds stepped at once, finished worlds reset in place."""

from __future__ import annotations

import torch

from multipick.compiling import compiled
from multipick.configuration import check_range
from multipick.env.observations import ObservationBuilder
from multipick.env.task import Task
from multipick.rewards import terms
from multipick.rewards.motion import motion_terms
from multipick.world.random import stream_keys, uniform
from multipick.world.world import World

REWARD_TERMS = ("goal", "obstacle", "time", "collision", "team")
"""Names of the reward breakdown; the terms sum exactly to each agent's reward."""
MID_TASK_DRAW = 1 << 28
"""First draw of a scene stream's mid-task start choice (see ``VecEnv.start_mid_task``): past the scene's own draws."""


def check_mid_task_starts(task: Task, share: float) -> None:
    """Raises a one-line ``ValueError`` unless ``task`` can start ``share`` of its episodes mid-task
    (:meth:`VecEnv.start_mid_task`): a share in [0, 1], and for any but 0 a picker, a collector and
    two bunches or more, the collector starting empty-handed."""
    check_range("mid_task_starts", share, 0.0, 1.0)
    roles = set(task.roles)
    if share and ({"picker", "collector"} - roles or task.config.scene.num_bunches < 2 or task.start_holding):
        raise ValueError(f"mid_task_starts={share} needs a picker, a collector and two bunches or more (the dual task)")


class VecEnv:
    """``B`` independent worlds of one task, as torch tensors per agent.

    ``reset()`` → ``(obs, infos)`` and ``step(actions)`` → ``(obs, rewards, terminations,
    truncations, infos)``, each a dict keyed by agent of tensors whose first dimension is ``B``.
    ``infos[agent]["reward_terms"]`` maps every term of :data:`REWARD_TERMS` to its ``(B,)`` value;
    on a step where worlds finish, ``infos[agent]["episode"]`` holds per-world episode statistics with
    a ``done`` mask. :meth:`critic_state` is the global state for a centralised critic.

    Every callable in :attr:`step_observers` is called once per step, after the move, the rewards and
    the task's events and before finished worlds reset, as ``observer(env, action, targets, terms,
    episode)``: the clipped actions ``(B, A, n)``, the targets the step was rewarded against
    ``(B, A, 3)``, the reward terms ``(B, A, T)`` and the episode statistics of the worlds ending now
    (a dict with a ``done`` mask, or None). Recorders use it to see an episode's last state.

    Args:
        task: The task.
        num_envs: Number of worlds ``B``.
        device: Torch device.
        seed: Run seed (world ``i`` has seed ``seed + i``).
        autoreset: Reset finished worlds inside ``step`` (True for training; the PettingZoo
            wrapper turns it off and resets on request).
        compile: Fuse the step's kinematics, distances, rewards and observations with
            ``torch.compile`` (worth it for large batches; the first step then takes a while).
    """

    def __init__(
        self, task: Task, num_envs: int, device="cpu", seed: int = 0, autoreset: bool = True, compile: bool = False
    ):
        self.task = task
        self.config = config = task.config
        self.agents = tuple(config.agents)
        self.possible_agents = self.agents
        self.num_envs = num_envs
        self.device = torch.device(device)
        self.autoreset = autoreset
        self.compiled = compile
        self.world = World(
            task.make_arms(), task.roles, config.scene, num_envs, seed=seed, device=self.device, compile=compile,
            start_holding=task.start_holding,
        )  # fmt: skip
        task.bind(self.world)
        self.observer = ObservationBuilder(
            self.world, self.agents, config.observations, config.nearest_obstacles, config.max_steps,
            link_offsets=config.link_offsets, near_gaps=config.near_gaps, bunch_gaps=config.bunch_gaps,
        )
        # A step's outcome in two kernels: the reward terms, contacts and the task's events of the
        # move, then (after any forgiven contact) the episode ends and the terms' sums
        self._settle = compiled(self._settle_now, self.device, compile)
        self._tally = compiled(self._tally_now, self.device, compile)
        # The observations and the critic's state, each with the task's phases and progress: one kernel each
        self._observe = compiled(self._observe_now, self.device, compile)
        self._critic_state = compiled(self._critic_state_now, self.device, compile)
        # The task's targets once the step's resets are done, with the restart of D_min and D_s0 of
        # the agents whose target changed: one kernel
        self._retargeted = compiled(self._retargeted_now, self.device, compile)
        B, A, n = num_envs, len(self.agents), self.world.n_joints
        dev = self.device
        self.steps = torch.zeros(B, dtype=torch.int64, device=dev)
        self.best_distance = torch.zeros(B, A, device=dev)  # D_min
        self.start_distance = torch.ones(B, A, device=dev)  # D_s0
        self.target_reached = torch.zeros(B, A, dtype=torch.bool, device=dev)  # k2 already paid for this target
        self.last_action = torch.zeros(B, A, n, device=dev)
        self.episode_terms = torch.zeros(B, A, len(REWARD_TERMS), device=dev)
        self.path_length = torch.zeros(B, A, device=dev)
        self.step_observers: list = []
        self.replay_failed = 0  # times a world plays a scene it failed again (see replay_failed_scenes)
        self.scene_replays = torch.zeros(B, dtype=torch.int64, device=dev)  # (B,) times the current scene came again
        self.collision_share = 1.0  # share of k_obs a contact of an episode starting now pays (see scale_collisions)
        self.episode_collision_share = torch.ones(B, 1, device=dev)  # (B, 1) the share of each world's episode
        self.contacts_forgiven = 0  # contacts a training episode survives (see forgive_contacts)
        self.episode_contacts = torch.zeros(B, dtype=torch.int64, device=dev)  # (B,) contacts forgiven this episode
        self.episode_blocked = torch.zeros(B, dtype=torch.int64, device=dev)  # (B,) moves blocked this episode
        self.blocked_move_cost: float | None = None  # what a move that would touch costs when it is blocked (see block_contacts)
        self.blocked_move_margin = 0.0  # gap (m) to the rigid obstacles a move may not close further (see block_contacts)
        self.mid_task_share = 0.0  # share of the episodes that start right after an earlier cut (see start_mid_task)
        self.task.reset_idx(self.world, torch.arange(B, device=dev))
        self.episode_start_cuts = self.task.bunches_cut.clone()  # (B,) bunches cut when each episode started
        self.targets = torch.zeros(B, A, 3, device=dev)  # (B, A, 3) each agent's current target
        self._retarget(torch.ones(B, A, dtype=torch.bool, device=dev))

    # ------------------------------------------------------------------ spaces
    @property
    def observation_dim(self) -> int:
        """Length of an agent's observation."""
        return self.observer.agent_dim

    @property
    def critic_dim(self) -> int:
        """Length of the critic's global state."""
        return self.observer.critic_dim

    @property
    def action_dim(self) -> int:
        """Joints per arm; actions are in [-1, 1] per joint."""
        return self.world.n_joints

    # ------------------------------------------------------------------ reset
    def reset(self, seed: int | None = None, env_ids: torch.Tensor | None = None):
        """Resets worlds (all by default); with ``seed``, world ``i`` restarts its stream at ``seed + i``.

        Returns:
            ``(obs, infos)``.
        """
        ids = torch.arange(self.num_envs, device=self.device) if env_ids is None else env_ids.to(self.device)
        if seed is not None:
            self.world.reseed(ids, torch.arange(ids.numel(), device=self.device) + int(seed))
        self._reset_idx(ids)
        return self.observations(), self._infos(None, None)

    def reset_to_episodes(self, world_seeds: torch.Tensor, episodes: torch.Tensor):
        """Restarts world ``i`` in episode ``episodes[i]`` of the stream seeded ``world_seeds[i]``: the scene
        that world saw in that episode, whatever batch it ran in (how recordings are re-simulated).

        Args:
            world_seeds: ``(num_envs,)`` int64.
            episodes: ``(num_envs,)`` int64, 0 for a stream's first episode.

        Returns:
            ``(obs, infos)``.
        """
        ids = torch.arange(self.num_envs, device=self.device)
        if world_seeds.shape != (self.num_envs,) or episodes.shape != (self.num_envs,):
            raise ValueError(f"reset_to_episodes needs one seed and one episode index per world ({self.num_envs})")
        self.world.reseed(ids, world_seeds, episodes)
        self._reset_idx(ids)
        return self.observations(), self._infos(None, None)

    def _reset_idx(self, env_ids: torch.Tensor) -> None:
        """New scenes and fresh episode bookkeeping for the given worlds (see :meth:`World.reset_idx`)."""
        if env_ids.numel() == 0:
            return
        self.world.reset_idx(env_ids)
        self._restart_episodes(env_ids)

    def _reset_finished(self, ended: torch.Tensor, again: torch.Tensor | None) -> None:
        """New scenes, drawn ahead, and fresh bookkeeping for the worlds ``ended`` ``(m,)`` that finished
        this step (``again``: see :meth:`World.reset_idx`); the step reads their targets afresh."""
        self.world.reset_idx(ended, draw_ahead=True, again=again)
        self._restart_bookkeeping(ended)

    def replay_failed_scenes(self, times: int) -> None:
        """From now on a world whose episode fails (a collision, a failed task or a time-out) plays the
        same scene again, up to ``times`` times in a row, before it draws a new one: in training the
        scenes the policy fails come back more often. 0 (the default) draws a new scene every episode.

        Raises:
            ValueError: for a negative ``times``.
        """
        check_range("replay_failed", times, 0)
        self.replay_failed = int(times)
        self.scene_replays.zero_()

    def forgive_contacts(self, times: int) -> None:
        """From now on an episode survives its first ``times`` contacts: each still pays ``k_obs``,
        but the move that touched is undone (the arms stand where they stood, which touched
        nothing) and the episode goes on; the next contact ends it. Such an episode is never a
        success, and its statistics count it as collided. For training: a policy learns what a
        blocked move costs and what to do next, as behind the safety shield. 0 (the default) ends
        an episode at its first contact, as every evaluation does.

        Raises:
            ValueError: for a negative ``times``.
        """
        check_range("forgive_contacts", times, 0)
        if times and self.blocked_move_cost is not None:
            raise ValueError("forgive_contacts and block_contacts exclude each other: a blocked move never ends an episode")
        self.contacts_forgiven = int(times)
        self.episode_contacts.zero_()

    def block_contacts(self, cost: float | None, margin: float = 0.0) -> None:
        """From now on a move that would touch something is not made, as behind a safety shield that
        lets the arms stand still: the arms of that world stand where they stood (which touched
        nothing), each arm that would have touched pays ``cost`` (≤ 0) instead of ``k_obs``, scaled
        by the episode's collision share as ``k_obs`` is (see :meth:`scale_collisions`; every arm
        of the world when ``collision_paid_by`` is 'team'), and the episode goes on; it
        succeeds if it places every bunch in time. For training a policy that is run behind the
        shield (``--planner policy+shield``). None (the default) ends an episode at its first
        contact, as every evaluation does.

        With a ``margin`` (m) > 0 a move that leaves an arm (or the bunch it carries) nearer than
        ``margin`` to a rigid obstacle, and nearer than it stood, is blocked too and costs the same:
        training against obstacles grown by the margin, where an arm that starts inside it may still
        move away. Contacts, and so evaluation, are unchanged.

        Raises:
            ValueError: for a positive ``cost``, a margin outside [0, 0.05] or without a cost, or
                while contacts are forgiven.
        """
        if cost is not None:
            check_range("block_contacts", cost, high=0.0)
            if self.contacts_forgiven:
                raise ValueError("block_contacts and forgive_contacts exclude each other: a blocked move never ends an episode")
        check_range("block_margin", margin, 0.0, 0.05)
        if margin and cost is None:
            raise ValueError(f"block_margin={margin} needs block_contacts: the margin blocks moves as a contact would")
        self.blocked_move_cost = None if cost is None else float(cost)
        self.blocked_move_margin = float(margin)

    def start_mid_task(self, share: float) -> None:
        """From now on ``share`` of the episodes start right after the cut of one of their scene's
        earlier bunches, drawn evenly: the picker at that stem and the collector at its hold point
        (their poses at the cut, ``goal_q``), the collector holding the bunch, the bunches before it
        placed. The rest of the episode, leaving a stem among its obstacles and carrying a bunch
        away, is then played more often than once per episode (a training start-state curriculum;
        0, the default: every episode starts in the start pose, as every evaluation does).

        Raises:
            ValueError: for a share outside [0, 1], or a task without both a picker and a collector
                or with a single bunch.
        """
        check_mid_task_starts(self.task, share)
        self.mid_task_share = float(share)

    def _start_mid_task(self, env_ids: torch.Tensor) -> None:
        """Moves a ``mid_task_share`` of the restarted worlds ``env_ids`` ``(m,)`` to just after an earlier
        cut of their scene. The choice is a draw of each world's scene stream."""
        w, task = self.world, self.task
        keys = stream_keys(w.world_seed[env_ids], w.episode[env_ids] - 1)  # the episode each world just drew
        u = uniform(keys, MID_TASK_DRAW, 2)  # (m, 2)
        chosen = u[:, 0] < self.mid_task_share
        ids = env_ids[chosen]
        if ids.numel() == 0:
            return
        N = w.num_bunches
        cut = 1 + (u[chosen, 1] * (N - 1)).long().clamp(max=N - 2)  # (k,) bunches cut, 1 … N − 1
        w.start_episodes_at(ids, w.goal_q[ids, cut - 1], carrying=True)  # the last cut's poses, its bunch held
        task.bunches_cut[ids] = cut
        task.bunches_placed[ids] = cut - 1
        task.carried_bunch[ids] = cut - 1
        task.rest_point[ids] = w.tool_point[ids]

    def scale_collisions(self, share: float, restart: bool = False) -> None:
        """A contact in the episodes that start from now on pays ``share`` × ``k_obs``, and a blocked
        move ``share`` × its cost (a training ramp; 1, the default, pays all of it); with
        ``restart`` the episodes under way pay it too."""
        check_range("collision share", share, 0.0, 1.0)
        self.collision_share = float(share)
        if restart:
            self.episode_collision_share.fill_(self.collision_share)

    def _replays(self, env_ids: torch.Tensor, success: torch.Tensor) -> torch.Tensor | None:
        """Which of the worlds ``env_ids`` ``(m,)`` ending now play their scene again, ``(m,)`` bool
        (None when failed scenes are not replayed); ``success`` ``(m,)`` is how their episode ended."""
        if not self.replay_failed:
            return None
        replays = self.scene_replays[env_ids]
        again = ~success & (replays < self.replay_failed)
        self.scene_replays[env_ids] = torch.where(again, replays + 1, torch.zeros_like(replays))
        return again

    def shift_platform(self, env_ids: torch.Tensor, offset: torch.Tensor) -> torch.Tensor:
        """Drives the platform of the given worlds by ``offset`` ``(m, 3)`` (m) and restarts their episodes
        in the same scene, seen from there (see :meth:`World.shift_platform`).

        Returns:
            ``(m,)`` bool: whether each world's arms still reach every target.
        """
        env_ids = env_ids.to(self.device)
        reaches = self.world.shift_platform(env_ids, offset)
        self._restart_episodes(env_ids)
        return reaches

    def _restart_episodes(self, env_ids: torch.Tensor) -> None:
        """Fresh episode bookkeeping and targets for the given worlds, in the scene they hold now."""
        self._restart_bookkeeping(env_ids)
        restarted = torch.zeros(self.num_envs, len(self.agents), dtype=torch.bool, device=self.device)
        restarted[env_ids] = True
        self._retarget(restarted)

    def _restart_bookkeeping(self, env_ids: torch.Tensor) -> None:
        """Fresh task state and episode counters for the given worlds (their targets are left to :meth:`_retarget`)."""
        self.task.reset_idx(self.world, env_ids)
        if self.mid_task_share:
            self._start_mid_task(env_ids)
        self.episode_start_cuts[env_ids] = self.task.bunches_cut[env_ids]
        self.steps[env_ids] = 0
        self.last_action[env_ids] = 0.0
        self.episode_terms[env_ids] = 0.0
        self.path_length[env_ids] = 0.0
        self.episode_contacts[env_ids] = 0
        self.episode_blocked[env_ids] = 0
        self.episode_collision_share[env_ids] = self.collision_share

    def _retarget(self, restarted: torch.Tensor, before: torch.Tensor | None = None) -> None:
        """Reads every agent's target afresh and restarts ``D_min`` and ``D_s0`` of the agents whose
        episode restarted, ``restarted`` ``(B, A)`` bool (contiguous: a compiled kernel that
        broadcasts a ``(B,)`` mask over the agents runs several times slower), or whose target moved
        from ``before`` ``(B, A, 3)``."""
        self.targets, self.best_distance, self.start_distance, self.target_reached = self._retargeted(restarted, before)

    def _retargeted_now(self, restarted: torch.Tensor, before: torch.Tensor | None):
        """What :meth:`_retarget` sets: the targets ``(B, A, 3)``, ``D_min``, ``D_s0`` and the
        reached flags ``(B, A)``."""
        targets = self.task.targets(self.world)
        changed = restarted
        if before is not None:
            changed = changed | (targets != before).any(dim=-1)
        distance = (targets - self.world.tool_point).norm(dim=-1)
        best = torch.where(changed, distance, self.best_distance)
        start = torch.where(changed, distance, self.start_distance)
        return targets, best, start, self.target_reached & ~changed

    # ------------------------------------------------------------------ step
    def step(self, actions: dict[str, torch.Tensor]):
        """Advances every world by one step.

        Args:
            actions: Per agent, ``(B, n_joints)`` in [-1, 1] (values outside are clipped).

        Returns:
            ``(obs, rewards, terminations, truncations, infos)``, dicts keyed by agent.

        Raises:
            ValueError: for a missing agent, an action of the wrong shape, or a NaN or infinite value.
        """
        world, cfg = self.world, self.config.rewards
        action = self._checked_actions(actions).clamp(-1.0, 1.0)  # (B, A, n)

        # Move, remembering the contact geometry the action was chosen in
        geometry_before = world.geometry()
        capsules_before = world.link_capsules
        param_before = world.closest_param
        gap_before = world.obstacle_gap
        tool_before = world.tool_point
        obstacle_before = world.obstacle_clearance() if self.blocked_move_margin else None  # (B, A) or None
        world.move(action)
        blocked = self._block(geometry_before, obstacle_before) if self.blocked_move_cost is not None else None  # (B, A) or None

        # Reward terms, contacts and the task's events (targets read afresh: the world may have been edited since the last step)
        touching, penetration = world.contacts()  # (B, A) each
        blocked_collision = None  # (B, A): what the blocked moves cost, instead of k_obs
        if blocked is not None:
            world_blocked = blocked.any(dim=-1)  # (B,) the worlds whose move was not made
            payers = world_blocked[:, None].expand_as(blocked) if cfg.collision_paid_by == "team" else blocked
            blocked_collision = torch.where(payers, self.blocked_move_cost * self.episode_collision_share, 0.0)
            self.episode_blocked += world_blocked
        targets, goal, obstacle, time, collision, collided, events = self._settle(
            capsules_before, param_before, gap_before, tool_before, touching, penetration, blocked_collision
        )
        crashed = collided[:, 0]
        if self.contacts_forgiven:
            crashed = self._forgive(crashed, geometry_before, tool_before)
        self.last_action = action if blocked is None else torch.where(world_blocked[:, None, None], 0.0, action)  # the move made

        # Episode ends
        step_terms, reward, success, terminated, truncated, done, any_done = self._tally(
            goal, obstacle, time, collision, events.team, events.success, events.failed, crashed
        )
        episode = None
        if bool(any_done):
            episode = self._episode_stats(done, success, crashed | (self.episode_contacts > 0))
        for observer in self.step_observers:
            observer(self, action, targets, step_terms, episode)
        restarted = torch.zeros_like(touching)  # (B, A) the agents whose episode starts now
        if self.autoreset and episode is not None:
            ended = done.nonzero(as_tuple=True)[0]
            self._reset_finished(ended, self._replays(ended, success[ended]))
            restarted = done.unsqueeze(-1).expand_as(touching).contiguous()
        self._retarget(restarted, before=targets)  # the targets the task's events and the new scenes set

        observations = self.observations()
        rewards = {agent: reward[:, i] for i, agent in enumerate(self.agents)}
        terminations = {agent: terminated for agent in self.agents}
        truncations = {agent: truncated for agent in self.agents}
        return observations, rewards, terminations, truncations, self._infos(step_terms, episode)

    def _settle_now(self, capsules_before, param_before, gap_before, tool_before, touching, penetration, blocked_collision):
        """The move's reward terms, contacts and task events, in :meth:`step`'s first kernel.

        Updates ``steps``, ``path_length``, ``D_min``, the reached flags and the task's state (its
        cuts, holds and places). Returns the targets ``(B, A, 3)``, the goal, obstacle, time and
        collision terms and the terminal contacts (of the whole world), ``(B, A)`` each, and the
        task's :class:`TaskStep`.
        """
        world, cfg = self.world, self.config.rewards
        self.steps += 1
        self.path_length += (world.tool_point - tool_before).norm(dim=-1)
        targets = self.task.targets(world)
        goal, obstacle, time, self.best_distance, within = motion_terms(
            cfg,
            capsules_before,
            world.link_capsules,
            param_before,
            world.obstacle_gap,
            gap_before,
            world.link_radii,
            world.obstacles.centre,
            world.obstacle_support,
            tool_before,
            world.tool_point,
            targets,
            self.best_distance,
            self.start_distance,
            self.target_reached,
            world.solid,
        )
        collided = touching.any(dim=-1, keepdim=True).expand_as(touching)  # a contact ends it for every agent
        payers = collided if cfg.collision_paid_by == "team" else touching
        collision = terms.collision(payers, penetration, cfg.k_obs * self.episode_collision_share, cfg.k_flex)
        if blocked_collision is not None:
            collision = collision + blocked_collision
        reached = within & ~collided
        self.target_reached = self.target_reached | reached
        events = self.task.advance(world, reached)
        return targets, goal, obstacle, time, collision, collided, events

    def _tally_now(self, goal, obstacle, time, collision, team, task_success, task_failed, crashed):
        """The step's terms summed and the episodes' ends, in :meth:`step`'s second kernel: the terms
        ``(B, A, T)``, the rewards ``(B, A)``, success, termination, truncation and end ``(B,)``, and
        whether any episode ends (a 0-d tensor). Adds the terms to the episodes' sums."""
        step_terms = torch.stack((goal, obstacle, time, collision, team), dim=-1)  # (B, A, T)
        self.episode_terms += step_terms
        completed = task_success & ~crashed
        success = completed & (self.episode_contacts == 0)  # a forgiven contact is no success
        terminated = completed | crashed | task_failed
        truncated = (self.steps >= self.config.max_steps) & ~terminated
        done = terminated | truncated
        return step_terms, step_terms.sum(dim=-1), success, terminated, truncated, done, done.any()

    def _block(self, geometry_before: tuple, obstacle_before: torch.Tensor | None) -> torch.Tensor:
        """Undoes the move of every world where an arm now touches something, or came nearer a rigid
        obstacle inside the margin (``obstacle_before``: each arm's gap to them before the move, see
        :meth:`block_contacts`), before anything else of the step sees it; returns which arms would
        have touched, ``(B, A)``."""
        touching = self.world.contacts()[0].clone()  # (B, A); undoing the move rewrites the world's own
        if obstacle_before is not None:
            after = self.world.obstacle_clearance()  # (B, A)
            touching |= (after < self.blocked_move_margin) & (after < obstacle_before)
        ids = touching.any(dim=-1).nonzero().squeeze(-1)
        if ids.numel() > 0:
            self.world.undo_move(ids, geometry_before)
        return touching

    def _forgive(self, crashed: torch.Tensor, geometry_before: tuple, tool_before: torch.Tensor) -> torch.Tensor:
        """Undoes the move of the worlds ``crashed`` ``(B,)`` whose episode survives this contact
        (see :meth:`forgive_contacts`); returns the worlds whose episode it ends, ``(B,)``."""
        forgiven = crashed & (self.episode_contacts < self.contacts_forgiven)
        ids = forgiven.nonzero().squeeze(-1)
        if ids.numel() > 0:
            self.episode_contacts[ids] += 1
            self.path_length[ids] -= (self.world.tool_point[ids] - tool_before[ids]).norm(dim=-1)
            self.world.undo_move(ids, geometry_before)
        return crashed & ~forgiven

    def _checked_actions(self, actions: dict[str, torch.Tensor]) -> torch.Tensor:
        """The actions as one ``(B, A, n)`` float32 tensor, rejected when malformed."""
        expected = (self.num_envs, self.action_dim)
        missing = [agent for agent in self.agents if agent not in actions]
        if missing:
            raise ValueError(f"actions lack agents {missing}; step needs one (B, n_joints) tensor per agent of {list(self.agents)}")
        for agent in self.agents:
            shape = tuple(actions[agent].shape)
            if shape != expected:
                raise ValueError(f"action for {agent!r} has shape {shape}; expected {expected} (worlds, joints)")
        action = torch.stack([torch.as_tensor(actions[agent]) for agent in self.agents], dim=1).to(self.device, torch.float32)
        if not bool(torch.isfinite(action.abs().amax())):  # one reduction: a NaN or an infinity carries through the maximum
            bad = [agent for a, agent in enumerate(self.agents) if not bool(torch.isfinite(action[:, a]).all())]
            raise ValueError(f"actions for {bad} hold NaN or infinite values; actions must be finite (values outside [-1, 1] are clipped)")
        return action

    # ------------------------------------------------------------------ outputs
    def observations(self) -> dict[str, torch.Tensor]:
        """Every agent's current observation ``(B, D)``."""
        obs = self._observe()  # (B, A, D)
        return {agent: obs[:, i] for i, agent in enumerate(self.agents)}

    def critic_state(self) -> torch.Tensor:
        """The global state ``(B, Dc)`` for a centralised critic."""
        return self._critic_state()

    def _task_features(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The current targets ``(B, A, 3)``, phases ``(B, A)`` and task progress ``(B, 2)``."""
        targets = self.targets
        return targets, self.task.phase(self.world, targets), self.task.progress(self.world)

    def _observe_now(self) -> torch.Tensor:
        """Every agent's observation ``(B, A, D)`` in the current state."""
        targets, phase, progress = self._task_features()
        return self.observer.agent_observations(targets, self.best_distance, phase, progress, self.steps, self.last_action)

    def _critic_state_now(self) -> torch.Tensor:
        """The critic's global state ``(B, Dc)`` in the current state."""
        targets, phase, progress = self._task_features()
        return self.observer.critic_state(targets, self.best_distance, phase, progress, self.steps)

    def _episode_stats(self, done: torch.Tensor, success: torch.Tensor, collided: torch.Tensor) -> dict:
        """Per-world statistics of the episodes ending now (valid where ``done``)."""
        stats = {"done": done, "success": success, "collided": collided, "steps": self.steps.clone()}
        stats["path_length"] = self.path_length.clone()
        stats["terms"] = self.episode_terms.clone()  # (B, A, T)
        stats["bunches_cut"] = self.task.bunches_cut - self.task.bunches_dropped
        stats["bunches_placed"] = self.task.bunches_placed.clone()
        stats["blocked_moves"] = self.episode_blocked.clone()  # 0 unless contacts are blocked
        return stats

    def _infos(self, step_terms: torch.Tensor | None, episode: dict | None) -> dict:
        infos: dict = {}
        for i, agent in enumerate(self.agents):
            info: dict = {}
            if step_terms is not None:
                info["reward_terms"] = {name: step_terms[:, i, t] for t, name in enumerate(REWARD_TERMS)}
            if episode is not None:
                keys = ("done", "success", "collided", "steps", "bunches_cut", "bunches_placed", "blocked_moves")
                agent_episode = {key: episode[key] for key in keys}
                agent_episode["path_length"] = episode["path_length"][:, i]
                for t, name in enumerate(REWARD_TERMS):
                    agent_episode[name] = episode["terms"][:, i, t]
                info["episode"] = agent_episode
            infos[agent] = info
        return infos
