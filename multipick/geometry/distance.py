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
    "point_obb_offset",
    "point_obb_signed_distance",
    "segment_obb_distance",
    "segment_obb_penetration",
    "segment_point",
    "segment_segment_distance",
]

# Golden-section ratio (sqrt(5) - 1) / 2: the bracket shrinks by this factor per iteration.
_GOLDEN = 0.6180339887498949


# ------------------------------------------------------------------ layout helpers
def _batch_shape(*shapes: torch.Size) -> torch.Size:
    """Broadcast shape of the leading (batch) dims.

    Eager calls broadcast the sizes here: ``torch.broadcast_shapes`` costs about 0.1 ms a call on
    CPU (its reference implementation checks symbolic sizes), as much as several small kernels.
    A compiled trace keeps ``torch.broadcast_shapes``, which reasons about symbolic sizes.
    """
    if torch.compiler.is_compiling():
        return torch.broadcast_shapes(*shapes)
    ndim = max(len(shape) for shape in shapes)
    batch = [1] * ndim
    for shape in shapes:
        for dim, size in enumerate(shape, start=ndim - len(shape)):
            if size != 1:
                if batch[dim] not in (1, size):
                    raise ValueError(f"batch shapes {[tuple(s) for s in shapes]} do not broadcast")
                batch[dim] = size
    return torch.Size(batch)


def _components(x: torch.Tensor, ndim: int, trailing: int = 1) -> torch.Tensor:
    """``x`` (..., 3) or (..., 3, 3) laid out component-first and contiguous, (3, *lead) or (3, 3, *lead).

    The leading dims are padded with ones to ``ndim`` dims so that the result broadcasts against
    other component-first tensors of ``ndim`` batch dims. The copy is made before any
    broadcasting, so it costs the size of ``x``, not of the batch.
    """
    lead = x.dim() - trailing
    x = x.reshape((1,) * (ndim - lead) + tuple(x.shape))
    order = (*range(ndim, ndim + trailing), *range(ndim))
    # A compiled trace reads the components of storage laid out worlds last in place (each is a
    # contiguous run of worlds) and stacks those of storage laid out world first; it does not use
    # the copy below, with which dual's step at 4096 worlds once took twice as long
    if torch.compiler.is_compiling():
        if x.stride(-1) != 1:
            return x.permute(*order)
        stacked = torch.stack(x.flatten(-trailing).unbind(-1))  # (3 ** trailing, *lead)
        return stacked.view(*x.shape[x.dim() - trailing :], *stacked.shape[1:])
    # Eager: one copy into the new order, fewer operations (a permuted view would alias the input)
    return x.permute(*order).clone(memory_format=torch.contiguous_format)


def _to_box_frame(vector: torch.Tensor, rotation: torch.Tensor) -> torch.Tensor:
    """``rotation^T @ vector`` for component-first ``vector`` (3, *batch) and ``rotation`` (3, 3, *batch)."""
    local = vector[0] * rotation[0]  # (3, *batch)
    local = torch.addcmul(local, vector[1], rotation[1])
    return local.addcmul_(vector[2], rotation[2])


