"""Tests of segment/capsule/point distances to oriented boxes and between segments."""

from __future__ import annotations

import math

import pytest
import torch

from multipick.geometry.distance import (
    _batch_shape,
    capsule_capsule_distance,
    capsule_obb_distance,
    obb_support_half_widths,
    point_obb_offset,
    point_obb_signed_distance,
    segment_obb_distance,
    segment_obb_penetration,
    segment_point,
    segment_segment_distance,
)
from multipick.geometry.rotations import random_rotation

F64 = torch.float64


# ------------------------------------------------------------------ helpers
def _rot_z(angle: float) -> torch.Tensor:
    """Rotation about the world z axis, (3, 3) float64."""
    c, s = math.cos(angle), math.sin(angle)
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=F64)


def _random_boxes(n: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Obstacle boxes around the origin: centres (n, 3), rotations (n, 3, 3), half extents (n, 3)."""
    centre = torch.rand(n, 3, generator=generator, dtype=F64) - 0.5
    rotation = random_rotation(torch.rand(n, 3, generator=generator, dtype=F64))
    half = 0.02 + 0.28 * torch.rand(n, 3, generator=generator, dtype=F64)
    return centre, rotation, half


def _random_links(
    n: int, centre: torch.Tensor, rotation: torch.Tensor, generator: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """Link segments (n, 3) start and end: a mix of generic, degenerate, axis- and face-parallel, short."""
    start = 1.6 * (torch.rand(n, 3, generator=generator, dtype=F64) - 0.5)
    end = 1.6 * (torch.rand(n, 3, generator=generator, dtype=F64) - 0.5)
    kind = torch.arange(n) % 8
    length = 0.1 + torch.rand(n, 1, generator=generator, dtype=F64)

    # Degenerate (points)
    end = torch.where((kind == 1)[:, None], start, end)
    # Parallel to a box axis (so to four faces)
    axis = rotation[torch.arange(n), :, torch.arange(n) % 3]  # (n, 3)
    end = torch.where((kind == 2)[:, None], start + length * axis, end)
    # Parallel to one face pair (one zero component in the box frame)
    local = torch.randn(n, 3, generator=generator, dtype=F64)
    local[torch.arange(n), torch.arange(n) % 3] = 0.0
    in_face = (rotation @ local.unsqueeze(-1)).squeeze(-1)
    end = torch.where((kind == 3)[:, None], start + length * in_face / in_face.norm(dim=-1, keepdim=True), end)
    # Short
    end = torch.where((kind == 4)[:, None], start + 1e-3 * (end - start), end)
    # Through the box centre
    end = torch.where((kind == 5)[:, None], 2.0 * centre - start, end)
    return start, end


def _box_frame(vectors: torch.Tensor, rotation: torch.Tensor) -> torch.Tensor:
    """Vectors (n, 3) in the frames of boxes (n, 3, 3): ``rotation^T @ vector``, float64."""
    return torch.einsum("ne,nek->nk", vectors, rotation)


def _dense_segment_box_distance(
    start: torch.Tensor, end: torch.Tensor, centre: torch.Tensor, rotation: torch.Tensor, half: torch.Tensor
) -> torch.Tensor:
    """Reference distance (n,): 20001 samples along each segment, then 2001 around the best one.

    The distance along a segment is convex, so the minimiser lies within one sample of the best
    sample; the refinement leaves a sampling error below 1e-7 m for segments up to 3 m.
    """
    a, b = _box_frame(start - centre, rotation), _box_frame(end - start, rotation)  # (n, 3)
    coarse = torch.linspace(0.0, 1.0, 20001, dtype=F64)
    offsets = torch.linspace(-1.0, 1.0, 2001, dtype=F64) / 20000
    out = []
    for i in range(0, start.shape[0], 256):
        a_, b_, h_ = a[i : i + 256], b[i : i + 256], half[i : i + 256]
        dist = _outside_distance(a_, b_, h_, coarse.expand(a_.shape[0], -1))
        fine = (coarse[dist.argmin(1)][:, None] + offsets).clamp(0.0, 1.0)
        out.append(torch.minimum(dist.amin(1), _outside_distance(a_, b_, h_, fine).amin(1)))
    return torch.cat(out)


def _outside_distance(a, b, h, ts):
    """Distance from the box-frame points a + t b (chunk, m) to the boxes [-h, h]."""
    excess = (a[:, None] + ts[..., None] * b[:, None]).abs_().sub_(h[:, None]).clamp_min_(0.0)
    return excess.square_().sum(-1).sqrt_()


def _dense_segment_box_sdf_min(start, end, centre, rotation, half):
    """Minimum over 20001 samples of the signed distance along each segment, (n,), float64."""
    a, b = _box_frame(start - centre, rotation), _box_frame(end - start, rotation)
    ts = torch.linspace(0.0, 1.0, 20001, dtype=F64)
    out = []
    for i in range(0, start.shape[0], 256):
        q = (a[i : i + 256, None] + ts[None, :, None] * b[i : i + 256, None]).abs_().sub_(half[i : i + 256, None])
        sdf = q.clamp_min(0.0).norm(dim=-1) + q.amax(-1).clamp_max(0.0)
        out.append(sdf.amin(1))
    return torch.cat(out)


def _f32(*xs):
    return tuple(x.float() for x in xs)


# ------------------------------------------------------------------ point – box
def test_point_obb_signed_distance_hand_cases():
    centre = torch.zeros(3, dtype=F64)
    rotation = torch.eye(3, dtype=F64)
    half = torch.tensor([1.0, 2.0, 3.0], dtype=F64)
    points = torch.tensor(
        [[0.5, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 5.0], [2.0, 3.0, 0.0], [2.0, 3.0, 4.0], [1.0, 0.0, 0.0]],
        dtype=F64,
    )
    expected = torch.tensor([-0.5, -1.0, 2.0, math.sqrt(2.0), math.sqrt(3.0), 0.0], dtype=F64)
    torch.testing.assert_close(point_obb_signed_distance(points, centre, rotation, half), expected)


def test_point_obb_signed_distance_rotated_and_broadcast():
    # Unit cube turned 45° about z and moved: its x-corner is sqrt(2) from its centre
    centre = torch.tensor([1.0, -2.0, 0.5], dtype=F64)
    rotation = _rot_z(math.pi / 4)
    half = torch.ones(3, dtype=F64)
    points = centre + torch.tensor([[3.0, 0.0, 0.0], [0.0, 0.0, 0.25], [0.0, 0.0, -4.0]], dtype=F64)
    expected = torch.tensor([3.0 - math.sqrt(2.0), -0.75, 3.0], dtype=F64)
    torch.testing.assert_close(point_obb_signed_distance(points, centre, rotation, half), expected)

    # (P, 1, 3) points against (1, B) boxes
    generator = torch.Generator().manual_seed(1)
    c, r, h = _random_boxes(5, generator)
    p = torch.randn(7, 3, generator=generator, dtype=F64)
    grid = point_obb_signed_distance(p[:, None], c[None], r[None], h[None])
    assert grid.shape == (7, 5)
    pairs = point_obb_signed_distance(p.repeat_interleave(5, 0), c.repeat(7, 1), r.repeat(7, 1, 1), h.repeat(7, 1))
    torch.testing.assert_close(grid.flatten(), pairs)


def test_point_obb_offset_reaches_the_box_surface_at_the_signed_distance():
    generator = torch.Generator().manual_seed(3)
    c, r, h = _random_boxes(5, generator)
    p = torch.randn(200, 1, 3, generator=generator, dtype=F64)
    offset = point_obb_offset(p, c[None], r[None], h[None])  # (200, 5, 3)
    distance = point_obb_signed_distance(p, c[None], r[None], h[None])
    outside = distance > 0
    assert outside.any() and (~outside).any()
    torch.testing.assert_close(offset.norm(dim=-1)[outside], distance[outside])
    reached = point_obb_signed_distance(p + offset, c[None], r[None], h[None])
    torch.testing.assert_close(reached[outside], torch.zeros_like(reached[outside]))
    assert torch.equal(offset[~outside], torch.zeros_like(offset[~outside]))  # inside: the point itself


def test_segment_point_interpolates_each_segment():
    segments = torch.tensor([[[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]], [[1.0, 1.0, 1.0], [1.0, 3.0, 1.0]]], dtype=F64)
    param = torch.tensor([[0.0, 0.25, 1.0], [0.5, 0.5, 0.0]], dtype=F64)
    expected = torch.tensor([[[0.0, 0, 0], [0.5, 0, 0], [2.0, 0, 0]], [[1.0, 2, 1], [1.0, 2, 1], [1.0, 1, 1]]], dtype=F64)
    torch.testing.assert_close(segment_point(segments, param), expected)


def test_obb_support_half_widths():
    half = torch.tensor([0.1, 0.2, 0.3], dtype=F64)
    torch.testing.assert_close(obb_support_half_widths(torch.eye(3, dtype=F64), half), half)
    quarter = obb_support_half_widths(_rot_z(math.pi / 2), half)
    torch.testing.assert_close(quarter, torch.tensor([0.2, 0.1, 0.3], dtype=F64))

    # Against the extreme corners of random boxes
    generator = torch.Generator().manual_seed(2)
    _, rotation, half = _random_boxes(64, generator)
    signs = torch.tensor([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=F64)  # (8, 3)
    corners = torch.einsum("nek,nck->nce", rotation, signs * half[:, None])  # (n, 8, 3)
    torch.testing.assert_close(obb_support_half_widths(rotation, half), corners.abs().amax(1))


# ------------------------------------------------------------------ segment – box
def test_segment_obb_distance_matches_dense_reference():
    generator = torch.Generator().manual_seed(0)
    n = 2048
    centre, rotation, half = _random_boxes(n, generator)
    start, end = _random_links(n, centre, rotation, generator)
    reference = _dense_segment_box_distance(start, end, centre, rotation, half)
    assert (reference > 0).float().mean() > 0.5 and (reference == 0).any()

    # float32: exact up to rounding
    distance, t = segment_obb_distance(*_f32(start, end, centre, rotation, half))
    assert distance.dtype == torch.float32 and distance.shape == (n,)
    assert (t >= 0).all() and (t <= 1).all()
    error = (distance.double() - reference).abs()
    assert error.max() < 1e-6, f"max error {error.max():.3e} at {error.argmax()}"  # (brief: 1e-5)

    # The returned t gives the returned distance (world frame, float64)
    closest = start + t.double()[:, None] * (end - start)
    at_t = point_obb_signed_distance(closest, centre, rotation, half).clamp_min(0.0)
    assert (at_t - distance.double()).abs().max() < 1e-6

    # float64: exact to the reference's sampling error, and never above it
    distance64, t64 = segment_obb_distance(start, end, centre, rotation, half)
    assert distance64.dtype == F64
    assert (distance64 - reference).abs().max() < 2e-7
    assert (distance64 - reference).max() < 1e-12


def test_segment_obb_distance_hand_cases():
    centre = torch.zeros(3, dtype=F64)
    rotation = torch.eye(3, dtype=F64)
    half = torch.ones(3, dtype=F64)

    def run(start, end):
        start, end = torch.tensor(start, dtype=F64), torch.tensor(end, dtype=F64)
        d, t = segment_obb_distance(start, end, centre, rotation, half)
        return d.item(), t.item()

    # Through the box
    d, t = run([-2.0, 0.0, 0.0], [2.0, 0.0, 0.0])
    assert d == 0.0 and 0.25 <= t <= 0.75
    # Parallel to the y = 1 face, 0.5 above it
    d, t = run([-3.0, 1.5, 0.0], [3.0, 1.5, 0.0])
    assert d == pytest.approx(0.5, abs=1e-12) and 1 / 3 - 1e-12 <= t <= 2 / 3 + 1e-12
    # Parallel to a face, beyond its edge: closest at the start
    d, t = run([2.0, 1.5, 0.0], [5.0, 1.5, 0.0])
    assert d == pytest.approx(math.sqrt(1.25), abs=1e-12) and t == 0.0
    # Same, reversed: closest at the end
    d, t = run([5.0, 1.5, 0.0], [2.0, 1.5, 0.0])
    assert d == pytest.approx(math.sqrt(1.25), abs=1e-12) and t == 1.0
    # Degenerate segments (points), outside and inside
    d, t = run([2.0, 3.0, 1.0], [2.0, 3.0, 1.0])
    assert d == pytest.approx(math.sqrt(5.0), abs=1e-12) and 0.0 <= t <= 1.0
    d, _ = run([0.5, 0.0, 0.0], [0.5, 0.0, 0.0])
    assert d == 0.0
    # Touching a face with its start
    d, t = run([1.0, 0.0, 0.0], [3.0, 0.0, 0.0])
    assert d == 0.0 and t == 0.0
    # Passing an edge diagonally: closest point is the middle of the segment
    d, t = run([3.0, 1.0, 0.0], [1.0, 3.0, 0.0])
    assert d == pytest.approx(math.sqrt(2.0), abs=1e-12) and t == pytest.approx(0.5, abs=1e-12)

    # Box turned 45° about z: vertical segment at x = 3 is 3 - sqrt(2) from the x-corner edge
    start, end = torch.tensor([3.0, 0.0, -5.0], dtype=F64), torch.tensor([3.0, 0.0, 5.0], dtype=F64)
    d, t = segment_obb_distance(start, end, centre, _rot_z(math.pi / 4), half)
    assert d.item() == pytest.approx(3.0 - math.sqrt(2.0), abs=1e-12) and 0.4 - 1e-12 <= t.item() <= 0.6 + 1e-12


def test_batch_shapes_broadcast_as_torch_broadcasts_them_and_mismatches_are_named():
    # The distances broadcast their inputs' batch shapes without torch.broadcast_shapes (slow eager)
    generator = torch.Generator().manual_seed(0)
    for _ in range(500):
        full = torch.randint(1, 4, (int(torch.randint(0, 5, (1,), generator=generator)),), generator=generator)
        shapes = []
        for _ in range(int(torch.randint(1, 5, (1,), generator=generator))):
            kept = full[int(torch.randint(0, full.numel() + 1, (1,), generator=generator)) :]
            ones = torch.rand(kept.shape, generator=generator) < 0.4
            shapes.append(torch.Size(torch.where(ones, 1, kept).tolist()))
        assert _batch_shape(*shapes) == torch.broadcast_shapes(*shapes), shapes
    with pytest.raises(ValueError, match="do not broadcast"):
        segment_obb_distance(torch.zeros(4, 2, 3), torch.ones(4, 2, 3), torch.zeros(3, 2, 3), torch.eye(3), torch.ones(3))


def test_segment_obb_distance_broadcasts():
    generator = torch.Generator().manual_seed(3)
    c, r, h = _random_boxes(6, generator)
    start = torch.randn(4, 3, generator=generator, dtype=F64)
    end = torch.randn(4, 3, generator=generator, dtype=F64)

    # (S, 1) segments against (1, B) boxes, and one half-extent shared by all boxes
    grid, t_grid = segment_obb_distance(start[:, None], end[:, None], c[None], r[None], h[0])
    assert grid.shape == t_grid.shape == (4, 6)
    pairs, t_pairs = segment_obb_distance(
        start.repeat_interleave(6, 0), end.repeat_interleave(6, 0), c.repeat(4, 1), r.repeat(4, 1, 1), h[0]
    )
    torch.testing.assert_close(grid.flatten(), pairs)
    torch.testing.assert_close(t_grid.flatten(), t_pairs)

    # Unbatched inputs give a 0-dim result
    d, t = segment_obb_distance(start[0], end[0], c[0], r[0], h[0])
    assert d.shape == t.shape == ()

    # One shared start (a link fanning out) against one box: only the ends carry the batch
    d, t = segment_obb_distance(start[0], end, c[0], r[0], h[0])
    depth = segment_obb_penetration(start[0], end, c[0], r[0], h[0])
    assert d.shape == t.shape == depth.shape == (4,)
    torch.testing.assert_close(d, segment_obb_distance(start[0].expand(4, 3), end, c[0], r[0], h[0])[0])
    torch.testing.assert_close(depth, segment_obb_penetration(start[0].expand(4, 3), end, c[0], r[0], h[0]))


def test_segment_obb_distance_gradient():
    generator = torch.Generator().manual_seed(4)
    centre, rotation, half = _random_boxes(64, generator)
    start, end = _random_links(64, centre, rotation, generator)
    distance, _ = segment_obb_distance(start, end, centre, rotation, half)

    # Exact gradient (envelope theorem) where the segment is clear of the box and not degenerate
    # (segments parallel to a face, kinds 2 and 3, sit on a kink of the distance: excluded)
    kind = torch.arange(64) % 8
    clear = (distance > 1e-3) & ((end - start).norm(dim=-1) > 1e-2) & (kind != 2) & (kind != 3)
    args = [x[clear].clone().requires_grad_() for x in (start, end, centre, half)]
    fixed_rotation = rotation[clear]
    assert torch.autograd.gradcheck(lambda s, e, c, h: segment_obb_distance(s, e, c, fixed_rotation, h)[0], args)

    # Finite (zero) gradients where they intersect
    s = start.clone().requires_grad_()
    segment_obb_distance(s, end, centre, rotation, half)[0].sum().backward()
    assert torch.isfinite(s.grad).all()


def test_distance_functions_compile_without_graph_breaks():
    generator = torch.Generator().manual_seed(5)
    centre, rotation, half = _f32(*_random_boxes(32, generator))
    start, end = _f32(*_random_links(32, centre.double(), rotation.double(), generator))
    cases = (
        (segment_obb_distance, (start, end, centre, rotation, half)),
        (segment_obb_penetration, (start, end, centre, rotation, half)),
        (segment_segment_distance, (start, end, centre, half)),
    )
    for function, args in cases:
        compiled = torch.compile(function, fullgraph=True, backend="eager")
        want = function(*args)
        got = compiled(*args)
        if function is segment_obb_distance:
            # A compiled trace finds the closest parameter by the same steps written per axis; where
            # several parameters are closest (a segment crossing its box) it may return another one,
            # at the same distance
            torch.testing.assert_close(got[0], want[0])
            point = torch.lerp(start, end, got[1].unsqueeze(-1))
            torch.testing.assert_close(point_obb_signed_distance(point, centre, rotation, half).clamp_min(0.0), want[0], atol=1e-6, rtol=0)
            unique = want[0] > 1e-4
            torch.testing.assert_close(got[1][unique], want[1][unique], atol=1e-4, rtol=0)
            continue
        for g, w in zip(got if isinstance(got, tuple) else (got,), want if isinstance(want, tuple) else (want,)):
            torch.testing.assert_close(g, w)


def test_capsule_obb_distance():
    centre = torch.zeros(3, dtype=F64)
    rotation = torch.eye(3, dtype=F64)
    half = torch.ones(3, dtype=F64)
    start = torch.tensor([[-3.0, 1.5, 0.0], [-3.0, 0.0, 0.0]], dtype=F64)
    end = torch.tensor([[3.0, 1.5, 0.0], [3.0, 0.0, 0.0]], dtype=F64)
    gap, t = capsule_obb_distance(start, end, torch.tensor([0.2, 0.1], dtype=F64), centre, rotation, half)
    torch.testing.assert_close(gap, torch.tensor([0.3, -0.1], dtype=F64))
    assert t.shape == (2,)


# ------------------------------------------------------------------ penetration
def test_segment_obb_penetration_along_an_axis():
    # Along the box's x axis through its centre: depth is the smaller perpendicular half extent
    generator = torch.Generator().manual_seed(6)
    rotation = random_rotation(torch.rand(3, generator=generator, dtype=F64))
    centre = torch.tensor([0.2, -0.1, 0.7], dtype=F64)
    half = torch.tensor([0.3, 0.1, 0.2], dtype=F64)
    axis = rotation[:, 0]
    depth = segment_obb_penetration(centre - axis, centre + axis, centre, rotation, half)
    assert depth.item() == pytest.approx(0.1, abs=1e-12)

    # Along z: the smaller of 0.3 and 0.1
    axis = rotation[:, 2]
    depth = segment_obb_penetration(centre - axis, centre + axis, centre, rotation, half)
    assert depth.item() == pytest.approx(0.1, abs=1e-12)


def test_segment_obb_penetration_hand_cases():
    centre = torch.zeros(3, dtype=F64)
    rotation = torch.eye(3, dtype=F64)
    half = torch.tensor([0.3, 0.1, 0.2], dtype=F64)
    starts = torch.tensor([[0.25, 0.0, 0.0], [-2.0, 0.5, 0.0], [0.0, 0.0, 0.0], [-1.0, -1.0, 0.0]], dtype=F64)
    ends = torch.tensor([[2.0, 0.0, 0.0], [2.0, 0.5, 0.0], [0.0, 0.0, 0.0], [1.0, 1.0, 0.0]], dtype=F64)
    depth = segment_obb_penetration(starts, ends, centre, rotation, half)
    # Start inside (deepest at the end point), outside, a point at the centre
    torch.testing.assert_close(depth[:3], torch.tensor([0.05, 0.0, 0.1], dtype=F64))
    assert depth[1] == 0.0
    # Diagonal through the centre: V-shaped minimum -0.1 at t = 0.5, within the stated bound
    length = math.sqrt(8.0)
    assert 0.1 - length * 0.618**16 <= depth[3].item() <= 0.1 + 1e-12
    deep = segment_obb_penetration(starts[3], ends[3], centre, rotation, half, iterations=40)
    assert deep.item() == pytest.approx(0.1, abs=length * 0.618**40 + 1e-12)


def test_segment_obb_penetration_matches_dense_reference():
    generator = torch.Generator().manual_seed(7)
    n = 1024
    centre, rotation, half = _random_boxes(n, generator)
    # Links aimed through the boxes, so that most penetrate
    start = centre + 0.6 * torch.randn(n, 3, generator=generator, dtype=F64)
    end = 2.0 * centre - start + 0.2 * torch.randn(n, 3, generator=generator, dtype=F64)
    length = (end - start).norm(dim=-1)
    sampled = (-_dense_segment_box_sdf_min(start, end, centre, rotation, half)).clamp_min(0.0)
    assert (sampled > 0).float().mean() > 0.5 and (sampled == 0).any()

    # Reference: sampled <= true depth <= sampled + half the sample spacing (1-Lipschitz)
    for iterations in (8, 16):
        depth = segment_obb_penetration(start, end, centre, rotation, half, iterations=iterations)
        bound = length * 0.618**iterations
        assert (depth <= sampled + length / 40000 + 1e-12).all()
        assert (depth >= sampled - bound - 1e-12).all()
        assert depth[sampled == 0].abs().max() == 0.0

    depth32 = segment_obb_penetration(*_f32(start, end, centre, rotation, half))
    assert depth32.dtype == torch.float32
    assert ((depth32.double() - sampled).abs() <= length * 0.618**16 + length / 40000 + 1e-6).all()


def test_segment_obb_penetration_gradient_is_finite():
    generator = torch.Generator().manual_seed(8)
    centre, rotation, half = _random_boxes(16, generator)
    start = (centre + 0.3 * torch.randn(16, 3, generator=generator, dtype=F64)).requires_grad_()
    depth = segment_obb_penetration(start, 2.0 * centre - start.detach(), centre, rotation, half)
    depth.sum().backward()
    assert torch.isfinite(start.grad).all() and start.grad.abs().sum() > 0


# ------------------------------------------------------------------ segment – segment
def _dense_segment_segment_grid(p0, p1, q0, q1, steps=401):
    """Minimum distance over a steps x steps grid of (s, t), (n,), float64."""
    grid = torch.linspace(0.0, 1.0, steps, dtype=F64)
    out = []
    for i in range(0, p0.shape[0], 16):
        a0, a1, b0, b1 = (x[i : i + 16] for x in (p0, p1, q0, q1))
        ps = a0[:, None] + grid[None, :, None] * (a1 - a0)[:, None]  # (chunk, steps, 3)
        qs = b0[:, None] + grid[None, :, None] * (b1 - b0)[:, None]
        out.append(torch.cdist(ps, qs).flatten(1).amin(1))
    return torch.cat(out)


def _dense_segment_segment_fine(p0, p1, q0, q1):
    """Reference (n,): s sampled (20001, then 2001 around the best), t exact for each s, float64.

    The distance from P(s) to the second segment is convex in s, so the refinement is valid.
    """

    def along(p0, d1, q0, d2, s):  # (chunk, m) → distance from P(s) to the second segment
        points = (p0 - q0)[:, None] + s[..., None] * d1[:, None]  # relative to q0
        t = ((points * d2[:, None]).sum(-1) / (d2 * d2).sum(-1, keepdim=True).clamp_min(1e-300)).clamp_(0.0, 1.0)
        return points.sub_(t[..., None] * d2[:, None]).square_().sum(-1).sqrt_()

    coarse = torch.linspace(0.0, 1.0, 20001, dtype=F64)
    offsets = torch.linspace(-1.0, 1.0, 2001, dtype=F64) / 20000
    out = []
    for i in range(0, p0.shape[0], 256):
        chunk = (p0[i : i + 256], p1[i : i + 256] - p0[i : i + 256], q0[i : i + 256], q1[i : i + 256] - q0[i : i + 256])
        dist = along(*chunk, coarse.expand(chunk[0].shape[0], -1))
        fine = (coarse[dist.argmin(1)][:, None] + offsets).clamp(0.0, 1.0)
        out.append(torch.minimum(dist.amin(1), along(*chunk, fine).amin(1)))
    return torch.cat(out)


def _random_segment_pairs(n, generator):
    p0, p1, q0, q1 = (torch.rand(n, 3, generator=generator, dtype=F64) - 0.5 for _ in range(4))
    kind = torch.arange(n) % 6
    # Parallel, nearly parallel, degenerate first, degenerate both, crossing
    offset = 0.3 * torch.randn(n, 3, generator=generator, dtype=F64)
    q1 = torch.where((kind == 1)[:, None], q0 + 0.7 * (p1 - p0), q1)
    tilt = 1e-4 * torch.randn(n, 3, generator=generator, dtype=F64)
    q1 = torch.where((kind == 2)[:, None], q0 + (p1 - p0) + tilt, q1)
    p1 = torch.where((kind == 3)[:, None], p0, p1)
    p1 = torch.where((kind == 4)[:, None], p0, p1)
    q1 = torch.where((kind == 4)[:, None], q0, q1)
    mid = 0.5 * (p0 + p1)
    q0 = torch.where((kind == 5)[:, None], mid + offset, q0)
    q1 = torch.where((kind == 5)[:, None], mid - offset, q1)
    return p0, p1, q0, q1


def test_segment_segment_distance_matches_grid_reference():
    generator = torch.Generator().manual_seed(9)
    p0, p1, q0, q1 = _random_segment_pairs(192, generator)
    distance, s, t = segment_segment_distance(p0, p1, q0, q1)
    grid = _dense_segment_segment_grid(p0, p1, q0, q1)

    # The grid's best point is within half a step of the optimum in s and in t
    bound = ((p1 - p0).norm(dim=-1) + (q1 - q0).norm(dim=-1)) / 800
    assert (distance <= grid + 1e-12).all()
    assert (distance >= grid - bound - 1e-12).all()

    # The returned parameters give the returned distance
    gap = (p0 + s[:, None] * (p1 - p0)) - (q0 + t[:, None] * (q1 - q0))
    torch.testing.assert_close(gap.norm(dim=-1), distance)
    assert ((s >= 0) & (s <= 1) & (t >= 0) & (t <= 1)).all()


def test_segment_segment_distance_is_exact():
    generator = torch.Generator().manual_seed(10)
    p0, p1, q0, q1 = _random_segment_pairs(768, generator)
    reference = _dense_segment_segment_fine(p0, p1, q0, q1)
    distance, _, _ = segment_segment_distance(p0, p1, q0, q1)
    assert (distance - reference).abs().max() < 1e-7
    assert (distance - reference).max() < 1e-12

    # float32, including nearly parallel pairs
    distance32, s, t = segment_segment_distance(*_f32(p0, p1, q0, q1))
    assert distance32.dtype == torch.float32
    assert (distance32.double() - reference).abs().max() < 1e-6


def test_segment_segment_distance_hand_cases():
    def run(p0, p1, q0, q1):
        d, s, t = segment_segment_distance(*(torch.tensor(x, dtype=F64) for x in (p0, p1, q0, q1)))
        return d.item(), s.item(), t.item()

    # Parallel, overlapping: distance between the lines
    d, s, t = run([0, 0, 0], [1, 0, 0], [0.5, 1, 0], [1.5, 1, 0])
    assert d == pytest.approx(1.0, abs=1e-12)
    # Parallel, disjoint: end of the first to start of the second
    d, s, t = run([0, 0, 0], [1, 0, 0], [2, 1, 0], [3, 1, 0])
    assert (d, s, t) == pytest.approx((math.sqrt(2.0), 1.0, 0.0), abs=1e-12)
    # Anti-parallel, collinear, disjoint
    d, s, t = run([0, 0, 0], [1, 0, 0], [4, 0, 0], [2, 0, 0])
    assert (d, s, t) == pytest.approx((1.0, 1.0, 1.0), abs=1e-12)
    # Crossing
    d, s, t = run([-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0])
    assert (d, s, t) == pytest.approx((0.0, 0.5, 0.5), abs=1e-12)
    # Skew, one above the other
    d, s, t = run([-1, 0, 0], [1, 0, 0], [0, -1, 2], [0, 1, 2])
    assert (d, s, t) == pytest.approx((2.0, 0.5, 0.5), abs=1e-12)
    # Degenerate both (two points)
    d, s, t = run([1, 2, 3], [1, 2, 3], [4, 6, 3], [4, 6, 3])
    assert (d, s, t) == pytest.approx((5.0, 0.0, 0.0), abs=1e-12)
    # Degenerate first / second
    d, s, t = run([0, 1, 0], [0, 1, 0], [-1, 0, 0], [1, 0, 0])
    assert (d, s, t) == pytest.approx((1.0, 0.0, 0.5), abs=1e-12)
    d, s, t = run([-1, 0, 0], [1, 0, 0], [0.5, 0, 3], [0.5, 0, 3])
    assert (d, s, t) == pytest.approx((3.0, 0.75, 0.0), abs=1e-12)


def test_segment_segment_distance_broadcasts_and_gradient():
    generator = torch.Generator().manual_seed(11)
    p0, p1 = torch.randn(2, 5, 1, 3, generator=generator, dtype=F64)
    q0, q1 = torch.randn(2, 1, 4, 3, generator=generator, dtype=F64)
    d, s, t = segment_segment_distance(p0, p1, q0, q1)
    assert d.shape == s.shape == t.shape == (5, 4)
    flat = segment_segment_distance(*(x.expand(5, 4, 3).reshape(-1, 3) for x in (p0, p1, q0, q1)))[0]
    torch.testing.assert_close(d.flatten(), flat)

    args = [x.reshape(-1, 3)[:4].clone().requires_grad_() for x in (p0, p1, q0, q1)]
    assert torch.autograd.gradcheck(lambda a, b, c, e: segment_segment_distance(a, b, c, e)[0], args)


def test_capsule_capsule_distance():
    p0, p1 = torch.tensor([0.0, 0.0, 0.0]), torch.tensor([1.0, 0.0, 0.0])
    q0, q1 = torch.tensor([0.0, 1.0, 0.0]), torch.tensor([1.0, 1.0, 0.0])
    assert capsule_capsule_distance(p0, p1, 0.2, q0, q1, 0.3).item() == pytest.approx(0.5, abs=1e-6)
    gap = capsule_capsule_distance(p0, p1, torch.tensor([0.6, 0.2]), q0, q1, 0.3)
    torch.testing.assert_close(gap, torch.tensor([0.1, 0.5]))
