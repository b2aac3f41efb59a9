"""The arm model: D-H chain, fused forward kinematics, inverse kinematics, limits."""

import math

import pytest
import torch

from multipick import Arm
from multipick.robot.urdf import PAPER_DH, dh_to_urdf

# A 3-joint arm with joints about y and x, offsets in every direction (not of the paper's structure).
OTHER_URDF = """<?xml version="1.0"?>
<robot name="other">
  <link name="root"/><link name="a"/><link name="b"/><link name="c"/><link name="hand"/>
  <joint name="j1" type="revolute"><parent link="root"/><child link="a"/>
    <origin xyz="0.1 0 0.05" rpy="0 0 0.3"/><axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="a"/><child link="b"/>
    <origin xyz="0 0.02 0.2" rpy="0.2 0 0"/><axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="j3" type="revolute"><parent link="b"/><child link="c"/>
    <origin xyz="0.25 0 0" rpy="0 0.1 0"/><axis xyz="1 1 0"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="tool" type="fixed"><parent link="c"/><child link="hand"/><origin xyz="0.1 0 0.01" rpy="0 0 0"/></joint>
</robot>
"""


def test_start_pose_matches_the_paper_geometry():
    arm = Arm.paper()
    points = arm.joint_positions(arm.start_q)
    assert points.shape == (5, 3)
    assert torch.allclose(points[-1], torch.tensor([0.315, 0.0, 0.0779]), atol=1e-4)
    assert points[2, 2] == pytest.approx(-0.27 * math.sin(math.pi / 3), abs=1e-5)  # elbow below the base


def test_fused_kinematics_matches_pytorch_kinematics_batched():
    arm = Arm.paper()
    generator = torch.Generator().manual_seed(0)
    q = torch.rand(64, 2, 4, generator=generator) * (arm.joint_upper - arm.joint_lower) + arm.joint_lower
    fused = arm.joint_positions(q)
    assert fused.shape == (64, 2, 5, 3)
    assert (fused - arm.joint_positions_reference(q)).abs().max() < 1e-5


def test_any_urdf_arm_matches_pytorch_kinematics(tmp_path):
    path = tmp_path / "other.urdf"
    path.write_text(OTHER_URDF)
    arm = Arm.from_urdf(path, tool_link="hand", base_position=(0.1, -0.2, 0.3), base_yaw=0.5)
    assert arm.n_joints == 3
    q = torch.rand(100, 3) * 4 - 2
    assert (arm.joint_positions(q) - arm.joint_positions_reference(q)).abs().max() < 1e-5
    assert not arm.has_closed_form_inverse
    with pytest.raises(NotImplementedError):
        arm.inverse(torch.zeros(3))


@pytest.mark.parametrize("which", ["paper", "other"])
def test_kinematics_by_components_matches_pytorch_kinematics_when_compiled(which, tmp_path):
    """The components form (what compiled steps run) traces without a break and gives the points
    and capsules of the tensor form and of pytorch_kinematics."""
    if which == "paper":
        arm = Arm.paper()
    else:  # joints about y and about a slanted axis, a turned base: every branch of the components form
        path = tmp_path / "other.urdf"
        path.write_text(OTHER_URDF)
        arm = Arm.from_urdf(path, tool_link="hand", base_position=(0.1, -0.2, 0.3), base_yaw=0.5, tool_length=0.3)
    generator = torch.Generator().manual_seed(1)
    q = arm.joint_lower + torch.rand(256, arm.n_joints, generator=generator) * (arm.joint_upper - arm.joint_lower)

    def by_components(q):
        points = arm.joint_point_components(q)
        capsules = arm.segment_components(points)
        stack = lambda vectors: torch.stack([torch.stack(v, dim=-1) for v in vectors], dim=-2)  # noqa: E731
        return stack(points), torch.stack([stack(capsule) for capsule in capsules], dim=-3)

    points, capsules = torch.compile(by_components, fullgraph=True, backend="eager")(q)
    assert points.shape == (256, arm.n_joints + 1, 3) and capsules.shape == (256, arm.n_capsules, 2, 3)
    assert (points - arm.joint_positions_reference(q)).abs().max() < 1e-5
    assert (capsules - arm.link_segments(q)).abs().max() < 1e-5


@pytest.mark.parametrize("which", ["paper", "other"])
def test_no_capsule_point_moves_farther_than_the_joint_reach_allows(which, tmp_path):
    if which == "paper":
        arm = Arm.paper()
    else:
        path = tmp_path / "other.urdf"
        path.write_text(OTHER_URDF)
        arm = Arm.from_urdf(path, tool_link="hand", base_position=(0.1, -0.2, 0.3), base_yaw=0.5, tool_length=0.3)
    generator = torch.Generator().manual_seed(0)
    q = arm.joint_lower + torch.rand(4000, arm.n_joints, generator=generator) * (arm.joint_upper - arm.joint_lower)
    dq = (torch.rand(4000, arm.n_joints, generator=generator) * 2 - 1) * torch.rand(4000, 1, generator=generator) * 0.2
    moved = (arm.link_segments(q + dq) - arm.link_segments(q)).norm(dim=-1).flatten(1).amax(dim=-1)  # (4000,)
    bound = (dq.abs() * arm.joint_reach).sum(dim=-1)
    assert (moved <= bound + 1e-5).all()
    assert (moved > 0.5 * bound).any()  # a bound of the right size, not one that rules nothing out


