"""Generated URDF for arms described by a standard Denavit-Hartenberg table."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class DHJoint:
    """One revolute joint of a standard D-H table: ``T = Rot(z,θ)·Trans(z,d)·Trans(x,a)·Rot(x,α)``."""

    d: float
    """Offset along the previous z axis (m)."""
    a: float
    """Length of the common normal (m)."""
    alpha: float
    """Twist about the new x axis (rad)."""
    lower: float
    """Lower joint limit (rad)."""
    upper: float
    """Upper joint limit (rad)."""


# The paper's 4-DOF picking arm (SPEC §1), with joint limits chosen so the start pose
# (0°, −60°, 120°, 0°) has room to move both ways.
PAPER_DH = (
    DHJoint(d=0.0, a=0.0, alpha=math.pi / 2, lower=math.radians(-170), upper=math.radians(170)),
    DHJoint(d=0.0, a=0.27, alpha=0.0, lower=math.radians(-150), upper=math.radians(60)),
    DHJoint(d=0.0, a=0.18, alpha=0.0, lower=math.radians(-150), upper=math.radians(150)),
    DHJoint(d=0.0, a=0.18, alpha=math.pi / 2, lower=math.radians(-120), upper=math.radians(120)),
)


def dh_to_urdf(table: tuple[DHJoint, ...] | list[DHJoint], name: str = "dh_arm") -> str:
    """Writes a URDF whose chain ``base → link_1 … link_n → tool`` equals the D-H product.

    Joint ``i + 1`` sits at the end of ``T_i``'s constant part ``Trans(z,d_i)·Trans(x,a_i)·Rot(x,α_i)``
    (URDF applies the origin's translation before its rotation, which is that product), and turns
    about its own z axis. A fixed joint carries the last constant part to the ``tool`` link.

    Args:
        table: The D-H rows, one per revolute joint.
        name: The robot's name in the URDF.

    Returns:
        The URDF document as a string; base link ``base``, tool link ``tool``.
    """
    links = ["base"] + [f"link_{i + 1}" for i in range(len(table))] + ["tool"]
    parts = [f'<?xml version="1.0"?>\n<robot name="{name}">']
    parts += [f'  <link name="{link}"/>' for link in links]
    previous = None
    for i, row in enumerate(table):
        origin = _origin(previous)
        parts.append(
            f'  <joint name="joint_{i + 1}" type="revolute">\n'
            f'    <parent link="{links[i]}"/>\n    <child link="{links[i + 1]}"/>\n'
            f"    {origin}\n"
            '    <axis xyz="0 0 1"/>\n'
            f'    <limit lower="{row.lower!r}" upper="{row.upper!r}" effort="10" velocity="1"/>\n'
            "  </joint>"
        )
        previous = row
    parts.append(
        '  <joint name="tool_joint" type="fixed">\n'
        f'    <parent link="{links[-2]}"/>\n    <child link="tool"/>\n'
        f"    {_origin(previous)}\n"
        "  </joint>"
    )
    parts.append("</robot>\n")
    return "\n".join(parts)


def _origin(row: DHJoint | None) -> str:
    """URDF origin of the constant part of a D-H row (identity for the first joint)."""
    if row is None:
        return '<origin xyz="0 0 0" rpy="0 0 0"/>'
    return f'<origin xyz="{row.a!r} 0 {row.d!r}" rpy="{row.alpha!r} 0 0"/>'
