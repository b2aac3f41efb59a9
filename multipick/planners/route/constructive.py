"""A learned constructive policy: an attention encoder and a pointer decoder that build a tour point by point.

The network follows Kool et al., "Attention, Learn to Solve Routing Problems!" (ICLR 2019), with
the multi-start decoding of POMO (Kwon et al., NeurIPS 2020):

* **Encoder**: the picking points (normalised to the unit square) are embedded linearly and
  passed through a few transformer layers (multi-head self-attention and a feed-forward layer,
  each with a residual connection and instance normalisation over the points).
* **Decoder**: a tour is built one point at a time. The query is made of the mean embedding
  (the whole instance), the first point's and the current point's embeddings; one multi-head
  attention *glimpse* over the points not yet visited, then a single-head *pointer* gives the
  logits of the next point (clipped to ``±tanh_clip`` with ``tanh``; visited points masked out).
* **Multi-start**: one rollout starts from every picking point (POMO); at inference each
  instance is also seen in its 8 symmetries of the square (rotations and reflections, which keep
  every length), so a greedy decode yields ``8 n`` tours, of which the shortest are kept.

Training (REINFORCE with the shared POMO baseline) is in :mod:`multipick.planners.route.training`;
this module holds the network, the decoding and the checkpoint format.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import torch
from torch import nn

from multipick.files import atomic_save

# File format tag and version of a saved policy.
FORMAT = "multipick.route-policy"
VERSION = 1


@dataclass
class PolicyConfig:
    """Shape of the policy network and the problem it is trained for."""

    points: int = 49
    """Picking points per instance it is trained on (it decodes any size, best near this one)."""
    open: bool = False
    """Trained for open routes (free ends, no way back) rather than closed tours."""
    embedding_dim: int = 64
    """Width of the point embeddings."""
    heads: int = 4
    """Attention heads of the encoder and the decoder's glimpse."""
    encoder_layers: int = 3
    """Transformer layers of the encoder."""
    feed_forward: int = 256
    """Hidden width of each encoder layer's feed-forward part."""
    tanh_clip: float = 10.0
    """Logits of the pointer are ``tanh_clip * tanh(·)``."""

    def validate(self) -> None:
        """Raises a one-line ``ValueError`` for a bad value."""
        if self.points < 3:
            raise ValueError(f"points={self.points} must be >= 3")
        if self.embedding_dim < 1 or self.heads < 1 or self.embedding_dim % self.heads:
            raise ValueError(f"embedding_dim={self.embedding_dim} must be a positive multiple of heads={self.heads}")
        if self.encoder_layers < 0 or self.feed_forward < 1 or not self.tanh_clip > 0:
            raise ValueError("encoder_layers must be >= 0, feed_forward >= 1 and tanh_clip > 0")


class EncoderLayer(nn.Module):
    """Self-attention and a feed-forward layer, each with a residual connection and instance normalisation."""

    def __init__(self, dim: int, heads: int, hidden: int):
        super().__init__()
        self.attention = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.norm_attention = nn.InstanceNorm1d(dim, affine=True)
        self.feed_forward = nn.Sequential(nn.Linear(dim, hidden), nn.ReLU(), nn.Linear(hidden, dim))
        self.norm_feed_forward = nn.InstanceNorm1d(dim, affine=True)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        """``(B, n, d)`` embeddings in, ``(B, n, d)`` out."""
        h = self._norm(self.norm_attention, h + self.attention(h, h, h, need_weights=False)[0])
        return self._norm(self.norm_feed_forward, h + self.feed_forward(h))

    @staticmethod
    def _norm(norm: nn.InstanceNorm1d, h: torch.Tensor) -> torch.Tensor:
        """Instance normalisation over the points of each instance (features as channels)."""
        return norm(h.transpose(1, 2)).transpose(1, 2)


