"""Property-based tests of the link–obstacle and link–link distances (``multipick.geometry.distance``).

Obstacles are oriented boxes (a vine cane, a leaf, a trellis post), links are segments or capsules
(an arm link with its radius). Hypothesis draws the scenes; every property is checked in float64,
where the functions are exact up to rounding, so the tolerances are tight:

* distances do not depend on the world frame (a rigid motion of the whole scene) nor on how a box
  is described (its axes permuted or two of them flipped);
* capsule–capsule and segment–segment distances are symmetric;
* touching shapes are at distance zero, overlapping ones at zero (segments) or negative gap
  (capsules), separated ones at a positive distance, equal to the constructed clearance;
* every result agrees with a brute-force reference sampled densely along the link, within the
  sampling error bound, and never goes below zero (or below ``-radius`` for capsule gaps).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from multipick.geometry.distance import (
    capsule_capsule_distance,
    capsule_obb_distance,
    obb_support_half_widths,
    point_obb_signed_distance,
    segment_obb_distance,
    segment_obb_penetration,
    segment_segment_distance,
)

F64 = torch.float64
# Rounding tolerance of a float64 distance of scenes a few metres across.
EXACT = 1e-9
# Golden-section iterations of segment_obb_penetration by default, and its error bound per metre.
PENETRATION_BOUND_PER_METRE = 0.618**16
# Samples along a link for the brute-force references.
SAMPLES = 4001

PROPERTY_SETTINGS = settings(max_examples=60, deadline=None, derandomize=True, database=None)


# ------------------------------------------------------------------ scene values
@dataclass(frozen=True)
class ObstacleBox:
    """An obstacle's oriented bounding box, float64 tensors.

    Attributes:
        centre: Box centre in the world, (3,).
        rotation: Box axes as columns, (3, 3).
        half_extents: Half sizes along the box axes, (3,).
    """

    centre: torch.Tensor
    rotation: torch.Tensor
    half_extents: torch.Tensor

    def args(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(centre, rotation, half_extents)``, as the distance functions take them."""
        return self.centre, self.rotation, self.half_extents

    def world_point(self, local: torch.Tensor) -> torch.Tensor:
        """A point given in the box frame, (3,), in world coordinates."""
        return self.centre + self.rotation @ local


@dataclass(frozen=True)
class RigidMotion:
    """A rotation followed by a translation of the whole scene, float64 tensors."""

    rotation: torch.Tensor
    translation: torch.Tensor

    def point(self, point: torch.Tensor) -> torch.Tensor:
        """A point (..., 3) moved by the motion."""
        return point @ self.rotation.T + self.translation

    def box(self, box: ObstacleBox) -> ObstacleBox:
        """A box moved by the motion (same size, new pose)."""
        return ObstacleBox(self.point(box.centre), self.rotation @ box.rotation, box.half_extents)


def _vector(values) -> torch.Tensor:
    """A float64 tensor from a sequence of numbers."""
    return torch.tensor(values, dtype=F64)


