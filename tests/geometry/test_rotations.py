"""Tests of rotation sampling, 6-D representation and quaternion conversions."""

from __future__ import annotations

import math

import torch

from multipick.geometry.rotations import (
    matrix_to_quaternion,
    quaternion_to_matrix,
    random_rotation,
    rotation_from_6d,
    rotation_to_6d,
)

F64 = torch.float64


def _assert_rotations(rotation: torch.Tensor, atol: float) -> None:
    eye = torch.eye(3, dtype=rotation.dtype)
    torch.testing.assert_close(rotation.mT @ rotation, eye.expand_as(rotation), atol=atol, rtol=0.0)
    det = torch.linalg.det(rotation)
    torch.testing.assert_close(det, torch.ones_like(det), atol=atol, rtol=0.0)


def _random_quaternions(n: int, generator: torch.Generator) -> torch.Tensor:
    q = torch.randn(n, 4, generator=generator, dtype=F64)
    return q / q.norm(dim=-1, keepdim=True)


def test_random_rotation_is_proper_and_batched():
    generator = torch.Generator().manual_seed(0)
    u = torch.rand(4, 5, 3, generator=generator)
    rotation = random_rotation(u)
    assert rotation.shape == (4, 5, 3, 3) and rotation.dtype == torch.float32
    _assert_rotations(rotation, atol=1e-5)
    # Corners of the unit cube of uniforms
    _assert_rotations(random_rotation(torch.tensor([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [0.0, 0.5, 0.25]])), atol=1e-6)


def test_random_rotation_is_uniform():
    # Haar measure on SO(3): E[R] = 0 and E[R_ij^2] = 1/3 (std of the means: 0.004 and 0.002)
    generator = torch.Generator().manual_seed(1)
    rotation = random_rotation(torch.rand(20000, 3, generator=generator, dtype=F64))
    assert rotation.mean(0).abs().max() < 0.02
    assert ((rotation**2).mean(0) - 1 / 3).abs().max() < 0.012
    # Rotation angle density (1 - cos θ) / π: P(θ < π/2) = 1/2 - 1/π
    cos_angle = (rotation.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    assert abs((cos_angle > 0).double().mean().item() - (0.5 - 1 / math.pi)) < 0.015


def test_rotation_6d_round_trip():
    generator = torch.Generator().manual_seed(2)
    rotation = random_rotation(torch.rand(256, 3, generator=generator, dtype=F64))
    six = rotation_to_6d(rotation)
    assert six.shape == (256, 6)
    torch.testing.assert_close(six[:, :3], rotation[:, :, 0])
    torch.testing.assert_close(six[:, 3:], rotation[:, :, 1])
    torch.testing.assert_close(rotation_from_6d(six), rotation)

    # float32 round trip
    torch.testing.assert_close(rotation_from_6d(rotation_to_6d(rotation.float())), rotation.float(), atol=1e-6, rtol=0)


def test_rotation_from_6d_of_any_vectors_is_a_rotation():
    generator = torch.Generator().manual_seed(3)
    x = torch.randn(3, 100, 6, generator=generator, dtype=F64)
    rotation = rotation_from_6d(x)
    assert rotation.shape == (3, 100, 3, 3)
    _assert_rotations(rotation, atol=1e-12)
    # First column along the first vector, second in the plane of both
    first = x[..., :3] / x[..., :3].norm(dim=-1, keepdim=True)
    torch.testing.assert_close(rotation[..., :, 0], first)
    assert (rotation[..., :, 2] * x[..., 3:]).sum(-1).abs().max() < 1e-12


def test_quaternion_to_matrix_known_cases():
    half = math.sqrt(0.5)
    quarter_z = quaternion_to_matrix(torch.tensor([half, 0.0, 0.0, half], dtype=F64))
    torch.testing.assert_close(quarter_z, torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=F64))
    identity = quaternion_to_matrix(torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=F64))
    torch.testing.assert_close(identity, torch.eye(3, dtype=F64))
    # Any non-zero scale gives the same rotation
    q = torch.tensor([0.3, -0.2, 0.9, 0.1], dtype=F64)
    torch.testing.assert_close(quaternion_to_matrix(5.0 * q), quaternion_to_matrix(q / q.norm()))


def test_quaternion_round_trip():
    generator = torch.Generator().manual_seed(4)
    q = _random_quaternions(1000, generator)
    # Half turns and near half turns (w = 0, w tiny), and the identity
    special = torch.tensor(
        [
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
            [0.0, 0.6, 0.8, 0.0],
            [1e-9, 0.0, 0.6, 0.8],
            [1.0, 0.0, 0.0, 0.0],
        ],
        dtype=F64,
    )
    q = torch.cat((q, special / special.norm(dim=-1, keepdim=True)))
    rotation = quaternion_to_matrix(q)
    _assert_rotations(rotation, atol=1e-12)
    back = matrix_to_quaternion(rotation)
    assert (back[:, 0] >= 0).all()
    # Equal up to the sign (q and -q are the same rotation); compare with w >= 0 unless w = 0
    aligned = torch.where((back * q).sum(-1, keepdim=True) < 0, -q, q)
    torch.testing.assert_close(back, aligned, atol=1e-12, rtol=0)
    torch.testing.assert_close(quaternion_to_matrix(back), rotation, atol=1e-12, rtol=0)

    # float32 and batch dims
    rotation32 = random_rotation(torch.rand(2, 7, 3, generator=generator))
    torch.testing.assert_close(quaternion_to_matrix(matrix_to_quaternion(rotation32)), rotation32, atol=1e-6, rtol=0)
