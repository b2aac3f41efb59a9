"""The cache key of an ahead-of-time kernel names what it computes (no compile: export only)."""

import torch

from multipick.world.ahead_of_time import _program_key, _RowFunction, cache_folder


def _key(function, rows):
    rows_dim = torch.export.Dim("rows", min=2)
    program = torch.export.export(_RowFunction(function), rows, dynamic_shapes=(tuple({0: rows_dim} for _ in rows),))
    return _program_key(program)


def test_the_key_changes_with_the_function_its_constants_and_its_shapes():
    scale, same, other = torch.tensor([1.0, 2.0, 3.0]), torch.tensor([1.0, 2.0, 3.0]), torch.tensor([1.0, 2.0, 4.0])
    rows = (torch.zeros(2, 3),)
    key = _key(lambda x: x * scale, rows)
    assert _key(lambda x: x * same, (torch.ones(5, 3),)) == key  # the same values, other example rows
    assert _key(lambda x: x * other, rows) != key
    assert _key(lambda x: x + scale, rows) != key
    assert _key(lambda x: x * scale[:2], (torch.zeros(2, 2),)) != key


def test_the_cache_folder_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("MULTIPICK_CACHE", str(tmp_path))
    assert cache_folder() == tmp_path / "kernels"
    monkeypatch.delenv("MULTIPICK_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_folder() == tmp_path / "xdg" / "multipick" / "kernels"
