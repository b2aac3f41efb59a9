"""Property-based tests of the paper arm's kinematics (``multipick.robot.arm``).

Hypothesis draws joint configurations inside the joint limits of ``Arm.paper()`` (the paper's 4-DOF
picking arm: a yaw joint, then three parallel pitch joints) and tool-point targets around it:

* the fused forward kinematics agrees with ``pytorch_kinematics`` (SPEC §3: to 1e-5 m), keeps every
  link at its D-H length and keeps the arm in the vertical plane of its yaw joint;
* inverse kinematics round-trips: whenever ``inverse`` reports a target reachable, its solution
  lies inside the limits and puts the tool point on the target (to 1e-4 m), and it is the valid
  candidate nearest the reference configuration; every valid candidate of
  ``inverse_candidates`` reaches the target; and a pose's own approach angle always yields it back;
* moving or turning the arm's base (``base_position``, ``base_yaw``) moves every joint rigidly, and
  inverse kinematics follows.
"""

from __future__ import annotations

import math

import torch
from hypothesis import event, given, settings
from hypothesis import strategies as st

from multipick import Arm

PAPER_ARM = Arm.paper()
# D-H link lengths between consecutive joint origins (joint 1 and joint 2 coincide), then the tool.
LINK_LENGTHS = (0.0, 0.27, 0.18, 0.18)
# SPEC §3: the fused kinematics agrees with pytorch_kinematics to this (m).
FK_TOLERANCE = 1e-5
# A target counts as reached by an inverse-kinematics solution within this (m).
REACH_TOLERANCE = 1e-4
# Margin kept from the joint limits (rad), so that float32 rounding of a pose at a limit does not
# put it outside; none is needed from the straight elbow (see the test at the end).
LIMIT_MARGIN = 1e-3
STRAIGHT_ELBOW_MARGIN = 0.0

PROPERTY_SETTINGS = settings(max_examples=60, deadline=None, derandomize=True, database=None)


# ------------------------------------------------------------------ helpers
def _wrapped(angle: torch.Tensor) -> torch.Tensor:
    """Angles wrapped into [-π, π)."""
    return torch.remainder(angle + math.pi, 2 * math.pi) - math.pi


def _approach_elevation(q: torch.Tensor) -> float:
    """Elevation (rad, in [-π/2, π/2]) of the last link of pose ``q`` (4,), from its joint angles.

    The three pitch joints turn in one plane, so the last link points at the planar angle
    ``φ = θ2 + θ3 + θ4`` from the horizontal; its elevation is ``φ`` folded into [-π/2, π/2].
    """
    phi = float(_wrapped(q[1:].sum()))
    if phi > math.pi / 2:
        return math.pi - phi
    if phi < -math.pi / 2:
        return -math.pi - phi
    return phi


def _tool_point(arm: Arm, q: torch.Tensor) -> torch.Tensor:
    """The tool point of ``arm`` in configuration(s) ``q`` (..., 4), (..., 3)."""
    return arm.joint_positions(q)[..., -1, :]


def _yaw_matrix(yaw: float) -> torch.Tensor:
    """Rotation about the world z axis, (3, 3)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# ------------------------------------------------------------------ strategies
def joint_angles(margin: float = LIMIT_MARGIN, elbow_margin: float = 0.0) -> st.SearchStrategy[torch.Tensor]:
    """Configurations (4,) float32 of the paper arm inside its joint limits (by ``margin`` rad).

    Args:
        margin: Distance kept from every joint limit (rad).
        elbow_margin: Smallest ``|θ3|`` (rad): 0 allows a straight elbow.
    """
    lower, upper = PAPER_ARM.joint_lower.tolist(), PAPER_ARM.joint_upper.tolist()
    ranges = [st.floats(low + margin, high - margin) for low, high in zip(lower, upper)]
    return st.tuples(*ranges).filter(lambda q: abs(q[2]) >= elbow_margin).map(lambda q: torch.tensor(q))


def targets_in_reach() -> st.SearchStrategy[torch.Tensor]:
    """Tool-point targets (3,) around the arm's base, inside and just outside its reach (0.63 m)."""
    coordinate = st.floats(-0.7, 0.7)
    return st.tuples(coordinate, coordinate, coordinate).map(lambda p: torch.tensor(p))