def _rotation_from_quaternion(quaternion: torch.Tensor) -> torch.Tensor:
    """Rotation matrix (3, 3) of a non-zero quaternion (w, x, y, z), normalised first.

    Written out here (not taken from ``multipick.geometry.rotations``) so that the scenes do not
    depend on the library under test.
    """
    w, x, y, z = (quaternion / quaternion.norm()).tolist()
    return _vector(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _unit(vector: torch.Tensor) -> torch.Tensor:
    """``vector`` scaled to length 1."""
    return vector / vector.norm()


# ------------------------------------------------------------------ strategies
def _floats(low: float, high: float) -> st.SearchStrategy[float]:
    """Finite floats in [low, high]."""
    return st.floats(low, high, allow_nan=False, allow_infinity=False)


def points(scale: float = 1.0) -> st.SearchStrategy[torch.Tensor]:
    """World points (3,) in the cube [-scale, scale]^3, float64."""
    return st.tuples(_floats(-scale, scale), _floats(-scale, scale), _floats(-scale, scale)).map(_vector)


def directions() -> st.SearchStrategy[torch.Tensor]:
    """Unit vectors (3,), float64."""
    return points().filter(lambda v: float(v.norm()) > 0.1).map(_unit)


def rotations() -> st.SearchStrategy[torch.Tensor]:
    """Proper rotation matrices (3, 3), float64, from quaternions."""
    quaternion = st.tuples(*[_floats(-1.0, 1.0)] * 4).map(_vector).filter(lambda q: float(q.norm()) > 0.1)
    return quaternion.map(_rotation_from_quaternion)


@st.composite
def obstacle_boxes(draw) -> ObstacleBox:
    """Obstacles near the origin: canes and posts (thin, long), leaves (flat) and bulky boxes."""
    half = draw(st.tuples(*[_floats(0.005, 0.4)] * 3))
    return ObstacleBox(draw(points(0.5)), draw(rotations()), _vector(half))


@st.composite
def rigid_motions(draw) -> RigidMotion:
    """Rigid motions of the world: any rotation, translations up to 2 m."""
    return RigidMotion(draw(rotations()), draw(points(2.0)))


LINK_KINDS = ("free", "point", "along_box_axis", "parallel_to_face", "through_box")


@st.composite
def boxes_and_links(draw) -> tuple[ObstacleBox, torch.Tensor, torch.Tensor]:
    """An obstacle box and a link segment (start, end) around it, of one of :data:`LINK_KINDS`.

    Besides generic segments, the hard cases of the closed-form search are drawn on purpose:
    degenerate links (a point), links along a box axis or parallel to a face pair, and links
    through the box's interior.
    """
    box = draw(obstacle_boxes())
    kind = draw(st.sampled_from(LINK_KINDS))
    start = draw(points(1.2))
    if kind == "free":
        end = draw(points(1.2))
    elif kind == "point":
        end = start.clone()
    elif kind == "along_box_axis":
        axis = draw(st.integers(0, 2))
        end = start + draw(_floats(-1.0, 1.0)) * box.rotation[:, axis]
    elif kind == "parallel_to_face":
        local = draw(points()).clone()
        local[draw(st.integers(0, 2))] = 0.0
        end = start + box.rotation @ local
    else:  # through_box: through an interior point, well inside every face
        inside = box.world_point(draw(points(0.9)) * box.half_extents)
        direction = draw(directions())
        start = inside - draw(_floats(0.0, 1.0)) * direction
        end = inside + draw(_floats(0.0, 1.0)) * direction
    return box, start, end


@st.composite
def link_pairs(draw) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Two link segments ``(p0, p1, q0, q1)``: generic, parallel, nearly parallel, collinear, crossing or points."""
    p0, p1, q0 = draw(points()), draw(points()), draw(points())
    kind = draw(st.sampled_from(("free", "parallel", "nearly_parallel", "collinear", "crossing", "points")))
    if kind == "free":
        q1 = draw(points())
    elif kind == "parallel":
        q1 = q0 + draw(_floats(-1.5, 1.5)) * (p1 - p0)
    elif kind == "nearly_parallel":
        q1 = q0 + (p1 - p0) + 1e-5 * draw(points())
    elif kind == "collinear":
        q0 = p0 + draw(_floats(-2.0, 2.0)) * (p1 - p0)
        q1 = p0 + draw(_floats(-2.0, 2.0)) * (p1 - p0)
    elif kind == "crossing":
        middle = p0 + draw(_floats(0.0, 1.0)) * (p1 - p0)
        q1 = 2.0 * middle - q0
    else:
        p1, q1 = p0.clone(), q0.clone()
    return p0, p1, q0, q1


# ------------------------------------------------------------------ brute-force references
def _samples_along(start: torch.Tensor, end: torch.Tensor) -> torch.Tensor:
    """:data:`SAMPLES` evenly spaced points of the segment, (SAMPLES, 3)."""
    t = torch.linspace(0.0, 1.0, SAMPLES, dtype=F64)[:, None]
    return start + t * (end - start)


def _sampling_bound(start: torch.Tensor, end: torch.Tensor) -> float:
    """Largest error of a minimum over :func:`_samples_along`, for a 1-Lipschitz function of arc length."""
    return float((end - start).norm()) / (2 * (SAMPLES - 1)) + EXACT


def _reference_point_box_signed_distance(point: torch.Tensor, box: ObstacleBox) -> torch.Tensor:
    """Signed distance (m) of points (..., 3) to the box, written out: Euclidean outside, minus the
    distance to the nearest face inside."""
    local = (point - box.centre) @ box.rotation
    excess = local.abs() - box.half_extents
    return excess.clamp_min(0.0).norm(dim=-1) + excess.amax(-1).clamp_max(0.0)


def _box_surface_samples(box: ObstacleBox, per_side: int = 41) -> tuple[torch.Tensor, float]:
    """A grid of points on every face of the box, and the farthest any surface point lies from it.

    Returns:
        Points (6 * per_side^2, 3) in the world, and the covering radius (m).
    """
    grid = torch.linspace(-1.0, 1.0, per_side, dtype=F64)
    u, v = torch.meshgrid(grid, grid, indexing="ij")
    u, v = u.flatten(), v.flatten()
    faces = []
    for axis in range(3):
        others = [k for k in range(3) if k != axis]
        for sign in (-1.0, 1.0):
            local = torch.empty(u.numel(), 3, dtype=F64)
            local[:, axis] = sign
            local[:, others[0]], local[:, others[1]] = u, v
            faces.append(local * box.half_extents)
    spacing = 2.0 * box.half_extents / (per_side - 1)
    radius = 0.5 * float(spacing.norm())  # half the diagonal of the largest grid cell, at most
    return box.centre + torch.cat(faces) @ box.rotation.T, radius


def _point_segment_distance(points: torch.Tensor, q0: torch.Tensor, q1: torch.Tensor) -> torch.Tensor:
    """Exact distance from points (N, 3) to the segment q0–q1, by projection."""
    direction = q1 - q0
    t = ((points - q0) @ direction / (direction @ direction).clamp_min(1e-300)).clamp(0.0, 1.0)
    return (points - q0 - t[:, None] * direction).norm(dim=-1)


# ------------------------------------------------------------------ frame invariance
@PROPERTY_SETTINGS
@given(box=obstacle_boxes(), point=points(1.2), motion=rigid_motions())
def test_point_box_signed_distance_is_invariant_under_rigid_motion(box, point, motion):
    here = point_obb_signed_distance(point, *box.args())
    moved = point_obb_signed_distance(motion.point(point), *motion.box(box).args())
    assert abs(float(here - moved)) < EXACT


@PROPERTY_SETTINGS
@given(scene=boxes_and_links(), motion=rigid_motions(), radius=_floats(0.001, 0.1))
def test_link_box_distances_are_invariant_under_rigid_motion(scene, motion, radius):
    box, start, end = scene
    moved_box, moved_start, moved_end = motion.box(box), motion.point(start), motion.point(end)

    # Segment and capsule distance: exact, so equal up to rounding
    distance, _ = segment_obb_distance(start, end, *box.args())
    moved_distance, _ = segment_obb_distance(moved_start, moved_end, *moved_box.args())
    assert abs(float(distance - moved_distance)) < EXACT
    gap, _ = capsule_obb_distance(start, end, radius, *box.args())
    moved_gap, _ = capsule_obb_distance(moved_start, moved_end, radius, *moved_box.args())
    assert abs(float(gap - moved_gap)) < EXACT

    # Penetration: a golden-section search, equal within its stated error bound
    depth = segment_obb_penetration(start, end, *box.args())
    moved_depth = segment_obb_penetration(moved_start, moved_end, *moved_box.args())
    bound = float((end - start).norm()) * PENETRATION_BOUND_PER_METRE + EXACT
    assert abs(float(depth - moved_depth)) <= bound


@PROPERTY_SETTINGS
@given(pair=link_pairs(), motion=rigid_motions(), radii=st.tuples(_floats(0.0, 0.1), _floats(0.0, 0.1)))
def test_link_link_distances_are_invariant_under_rigid_motion(pair, motion, radii):
    moved = tuple(motion.point(p) for p in pair)
    distance, _, _ = segment_segment_distance(*pair)
    moved_distance, _, _ = segment_segment_distance(*moved)
    assert abs(float(distance - moved_distance)) < EXACT

    (p0, p1, q0, q1), (r0, r1) = pair, radii
    gap = capsule_capsule_distance(p0, p1, r0, q0, q1, r1)
    moved_gap = capsule_capsule_distance(moved[0], moved[1], r0, moved[2], moved[3], r1)
    assert abs(float(gap - moved_gap)) < EXACT


@PROPERTY_SETTINGS
@given(scene=boxes_and_links(), shift=st.integers(1, 2), flipped=st.integers(0, 2))
def test_box_distances_do_not_depend_on_how_the_box_is_described(scene, shift, flipped):
    # The same box with its axes cyclically relabelled (half extents along) and two axes reversed
    box, start, end = scene
    order = [(k + shift) % 3 for k in range(3)]
    signs = _vector([1.0, 1.0, 1.0])
    signs[[k for k in range(3) if k != flipped]] = -1.0
    same = ObstacleBox(box.centre, box.rotation[:, order] * signs, box.half_extents[order])
    assert torch.linalg.det(same.rotation) > 0  # still a proper rotation

    signed = point_obb_signed_distance(start, *box.args())
    assert abs(float(signed - point_obb_signed_distance(start, *same.args()))) < EXACT
    assert torch.allclose(
        obb_support_half_widths(box.rotation, box.half_extents),
        obb_support_half_widths(same.rotation, same.half_extents),
        atol=EXACT,
        rtol=0.0,
    )
    distance, _ = segment_obb_distance(start, end, *box.args())
    assert abs(float(distance - segment_obb_distance(start, end, *same.args())[0])) < EXACT
    bound = float((end - start).norm()) * PENETRATION_BOUND_PER_METRE + EXACT
    depth = segment_obb_penetration(start, end, *box.args())
    assert abs(float(depth - segment_obb_penetration(start, end, *same.args()))) <= bound


# ------------------------------------------------------------------ symmetry
@PROPERTY_SETTINGS
@given(pair=link_pairs(), radii=st.tuples(_floats(0.0, 0.1), _floats(0.0, 0.1)))
def test_link_link_distances_are_symmetric(pair, radii):
    (p0, p1, q0, q1), (r0, r1) = pair, radii
    distance, s, t = segment_segment_distance(p0, p1, q0, q1)

    # Swapping the links, or reversing either one, keeps the distance
    for other in ((q0, q1, p0, p1), (p1, p0, q0, q1), (p0, p1, q1, q0), (q1, q0, p1, p0)):
        assert abs(float(distance - segment_segment_distance(*other)[0])) < EXACT
    gap = capsule_capsule_distance(p0, p1, r0, q0, q1, r1)
    assert abs(float(gap - capsule_capsule_distance(q0, q1, r1, p0, p1, r0))) < EXACT

    # The returned parameters name closest points at that distance
    assert 0.0 <= float(s) <= 1.0 and 0.0 <= float(t) <= 1.0
    closest_p, closest_q = p0 + s * (p1 - p0), q0 + t * (q1 - q0)
    assert abs(float((closest_p - closest_q).norm() - distance)) < EXACT


@PROPERTY_SETTINGS
@given(scene=boxes_and_links())
def test_link_box_distance_does_not_depend_on_the_link_direction(scene):
    box, start, end = scene
    distance, t = segment_obb_distance(start, end, *box.args())
    reversed_distance, _ = segment_obb_distance(end, start, *box.args())
    assert abs(float(distance - reversed_distance)) < EXACT

    # The returned parameter names a closest point of the link at that distance
    assert 0.0 <= float(t) <= 1.0
    closest = start + t * (end - start)
    assert abs(float(_reference_point_box_signed_distance(closest, box).clamp_min(0.0) - distance)) < EXACT

    bound = float((end - start).norm()) * PENETRATION_BOUND_PER_METRE + EXACT
    depth = segment_obb_penetration(start, end, *box.args())
    assert abs(float(depth - segment_obb_penetration(end, start, *box.args()))) <= bound


# ------------------------------------------------------------------ touching, overlapping, separated
@st.composite
def capsules_at_a_face(draw) -> tuple[ObstacleBox, torch.Tensor, torch.Tensor, float, float]:
    """A capsule whose surface lies at a chosen clearance from a box face.

    The axis starts above a point of the face (along its outward normal, at ``radius +
    clearance``) and runs into the outward half-space of that face, so the start is the axis'
    closest point and the gap is exactly ``clearance``: 0 touches, negative overlaps (down to
    ``-0.9 radius``, the axis stays outside), positive is clear.

    Returns:
        ``(box, start, end, radius, clearance)``.
    """
    box = draw(obstacle_boxes())
    radius = draw(_floats(0.002, 0.1))
    clearance = draw(st.one_of(st.just(0.0), _floats(-0.9 * radius, 0.3)))
    axis, side = draw(st.integers(0, 2)), draw(st.sampled_from((-1.0, 1.0)))

    # Start: above a point of the face (anywhere on it, edges and corners included)
    foot = draw(points()) * box.half_extents
    foot[axis] = side * box.half_extents[axis]
    normal = torch.zeros(3, dtype=F64)
    normal[axis] = side
    start_local = foot + (radius + clearance) * normal

    # End: anywhere in the outward half-space of the face, seen from the start
    step = draw(points()).clone()
    step[axis] = side * abs(float(step[axis]))
    return box, box.world_point(start_local), box.world_point(start_local + step), radius, clearance


@PROPERTY_SETTINGS
@given(scene=capsules_at_a_face())
def test_capsule_box_gap_is_the_constructed_clearance(scene):
    box, start, end, radius, clearance = scene
    gap, t = capsule_obb_distance(start, end, radius, *box.args())
    assert abs(float(gap) - clearance) < EXACT
    assert float(gap) >= -radius  # the documented floor
    if clearance == 0.0:
        assert abs(float(gap)) < EXACT  # touching: zero
    elif clearance < -EXACT:
        assert float(gap) < 0.0  # overlapping: negative
    elif clearance > EXACT:
        assert float(gap) > 0.0  # separated: positive

    # The axis stays outside the box, so it does not penetrate it
    assert float(segment_obb_penetration(start, end, *box.args())) == 0.0
    assert float(segment_obb_distance(start, end, *box.args())[0]) > 0.0


@PROPERTY_SETTINGS
@given(box=obstacle_boxes(), inside=points(0.9), direction=directions(), reach=st.tuples(*[_floats(0.0, 1.0)] * 2))
def test_link_through_a_box_is_at_distance_zero_and_penetrates(box, inside, direction, reach):
    # A link through a point well inside the box (at least 10 % of each half extent from the faces)
    interior = box.world_point(inside * box.half_extents)
    start, end = interior - reach[0] * direction, interior + reach[1] * direction
    distance, _ = segment_obb_distance(start, end, *box.args())
    assert 0.0 <= float(distance) < EXACT  # zero up to rounding (the root may land on the entry face)
    assert abs(float(capsule_obb_distance(start, end, 0.02, *box.args())[0]) + 0.02) < EXACT

    # Penetration at least as deep as the interior point, up to the search's error bound
    point_depth = float(-_reference_point_box_signed_distance(interior, box))
    bound = float((end - start).norm()) * PENETRATION_BOUND_PER_METRE + EXACT
    depth = float(segment_obb_penetration(start, end, *box.args()))
    assert depth >= point_depth - bound and depth > 0.0
    assert depth <= float(box.half_extents.min()) + EXACT  # never deeper than the box's half thickness


@PROPERTY_SETTINGS
@given(box=obstacle_boxes(), on_face=points(), axis=st.integers(0, 2), side=st.sampled_from((-1.0, 1.0)), step=points())
def test_link_touching_a_box_face_is_at_distance_zero(box, on_face, axis, side, step):
    # A link whose start lies on a face (edges and corners included), pointing anywhere
    local = on_face * box.half_extents
    local[axis] = side * box.half_extents[axis]
    start = box.world_point(local)
    distance, _ = segment_obb_distance(start, start + step, *box.args())
    assert float(distance) < EXACT
    assert abs(float(point_obb_signed_distance(start, *box.args()))) < EXACT


@st.composite
def capsules_at_a_clearance(draw) -> tuple[tuple[torch.Tensor, ...], float, float, float]:
    """Two capsules whose surfaces lie at a chosen clearance.

    Both axes are perpendicular to a common normal ``n`` and pass through points ``X`` and ``X +
    (r0 + r1 + clearance) n``, inside both segments, so the axis distance is ``r0 + r1 +
    clearance`` (the offset between any two axis points splits into ``n`` and a part
    perpendicular to it). Parallel and degenerate axes are included.

    Returns:
        ``((p0, p1, q0, q1), r0, r1, clearance)``.
    """
    r0, r1 = draw(_floats(0.002, 0.1)), draw(_floats(0.002, 0.1))
    clearance = draw(st.one_of(st.just(0.0), _floats(-0.9 * (r0 + r1), 0.3)))
    normal = draw(directions())

    def across(vector: torch.Tensor) -> torch.Tensor:
        return vector - (vector @ normal) * normal

    closest_p = draw(points())
    closest_q = closest_p + (r0 + r1 + clearance) * normal
    d1, d2 = across(draw(points())), across(draw(points()))
    if draw(st.booleans()):
        d2 = draw(_floats(-1.0, 1.0)) * d1  # parallel axes
    a, b, c, e = (draw(_floats(0.0, 1.0)) for _ in range(4))
    return (closest_p - a * d1, closest_p + b * d1, closest_q - c * d2, closest_q + e * d2), r0, r1, clearance


@PROPERTY_SETTINGS
@given(scene=capsules_at_a_clearance())
def test_capsule_capsule_gap_is_the_constructed_clearance(scene):
    (p0, p1, q0, q1), r0, r1, clearance = scene
    gap = float(capsule_capsule_distance(p0, p1, r0, q0, q1, r1))
    assert abs(gap - clearance) < EXACT
    if clearance == 0.0:
        assert abs(gap) < EXACT  # touching: zero
    elif clearance < -EXACT:
        assert gap < 0.0  # overlapping: negative
    elif clearance > EXACT:
        assert gap > 0.0  # separated: positive


@PROPERTY_SETTINGS
@given(pair=link_pairs(), fraction=st.tuples(_floats(0.0, 1.0), _floats(0.0, 1.0)), step=points())
def test_links_through_a_common_point_are_at_distance_zero(pair, fraction, step):
    # The second link is rebuilt to pass through a point of the first
    p0, p1, _, _ = pair
    common = p0 + fraction[0] * (p1 - p0)
    q0, q1 = common - fraction[1] * step, common + (1.0 - fraction[1]) * step
    distance, _, _ = segment_segment_distance(p0, p1, q0, q1)
    assert float(distance) < EXACT


# ------------------------------------------------------------------ brute-force references
@PROPERTY_SETTINGS
@given(scene=boxes_and_links(), radius=_floats(0.0, 0.1))
def test_link_box_distances_match_a_sampled_reference(scene, radius):
    box, start, end = scene
    samples = _samples_along(start, end)
    signed = _reference_point_box_signed_distance(samples, box)
    sampled_distance, sampled_depth = float(signed.clamp_min(0.0).min()), float((-signed).clamp_min(0.0).max())
    bound = _sampling_bound(start, end)

    # Exact distance: never above the sampled minimum, never below it by more than the bound
    distance, t = segment_obb_distance(start, end, *box.args())
    assert sampled_distance - bound <= float(distance) <= sampled_distance + EXACT
    assert float(distance) >= 0.0 and 0.0 <= float(t) <= 1.0
    gap, _ = capsule_obb_distance(start, end, radius, *box.args())
    assert abs(float(gap) - (float(distance) - radius)) < EXACT and float(gap) >= -radius

    # Penetration: never deeper than the deepest sample (+ the bound), at most the search's bound shallower
    depth = float(segment_obb_penetration(start, end, *box.args()))
    search_bound = float((end - start).norm()) * PENETRATION_BOUND_PER_METRE + EXACT
    assert sampled_depth - search_bound <= depth <= sampled_depth + bound
    assert depth >= 0.0
    if float(distance) > EXACT:
        assert depth == 0.0  # a link clear of the box does not penetrate it
    if depth > 0.0:
        assert float(distance) < EXACT  # a link inside the box touches it


@PROPERTY_SETTINGS
@given(box=obstacle_boxes(), point=points(1.2))
def test_point_box_signed_distance_matches_the_nearest_surface_sample(box, point):
    surface, covering_radius = _box_surface_samples(box)
    to_surface = float((surface - point).norm(dim=-1).min())
    signed = float(point_obb_signed_distance(point, *box.args()))

    # |signed distance| is the distance to the surface; negative exactly inside
    assert to_surface - covering_radius - EXACT <= abs(signed) <= to_surface + EXACT
    local = (point - box.centre) @ box.rotation
    inside = bool((local.abs() < box.half_extents).all())
    if inside:
        assert signed <= 0.0
    else:
        assert signed >= -EXACT
    assert signed >= -float(box.half_extents.min()) - EXACT


@PROPERTY_SETTINGS
@given(box=obstacle_boxes(), inside=st.lists(points(), min_size=1, max_size=8))
def test_support_half_widths_bound_the_box_tightly(box, inside):
    support = obb_support_half_widths(box.rotation, box.half_extents)

    # Attained at a corner of the box
    signs = _vector([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
    corners = (signs * box.half_extents) @ box.rotation.T  # relative to the centre, (8, 3)
    assert torch.allclose(support, corners.abs().amax(0), atol=EXACT, rtol=0.0)

    # Every point of the box lies inside its world-axis bounds
    offsets = (torch.stack(inside) * box.half_extents) @ box.rotation.T
    assert (offsets.abs() <= support + EXACT).all()


@PROPERTY_SETTINGS
@given(pair=link_pairs(), radii=st.tuples(_floats(0.0, 0.1), _floats(0.0, 0.1)))
def test_link_link_distances_match_a_sampled_reference(pair, radii):
    # Samples along the first link, each with its exact distance to the second
    p0, p1, q0, q1 = pair
    sampled = float(_point_segment_distance(_samples_along(p0, p1), q0, q1).min())
    bound = _sampling_bound(p0, p1)
    distance, _, _ = segment_segment_distance(p0, p1, q0, q1)
    assert sampled - bound <= float(distance) <= sampled + EXACT
    assert float(distance) >= 0.0

    r0, r1 = radii
    gap = float(capsule_capsule_distance(p0, p1, r0, q0, q1, r1))
    assert abs(gap - (float(distance) - r0 - r1)) < EXACT and gap >= -(r0 + r1) - EXACT


# ------------------------------------------------------------------ float32, as the worlds use it
@PROPERTY_SETTINGS
@given(scene=boxes_and_links(), pair=link_pairs())
def test_float32_distances_agree_with_float64(scene, pair):
    box, start, end = scene
    single = [x.float() for x in (start, end, *box.args())]
    tolerance = 1e-5  # metres, a few float32 ulps of metre-scale coordinates
    distance64 = float(segment_obb_distance(start, end, *box.args())[0])
    assert abs(float(segment_obb_distance(*single)[0]) - distance64) < tolerance
    signed64 = float(point_obb_signed_distance(start, *box.args()))
    assert abs(float(point_obb_signed_distance(single[0], *single[2:])) - signed64) < tolerance
    bound = float((end - start).norm()) * PENETRATION_BOUND_PER_METRE
    depth64 = float(segment_obb_penetration(start, end, *box.args()))
    assert abs(float(segment_obb_penetration(*single)) - depth64) < tolerance + bound

    between_links64 = float(segment_segment_distance(*pair)[0])
    assert abs(float(segment_segment_distance(*(p.float() for p in pair))[0]) - between_links64) < tolerance
    assert math.isfinite(between_links64)
