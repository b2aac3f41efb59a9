"""Rotation matrices for obstacle boxes: sampling, 6-D features and quaternions.

Rotation matrices are (..., 3, 3) with the box axes as COLUMNS (``world = rotation @ local``).
Quaternions are (..., 4) in (w, x, y, z) order. All functions are batched over leading dims.
"""

from __future__ import annotations

import math

import torch

__all__ = [
    "matrix_to_quaternion",
    "quaternion_to_matrix",
    "random_rotation",
    "rotation_from_6d",
    "rotation_to_6d",
]


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrices from quaternions (normalised first, so any non-zero scale is fine).

    Args:
        q: Quaternions (w, x, y, z), (..., 4).

    Returns:
        Rotation matrices, (..., 3, 3).
    """
    w, x, y, z = q.unbind(-1)
    scale = 2.0 / (q * q).sum(-1)  # 2 / |q|^2

    # Entries of the rotation, row by row
    xx, yy, zz = scale * x * x, scale * y * y, scale * z * z
    xy, xz, yz = scale * x * y, scale * x * z, scale * y * z
    wx, wy, wz = scale * w * x, scale * w * y, scale * w * z
    entries = (
        1.0 - yy - zz, xy - wz, xz + wy,
        xy + wz, 1.0 - xx - zz, yz - wx,
        xz - wy, yz + wx, 1.0 - xx - yy,
    )  # fmt: skip
    return torch.stack(entries, dim=-1).unflatten(-1, (3, 3))


def matrix_to_quaternion(rotation: torch.Tensor) -> torch.Tensor:
    """Unit quaternions from rotation matrices, with ``w >= 0``.

    Branch-free Shepperd method: the four candidate quaternions, each computed by dividing by one
    of ``4w, 4x, 4y, 4z``, and the best-conditioned one (largest divisor) kept; accurate for all
    rotations, including half turns (w = 0).

    Args:
        rotation: Rotation matrices, (..., 3, 3).

    Returns:
        Quaternions (w, x, y, z), (..., 4).
    """
    m = rotation.flatten(-2).unbind(-1)
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m

    # 4 w^2, 4 x^2, 4 y^2, 4 z^2 from the diagonal
    squares = torch.stack(
        (1.0 + m00 + m11 + m22, 1.0 + m00 - m11 - m22, 1.0 - m00 + m11 - m22, 1.0 - m00 - m11 + m22), dim=-1
    )  # (..., 4)

    # Candidate i is 4 q_i q, divided by 4 |q_i| = 2 sqrt(squares_i)
    candidates = torch.stack(
        (
            torch.stack((squares[..., 0], m21 - m12, m02 - m20, m10 - m01), dim=-1),
            torch.stack((m21 - m12, squares[..., 1], m10 + m01, m02 + m20), dim=-1),
            torch.stack((m02 - m20, m10 + m01, squares[..., 2], m12 + m21), dim=-1),
            torch.stack((m10 - m01, m20 + m02, m21 + m12, squares[..., 3]), dim=-1),
        ),
        dim=-2,
    )  # (..., 4, 4)
    divisor = 2.0 * squares.clamp_min(0.1).sqrt()  # the kept one is >= 1, so the clamp never binds there
    candidates = candidates / divisor.unsqueeze(-1)

    # Best-conditioned candidate, normalised, with w >= 0
    best = squares.argmax(-1, keepdim=True)  # (..., 1)
    q = candidates.gather(-2, best.unsqueeze(-1).expand(*best.shape[:-1], 1, 4)).squeeze(-2)
    q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


def random_rotation(u: torch.Tensor) -> torch.Tensor:
    """Uniformly distributed (Haar) rotations from uniforms, by Shoemake's quaternion method.

    Args:
        u: Uniform samples in [0, 1), (..., 3).

    Returns:
        Rotation matrices, (..., 3, 3), box axes as columns.
    """
    u1, u2, u3 = u.unbind(-1)
    low, high = (1.0 - u1).sqrt(), u1.sqrt()
    angle2, angle3 = (2.0 * math.pi) * u2, (2.0 * math.pi) * u3
    q = torch.stack((high * angle3.cos(), low * angle2.sin(), low * angle2.cos(), high * angle3.sin()), dim=-1)
    return quaternion_to_matrix(q)


def rotation_to_6d(rotation: torch.Tensor) -> torch.Tensor:
    """Continuous 6-D representation (Zhou et al., 2019): the first two columns, concatenated.

    Args:
        rotation: Rotation matrices, (..., 3, 3).

    Returns:
        ``[first column, second column]``, (..., 6).
    """
    return torch.cat((rotation[..., :, 0], rotation[..., :, 1]), dim=-1)


def rotation_from_6d(x: torch.Tensor) -> torch.Tensor:
    """Rotation matrices from 6-D representations, by Gram–Schmidt (inverse of :func:`rotation_to_6d`).

    Any 6-vector whose two halves are linearly independent gives a proper rotation.

    Args:
        x: Two 3-vectors, concatenated, (..., 6).

    Returns:
        Rotation matrices, (..., 3, 3), with columns ``b1, b2, b1 × b2``.
    """
    first, second = x[..., :3], x[..., 3:]
    b1 = torch.nn.functional.normalize(first, dim=-1)
    b2 = torch.nn.functional.normalize(second - (b1 * second).sum(-1, keepdim=True) * b1, dim=-1)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack((b1, b2, b3), dim=-1)
