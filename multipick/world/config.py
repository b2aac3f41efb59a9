"""Configuration of the simulated worlds: arms, targets, obstacles, platform."""

from __future__ import annotations

from dataclasses import dataclass

from multipick.configuration import check_range


@dataclass
class SceneConfig:
    """How each world's scene is sampled and moved (SPEC §3)."""

    # Obstacles
    num_obstacles: int = 6
    """Padded maximum number of obstacles per world (K)."""
    min_obstacles: int = 3
    """Fewest obstacles a world is drawn with; each world draws its count in [min_obstacles, num_obstacles]."""
    flexible: bool = False
    """Flexible mode: flexible obstacles (leaves, shoots) may be pushed, paying a penetration penalty."""
    flexible_fraction: float = 0.5
    """Share of obstacles that are flexible in flexible mode (all are rigid otherwise)."""
    obstacle_line_span: tuple[float, float] = (0.25, 0.85)
    """Where obstacle centres lie along the start-tool → target line, as fractions of its length."""
    obstacle_spread: float = 0.08
    """Largest offset of an obstacle centre from that line (m)."""
    rigid_radius: tuple[float, float] = (0.008, 0.02)
    """Half-width range of rigid obstacles (canes, wires, posts) across their long axis (m)."""
    rigid_half_length: tuple[float, float] = (0.04, 0.12)
    """Half-length range of rigid obstacles along their long axis (m)."""
    leaf_half_width: tuple[float, float] = (0.025, 0.05)
    """Half-width range of flexible obstacles (leaves) in their plane (m)."""
    leaf_half_thickness: tuple[float, float] = (0.002, 0.006)
    """Half-thickness range of flexible obstacles (m)."""
    target_clearance: float = 0.05
    """Smallest gap between an obstacle and the target (m): an obstacle never contains a target."""
    start_clearance: float = 0.04
    """Smallest gap between an obstacle and the arm in its start pose (m)."""
    goal_clearance: float = 0.005
    """Smallest gap between an obstacle and the arm in its inverse-kinematics pose at the target (m)."""
    obstacle_candidates: int = 3
    """Placements tried per obstacle before its slot is left empty."""

    # Grapes
    num_bunches: int = 1
    """Bunches per episode, each with a stem cutting point and a hold point below it."""
    hold_drop: float = 0.08
    """How far the hold point (where the gripper takes the bunch) lies below the stem cutting point (m)."""
    bunch_radius: float = 0.03
    """Radius of a bunch's capsule (m)."""
    bunch_length: float = 0.06
    """Length of a bunch's capsule, hanging down from the hold point (m)."""
    bunch_spacing: float = 0.1
    """Smallest distance between the stems of two bunches of one episode (m)."""
    arm_clearance: float = 0.02
    """Smallest gap between the picker's pose at a stem and the collector's pose at its hold point (m)."""
    cutter_approach_deg: tuple[float, float] = (-90.0, 20.0)
    """With two arms, the elevation range of the picker's last link at a stem (deg; −90 comes straight down)."""
    gripper_approach_deg: tuple[float, float] = (-20.0, 90.0)
    """With two arms, the elevation range of the collector's last link at a hold point (deg; 90 comes straight up)."""

    # Targets
    target_radius: tuple[float, float] = (0.25, 0.55)
    """Range of the target's distance from the sector origin: the shoulder, or the mid-point of both shoulders (m)."""
    target_azimuth_deg: float = 60.0
    """Largest target azimuth either side of the arm's forward axis (deg)."""
    target_elevation_deg: tuple[float, float] = (-30.0, 40.0)
    """Range of the target's elevation seen from the shoulder (deg)."""
    min_target_distance: float = 0.15
    """Smallest distance between the start tool point and the target (m)."""
    target_candidates: int = 4
    """Target points drawn per reset; the first one inverse kinematics reaches is kept."""

    # Grid collection box (used when a task has a collector)
    grid_rows: int = 3
    """Rows of cells in the collection box."""
    grid_cols: int = 3
    """Columns of cells in the collection box."""
    cell_size: float = 0.08
    """Side of a square cell (m)."""
    box_centre: tuple[float, float] = (0.1, -0.7)
    """Centre of the collection box on the deck, x and y (m)."""
    box_top_z: float = -0.3
    """Height of the box's rim (m); the box is solid from the deck up to it."""
    place_height: float = 0.12
    """Height above the rim of the point where the gripper releases a bunch into its cell (m)."""
    fixture_clearance: float = 0.01
    """Smallest gap between a target pose (at a stem, hold point or cell) and the deck or the box (m)."""

    # Platform and motion
    ground_z: float = -0.35
    """Height of the platform deck, the ground plane for collisions (m)."""
    action_step_deg: float = 2.0
    """Largest joint move per step (deg); actions in [-1, 1] scale to it."""

    def validate(self) -> None:
        """Raises ``ValueError`` naming the first bad field."""
        check_range("num_obstacles", self.num_obstacles, 0, 64)
        check_range("min_obstacles", self.min_obstacles, 0, self.num_obstacles)
        check_range("flexible_fraction", self.flexible_fraction, 0.0, 1.0)
        check_range("obstacle_spread", self.obstacle_spread, 0.0)
        check_range("obstacle_candidates", self.obstacle_candidates, 1, 64)
        check_range("target_candidates", self.target_candidates, 1, 256)
        check_range("target_azimuth_deg", self.target_azimuth_deg, 0.0, 180.0)
        check_range("action_step_deg", self.action_step_deg, 0.0, 45.0, open_low=True)
        check_range("num_bunches", self.num_bunches, 1, 64)
        check_range("grid_rows", self.grid_rows, 1, 64)
        check_range("grid_cols", self.grid_cols, 1, 64)
        for name in ("cell_size", "bunch_radius", "bunch_length"):
            check_range(name, getattr(self, name), 0.0, open_low=True)
        for name in ("hold_drop", "bunch_spacing", "arm_clearance", "place_height", "fixture_clearance"):
            check_range(name, getattr(self, name), 0.0)
        if self.box_top_z <= self.ground_z:
            raise ValueError(f"box_top_z={self.box_top_z!r} must lie above the deck (ground_z={self.ground_z!r})")
        for name in ("target_clearance", "start_clearance", "goal_clearance", "min_target_distance"):
            check_range(name, getattr(self, name), 0.0)
        for name in (
            "obstacle_line_span",
            "rigid_radius",
            "rigid_half_length",
            "leaf_half_width",
            "leaf_half_thickness",
            "target_radius",
            "target_elevation_deg",
            "cutter_approach_deg",
            "gripper_approach_deg",
        ):
            low, high = getattr(self, name)
            if low > high:
                raise ValueError(f"{name}={(low, high)!r} must be an increasing (low, high) pair")
        check_range("obstacle_line_span", self.obstacle_line_span[0], 0.0, 1.0)
        check_range("obstacle_line_span", self.obstacle_line_span[1], 0.0, 1.0)
        check_range("rigid_radius", self.rigid_radius[0], 0.0, open_low=True)
        check_range("leaf_half_thickness", self.leaf_half_thickness[0], 0.0, open_low=True)
        check_range("target_radius", self.target_radius[0], 0.0, open_low=True)
