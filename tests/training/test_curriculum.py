"""The obstacle curriculum: when the limit rises, where it stops, how it resumes."""

import math

import pytest

from multipick.training.curriculum import ObstacleCurriculum


def test_the_limit_rises_one_slot_at_a_time_once_episodes_started_under_it_succeed():
    curriculum = ObstacleCurriculum.for_episodes(full=2, start=0, success=0.5, max_steps=600, steps_per_iteration=32)
    assert curriculum.hold == 19  # 600 steps take 19 iterations of 32
    rises = [curriculum.update(0.9) for _ in range(19)]
    assert rises == [False] * 18 + [True] and curriculum.limit == 1
    assert not any(curriculum.update(rate) for rate in [0.9] * 18)  # the episodes under way started before the rise
    assert not curriculum.update(0.4) and not curriculum.update(math.nan)  # too few successes, or no episode ended
    assert curriculum.update(0.5) and curriculum.limit == 2 and curriculum.done
    assert not any(curriculum.update(1.0) for _ in range(40)) and curriculum.limit == 2


def test_a_resumed_curriculum_goes_on_where_it_was():
    curriculum = ObstacleCurriculum.for_episodes(full=6, start=1, success=0.3, max_steps=10, steps_per_iteration=4)
    for _ in range(5):
        curriculum.update(1.0)
    resumed = ObstacleCurriculum.for_episodes(full=6, start=1, success=0.3, max_steps=10, steps_per_iteration=4)
    resumed.restore(curriculum.state())
    assert (resumed.limit, resumed.since) == (curriculum.limit, curriculum.since) == (2, 2)
    assert [resumed.update(1.0) for _ in range(3)] == [curriculum.update(1.0) for _ in range(3)]


@pytest.mark.parametrize(
    ("start", "success", "message"),
    [(7, 0.5, "curriculum_obstacles=7 is out of range; allowed: >= 0 and <= 6"), (-1, 0.5, "curriculum_obstacles=-1"),
     (0, 0.0, "curriculum_success=0.0 is out of range"), (0, 1.5, "curriculum_success=1.5")],
)  # fmt: skip
def test_a_start_past_the_tasks_slots_or_a_success_outside_0_1_is_refused(start, success, message):
    with pytest.raises(ValueError, match=message):
        ObstacleCurriculum.for_episodes(full=6, start=start, success=success, max_steps=600, steps_per_iteration=32)