class RoutePolicy(nn.Module):
    """The attention encoder and pointer decoder; :meth:`rollout` builds tours from every start."""

    def __init__(self, config: PolicyConfig):
        super().__init__()
        config.validate()
        self.config = config
        d = config.embedding_dim
        self.embed = nn.Linear(2, d)
        layers = range(config.encoder_layers)
        self.encoder = nn.ModuleList(EncoderLayer(d, config.heads, config.feed_forward) for _ in layers)
        self.project_nodes = nn.Linear(d, 3 * d, bias=False)  # glimpse keys, values and pointer keys
        self.project_graph = nn.Linear(d, d, bias=False)
        self.project_first = nn.Linear(d, d, bias=False)
        self.project_current = nn.Linear(d, d, bias=False)
        self.project_out = nn.Linear(d, d, bias=False)

    def encode(self, coords: torch.Tensor) -> torch.Tensor:
        """Point embeddings, ``(B, n, d)``, of unit-square coordinates ``(B, n, 2)``."""
        h = self.embed(coords)
        for layer in self.encoder:
            h = layer(h)
        return h

    def rollout(
        self,
        coords: torch.Tensor,
        greedy: bool,
        starts: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Builds tours, one per start point.

        Args:
            coords: Unit-square coordinates of the picking points, ``(B, n, 2)``.
            greedy: Take the most likely next point (else sample it).
            starts: First point of each rollout, ``(B, P)`` (None: every point, ``P = n``).
            generator: Random generator of the sampling.

        Returns:
            ``(tours (B, P, n) int64, log_probs (B, P))``: the tours and the summed log-probability
            of each one's choices.
        """
        B, n, _ = coords.shape
        d, H = self.config.embedding_dim, self.config.heads
        h = self.encode(coords)  # (B, n, d)
        if starts is None:
            starts = torch.arange(n, device=coords.device).expand(B, n)
        P = starts.shape[1]

        # Fixed parts of the decoder: keys and values of the points, the instance and first-point queries;
        # the current point's query part and the output projection folded into the pointer keys are per point
        glimpse_k, glimpse_v, pointer_k = self.project_nodes(h).chunk(3, dim=-1)  # (B, n, d) each
        glimpse_k = glimpse_k.view(B, n, H, d // H).transpose(1, 2)  # (B, H, n, d/H)
        glimpse_v = glimpse_v.view(B, n, H, d // H).transpose(1, 2)  # (B, H, n, d/H)
        pointer_k = torch.matmul(pointer_k, self.project_out.weight) / math.sqrt(d)  # (B, n, d): k·(W g) = (Wᵀk)·g
        current_q = self.project_current(h)  # (B, n, d)
        fixed = self.project_graph(h.mean(1, keepdim=True)) + self.project_first(_gather(h, starts))  # (B, P, d)
        scale = 1.0 / math.sqrt(d // H)

        # One point per step, from the start
        visited = torch.zeros(B, P, n, dtype=torch.bool, device=coords.device)
        visited.scatter_(2, starts[..., None], True)
        current, steps = starts, [starts]
        log_probs = torch.zeros(B, P, device=coords.device)
        for _ in range(n - 1):
            query = (fixed + _gather(current_q, current)).view(B, P, H, d // H).transpose(1, 2)  # (B, H, P, d/H)
            masked = visited[:, None]  # (B, 1, P, n)
            scores = torch.matmul(query, glimpse_k.transpose(2, 3)).mul_(scale).masked_fill_(masked, -math.inf)
            glimpse = torch.matmul(torch.softmax(scores, dim=-1), glimpse_v)  # (B, H, P, d/H)
            logits = torch.matmul(glimpse.transpose(1, 2).reshape(B, P, d), pointer_k.transpose(1, 2))  # (B, P, n)
            logits = (self.config.tanh_clip * torch.tanh(logits)).masked_fill(visited, -math.inf)
            log_p = torch.log_softmax(logits, dim=-1)  # (B, P, n)
            if greedy:
                current = log_p.argmax(-1)
            else:  # inverse-CDF sampling: the first point whose cumulative probability passes a uniform draw
                cumulative = log_p.detach().exp().cumsum(-1)  # (B, P, n)
                draw = torch.rand(B, P, 1, generator=generator) * cumulative[..., -1:]
                current = torch.searchsorted(cumulative, draw, right=True)[..., 0].clamp_(max=n - 1)
            log_probs = log_probs + log_p.gather(2, current[..., None])[..., 0]
            visited = visited.scatter(2, current[..., None], True)
            steps.append(current)
        return torch.stack(steps, dim=-1), log_probs


def _gather(h: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """Rows of ``h (B, n, d)`` at ``index (B, P)``: ``(B, P, d)``."""
    return h.gather(1, index[..., None].expand(-1, -1, h.shape[-1]))


def tour_lengths(coords: torch.Tensor, tours: torch.Tensor, open: bool = False) -> torch.Tensor:
    """Lengths of tours ``(B, P, n)`` on coordinates ``(B, n, 2)``: ``(B, P)``; ``open`` leaves out the way back."""
    B, P, n = tours.shape
    ordered = coords.gather(1, tours.reshape(B, P * n, 1).expand(-1, -1, 2)).view(B, P, n, 2)
    steps = (ordered[:, :, 1:] - ordered[:, :, :-1]).norm(dim=-1).sum(-1)  # (B, P)
    return steps if open else steps + (ordered[:, :, 0] - ordered[:, :, -1]).norm(dim=-1)


def symmetries(coords: torch.Tensor) -> torch.Tensor:
    """The 8 symmetries of the unit square applied to ``(B, n, 2)`` coordinates: ``(8 B, n, 2)``, symmetry-major."""
    x, y = coords[..., :1], coords[..., 1:]
    variants = [(x, y), (y, x), (1 - x, y), (y, 1 - x), (x, 1 - y), (1 - y, x), (1 - x, 1 - y), (1 - y, 1 - x)]
    return torch.cat([torch.cat(pair, dim=-1) for pair in variants], dim=0)


def unit_square(picking_points: np.ndarray) -> np.ndarray:
    """Picking points moved and scaled (the same factor on both axes) into the unit square, ``(n, 2)``.

    Lengths only scale, so the shortest tour stays the shortest.
    """
    points = np.asarray(picking_points, dtype=np.float64)
    low = points.min(0)
    side = float((points.max(0) - low).max())
    return (points - low) / (side if side > 0 else 1.0)


@torch.no_grad()
def policy_tours(policy: RoutePolicy, picking_points: np.ndarray, keep: int = 1, augment: bool = True) -> list[np.ndarray]:
    """The policy's shortest greedy tours of one instance, from every start point (and 8 symmetries).

    Args:
        policy: The trained policy.
        picking_points: ``(n, 2)`` coordinates (any scale: they are brought to the unit square).
        keep: Number of distinct tours to return, shortest first.
        augment: Decode the 8 symmetries of the square too (else the instance as it is).

    Returns:
        Up to ``keep`` distinct visiting orders of the ``n`` points, ``(n,)`` int64 each, shortest first.
        For a policy trained with ``open`` they are open routes (a path from the first to the last).
    """
    policy.eval()
    coords = torch.as_tensor(unit_square(picking_points), dtype=torch.float32)[None]  # (1, n, 2)
    if augment:
        coords = symmetries(coords)  # (8, n, 2)
    tours, _ = policy.rollout(coords, greedy=True)  # (A, n, n)
    tours = tours.reshape(-1, tours.shape[-1])
    exact_points = torch.as_tensor(np.asarray(picking_points, dtype=np.float64))[None]
    lengths = tour_lengths(exact_points, tours[None], policy.config.open)[0]  # (A n,) on the real coordinates
    chosen, seen = [], set()
    for k in torch.argsort(lengths).tolist():
        tour = tours[k].numpy().astype(np.int64)
        if policy.config.open:  # one key per path: from its end with the smaller index
            tour = tour[::-1].copy() if tour[-1] < tour[0] else tour
        else:  # one key per cycle: from point 0, towards its neighbour with the smaller index
            tour = np.roll(tour, -int(np.flatnonzero(tour == 0)[0]))
            if tour[-1] < tour[1]:
                tour = np.concatenate((tour[:1], tour[1:][::-1]))
        key = tour.tobytes()
        if key not in seen:
            seen.add(key)
            chosen.append(tour)
        if len(chosen) == keep:
            break
    return chosen


def save_policy(policy: RoutePolicy, path: str | Path, training: dict | None = None) -> Path:
    """Writes the policy atomically (a temporary file in the same folder, then ``os.replace``) with its config.

    Args:
        policy: The policy.
        path: Target file.
        training: Plain facts about the training (settings, steps, seconds) to store with it.

    Returns:
        The path written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "config": asdict(policy.config),
        "training": training or {},
        "state_dict": policy.state_dict(),
    }
    atomic_save(payload, path)
    return path


def load_policy(path: str | Path) -> tuple[RoutePolicy, dict]:
    """Reads a policy written by :func:`save_policy`.

    Returns:
        ``(policy, training)``: the policy in evaluation mode and the training facts stored with it.

    Raises:
        ValueError: for a missing file, a folder or a file that is not a route policy.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: {'is a folder' if path.is_dir() else 'no such file'}; allowed: a route policy file")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises several kinds for a file that is not its own
        raise ValueError(f"{path}: not a route policy ({error.__class__.__name__})") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT or payload.get("version") != VERSION:
        raise ValueError(f"{path}: not a route policy of version {VERSION}")
    known = {f.name for f in fields(PolicyConfig)}
    policy = RoutePolicy(PolicyConfig(**{k: v for k, v in payload["config"].items() if k in known}))
    policy.load_state_dict(payload["state_dict"])
    return policy.eval(), payload.get("training", {})