def test_generated_urdf_file_round_trips(tmp_path):
    path = tmp_path / "paper.urdf"
    path.write_text(dh_to_urdf(PAPER_DH))
    from_file = Arm.from_urdf(path, tool_link="tool", start=(0.0, -math.pi / 3, 2 * math.pi / 3, 0.0))
    q = torch.rand(20, 4) - 0.5
    assert torch.allclose(from_file.joint_positions(q), Arm.paper().joint_positions(q), atol=1e-6)


def test_inverse_kinematics_round_trip_inside_limits():
    arm = Arm.paper()
    generator = torch.Generator().manual_seed(1)
    q = torch.rand(2000, 4, generator=generator) * (arm.joint_upper - arm.joint_lower) + arm.joint_lower
    tool = arm.joint_positions(q)[:, -1]
    solution, valid = arm.inverse(tool)
    assert valid.float().mean() > 0.97  # the approach angle is sampled, so a few edge poses are missed
    assert arm.within_limits(solution[valid]).all()
    error = (arm.joint_positions(solution)[:, -1] - tool).norm(dim=-1)
    assert error[valid].max() < 1e-4


def test_inverse_kinematics_rejects_unreachable_points():
    arm = Arm.paper()
    _, valid = arm.inverse(torch.tensor([[2.0, 0.0, 0.0], [0.0, 0.0, 0.7]]))
    assert not valid.any()


def test_joint_limits_are_enforced_by_clamp():
    arm = Arm.paper()
    q = torch.tensor([[10.0, -10.0, 10.0, -10.0]])
    clamped = arm.clamp(q)
    assert torch.equal(clamped[0], torch.stack((arm.joint_upper[0], arm.joint_lower[1], arm.joint_upper[2], arm.joint_lower[3])))
    assert arm.within_limits(clamped).all()


def test_capsules_skip_links_of_zero_length_and_end_at_the_tool():
    arm = Arm.paper()
    segments = arm.link_segments(arm.start_q)
    assert segments.shape == (4, 2, 3)  # links 2, 3, 4 and the cutter; link 1 has zero length
    assert torch.allclose(segments[-1, 1], arm.joint_positions(arm.start_q)[-1])
    assert arm.link_radii.tolist() == pytest.approx([0.025, 0.02, 0.02, 0.025])


def test_bad_inputs_are_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="URDF file not found"):
        Arm.from_urdf(tmp_path / "missing.urdf", tool_link="tool")
    path = tmp_path / "other.urdf"
    path.write_text(OTHER_URDF)
    with pytest.raises(ValueError, match="tool link"):
        Arm.from_urdf(path, tool_link="nowhere")
    with pytest.raises(ValueError, match="start"):
        Arm.paper(start=(0.0, 0.0))
    broken = tmp_path / "broken.urdf"
    broken.write_text("<robot><link name='a'")
    with pytest.raises(ValueError, match="from the URDF"):
        Arm.from_urdf(broken, tool_link="a")


def test_inverse_kinematics_keeps_the_approach_inside_its_elevation_range():
    arm = Arm.paper()
    points = torch.tensor([[0.4, 0.0, 0.0], [0.3, 0.15, -0.05], [0.3, -0.2, -0.1]])
    for low, high in ((-math.pi / 2, -0.3), (0.3, math.pi / 2)):
        q, valid = arm.inverse(points, approach_samples=8, approach_elevation=(low, high))
        assert valid.all()
        joints = arm.joint_positions(q)
        assert (joints[:, -1] - points).norm(dim=-1).max() < 1e-4
        direction = joints[:, -1] - joints[:, -2]
        elevation = torch.asin(direction[:, 2] / direction.norm(dim=-1))
        assert (elevation >= low - 1e-4).all() and (elevation <= high + 1e-4).all()


@pytest.mark.parametrize("approach", [None, (-math.pi / 2, -0.3)])
def test_compiled_inverse_kinematics_laid_out_targets_last_matches_eager(approach):
    from multipick.compiling import compiled

    arm = Arm.paper()
    generator = torch.Generator().manual_seed(3)
    q = torch.rand(6, 50, 4, generator=generator) * (arm.joint_upper - arm.joint_lower) + arm.joint_lower
    points = arm.joint_positions(q)[..., -1, :] + 0.05 * torch.randn(6, 50, 3, generator=generator)  # some out of reach
    reference = torch.rand(6, 50, 4, generator=generator) * (arm.joint_upper - arm.joint_lower) + arm.joint_lower
    for ref in (None, reference):
        solve = compiled(lambda p, r=ref: arm.inverse(p, reference=r, approach_samples=8, approach_elevation=approach), "cpu")
        q_traced, found_traced = solve(points)
        q_eager, found_eager = arm.inverse(points, reference=ref, approach_samples=8, approach_elevation=approach)
        assert q_traced.shape == q_eager.shape == (6, 50, 4) and found_traced.shape == (6, 50)
        assert torch.equal(found_traced, found_eager) and 0 < found_eager.sum() < found_eager.numel()
        # The same candidate up to rounding, or one as near the reference (the two elbows can tie)
        near = arm.start_q if ref is None else ref
        cost_traced, cost_eager = ((q - near).abs().sum(dim=-1) for q in (q_traced, q_eager))
        assert (cost_traced - cost_eager).abs().max() < 1e-5
        other = (q_traced - q_eager).abs().amax(dim=-1) > 1e-4
        assert other.float().mean() < 0.02
        tool_traced, tool_eager = (arm.joint_positions(q)[..., -1, :] for q in (q_traced, q_eager))
        assert (tool_traced - tool_eager).norm(dim=-1)[found_eager].max() < 1e-4