def elevation_ranges() -> st.SearchStrategy[tuple[float, float] | None]:
    """``approach_elevation`` arguments: None (any approach) or a (low, high) pair in [-π/2, π/2]."""
    angle = st.floats(-math.pi / 2, math.pi / 2)
    return st.one_of(st.none(), st.tuples(angle, angle).map(lambda pair: tuple(sorted(pair))))


# ------------------------------------------------------------------ forward kinematics
@PROPERTY_SETTINGS
@given(poses=st.lists(joint_angles(margin=0.0), min_size=1, max_size=6))
def test_fused_forward_kinematics_matches_pytorch_kinematics(poses):
    q = torch.stack(poses)  # (n, 4), limits included
    fused = PAPER_ARM.joint_positions(q)
    assert fused.shape == (len(poses), 5, 3)
    assert (fused - PAPER_ARM.joint_positions_reference(q)).abs().max() < FK_TOLERANCE

    # Batched over extra leading dims: each configuration gives the same points alone
    assert torch.allclose(PAPER_ARM.joint_positions(q[None, :, None]).squeeze(2)[0], fused, atol=1e-7)


@PROPERTY_SETTINGS
@given(q=joint_angles(margin=0.0))
def test_links_keep_their_lengths_and_the_arm_stays_in_its_yaw_plane(q):
    joints = PAPER_ARM.joint_positions(q)  # (5, 3): joints 1-4, then the tool point
    lengths = (joints[1:] - joints[:-1]).norm(dim=-1)
    assert torch.allclose(lengths, torch.tensor(LINK_LENGTHS), atol=FK_TOLERANCE)

    # Every point lies in the vertical plane through the base at heading θ1
    heading = torch.stack((torch.cos(q[0]), torch.sin(q[0])))
    sideways = joints[:, 0] * heading[1] - joints[:, 1] * heading[0]
    assert sideways.abs().max() < FK_TOLERANCE

    # The last link leaves at the planar approach angle θ2 + θ3 + θ4 (the IK's redundant freedom)
    direction = (joints[-1] - joints[-2]) / LINK_LENGTHS[-1]
    phi = q[1:].sum()
    expected = torch.stack((torch.cos(phi) * heading[0], torch.cos(phi) * heading[1], torch.sin(phi)))
    assert torch.allclose(direction, expected, atol=1e-4)


# ------------------------------------------------------------------ inverse kinematics
@PROPERTY_SETTINGS
@given(q=joint_angles(), reference=joint_angles())
def test_inverse_kinematics_round_trips_when_it_reports_the_target_reachable(q, reference):
    target = _tool_point(PAPER_ARM, q)
    for ref in (None, reference):
        solution, reachable = PAPER_ARM.inverse(target, reference=ref)
        assert solution.shape == (4,) and reachable.shape == ()
        event(f"reported reachable: {bool(reachable)}")
        if not reachable:
            assert torch.equal(solution, PAPER_ARM.start_q)  # documented fallback: the start pose
            continue
        assert PAPER_ARM.within_limits(solution)
        assert (_tool_point(PAPER_ARM, solution) - target).norm() < REACH_TOLERANCE

        # The solution is the valid candidate nearest the reference, in summed absolute joint angles
        candidates, valid = PAPER_ARM.inverse_candidates(target)
        near = PAPER_ARM.start_q if ref is None else ref
        cost = (candidates[valid] - near).abs().sum(-1)
        assert (solution - near).abs().sum() <= cost.min() + 1e-5


