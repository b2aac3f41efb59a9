"""A serial robot arm: kinematic model, fused batched forward kinematics, link capsules, inverse kinematics."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import pytorch_kinematics as pk
import torch

from multipick.robot.urdf import PAPER_DH, DHJoint, dh_to_urdf

# The paper's start configuration (0°, −60°, 120°, 0°), in radians.
PAPER_START = (0.0, -math.pi / 3, 2 * math.pi / 3, 0.0)
# Link radii of the paper arm, one per link (SPEC §3 defaults).
PAPER_LINK_RADII = (0.03, 0.025, 0.02, 0.02)


@dataclass(frozen=True)
class _FrameStep:
    """One frame of the serial chain, as the fused forward kinematics applies it."""

    translation: tuple[float, float, float]  # joint origin translation in the parent frame
    rotation_columns: tuple[tuple[float, float, float], ...]  # columns of the joint origin rotation
    identity_rotation: bool  # the offset does not rotate
    joint_index: int  # index into q, or -1 for a fixed joint
    axis: torch.Tensor  # (3,) unit joint axis in the joint frame
    axis_values: tuple[float, float, float]  # the same axis as Python numbers
    axis_is_z: bool  # fast path for joints turning about their own z axis


class Arm:
    """A serial arm with revolute joints, its link capsules and its joint limits.

    The kinematic model is a ``pytorch_kinematics`` serial chain (built from a URDF). The hot path,
    :meth:`joint_positions`, is a fused batched forward kinematics derived from that chain; it agrees
    with ``pytorch_kinematics`` (:meth:`joint_positions_reference`) to float32 rounding.

    Links are capsules: the segment between consecutive joint origins (links whose two origins
    coincide in every configuration, like the paper's link 1, have no capsule) plus a tool capsule
    that ends at the tool point and lies along the last link.

    Args:
        urdf: The URDF document (a string).
        tool_link: Name of the link whose origin is the tool point.
        base_link: Name of the root link of the chain ("" for the URDF's root).
        link_radii: Radius of each link's capsule, one per joint (m).
        tool_radius: Radius of the tool capsule (m).
        tool_length: Length of the tool capsule, measured back from the tool point (m).
        start: Start configuration (rad), one value per joint; defaults to the middle of the limits.
        base_position: Where the base link sits in the world frame (m).
        base_yaw: Rotation of the base about the world z axis (rad).
        dh: The D-H table the arm was generated from, if any (enables closed-form inverse kinematics).
        device: Torch device of the arm's tensors.
    """

    def __init__(
        self,
        urdf: str,
        tool_link: str,
        *,
        base_link: str = "",
        link_radii: tuple[float, ...] | None = None,
        tool_radius: float = 0.025,
        tool_length: float = 0.05,
        start: tuple[float, ...] | None = None,
        base_position: tuple[float, float, float] = (0.0, 0.0, 0.0),
        base_yaw: float = 0.0,
        dh: tuple[DHJoint, ...] | None = None,
        device: str | torch.device = "cpu",
    ):
        self.urdf = urdf
        self.tool_link = tool_link
        self.device = torch.device(device)
        try:
            chain = pk.build_serial_chain_from_urdf(urdf, tool_link, base_link)
        except Exception as error:  # the URDF parser raises many kinds (XML syntax, missing links, …)
            raise ValueError(f"cannot build a serial chain to tool link {tool_link!r} from the URDF: {error}") from None
        self.chain = chain.to(device=self.device)
        self.joint_names = list(self.chain.get_joint_parameter_names())
        self.n_joints = len(self.joint_names)
        if self.n_joints == 0:
            raise ValueError(f"the chain to {tool_link!r} has no moving joint")
        off_path = [name for name in _moving_joints(urdf) if name not in self.joint_names]
        if off_path:
            raise ValueError(
                f"the URDF is not a serial chain to {tool_link!r}: moving joints {off_path} lie off the path from the "
                "root to the tool link; make them fixed or remove them"
            )
        lower, upper = self.chain.get_joint_limits()
        self.joint_lower = torch.tensor(lower, dtype=torch.float32, device=self.device)  # (n,)
        self.joint_upper = torch.tensor(upper, dtype=torch.float32, device=self.device)  # (n,)
        self._steps = self._serial_steps()

        # Start pose
        if start is None:
            start_q = (self.joint_lower + self.joint_upper) / 2
        else:
            if len(start) != self.n_joints:
                raise ValueError(f"start has {len(start)} values, the arm has {self.n_joints} joints")
            start_q = torch.tensor(start, dtype=torch.float32, device=self.device)
        if bool(((start_q < self.joint_lower) | (start_q > self.joint_upper)).any()):
            raise ValueError("start configuration lies outside the joint limits")
        self.start_q = start_q

        # Base pose in the world
        self.base_position = torch.tensor(base_position, dtype=torch.float32, device=self.device)
        c, s = math.cos(base_yaw), math.sin(base_yaw)
        self.base_yaw = float(base_yaw)
        self.base_rotation = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], device=self.device)
        self._base_values = (tuple(self.base_position.tolist()), self.base_rotation.tolist())  # for compiled traces

        # Link capsules: consecutive joint origins that can separate, plus the tool capsule
        radii = link_radii if link_radii is not None else (0.02,) * self.n_joints
        if len(radii) != self.n_joints:
            raise ValueError(f"link_radii has {len(radii)} values, the arm has {self.n_joints} links")
        if min(radii) <= 0 or tool_radius <= 0 or tool_length < 0:
            raise ValueError("link radii and tool radius must be > 0 and tool_length >= 0")
        self._capsule_links = [i for i in range(self.n_joints) if self._link_length(i) > 1e-9]
        self.link_radii = torch.tensor(
            [radii[i] for i in self._capsule_links] + [tool_radius], dtype=torch.float32, device=self.device
        )  # (L,) with L = capsule links + tool
        self._radii_by_link = tuple(float(r) for r in radii)
        self.max_radius = max([float(radii[i]) for i in self._capsule_links] + [float(tool_radius)])
        self.tool_radius = float(tool_radius)
        self.tool_length = float(tool_length)
        self.dh = dh

    # ------------------------------------------------------------------ constructors
    @classmethod
    def paper(cls, **kwargs) -> "Arm":
        """The paper's 4-DOF picking arm from its D-H table (SPEC §1), start pose (0°, −60°, 120°, 0°)."""
        kwargs.setdefault("link_radii", PAPER_LINK_RADII)
        kwargs.setdefault("start", PAPER_START)
        return cls.from_dh(PAPER_DH, **kwargs)

    @classmethod
    def from_dh(cls, table: tuple[DHJoint, ...], **kwargs) -> "Arm":
        """An arm from a standard D-H table, through a generated URDF."""
        return cls(dh_to_urdf(table), "tool", dh=tuple(table), **kwargs)

    @classmethod
    def from_urdf(cls, path: str | Path, tool_link: str, **kwargs) -> "Arm":
        """An arm from a URDF file; ``tool_link`` is the link whose origin is the tool point."""
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"URDF file not found: {path}")
        return cls(path.read_text(), tool_link, **kwargs)

    # ------------------------------------------------------------------ kinematics
    def joint_positions(self, q: torch.Tensor) -> torch.Tensor:
        """Every joint origin and the tool point in the world frame (fused forward kinematics).

        Args:
            q: Joint angles (rad), shape ``(..., n_joints)``.

        Returns:
            Positions, shape ``(..., n_joints + 1, 3)``: joint 1 … joint n origins, then the tool point.
        """
        # The frame is kept as its three axis columns (each (..., 3) or a constant (3,)); the chain's
        # constant offsets are Python numbers, so each product is a few fused multiply-adds and the
        # zero entries of the offsets cost nothing.
        columns = list(self.base_rotation.unbind(-1))
        position = self.base_position.expand(*q.shape[:-1], 3)
        # Eager: every joint's cosine and sine in two operations (..., n, 1), not two a joint; a
        # compiled trace takes them joint by joint, which it fuses into each joint's products
        eager = not torch.compiler.is_compiling()
        if eager:
            cosines, sines = torch.cos(q).unsqueeze(-1), torch.sin(q).unsqueeze(-1)
        points = []
        for step in self._steps:
            position = _add_combination(position, columns, step.translation)
            if not step.identity_rotation:
                columns = [_add_combination(None, columns, coefficients) for coefficients in step.rotation_columns]
            if step.joint_index < 0:
                continue
            points.append(position)
            if eager:
                c, s = cosines[..., step.joint_index, :], sines[..., step.joint_index, :]
            else:
                angle = q[..., step.joint_index].unsqueeze(-1)
                c, s = torch.cos(angle), torch.sin(angle)
            if step.axis_is_z:
                x, y, z = columns
                columns = [c * x + s * y, c * y - s * x, z]
            else:
                turn = _axis_angle_matrix(step.axis, c, s)  # (..., 3, 3)
                x, y, z = columns
                columns = [x * turn[..., 0:1, j] + y * turn[..., 1:2, j] + z * turn[..., 2:3, j] for j in range(3)]
        points.append(position)
        return torch.stack(points, dim=-2)

    def joint_point_components(self, q: torch.Tensor) -> list[list[torch.Tensor]]:
        """:meth:`joint_positions` by components, for compiled traces: every joint origin and the tool
        point, each ``[x, y, z]`` of shape ``(...)`` (the same values, up to float rounding).

        Every operation is elementwise over the leading dims, so a compiled kernel runs one loop
        over them (at dual's 4096 worlds a loop over the worlds, with vector loads and stores)
        instead of many short loops over three components.
        """
        position, rotation = self._base_values
        columns = [[rotation[e][k] for e in range(3)] for k in range(3)]  # Python numbers until a joint turns
        points = []
        for step in self._steps:
            position = _combine(position, columns, step.translation)
            if not step.identity_rotation:
                columns = [_combine(None, columns, coefficients) for coefficients in step.rotation_columns]
            if step.joint_index < 0:
                continue
            points.append(position)
            angle = q[..., step.joint_index]
            c, s = torch.cos(angle), torch.sin(angle)
            x, y, z = columns
            if step.axis_is_z:
                columns = [[c * x[e] + s * y[e] for e in range(3)], [c * y[e] - s * x[e] for e in range(3)], z]
            else:
                turn = _axis_angle_entries(step.axis_values, c, s)
                columns = [[x[e] * turn[0][j] + y[e] * turn[1][j] + z[e] * turn[2][j] for e in range(3)] for j in range(3)]
        points.append(position)
        return [[_as_tensor(v, q) for v in point] for point in points]

    def segment_components(self, points: list[list[torch.Tensor]]) -> list[list[list[torch.Tensor]]]:
        """:meth:`segments_from_points` by components: ``L`` capsules, each ``[start, end]`` of
        ``[x, y, z]``, from :meth:`joint_point_components`."""
        tool, before = points[-1], points[-2]
        direction = [tool[e] - before[e] for e in range(3)]
        length = (direction[0] * direction[0] + direction[1] * direction[1] + direction[2] * direction[2]).sqrt().clamp_min(1e-9)
        tool_start = [tool[e] - self.tool_length * (direction[e] / length) for e in range(3)]
        return [[points[i], points[i + 1]] for i in self._capsule_links] + [[tool_start, tool]]

    def joint_positions_reference(self, q: torch.Tensor) -> torch.Tensor:
        """Same as :meth:`joint_positions`, computed by ``pytorch_kinematics`` (slow, for checks)."""
        lead = q.shape[:-1]
        flat = q.reshape(-1, self.n_joints)
        frames = self.chain.forward_kinematics(flat, end_only=False)
        names = [self._joint_child[name] for name in self.joint_names] + [self.tool_link]
        # A joint's origin is its child link's origin before the joint turns, which is where
        # pytorch_kinematics places the child frame (rotation about the joint axis keeps the origin).
        points = torch.stack([frames[name].get_matrix()[:, :3, 3] for name in names], dim=-2)
        world = points @ self.base_rotation.T + self.base_position
        return world.reshape(*lead, self.n_joints + 1, 3)

    def link_segments(self, q: torch.Tensor, joint_positions: torch.Tensor | None = None) -> torch.Tensor:
        """End points of every link capsule, tool capsule last.

        Args:
            q: Joint angles, ``(..., n_joints)``.
            joint_positions: Output of :meth:`joint_positions` for ``q``, if already computed.

        Returns:
            Segments, shape ``(..., L, 2, 3)`` (start, end), matching :attr:`link_radii`.
        """
        points = self.joint_positions(q) if joint_positions is None else joint_positions
        return self.segments_from_points(points)

    def segments_from_points(self, points: torch.Tensor) -> torch.Tensor:
        """Link capsule segments ``(..., L, 2, 3)`` from joint positions ``(..., n_joints + 1, 3)``."""
        links = self._capsule_links
        starts = points[..., links, :]
        ends = points[..., [i + 1 for i in links], :]
        tool = points[..., -1, :]
        direction = tool - points[..., -2, :]
        direction = direction / direction.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        tool_start = tool - self.tool_length * direction
        starts = torch.cat((starts, tool_start.unsqueeze(-2)), dim=-2)
        ends = torch.cat((ends, tool.unsqueeze(-2)), dim=-2)
        return torch.stack((starts, ends), dim=-2)

    @property
    def n_capsules(self) -> int:
        """Number of capsules ``L`` (moving links plus the tool)."""
        return len(self._capsule_links) + 1

    @property
    def reach(self) -> float:
        """Upper bound of the tool point's distance from the base (m)."""
        return sum(math.hypot(*step.translation) for step in self._steps)

    @property
    def joint_reach(self) -> torch.Tensor:
        """Upper bound of the distance from each joint's axis to any point of the capsules it moves,
        in every configuration, ``(n,)`` (m).

        A joint's origin lies on its axis, and every capsule point it moves lies within the summed
        offsets of the chain after it, plus the tool capsule's length (which may reach back past the
        last joint). Turning joint ``j`` by ``δ`` moves no point by more than ``|δ| · joint_reach[j]``,
        so a move ``Δq`` moves no capsule by more than ``Σ |Δq_j| · joint_reach[j]``.
        """
        offsets = [math.hypot(*step.translation) for step in self._steps]
        reach = [0.0] * self.n_joints
        for i, step in enumerate(self._steps):
            if step.joint_index >= 0:
                reach[step.joint_index] = sum(offsets[i + 1 :]) + self.tool_length
        return torch.tensor(reach, dtype=torch.float32, device=self.device)

    def clamp(self, q: torch.Tensor) -> torch.Tensor:
        """Joint angles clamped into the joint limits."""
        return torch.maximum(torch.minimum(q, self.joint_upper), self.joint_lower)

    def within_limits(self, q: torch.Tensor) -> torch.Tensor:
        """Whether each configuration ``(..., n)`` lies inside the joint limits → ``(...)`` bool."""
        return ((q >= self.joint_lower) & (q <= self.joint_upper)).all(dim=-1)

    # ------------------------------------------------------------------ inverse kinematics
    @property
    def has_closed_form_inverse(self) -> bool:
        """True when the arm has the paper's structure: a yaw joint, then three parallel pitch joints."""
        dh = self.dh
        return (
            dh is not None
            and len(dh) == 4
            and abs(dh[0].a) < 1e-12
            and abs(abs(dh[0].alpha) - math.pi / 2) < 1e-9
            and all(abs(row.alpha) < 1e-9 for row in dh[1:3])
            and all(abs(row.d) < 1e-12 for row in dh[1:])
        )

    def inverse(
        self,
        point: torch.Tensor,
        reference: torch.Tensor | None = None,
        approach_samples: int = 24,
        approach_elevation: tuple[float, float] | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Closed-form inverse kinematics of the tool point (Pieper arm: yaw joint + planar 3-link).

        Of the solutions of :meth:`inverse_candidates` inside the joint limits, the one nearest
        ``reference`` (in summed absolute joint angles) is kept.

        Args:
            point: Tool point targets in the world frame, ``(..., 3)``.
            reference: Configuration to stay near, ``(..., n)`` or ``(n,)``; defaults to the start pose.
            approach_samples: Number of approach angles tried.
            approach_elevation: ``(low, high)`` elevation of the last link's direction toward the tool
                point (rad, −π/2 points straight down): only solutions inside it count. None: any.

        Returns:
            ``(q, valid)``: joint angles ``(..., 4)`` and ``(...)`` bool, False where no solution lies
            inside the limits (``q`` is then the start pose).
        """
        lead = point.shape[:-1]
        if torch.compiler.is_compiling() and self.has_closed_form_inverse:
            return self._inverse_traced(point, reference, approach_samples, approach_elevation)
        candidates, valid = self.inverse_candidates(point, approach_samples, approach_elevation)
        ref = self.start_q if reference is None else reference
        ref = ref.expand(*lead, 4) if ref.dim() == 1 else ref
        cost = (candidates - ref.unsqueeze(-2)).abs().sum(dim=-1)
        cost = torch.where(valid, cost, torch.full_like(cost, float("inf")))
        best = cost.argmin(dim=-1, keepdim=True)
        q = torch.gather(candidates, -2, best.unsqueeze(-1).expand(*lead, 1, 4)).squeeze(-2)
        found = valid.any(dim=-1)
        q = torch.where(found.unsqueeze(-1), q, self.start_q.expand(*lead, 4))
        return q, found

    def inverse_candidates(
        self,
        point: torch.Tensor,
        approach_samples: int = 24,
        approach_elevation: tuple[float, float] | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Every closed-form inverse-kinematics solution of the tool point, valid or not.

        The 4-DOF arm has one redundant degree of freedom for a point target: the approach angle
        ``φ = θ2 + θ3 + θ4`` of the last link in the arm's plane. For each of ``approach_samples``
        values of ``φ``, both elbow branches and both base headings, the planar 2-link problem is
        solved in closed form.

        Args:
            point: Tool point targets in the world frame, ``(..., 3)``.
            approach_samples: Number of approach angles ``P``: spread over the circle, or with
                ``approach_elevation``, over its range (half from the front, half from behind).
            approach_elevation: As in :meth:`inverse`.

        Returns:
            ``(q, valid)``: ``(..., 4 P, 4)`` joint angles and ``(..., 4 P)`` bool, True where the
            solution exists, lies inside the joint limits and inside ``approach_elevation``.
        """
        if not self.has_closed_form_inverse:
            raise NotImplementedError(
                "closed-form inverse kinematics exists only for arms with the paper's structure "
                "(a yaw joint followed by three parallel pitch joints)"
            )
        local = (point - self.base_position) @ self.base_rotation  # (..., 3) in the arm's base frame
        lead = local.shape[:-1]

        # Candidates: heading × approach angle × elbow branch
        phi = self._approach_angles(approach_samples, approach_elevation, point.device)  # (P,)
        theta1, reach_x, height = self._headings(*local.unbind(dim=-1), dim=-1)  # (..., 2), (..., 2), (...)
        theta2, theta3, theta4, reachable = self._planar_solutions(
            reach_x.unsqueeze(-1), height[..., None, None], phi, elbow_dim=-1
        )  # (..., 2, P, 2) each, reachable (..., 2, P, 1)
        theta1 = theta1[..., :, None, None].expand_as(theta2)
        candidates = torch.stack((theta1, theta2, theta3, theta4), dim=-1)  # (..., 2, P, 2, 4)
        candidates = candidates.reshape(*lead, -1, 4)
        reachable = reachable.expand_as(theta2).reshape(*lead, -1)

        valid = reachable & self.within_limits(candidates)
        return candidates, valid

    def _approach_angles(
        self, approach_samples: int, approach_elevation: tuple[float, float] | None, device
    ) -> torch.Tensor:
        """The approach angles ``φ`` tried, ``(P,)``: spread over the circle, or elevations spread over
        ``approach_elevation``, each approached from the front and from behind."""
        if approach_elevation is None:
            return torch.linspace(-math.pi, math.pi, approach_samples + 1, device=device)[:-1]
        sign = self._plane_sign
        elevation = torch.linspace(*approach_elevation, max(approach_samples // 2, 2), device=device)
        return torch.cat((sign * elevation, math.pi - sign * elevation))

    @property
    def _plane_sign(self) -> float:
        """+1 or -1: which way the yaw joint's twist turns the arm's plane (the sign of ``alpha_1``)."""
        return 1.0 if self.dh[0].alpha > 0 else -1.0

    def _headings(self, x: torch.Tensor, y: torch.Tensor, z: torch.Tensor, dim: int):
        """Both base headings ``θ1`` of a tool point ``(x, y, z)`` in the base frame and the planar
        reach along each, stacked along ``dim``, and the height above the shoulder in the arm's plane."""
        heading = torch.atan2(y, x)
        planar_r = torch.hypot(x, y)
        theta1 = torch.stack((heading, _wrap(heading + math.pi)), dim=dim)
        reach_x = torch.stack((planar_r, -planar_r), dim=dim)
        return theta1, reach_x, (z - self.dh[0].d) * self._plane_sign

    def _planar_solutions(self, reach_x: torch.Tensor, height: torch.Tensor, phi: torch.Tensor, elbow_dim: int):
        """The planar 3-link problem in closed form for every broadcast combination of the reach,
        the height and the approach angle: ``θ2``, ``θ3`` and ``θ4`` with both elbow branches stacked
        along ``elbow_dim``, and whether the wrist is reachable (size 1 along ``elbow_dim``)."""
        a2, a3, a4 = (self.dh[i].a for i in (1, 2, 3))
        wrist_x = reach_x - a4 * torch.cos(phi)
        wrist_y = height - a4 * torch.sin(phi)
        cos3 = (wrist_x**2 + wrist_y**2 - a2**2 - a3**2) / (2 * a2 * a3)
        reachable = cos3.abs() <= 1.0 + REACH_ROUNDING  # a straight elbow rounds to 1 + 1 ulp in float32
        elbow = torch.acos(cos3.clamp(-1.0, 1.0))
        theta3 = torch.stack((elbow, -elbow), dim=elbow_dim)
        theta2 = torch.atan2(wrist_y, wrist_x).unsqueeze(elbow_dim) - torch.atan2(
            a3 * torch.sin(theta3), a2 + a3 * torch.cos(theta3)
        )
        theta2 = _wrap(theta2)
        theta4 = _wrap(phi.unsqueeze(elbow_dim) - theta2 - theta3)
        return theta2, theta3, theta4, reachable.unsqueeze(elbow_dim)

    def _inverse_traced(
        self,
        point: torch.Tensor,
        reference: torch.Tensor | None,
        approach_samples: int,
        approach_elevation: tuple[float, float] | None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`inverse` for a compiled trace: the same candidates in the same order, laid out
        targets last, ``(heading, approach, elbow, target)``, so that each loop of the kernel runs
        over the targets. Stacked targets first, its loops read each point's components three
        floats apart, which inductor left scalar: both arms for a scene draw's 2304 targets took
        7.7 ms, laid out so 2.5 ms. The values agree up to rounding (equally near candidates may
        swap)."""
        lead = point.shape[:-1]
        local = ((point - self.base_position) @ self.base_rotation).reshape(-1, 3).T  # (3, T) in the arm's base frame
        phi = self._approach_angles(approach_samples, approach_elevation, point.device)[None, :, None]  # (1, P, 1)
        theta1, reach_x, height = self._headings(*local.unbind(dim=0), dim=0)  # (2, T), (2, T), (T,)
        theta2, theta3, theta4, reachable = self._planar_solutions(
            reach_x[:, None], height, phi, elbow_dim=2
        )  # (2, P, 2, T) each, reachable (2, P, 1, T)
        theta1 = theta1[:, None, None]  # (2, 1, 1, T)
        joints = [angle.expand_as(theta3).flatten(0, 2) for angle in (theta1, theta2, theta3, theta4)]  # (4 P, T) each
        valid = reachable.expand_as(theta3).flatten(0, 2)
        ref = self.start_q if reference is None else reference
        reference = ref.expand(*lead, 4).reshape(-1, 4).T  # (4, T)
        cost = 0
        for j, angle in enumerate(joints):
            valid = valid & (angle >= self.joint_lower[j]) & (angle <= self.joint_upper[j])
            cost = cost + (angle - reference[j]).abs()
        cost = torch.where(valid, cost, math.inf)
        best = cost.argmin(dim=0, keepdim=True)  # (1, T): the first of equally near ones, as inverse keeps
        q = torch.cat([torch.gather(angle, 0, best) for angle in joints]).T  # (T, 4)
        found = valid.any(dim=0)
        q = torch.where(found[:, None], q, self.start_q)
        return q.reshape(*lead, 4), found.reshape(lead)

    # ------------------------------------------------------------------ internals
    def _serial_steps(self) -> list[_FrameStep]:
        """The chain's frames from root to tool, as (offset, joint) steps for the fused kinematics."""
        steps = []
        self._joint_child = {}
        frame = self.chain._root
        while True:
            joint = frame.joint
            if joint.joint_type not in ("fixed", "revolute", "continuous"):
                raise ValueError(f"joint {joint.name!r} is {joint.joint_type}; only revolute and fixed joints are supported")
            if joint.offset is None:
                matrix = torch.eye(4, device=self.device)
            else:
                matrix = joint.offset.get_matrix()[0].to(self.device, torch.float32)
            if frame.link.offset is not None:
                link = frame.link.offset.get_matrix()[0]
                if not torch.allclose(link, torch.eye(4, device=link.device), atol=1e-9):
                    raise ValueError(f"link {frame.link.name!r} has an inertial/visual offset the arm model does not support")
            index = self.joint_names.index(joint.name) if joint.joint_type != "fixed" else -1
            if index >= 0:
                self._joint_child[joint.name] = frame.name.strip("\n")
            axis = joint.axis.to(self.device, torch.float32)
            axis = axis / axis.norm().clamp_min(1e-12)
            steps.append(
                _FrameStep(
                    translation=tuple(_clean(v) for v in matrix[:3, 3].tolist()),
                    rotation_columns=tuple(tuple(_clean(v) for v in column) for column in matrix[:3, :3].T.tolist()),
                    identity_rotation=bool(torch.allclose(matrix[:3, :3], torch.eye(3, device=self.device), atol=1e-12)),
                    joint_index=index,
                    axis=axis,
                    axis_values=tuple(axis.tolist()),
                    axis_is_z=bool(torch.allclose(axis, torch.tensor([0.0, 0.0, 1.0], device=self.device))),
                )
            )
            if not frame.children:
                break
            frame = frame.children[0]
        return steps

    def _link_length(self, link: int) -> float:
        """Summed offsets from joint ``link`` to the next joint origin (or the tool point).

        Zero exactly when the two origins coincide in every configuration; otherwise an upper bound
        of the link's length.
        """
        revolute = [i for i, step in enumerate(self._steps) if step.joint_index >= 0]
        first = revolute[link]
        last = revolute[link + 1] if link + 1 < len(revolute) else len(self._steps)
        return sum(math.hypot(*self._steps[i].translation) for i in range(first + 1, min(last + 1, len(self._steps))))

    def to(self, device: str | torch.device) -> "Arm":
        """A copy of the arm on ``device``."""
        return Arm(
            self.urdf,
            self.tool_link,
            link_radii=self._radii_by_link,
            tool_radius=self.tool_radius,
            tool_length=self.tool_length,
            start=tuple(self.start_q.tolist()),
            base_position=tuple(self.base_position.tolist()),
            base_yaw=self.base_yaw,
            dh=self.dh,
            device=device,
        )

def _moving_joints(urdf: str) -> list[str]:
    """Names of the URDF's joints that move (every type but ``fixed``)."""
    import xml.etree.ElementTree as ElementTree

    return [joint.get("name") for joint in ElementTree.fromstring(urdf).iter("joint") if joint.get("type") != "fixed"]


REACH_ROUNDING = 1e-6
"""How far the elbow's cosine may round past 1 and the point still count as reachable (float32)."""


def _clean(value: float) -> float:
    """An offset entry with rounding noise (like cos 90°) snapped to 0, ±1."""
    for exact in (0.0, 1.0, -1.0):
        if abs(value - exact) < 1e-12:
            return exact
    return value


def _add_combination(base, columns, coefficients) -> torch.Tensor:
    """``base + Σ_k coefficients[k] · columns[k]``, skipping zero coefficients (``base`` may be None)."""
    total = base
    for column, weight in zip(columns, coefficients):
        if weight == 0.0:
            continue
        term = column if weight == 1.0 else (-column if weight == -1.0 else weight * column)
        total = term if total is None else total + term
    if total is None:
        return torch.zeros_like(columns[0])
    return total


def _combine(base, columns, coefficients) -> list:
    """``base + Σ_k coefficients[k] · columns[k]`` of vectors given as ``[x, y, z]`` (tensors or Python
    numbers), skipping zero coefficients (``base`` may be None)."""
    total = list(base) if base is not None else [0.0, 0.0, 0.0]
    for column, weight in zip(columns, coefficients):
        if weight == 0.0:
            continue
        for e in range(3):
            term = column[e] if weight == 1.0 else (-column[e] if weight == -1.0 else weight * column[e])
            total[e] = total[e] + term
    return total


def _as_tensor(value, like: torch.Tensor) -> torch.Tensor:
    """A component as a tensor shaped like ``like`` without its last dim (a Python number is broadcast)."""
    if isinstance(value, torch.Tensor):
        return value
    return torch.full(like.shape[:-1], value, dtype=like.dtype, device=like.device)


def _axis_angle_entries(axis: list[float], c: torch.Tensor, s: torch.Tensor) -> list[list[torch.Tensor]]:
    """The entries ``[i][j]`` of the rotations about a fixed unit ``axis`` by angles of cosines and sines
    ``c``, ``s`` ``(...)``: ``c I + s [axis]× + (1 - c) axis axisᵀ``."""
    x, y, z = axis
    cross = [[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]]
    return [[c * (1.0 if i == j else 0.0) + s * cross[i][j] + (1 - c) * (axis[i] * axis[j]) for j in range(3)] for i in range(3)]


def _wrap(angle: torch.Tensor) -> torch.Tensor:
    """Angles wrapped into (−π, π]."""
    return torch.remainder(angle + math.pi, 2 * math.pi) - math.pi


def _axis_angle_matrix(axis: torch.Tensor, c: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``(..., 3, 3)`` about a fixed unit ``axis`` with cosines/sines ``(..., 1)``."""
    x, y, z = axis
    k = torch.tensor([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]], device=axis.device)
    outer = torch.outer(axis, axis)
    eye = torch.eye(3, device=axis.device)
    c = c.unsqueeze(-1)
    s = s.unsqueeze(-1)
    return c * eye + s * k + (1 - c) * outer
