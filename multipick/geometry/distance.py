"""Distances between the arm's links (segments and capsules) and obstacles (oriented boxes).

Every function is a pure, fully batched function of tensors: inputs carry arbitrary leading
dimensions ``...`` that broadcast against each other, and the result has the broadcast shape.
Boxes are given by their ``centre`` (..., 3), ``rotation`` (..., 3, 3) whose COLUMNS are the box
axes (``world = centre + rotation @ local``) and ``half_extents`` (..., 3).

Implementation notes:
    * Internally, vectors are laid out component-first, ``(3, *batch)``, so that every op is an
      elementwise op over contiguous memory and sums over x, y, z are sums over the outer dim
      (on CPU this is several times faster than reducing a trailing dim of size 3).
    * The hot-path functions avoid boolean masks and ``torch.where`` (slow on CPU) in favour of
      ``sign``/``clamp``/``lerp`` arithmetic, and contain no data-dependent Python control flow,
      so they trace with ``torch.compile(fullgraph=True)``.
    * Closest parameters are searched on detached inputs; the distance is then evaluated at that
      parameter with gradients. By the envelope theorem this gives the exact gradient of the
      distance with respect to the inputs, and the returned parameters carry no gradient.
"""

from __future__ import annotations

import torch

__all__ = [
    "capsule_capsule_distance",
    "capsule_obb_distance",
    "obb_support_half_widths",
    "point_obb_signed_distance",
    "segment_obb_distance",
    "segment_obb_penetration",
    "segment_segment_distance",
]

# Smallest |direction component| (m) used when dividing by a segment's direction in the box frame.
_MIN_DIRECTION = 1e-9
# Golden-section ratio (sqrt(5) - 1) / 2: the bracket shrinks by this factor per iteration.
_GOLDEN = 0.6180339887498949


# ------------------------------------------------------------------ layout helpers
def _batch_shape(*shapes: torch.Size) -> torch.Size:
    """Broadcast shape of the leading (batch) dims."""
    return torch.broadcast_shapes(*shapes)


def _components(x: torch.Tensor, ndim: int, trailing: int = 1) -> torch.Tensor:
    """``x`` (..., 3) or (..., 3, 3) laid out component-first and contiguous, (3, *lead) or (3, 3, *lead).

    The leading dims are padded with ones to ``ndim`` dims so that the result broadcasts against
    other component-first tensors of ``ndim`` batch dims. The copy is made before any
    broadcasting, so it costs the size of ``x``, not of the batch.
    """
    lead = x.shape[: x.dim() - trailing]
    x = x.reshape((1,) * (ndim - len(lead)) + tuple(x.shape))
    stacked = torch.stack(x.flatten(-trailing).unbind(-1))  # (3 ** trailing, *lead)
    return stacked.view(*x.shape[x.dim() - trailing :], *stacked.shape[1:])


def _to_box_frame(vector: torch.Tensor, rotation: torch.Tensor) -> torch.Tensor:
    """``rotation^T @ vector`` for component-first ``vector`` (3, *batch) and ``rotation`` (3, 3, *batch)."""
    local = vector[0] * rotation[0]  # (3, *batch)
    local = torch.addcmul(local, vector[1], rotation[1])
    return local.addcmul_(vector[2], rotation[2])


def _norm0(x: torch.Tensor) -> torch.Tensor:
    """Euclidean norm over dim 0, (3, *batch) → (*batch), with a zero (not NaN) gradient at 0.

    (``torch.linalg.vector_norm`` over an outer dim is very slow on CPU.)
    """
    squared = (x * x).sum(0)
    return squared.clamp_min(torch.finfo(x.dtype).tiny).sqrt_().mul_(squared.sign())


