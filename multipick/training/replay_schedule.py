"""When a run starts to replay the scenes its worlds fail: from the first iteration, or once it succeeds.

``replay_failed`` plays a failed scene again, up to ``times`` in a row, so that the few scenes a good
policy still fails come back more often. Early in a ``dual`` run nearly every scene fails, so from
the first iteration most of them are played four times and the run learns to reach later. With
``from_success`` the replays begin only once the training success rate reaches it, and stay on
from then (the rate falls when the hard scenes come back, which is their point). The switch is
decided on the rate summed over every worker, so the workers switch together, and it travels in
the checkpoint, so a resumed run goes on replaying.
"""

from __future__ import annotations

from dataclasses import dataclass

from multipick.configuration import check_range


@dataclass
class ReplaySchedule:
    """Whether the training worlds replay their failed scenes, iteration by iteration."""

    times: int
    """Replays of a failed scene in a row once the schedule has started (``replay_failed``)."""
    from_success: float
    """Training success rate at which the replays start, in (0, 1]."""
    started: bool = False
    """Whether the rate has reached ``from_success`` yet."""

    def __post_init__(self):
        check_range("replay_failed", self.times, 1)
        check_range("replay_failed_from_success", self.from_success, 0.0, 1.0, open_low=True)

    @property
    def replays(self) -> int:
        """Replays of a failed scene now: ``times`` once started, 0 before."""
        return self.times if self.started else 0

    def update(self, success_rate: float) -> bool:
        """Takes an iteration's training success rate; True when the replays start now."""
        if self.started or not success_rate >= self.from_success:
            return False
        self.started = True
        return True

    def state(self) -> dict:
        """What a checkpoint keeps."""
        return {"started": self.started}

    def restore(self, state: dict) -> None:
        """Goes on from a checkpoint's :meth:`state`."""
        self.started = bool(state["started"])
