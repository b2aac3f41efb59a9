"""An SVG of an episode from the side or from above: deck, box, obstacles, bunches, both poses of each arm, tool trails."""

from __future__ import annotations

from pathlib import Path

import torch

from multipick.world.world import World

WIDTH, HEIGHT, MARGIN = 640, 420, 30  # pixels


class _View:
    """World (x, z) — or (x, y) seen from above — → SVG pixels, fitted around the given points."""

    def __init__(self, points: torch.Tensor, up_axis: int = 2):
        self.up = up_axis
        low, high = points.amin(dim=0), points.amax(dim=0)
        span_x, span_z = float(high[0] - low[0]) or 1.0, float(high[up_axis] - low[up_axis]) or 1.0
        self.scale = min((WIDTH - 2 * MARGIN) / span_x, (HEIGHT - 2 * MARGIN - 40) / span_z)
        self.left = float(low[0]) - (WIDTH - self.scale * span_x) / 2 / self.scale
        self.top = float(high[up_axis]) + (HEIGHT - 40 - self.scale * span_z) / 2 / self.scale + 40 / self.scale

    def __call__(self, point) -> tuple[float, float]:
        return self.scale * (float(point[0]) - self.left), self.scale * (self.top - float(point[self.up]))


def _hull(points: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """Convex hull of 2-D points (monotone chain)."""
    points = sorted(set(points))
    if len(points) <= 2:
        return points

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for p in points:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in reversed(points):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return lower[:-1] + upper[:-1]


def side_view_svg(
    world: World, index: int, start_points: torch.Tensor, trail: list, title: str, from_above: bool = False
) -> str:
    """The SVG document of world ``index``.

    Args:
        world: The world (its current pose is drawn as the end pose).
        index: Which world.
        start_points: Joint points of the start pose, ``(A, n + 1, 3)``.
        trail: Tool points visited, a list of ``(A, 3)`` tensors.
        title: Caption.
        from_above: Look down the z axis instead of along −y.
    """
    signs = torch.tensor([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=torch.float32)
    obstacles = world.obstacles
    boxes = [
        obstacles.centre[index, k] + (signs * obstacles.half_extents[index, k]) @ obstacles.rotation[index, k].T
        for k in range(obstacles.centre.shape[1])
        if bool(obstacles.present[index, k])
    ]
    deck_point = torch.tensor([[0.0, 0.0, world.scene.ground_z]])
    fixtures = []
    if world.box is not None:
        centre, half = world.box
        fixtures.append(centre + signs * half)
    everything = [start_points.reshape(-1, 3), world.joint_points[index].reshape(-1, 3), world.stem_point[index]]
    everything += [world.hold_point[index], torch.stack(trail).reshape(-1, 3), *boxes, *fixtures]
    if not from_above:
        everything.append(deck_point)
    _xy = _View(torch.cat(everything), up_axis=1 if from_above else 2)
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{WIDTH}" height="{HEIGHT}" viewBox="0 0 {WIDTH} {HEIGHT}">',
        '<rect width="100%" height="100%" fill="#fbfaf5"/>',
    ]
    if not from_above:
        deck = _xy(deck_point[0])[1]
        parts.append(f'<rect x="0" y="{deck:.1f}" width="{WIDTH}" height="{HEIGHT - deck:.1f}" fill="#d9cfb8"/>')
        parts.append(
            f'<text x="10" y="{deck + 18:.1f}" font-family="sans-serif" font-size="12" fill="#6b5d3f">platform deck</text>'
        )
    for corners in fixtures:
        hull = _hull([_xy(c) for c in corners])
        points = " ".join(f"{x:.1f},{y:.1f}" for x, y in hull)
        parts.append(f'<polygon points="{points}" fill="#b7a27a" stroke="#6b5d3f" stroke-width="0.8"/>')
    for cell in world.cell_point if world.box is not None else []:
        cx, cy = _xy(cell)
        parts.append(f'<circle cx="{cx:.1f}" cy="{cy:.1f}" r="2.5" fill="#6b5d3f"/>')
    # Obstacles as the outline of their projected corners
    present = [k for k in range(obstacles.centre.shape[1]) if bool(obstacles.present[index, k])]
    for k, corners in zip(present, boxes):
        hull = _hull([_xy(c) for c in corners])
        colour = "#6fbf4a" if bool(obstacles.flexible[index, k]) else "#8a5a32"
        points = " ".join(f"{x:.1f},{y:.1f}" for x, y in hull)
        parts.append(f'<polygon points="{points}" fill="{colour}" fill-opacity="0.75" stroke="#3b2a18" stroke-width="0.8"/>')
    # Arms: start pose faint, end pose solid
    for pose, opacity in ((start_points, 0.3), (world.joint_points[index], 1.0)):
        for a in range(pose.shape[0]):
            points = " ".join(f"{x:.1f},{y:.1f}" for x, y in (_xy(p) for p in pose[a]))
            parts.append(
                f'<polyline points="{points}" fill="none" stroke="#2f5d9b" stroke-opacity="{opacity}" '
                f'stroke-width="{max(2.0, 0.045 * _xy.scale):.1f}" stroke-linecap="round" stroke-linejoin="round"/>'
            )
    # Tool trail and target
    for a in range(world.num_arms):
        points = " ".join(f"{x:.1f},{y:.1f}" for x, y in (_xy(p[a]) for p in trail))
        parts.append(f'<polyline points="{points}" fill="none" stroke="#d1495b" stroke-width="2" stroke-dasharray="4 3"/>')
    for bunch in range(world.num_bunches):
        tx, ty = _xy(world.stem_point[index, bunch])
        parts.append(f'<circle cx="{tx:.1f}" cy="{ty:.1f}" r="6" fill="#7b2d8b"/>')
        if world.collector is not None:
            hx, hy = _xy(world.hold_point[index, bunch])
            parts.append(f'<circle cx="{hx:.1f}" cy="{hy:.1f}" r="4" fill="#b07cc6"/>')
        label = "stem point" if world.num_bunches == 1 else f"bunch {bunch}"
        parts.append(f'<text x="{tx + 9:.1f}" y="{ty - 8:.1f}" font-family="sans-serif" font-size="12">{label}</text>')
    parts.append(f'<text x="10" y="20" font-family="sans-serif" font-size="14">{title}</text>')
    legend = [
        ("#8a5a32", "rigid obstacle"),
        ("#6fbf4a", "flexible obstacle"),
        ("#d1495b", "tool trail"),
        ("#c0cddd", "arm, start pose"),
        ("#2f5d9b", "arm, last pose"),
    ]
    if world.box is not None:
        legend += [("#b07cc6", "hold point"), ("#b7a27a", "collection box")]
    for i, (colour, label) in enumerate(legend):
        y = 40 + 18 * i
        parts.append(f'<rect x="10" y="{y - 10}" width="12" height="12" fill="{colour}"/>')
        parts.append(f'<text x="28" y="{y}" font-family="sans-serif" font-size="12">{label}</text>')
    parts.append("</svg>")
    return "\n".join(parts) + "\n"


def write_svg(path: str | Path, document: str) -> None:
    """Writes the document atomically."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    temporary = target.with_suffix(target.suffix + ".tmp")
    temporary.write_text(document)
    temporary.replace(target)