def _segment_in_box_frame(
    seg_start: torch.Tensor,
    seg_end: torch.Tensor,
    centre: torch.Tensor,
    rotation: torch.Tensor,
    half_extents: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Segment start offset ``a`` and direction ``b`` in the box frame, (3, *batch) each, and
    the half extents ``h``, (3, *batch) after broadcasting."""
    batch = _batch_shape(
        seg_start.shape[:-1], seg_end.shape[:-1], centre.shape[:-1], rotation.shape[:-2], half_extents.shape[:-1]
    )
    ndim = len(batch)
    start = _components(seg_start, ndim)
    axes = _components(rotation, ndim, trailing=2)  # [e, k]: world axis e of box axis k
    a = _to_box_frame(start - _components(centre, ndim), axes)
    b = _to_box_frame(_components(seg_end, ndim) - start, axes)
    return a, b, _components(half_extents, ndim).expand(3, *batch)


# ------------------------------------------------------------------ point – box
def point_obb_signed_distance(
    point: torch.Tensor, centre: torch.Tensor, rotation: torch.Tensor, half_extents: torch.Tensor
) -> torch.Tensor:
    """Signed Euclidean distance from a point to an oriented box (negative inside).

    Outside the box this is the distance to the box; inside it is ``max_k(|q_k| - h_k)`` (minus
    the distance to the nearest face), with ``q`` the point in the box frame.

    Args:
        point: Points, (..., 3).
        centre: Box centres, (..., 3).
        rotation: Box orientations, (..., 3, 3), box axes as columns.
        half_extents: Box half extents, (..., 3).

    Returns:
        Signed distance (m), (...), the broadcast batch shape.
    """
    # Point in the box frame
    batch = _batch_shape(point.shape[:-1], centre.shape[:-1], rotation.shape[:-2], half_extents.shape[:-1])
    offset = _components(point, batch) - _components(centre, batch)
    q = _to_box_frame(offset, _rotation_components(rotation, batch)).abs_() - _components(half_extents, batch)

    # Outside part (Euclidean) plus inside part (nearest face)
    outside = torch.linalg.vector_norm(q.clamp_min(0.0), dim=0)
    inside = torch.maximum(torch.maximum(q[0], q[1]), q[2]).clamp_max(0.0)
    return outside + inside


def obb_support_half_widths(rotation: torch.Tensor, half_extents: torch.Tensor) -> torch.Tensor:
    """Half-widths of the boxes' projections on the world axes (half sizes of their world AABBs).

    Args:
        rotation: Box orientations, (..., 3, 3), box axes as columns.
        half_extents: Box half extents, (..., 3).

    Returns:
        ``sum_k h_k |R[e, k]|`` for each world axis e, (..., 3).
    """
    return (rotation.abs() * half_extents.unsqueeze(-2)).sum(-1)


# ------------------------------------------------------------------ segment – box
def _closest_segment_parameter(a: torch.Tensor, b: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
    """Exact minimiser over t in [0, 1] of the squared distance from ``a + t b`` to the box [-h, h].

    ``f(t) = sum_k max(0, |a_k + t b_k| - h_k)^2`` is convex and piecewise quadratic; its
    derivative ``f'(t) / 2 = sum_k b_k e_k(t)``, with ``e = p - clamp(p, -h, h)`` the signed excess
    of ``p = a + t b`` outside the slabs, is monotone and piecewise linear with breakpoints where
    ``a_k + t b_k = ±h_k``. The root is bracketed between the breakpoints (clamped to [0, 1]), and
    on the bracket f' is one linear piece whose root is found exactly.

    Args:
        a: Segment start in the box frame, (3, *batch).
        b: Segment direction in the box frame, (3, *batch).
        h: Half extents, (3, *batch).

    Returns:
        The closest parameter t, (*batch).
    """
    neg_h = -h

    # Breakpoints: parameters where each slab is entered or left, clamped to the segment
    b_safe = torch.copysign(b.abs().clamp_min(_MIN_DIRECTION), b)  # its weight b^2 vanishes where replaced
    breakpoints = torch.stack((neg_h, h)).sub_(a).div_(b_safe).clamp_(0.0, 1.0).flatten(0, 1)  # (6, *batch)

    # Half the derivative f'/2 = b · e at every breakpoint
    p = torch.addcmul(a.unsqueeze(1), breakpoints.unsqueeze(0), b.unsqueeze(1))  # (3, 6, *batch)
    excess = p - p.clamp(neg_h.unsqueeze(1), h.unsqueeze(1))
    slope = excess.mul_(b.unsqueeze(1)).sum(0)  # (6, *batch)

    # Bracket [lower, upper]: the last breakpoint with f' < 0 (or 0) and the first with f' >= 0 (or 1).
    # Breakpoints with f' >= 0 are shifted down by 2 so that a single min/max separates the two sets.
    rising = slope.sign_().add_(1.0).clamp_max_(1.0)  # 1 where f' >= 0, else 0
    shifted = breakpoints.sub_(rising, alpha=2.0)  # (6, *batch)
    shifted_min, shifted_max = torch.aminmax(shifted, dim=0)
    lower = shifted_max.clamp_min_(0.0)
    upper = shifted_min.add_(2.0).clamp_max_(1.0)

    # f' is linear on the bracket: evaluate value and slope at its middle, step to the root
    middle = (lower + upper).mul_(0.5)
    p_mid = torch.addcmul(a, middle, b)  # (3, *batch)
    excess_mid = p_mid - p_mid.clamp(neg_h, h)
    slope_mid = (excess_mid * b).sum(0)
    curvature = excess_mid.sign_().mul_(b).square_().sum(0)  # sum of b_k^2 over axes outside their slab
    step = slope_mid / curvature.clamp_min(torch.finfo(curvature.dtype).tiny)
    return (middle - step).clamp(lower, upper)


def segment_obb_distance(
    seg_start: torch.Tensor,
    seg_end: torch.Tensor,
    centre: torch.Tensor,
    rotation: torch.Tensor,
    half_extents: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact Euclidean distance between segments and solid oriented boxes.

    The segment is ``P(t) = seg_start + t (seg_end - seg_start)``, t in [0, 1]. In the box frame
    the squared distance is a convex piecewise quadratic of t whose minimiser is found exactly
    (no iterations), so the result is exact up to floating-point rounding. Degenerate
    (zero-length) segments and segments parallel to faces are handled; where several t are
    closest (a segment crossing the box, or running parallel to a face) one of them is returned.

    Args:
        seg_start: Segment start points, (..., 3).
        seg_end: Segment end points, (..., 3).
        centre: Box centres, (..., 3).
        rotation: Box orientations, (..., 3, 3), box axes as columns.
        half_extents: Box half extents, (..., 3).

    Returns:
        distance: Distance (m), 0 where segment and box intersect, (...).
        t: Parameter of the segment's closest point, in [0, 1], (...), without gradient.
    """
    a, b, h = _segment_in_box_frame(seg_start, seg_end, centre, rotation, half_extents)  # (3, *batch) each

    # Closest parameter (searched without gradient; the distance's gradient stays exact)
    t = _closest_segment_parameter(a.detach(), b.detach(), h.detach())

    # Distance of the closest point to the box
    p = torch.addcmul(a, t, b)  # (3, *batch)
    distance = torch.linalg.vector_norm((p.abs() - h).clamp_min(0.0), dim=0)
    return distance, t


def segment_obb_penetration(
    seg_start: torch.Tensor,
    seg_end: torch.Tensor,
    centre: torch.Tensor,
    rotation: torch.Tensor,
    half_extents: torch.Tensor,
    iterations: int = 16,
) -> torch.Tensor:
    """Depth of the deepest point of each segment inside its box, ``max(0, -min_t sdf(P(t)))``.

    Inside the box the signed distance equals ``max_k(|q_k| - h_k)``, and outside that maximum is
    below the signed distance, so both have the same negative minimum; the maximum is convex in t
    and cheaper, so it is minimised instead, by golden-section search over t in [0, 1] with a
    fixed number of iterations (plus the two end points).

    Error bound: the bracket shrinks by 0.618 per iteration and the signed distance is 1-Lipschitz
    in arc length, so the returned depth underestimates the true depth by at most
    ``segment_length * 0.618**iterations`` (16 iterations: 4.6e-4 per metre of segment), and it
    is exact where the deepest point is an end point or lies on a plateau the search reaches.

    Args:
        seg_start: Segment start points, (..., 3).
        seg_end: Segment end points, (..., 3).
        centre: Box centres, (..., 3).
        rotation: Box orientations, (..., 3, 3), box axes as columns.
        half_extents: Box half extents, (..., 3).
        iterations: Number of golden-section iterations (one evaluation each).

    Returns:
        Penetration depth (m) >= 0, 0 where the segment does not enter the box, (...).
    """
    a, b, h = _segment_in_box_frame(seg_start, seg_end, centre, rotation, half_extents)  # (3, *batch) each
    a0, b0, h0 = a.detach(), b.detach(), h.detach()

    def excess_at(t: torch.Tensor) -> torch.Tensor:
        return _max_axis_excess(torch.addcmul(a0, t, b0), h0)

    # Initial bracket [0, 1] with its two golden interior points
    low = torch.zeros_like(a0[0])
    high = torch.ones_like(low)
    x1 = torch.full_like(low, 1.0 - _GOLDEN)
    x2 = torch.full_like(low, _GOLDEN)
    f1, f2 = excess_at(x1), excess_at(x2)

    # Golden-section iterations, branch-free: left = 1 keeps [low, x2], left = 0 keeps [x1, high]
    for _ in range(iterations):
        left = (f2 - f1).sign_().clamp_min_(0.0)
        low = torch.lerp(x1, low, left)
        high = torch.lerp(high, x2, left)
        kept_x, kept_f = torch.lerp(x2, x1, left), torch.lerp(f2, f1, left)
        width = high - low
        new_x = torch.lerp(low + _GOLDEN * width, high - _GOLDEN * width, left)
        new_f = excess_at(new_x)
        x1, f1 = torch.lerp(kept_x, new_x, left), torch.lerp(kept_f, new_f, left)
        x2, f2 = torch.lerp(new_x, kept_x, left), torch.lerp(new_f, kept_f, left)

    # Deepest of the interior points and the end points, re-evaluated with gradient
    ends = (low.new_zeros(()), low.new_ones(()))
    ts = torch.stack((x1, x2, *(e.expand_as(low) for e in ends)))  # (4, *batch)
    fs = torch.stack((f1, f2, excess_at(ts[2]), excess_at(ts[3])))
    t_deepest = ts.gather(0, fs.argmin(0, keepdim=True)).squeeze(0)
    return (-_max_axis_excess(torch.addcmul(a, t_deepest, b), h)).clamp_min(0.0)


def capsule_obb_distance(
    seg_start: torch.Tensor,
    seg_end: torch.Tensor,
    radius: torch.Tensor | float,
    centre: torch.Tensor,
    rotation: torch.Tensor,
    half_extents: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Gap between capsules (segment axis and radius) and oriented boxes.

    Args:
        seg_start: Capsule axis start points, (..., 3).
        seg_end: Capsule axis end points, (..., 3).
        radius: Capsule radii, broadcastable to (...).
        centre: Box centres, (..., 3).
        rotation: Box orientations, (..., 3, 3), box axes as columns.
        half_extents: Box half extents, (..., 3).

    Returns:
        gap: Axis–box distance minus the radius (m), (...); negative when they overlap, but
            never below ``-radius`` (use :func:`segment_obb_penetration` for the axis's depth).
        t: Parameter of the axis's closest point, in [0, 1], (...).
    """
    distance, t = segment_obb_distance(seg_start, seg_end, centre, rotation, half_extents)
    return distance - radius, t


# ------------------------------------------------------------------ segment – segment
def segment_segment_distance(
    p0: torch.Tensor, p1: torch.Tensor, q0: torch.Tensor, q1: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Exact distance between segments ``P(s) = p0 + s (p1 - p0)`` and ``Q(t) = q0 + t (q1 - q0)``.

    Ericson, Real-Time Collision Detection §5.1.9, without branches: the closest points of the
    infinite lines (s clamped), then t for that s (clamped), then s for that t (clamped). The
    line solution uses cross products, ``s = ((d2 × r) · n) / |n|^2`` with ``n = d1 × d2``, which
    avoids the cancellation of ``a e - b^2`` for nearly parallel segments; for parallel and
    degenerate segments every s is optimal after the two projections, so no special case is
    needed.

    Args:
        p0: First segment start points, (..., 3).
        p1: First segment end points, (..., 3).
        q0: Second segment start points, (..., 3).
        q1: Second segment end points, (..., 3).

    Returns:
        distance: Distance (m), (...).
        s: Parameter of the closest point on the first segment, in [0, 1], (...), without gradient.
        t: Parameter of the closest point on the second segment, in [0, 1], (...), without gradient.
    """
    batch = _batch_shape(p0.shape[:-1], p1.shape[:-1], q0.shape[:-1], q1.shape[:-1])
    start_p, start_q = _components(p0, batch), _components(q0, batch)
    d1 = _components(p1, batch) - start_p  # (3, *batch)
    d2 = _components(q1, batch) - start_q
    r = start_p - start_q

    # Closest parameters (searched without gradient; the distance's gradient stays exact)
    with torch.no_grad():
        tiny = torch.finfo(d1.dtype).tiny
        a = (d1 * d1).sum(0)  # |d1|^2, (*batch)
        e = (d2 * d2).sum(0)  # |d2|^2
        b = (d1 * d2).sum(0)
        c = (d1 * r).sum(0)
        f = (d2 * r).sum(0)
        normal = torch.linalg.cross(d1, d2, dim=0)  # (3, *batch)
        numerator = (normal * torch.linalg.cross(d2, r, dim=0)).sum(0)
        s = (numerator / (normal * normal).sum(0).clamp_min(tiny)).clamp_(0.0, 1.0)
        t = ((b * s + f) / e.clamp_min(tiny)).clamp_(0.0, 1.0)
        s = ((b * t - c) / a.clamp_min(tiny)).clamp_(0.0, 1.0)

    # Distance between the closest points
    gap = torch.addcmul(torch.addcmul(r, s, d1), t, d2, value=-1.0)  # P(s) - Q(t), (3, *batch)
    return torch.linalg.vector_norm(gap, dim=0), s, t


def capsule_capsule_distance(
    p0: torch.Tensor,
    p1: torch.Tensor,
    r0: torch.Tensor | float,
    q0: torch.Tensor,
    q1: torch.Tensor,
    r1: torch.Tensor | float,
) -> torch.Tensor:
    """Gap between two capsules: axis distance minus both radii (negative when they overlap).

    Args:
        p0: First capsule axis start points, (..., 3).
        p1: First capsule axis end points, (..., 3).
        r0: First capsule radii, broadcastable to (...).
        q0: Second capsule axis start points, (..., 3).
        q1: Second capsule axis end points, (..., 3).
        r1: Second capsule radii, broadcastable to (...).

    Returns:
        Gap (m), (...).
    """
    distance, _, _ = segment_segment_distance(p0, p1, q0, q1)
    return distance - r0 - r1