@PROPERTY_SETTINGS
@given(q=joint_angles(elbow_margin=STRAIGHT_ELBOW_MARGIN))
def test_a_poses_own_approach_angle_gives_the_pose_back(q):
    # With the approach elevation of q itself, the closed form has q among its solutions
    target = _tool_point(PAPER_ARM, q)
    elevation = _approach_elevation(q)
    candidates, valid = PAPER_ARM.inverse_candidates(target, approach_elevation=(elevation, elevation))
    assert valid.any(), "a pose inside the limits was reported unreachable at its own approach angle"
    if torch.hypot(target[0], target[1]) > 1e-3:  # away from the yaw axis, the heading is defined
        angle_error = _wrapped(candidates[valid] - q).abs().amax(-1)
        assert angle_error.min() < 1e-3
    solution, reachable = PAPER_ARM.inverse(target, approach_elevation=(elevation, elevation))
    assert reachable and (_tool_point(PAPER_ARM, solution) - target).norm() < REACH_TOLERANCE


@PROPERTY_SETTINGS
@given(
    target=st.one_of(joint_angles().map(lambda q: _tool_point(PAPER_ARM, q)), targets_in_reach()),
    elevation=elevation_ranges(),
    samples=st.sampled_from((4, 8, 24)),
)
def test_every_valid_candidate_reaches_the_target_inside_the_limits(target, elevation, samples):
    candidates, valid = PAPER_ARM.inverse_candidates(target, approach_samples=samples, approach_elevation=elevation)
    assert candidates.shape[-1] == 4 and candidates.shape[:-1] == valid.shape
    good = candidates[valid]
    assert PAPER_ARM.within_limits(good).all()
    joints = PAPER_ARM.joint_positions(good)
    assert ((joints[:, -1] - target).norm(dim=-1) < REACH_TOLERANCE).all()
    if elevation is not None:
        direction = joints[:, -1] - joints[:, -2]
        rise = torch.asin((direction[:, 2] / direction.norm(dim=-1)).clamp(-1.0, 1.0))
        assert (rise >= elevation[0] - 1e-3).all() and (rise <= elevation[1] + 1e-3).all()

    # Nothing is reachable beyond the arm's reach
    if float(target.norm()) > PAPER_ARM.reach + 1e-3:
        assert not valid.any()


# ------------------------------------------------------------------ base pose
@settings(max_examples=25, deadline=None, derandomize=True, database=None)
@given(
    q=joint_angles(elbow_margin=STRAIGHT_ELBOW_MARGIN),
    base_position=st.tuples(*[st.floats(-1.0, 1.0)] * 3),
    base_yaw=st.floats(-math.pi, math.pi),
)
def test_moving_the_base_moves_the_whole_arm_rigidly(q, base_position, base_yaw):
    moved_arm = Arm.paper(base_position=base_position, base_yaw=base_yaw)
    offset = torch.tensor(base_position)
    expected = PAPER_ARM.joint_positions(q) @ _yaw_matrix(base_yaw).T + offset
    joints = moved_arm.joint_positions(q)
    assert torch.allclose(joints, expected, atol=FK_TOLERANCE)
    assert (joints - moved_arm.joint_positions_reference(q)).abs().max() < FK_TOLERANCE

    # Inverse kinematics of the moved arm finds the same pose for the moved target
    target = joints[-1]
    elevation = _approach_elevation(q)
    solution, reachable = moved_arm.inverse(target, approach_elevation=(elevation, elevation))
    assert reachable
    assert (_tool_point(moved_arm, solution) - target).norm() < REACH_TOLERANCE


# ------------------------------------------------------------------ a straight elbow
def test_a_straight_elbow_pose_is_found_at_its_own_approach_angle():
    q = torch.tensor([0.0, 0.2, 0.0, -1.5])  # elbow straight, inside every limit
    target = _tool_point(PAPER_ARM, q)  # (0.489, 0, -0.084)
    elevation = _approach_elevation(q)  # -1.3 rad
    _, valid = PAPER_ARM.inverse_candidates(target, approach_elevation=(elevation, elevation))
    assert valid.any()