def _dot0(u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Dot product over dim 0 of component-first vectors, (3, *batch) → (*batch).

    A compiled trace adds the three products: a sum over dim 0 is a reduction, which ends the
    fused loop and stores its inputs in memory; three products stay in the loop's registers.
    """
    if torch.compiler.is_compiling():
        return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]
    return (u * v).sum(0)


def _norm0(x: torch.Tensor) -> torch.Tensor:
    """Euclidean norm over dim 0, (3, *batch) → (*batch), with a zero (not NaN) gradient at 0.

    (``torch.linalg.vector_norm`` over an outer dim is very slow on CPU.)
    """
    squared = _dot0(x, x)
    return squared.clamp_min(torch.finfo(x.dtype).tiny).sqrt() * squared.sign()


def _segment_in_box_frame(
    seg_start: torch.Tensor,
    seg_end: torch.Tensor,
    centre: torch.Tensor,
    rotation: torch.Tensor,
    half_extents: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Segment start offset ``a`` and direction ``b`` in the box frame, (3, *batch) each, and the
    half extents ``h``, (3, ...) broadcastable to (3, *batch)."""
    batch = _batch_shape(
        seg_start.shape[:-1], seg_end.shape[:-1], centre.shape[:-1], rotation.shape[:-2], half_extents.shape[:-1]
    )
    ndim = len(batch)
    start = _components(seg_start, ndim)
    axes = _components(rotation, ndim, trailing=2)  # [e, k]: world axis e of box axis k
    a = _to_box_frame(start - _components(centre, ndim), axes).expand(3, *batch)
    b = _to_box_frame(_components(seg_end, ndim) - start, axes).expand(3, *batch)
    return a, b, _components(half_extents, ndim)


# ------------------------------------------------------------------ point – box
def point_obb_signed_distance(
    point: torch.Tensor, centre: torch.Tensor, rotation: torch.Tensor, half_extents: torch.Tensor
) -> torch.Tensor:
    """Signed Euclidean distance from points to oriented boxes (negative inside).

    Outside a box this is the Euclidean distance to it; inside it is ``max_k(|q_k| - h_k)``
    (minus the distance to the nearest face), with ``q`` the point in the box frame.

    Args:
        point: Points, (..., 3).
        centre: Box centres, (..., 3).
        rotation: Box orientations, (..., 3, 3), box axes as columns.
        half_extents: Box half extents, (..., 3).

    Returns:
        Signed distance (m), (...), the broadcast batch shape.
    """
    # Excess of the point over each face pair, in the box frame
    batch = _batch_shape(point.shape[:-1], centre.shape[:-1], rotation.shape[:-2], half_extents.shape[:-1])
    ndim = len(batch)
    offset = _components(point, ndim) - _components(centre, ndim)
    q = _to_box_frame(offset, _components(rotation, ndim, trailing=2)).abs() - _components(half_extents, ndim)

    # Outside part (Euclidean) plus inside part (nearest face)
    return _norm0(q.clamp_min(0.0)) + q.amax(0).clamp_max(0.0)


def point_obb_offset(
    point: torch.Tensor, centre: torch.Tensor, rotation: torch.Tensor, half_extents: torch.Tensor
) -> torch.Tensor:
    """The vector from points to the nearest point of oriented boxes, (..., 3); zero inside a box.

    Outside a box its length is :func:`point_obb_signed_distance`.
    """
    local = (rotation * (point - centre).unsqueeze(-1)).sum(-2)  # rotation^T (point - centre)
    nearest = torch.maximum(torch.minimum(local, half_extents), -half_extents)  # in the box frame
    return (rotation * (nearest - local).unsqueeze(-2)).sum(-1)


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
def segment_point(segments: torch.Tensor, param: torch.Tensor) -> torch.Tensor:
    """The points at parameters ``param`` (..., K) along segments (..., 2, 3) (start, end), (..., K, 3)."""
    start, end = segments[..., 0, :], segments[..., 1, :]
    return start.unsqueeze(-2) + param.unsqueeze(-1) * (end - start).unsqueeze(-2)


def _closest_segment_parameter(a: torch.Tensor, b: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
    """Exact minimiser over t in [0, 1] of the squared distance from ``a + t b`` to the box [-h, h].

    ``f(t) = sum_k max(0, |a_k + t b_k| - h_k)^2`` is convex and piecewise quadratic; its
    derivative ``f'(t) / 2 = sum_k b_k e_k(t)``, with ``e = p - clamp(p, -h, h)`` the signed
    excess of ``p = a + t b`` over the slabs, is monotone and piecewise linear with breakpoints
    where ``a_k + t b_k = ±h_k``. The root is bracketed between consecutive breakpoints (clamped
    to [0, 1]); there f' is one linear piece, whose root follows exactly from its value and slope
    at the middle of the bracket. ``e`` is exactly 0 inside a slab, so on plateaus of f (segments
    crossing the box or running parallel to a face) the distance is zero up to rounding (the root
    may land on the face where the segment enters, ~1e-16 m off in float64).

    Args:
        a: Segment start in the box frame, (3, *batch).
        b: Segment direction in the box frame, (3, *batch).
        h: Half extents, broadcastable to (3, *batch).

    Returns:
        The closest parameter t, (*batch).
    """
    if torch.compiler.is_compiling():
        return _closest_segment_parameter_traced(a, b, h)
    neg_h = -h

    # Breakpoints t = (±h - a) / b, clamped to the segment. Where b_k = 0 they are ±inf (clamped)
    # or NaN (set to 0): extra candidates are harmless, since that axis's weight b_k^2 is 0.
    faces = torch.stack((h, neg_h))  # (2, 3, ...)
    neg_inv_b = b.reciprocal().neg_()
    breakpoints = (a + faces).mul_(neg_inv_b).nan_to_num_(nan=0.0).clamp_(0.0, 1.0).flatten(0, 1)  # (6, *batch)
    del neg_inv_b

    # Half the derivative, f'/2 = b · e, at every breakpoint; one axis at a time (small temporaries)
    slope = breakpoints  # replaced at k == 0
    for k in range(3):
        p = torch.addcmul(a[k], breakpoints, b[k])  # (6, *batch)
        excess = p.sub_(p.clamp(neg_h[k], h[k]))
        slope = excess.mul_(b[k]) if k == 0 else slope.addcmul_(excess, b[k])

    # Bracket [lower, upper]: the last breakpoint with f' < 0 (else 0) and the first with f' >= 0
    # (else 1). Those with f' >= 0 are shifted down by 2 so that one max and one min separate them.
    rising = slope.sign_().add_(1.0).clamp_max_(1.0)  # 1 where f' >= 0, else 0
    shifted = breakpoints.sub_(rising, alpha=2.0)  # (6, *batch)
    lower = shifted.amax(0).clamp_min_(0.0)
    upper = shifted.amin(0).add_(2.0).clamp_max_(1.0)
    del rising, shifted, slope

    # f' is linear on the bracket: from its value and slope at the middle, step to the root
    middle = (lower + upper).mul_(0.5)
    p = torch.addcmul(a, middle, b)  # (3, *batch)
    excess = p.sub_(p.clamp(neg_h, h))
    slope_mid = (excess * b).sum(0)
    curvature = excess.sign_().mul_(b).square_().sum(0)  # sum of b_k^2 over the axes outside their slab
    step = slope_mid.div_(curvature.clamp_min_(torch.finfo(curvature.dtype).tiny))
    return middle.sub_(step).clamp_(lower, upper)


def _closest_segment_parameter_traced(a: torch.Tensor, b: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
    """:func:`_closest_segment_parameter` for a compiled trace: the same steps, written per axis and
    per breakpoint, so that the compiled kernel is one loop over the batch whose temporaries stay
    in registers. (The stacked form's maxima and sums over the six breakpoints and three axes are
    reductions, each ending a loop and storing its inputs: 2.4 against 4.7 ms for dual's 4096
    worlds' capsule–box pairs on two CPU cores, measured alone. Eagerly the stacked form is the
    faster, as it runs fewer, larger operations.)

    The values agree up to rounding; on a plateau of the distance (a segment crossing its box)
    rounding may select another of the equally close parameters.
    """
    axes = range(3)
    slab = [(-h[k], h[k]) for k in axes]

    def excess(t: torch.Tensor, k: int) -> torch.Tensor:  # signed excess of a_k + t b_k over its slab
        p = a[k] + t * b[k]
        return p - p.clamp(*slab[k])

    # Breakpoints t = (±h - a) / b, clamped to the segment (NaN where b_k = 0 set to 0)
    breakpoints = []
    for k in axes:
        neg_inv_b = -b[k].reciprocal()
        breakpoints += [((a[k] + face) * neg_inv_b).nan_to_num(nan=0.0).clamp(0.0, 1.0) for face in (h[k], -h[k])]

    # Bracket: the last breakpoint with f' < 0 (else 0) and the first with f' >= 0 (else 1)
    lower = upper = None
    for t in breakpoints:
        slope = excess(t, 0) * b[0] + excess(t, 1) * b[1] + excess(t, 2) * b[2]
        shifted = t - 2.0 * (slope.sign() + 1.0).clamp_max(1.0)
        lower = shifted if lower is None else torch.maximum(lower, shifted)
        upper = shifted if upper is None else torch.minimum(upper, shifted)
    lower, upper = lower.clamp_min(0.0), (upper + 2.0).clamp_max(1.0)

    # f' is linear on the bracket: from its value and slope at the middle, step to the root
    middle = (lower + upper) * 0.5
    middle_excess = [excess(middle, k) for k in axes]
    slope_mid = middle_excess[0] * b[0] + middle_excess[1] * b[1] + middle_excess[2] * b[2]
    curvature = sum((middle_excess[k].sign() * b[k]).square() for k in axes)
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
    the squared distance is a convex piecewise quadratic of t, whose minimiser is found in closed
    form (no iterations), so the result is exact up to floating-point rounding. Degenerate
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
    a, b, h = _segment_in_box_frame(seg_start, seg_end, centre, rotation, half_extents)  # (3, *batch)

    # Closest parameter (searched without gradient; the distance's gradient stays exact)
    t = _closest_segment_parameter(a.detach(), b.detach(), h.detach())

    # Distance of the closest point to the box
    p = torch.addcmul(a, t, b)  # (3, *batch)
    return _norm0((p.abs() - h).clamp_min(0.0)), t


def segment_obb_penetration(
    seg_start: torch.Tensor,
    seg_end: torch.Tensor,
    centre: torch.Tensor,
    rotation: torch.Tensor,
    half_extents: torch.Tensor,
    iterations: int = 16,
) -> torch.Tensor:
    """Depth of the deepest point of each segment inside its box, ``max(0, -min_t sdf(P(t)))``.

    Inside the box the signed distance equals ``m(p) = max_k(|p_k| - h_k)`` (p in the box frame);
    outside, ``m`` is below the signed distance but positive, so both have the same negative
    minimum over the segment. ``m`` is convex in t and cheaper, so it is minimised instead, by
    golden-section search over t in [0, 1] with a fixed number of iterations; the two end points
    are evaluated too.

    Error bound: the bracket shrinks by 0.618 per iteration and the signed distance is 1-Lipschitz
    in arc length, so the returned depth underestimates the true depth by at most
    ``segment_length * 0.618**iterations`` (16 iterations: 4.6e-4 per metre of segment), and it is
    exact where the deepest point is an end point. It never overestimates (up to rounding).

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
    a, b, h = _segment_in_box_frame(seg_start, seg_end, centre, rotation, half_extents)  # (3, *batch)
    a0, b0, h0 = a.detach(), b.detach(), h.detach()

    def face_excess(t: torch.Tensor) -> torch.Tensor:  # m(P(t)), (*batch)
        return torch.addcmul(a0, t, b0).abs_().sub_(h0).amax(0)

    # Bracket [low, low + width] (the width G^n is the same everywhere) and the values at its two
    # golden interior points x1 = low + (1 - G) width and x2 = low + G width
    low = torch.zeros_like(a0[0])
    width = 1.0
    f1 = face_excess(low + (1.0 - _GOLDEN))
    f2 = face_excess(low + _GOLDEN)

    # Golden-section iterations, branch-free: left = 1 keeps [low, x2], left = 0 keeps [x1, high]
    for _ in range(iterations):
        left = (f2 - f1).sign_().clamp_min_(0.0)  # 1 where f1 < f2
        low = torch.add(low, left, alpha=-(1.0 - _GOLDEN) * width).add_((1.0 - _GOLDEN) * width)
        width *= _GOLDEN
        # The kept interior point becomes x2 (left) or x1 (right); evaluate the other one
        new_x = torch.add(low, left, alpha=-(2.0 * _GOLDEN - 1.0) * width).add_(_GOLDEN * width)
        new_f = face_excess(new_x)
        kept_f = torch.lerp(f2, f1, left)
        f1, f2 = torch.lerp(kept_f, new_f, left), torch.lerp(new_f, kept_f, left)

    # Deepest of the two interior points and the two end points (running minimum: argmin over an
    # outer dim is slow on CPU), re-evaluated with gradient
    deepest, f_deepest = low + (1.0 - _GOLDEN) * width, f1
    for t_other, f_other in (
        (low + _GOLDEN * width, f2),
        (torch.zeros_like(low), face_excess(torch.zeros_like(low))),
        (torch.ones_like(low), face_excess(torch.ones_like(low))),
    ):
        deeper = (f_deepest - f_other).sign_().clamp_min_(0.0)  # 1 where the other is deeper
        deepest = torch.lerp(deepest, t_other, deeper)
        f_deepest = torch.minimum(f_deepest, f_other)
    return torch.addcmul(a, deepest, b).abs().sub(h).amax(0).neg().clamp_min(0.0)


def capsule_obb_distance(
    seg_start: torch.Tensor,
    seg_end: torch.Tensor,
    radius: torch.Tensor | float,
    centre: torch.Tensor,
    rotation: torch.Tensor,
    half_extents: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Gap between capsules (axis segment and radius) and oriented boxes.

    Args:
        seg_start: Capsule axis start points, (..., 3).
        seg_end: Capsule axis end points, (..., 3).
        radius: Capsule radii, broadcastable to (...).
        centre: Box centres, (..., 3).
        rotation: Box orientations, (..., 3, 3), box axes as columns.
        half_extents: Box half extents, (..., 3).

    Returns:
        gap: Axis–box distance minus the radius (m), (...); negative when they overlap, but never
            below ``-radius`` (:func:`segment_obb_penetration` gives the axis's depth).
        t: Parameter of the axis's closest point, in [0, 1], (...).
    """
    distance, t = segment_obb_distance(seg_start, seg_end, centre, rotation, half_extents)
    return distance - radius, t


# ------------------------------------------------------------------ segment – segment
def _cross0(u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Cross product of component-first vectors, (3, *batch)."""
    return torch.stack(
        (
            u[1] * v[2] - u[2] * v[1],
            u[2] * v[0] - u[0] * v[2],
            u[0] * v[1] - u[1] * v[0],
        )
    )


def segment_segment_distance(
    p0: torch.Tensor, p1: torch.Tensor, q0: torch.Tensor, q1: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Exact distance between segments ``P(s) = p0 + s (p1 - p0)`` and ``Q(t) = q0 + t (q1 - q0)``.

    Ericson, Real-Time Collision Detection §5.1.9, without branches: s of the closest points of
    the infinite lines (clamped), then the best t for that s (clamped), then the best s for that t
    (clamped). The line solution is computed with cross products,
    ``s = ((d2 × r) · n) / |n|^2`` with ``n = d1 × d2``, which avoids the cancellation in
    ``a e - b^2`` for nearly parallel segments. For parallel and degenerate segments every s of
    the first step is optimal after the two projections, so they need no special case.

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
    ndim = len(batch)
    start_p, start_q = _components(p0, ndim), _components(q0, ndim)
    d1 = _components(p1, ndim) - start_p  # (3, ...)
    d2 = _components(q1, ndim) - start_q
    r = (start_p - start_q).expand(3, *batch)  # (3, *batch)

    # Closest parameters (searched without gradient; the distance's gradient stays exact)
    with torch.no_grad():
        tiny = torch.finfo(r.dtype).tiny
        a = _dot0(d1, d1)  # |d1|^2
        e = _dot0(d2, d2)  # |d2|^2
        b = _dot0(d1, d2)
        c = _dot0(d1, r)
        f = _dot0(d2, r)
        normal = _cross0(d1, d2)  # (3, ...)
        numerator = _dot0(normal, _cross0(d2, r))
        s = numerator.div_(_dot0(normal, normal).clamp_min_(tiny)).clamp_(0.0, 1.0)
        t = torch.addcmul(f, b, s).div_(e.clamp_min(tiny)).clamp_(0.0, 1.0)
        s = torch.addcmul(-c, b, t).div_(a.clamp_min(tiny)).clamp_(0.0, 1.0)

    # Distance between the closest points
    gap = torch.addcmul(r, s, d1).addcmul_(t, d2, value=-1.0)  # P(s) - Q(t), (3, *batch)
    return _norm0(gap), s, t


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
