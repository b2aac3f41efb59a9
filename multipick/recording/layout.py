"""Where everything goes in a recording: entity paths, timelines, colours and the default blueprint.

A recording holds one or more *world roots*; every recorded episode lives under one root:

- training: ``/worker-<rank>/world-<w>`` for each sampled world ``w`` of each worker, the roots laid
  side by side in the 3-D view; evaluation and play: the root ``/`` (episodes one after another).

Under a root ``R``:

==================================  ==================================================  ============
entity                              what                                                when
==================================  ==================================================  ============
``R/scene/deck``, ``R/scene/box``   the platform's deck and the grid collection box      static
``R/scene/cells``                   the box's cells (placement points), labelled         static
``R/scene/obstacles``               ``Boxes3D`` with rotations, brown rigid, green       per episode
                                    flexible, pale grey harmless (not yet solid under
                                    a training curriculum)
``R/scene/stems``, ``…/holds``      stem cutting points and hold points                  per episode
``R/scene/bunches``                 the bunches, coloured hanging / carried / placed     per step
``R/arms/<agent>/links``            the arm's chain through its joint origins            per step
``R/arms/<agent>/capsules``         its collision capsules                               per step
``R/arms/<agent>/target``           the target the step was rewarded against             per step
``R/arms/<agent>/trail``            the tool's whole path in the episode                 per episode
``R/reward/<agent>/<term>``         each reward term, and ``total``                      per step
``R/action/<agent>``                the clipped action, one value per joint              per step
``R/episode``                       stream seed, stream episode, world row, iteration    frame 0
``R/episode/outcome``               a text line: outcome, steps, bunches placed          last frame
``R/episode/result``                the environment's episode sums                       last frame
==================================  ==================================================  ============

``<prefix>/run`` (``/worker-<rank>/run``, or ``/run``) holds the source's task, overrides and
settings as static values, and ``/training/...`` the curves of a run on the ``iteration`` timeline.

Timelines: ``step`` counts the source's steps (a training worker's env steps since the run began;
for evaluation, the recorded episodes one after another), ``episode`` numbers the recorded
episodes of a root, ``iteration`` is the training iteration.
"""

from __future__ import annotations

import rerun.blueprint as rrb

STEP, EPISODE, ITERATION = "step", "episode", "iteration"
"""Timeline names."""

# Colours (RGB)
RIGID_COLOUR = (125, 88, 60)  # canes, wires, posts
FLEXIBLE_COLOUR = (80, 170, 80)  # leaves, shoots
HARMLESS_COLOUR = (160, 160, 160, 90)  # RGBA: an obstacle a training curriculum has not made solid yet
DECK_COLOUR = (150, 150, 150)
BOX_COLOUR = (190, 160, 110)
BUNCH_COLOURS = {"hanging": (120, 50, 150), "carried": (200, 80, 230), "placed": (80, 40, 100)}
AGENT_COLOURS = {"picker": (235, 140, 30), "collector": (40, 120, 220)}
OTHER_AGENT_COLOUR = (200, 200, 60)
# Training worlds are shown this far apart in the 3-D view (m).
WORLD_SPACING = 2.0
# Where the 3-D view's camera starts, and what it looks at (m).
EYE_POSITION = (1.1, -1.5, 0.5)
EYE_TARGET = (0.05, -0.25, -0.15)


def world_root(rank: int | None, world: int | None) -> str:
    """The root of a recorded world: ``/worker-<rank>/world-<w>`` in training, ``""`` (the root ``/``) otherwise."""
    if rank is None:
        return ""
    return f"/worker-{rank}/world-{world}"


def run_prefix(rank: int | None) -> str:
    """Where a source's ``run`` entity lives: ``/worker-<rank>`` in training, ``""`` otherwise."""
    return "" if rank is None else f"/worker-{rank}"


def obstacle_styles(flexible, solid) -> tuple[list[tuple[int, ...]], list[str]]:
    """Colour and label of each obstacle of an episode: rigid, flexible, or harmless where ``solid``
    (``(K',)`` bool, or None: every obstacle solid) says a training curriculum made it so."""
    colours, labels = [], []
    for k, is_flexible in enumerate(flexible):
        if solid is not None and not solid[k]:
            colours.append(HARMLESS_COLOUR)
            labels.append("harmless")
        else:
            colours.append(FLEXIBLE_COLOUR if is_flexible else RIGID_COLOUR)
            labels.append("flexible" if is_flexible else "rigid")
    return colours, labels


def agent_colour(agent: str) -> tuple[int, int, int]:
    """The colour an agent is drawn in."""
    return AGENT_COLOURS.get(agent, OTHER_AGENT_COLOUR)


def default_blueprint(root: str, agents: tuple[str, ...], training: bool) -> rrb.Blueprint:
    """The viewer's opening layout: the 3-D scene beside the reward terms of each agent of ``root``
    (and the training curves when the recording comes from training)."""
    plots = [rrb.TimeSeriesView(origin=f"{root}/reward/{agent}", name=f"{agent} reward terms") for agent in agents]
    plots.append(rrb.TimeSeriesView(origin=f"{root}/action", name="actions"))
    if training:
        plots.append(rrb.TimeSeriesView(origin="/training", name="training curves"))
    eye = rrb.archetypes.EyeControls3D(position=EYE_POSITION, look_target=EYE_TARGET, eye_up=(0.0, 0.0, 1.0))
    scene = rrb.Spatial3DView(origin="/", name="worlds", eye_controls=eye)
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(scene, rrb.TextLogView(origin="/", name="outcomes"), row_shares=[4, 1]),
            rrb.Vertical(*plots),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )
