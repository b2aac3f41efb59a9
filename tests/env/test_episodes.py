"""Side-by-side episodes: deciding only for the worlds still playing changes no outcome."""

import torch

import multipick
from multipick.env.episodes import run_episodes


def row_wise_actor(seen_rows: list[int]):
    """Full-speed joint moves that depend on each row's observation only; records the rows it was asked for."""

    def act(obs, env_ids=None):
        rows = obs["picker"]
        seen_rows.append(rows.shape[0])
        return {"picker": torch.sin(13 * rows[:, :4].sum(-1, keepdim=True) + torch.arange(4)).sign()}

    return act


def test_acting_on_running_worlds_only_gives_the_same_episodes_with_fewer_decisions():
    results, seen = [], []
    for act_on_running in (False, True):
        env = multipick.make_vec_env("pick", num_envs=6, seed=4, max_steps=60)
        env.autoreset = False
        rows: list[int] = []
        results.append(run_episodes(env, row_wise_actor(rows), act_on_running=act_on_running))
        seen.append(rows)
    every, running = seen
    assert set(every) == {6}
    assert running[0] == 6 and min(running) < 6 and len(running) == len(every)  # a world ended early, then stood by
    for key, value in results[0].stats["picker"].items():
        assert torch.equal(value, results[1].stats["picker"][key]), key
    assert results[0].steps_taken == results[1].steps_taken
