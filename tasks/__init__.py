"""Task definitions, one file each, selected by name."""

from __future__ import annotations

from multipick.configuration import with_overrides
from multipick.env.task import Task
from tasks.collect import CollectTask
from tasks.dual import DualTask
from tasks.pick import PickTask

TASKS: dict[str, type[Task]] = {"dual": DualTask, "pick": PickTask, "collect": CollectTask}
"""Every task by name."""


def make_task(name: str, **overrides) -> Task:
    """The task ``name`` with its config fields overridden by name.

    Raises:
        ValueError: for an unknown task, an unknown field or a bad value.
    """
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; available tasks: {', '.join(sorted(TASKS))}")
    task_class = TASKS[name]
    config = with_overrides(task_class.config_class(), **overrides)
    return task_class(config)
