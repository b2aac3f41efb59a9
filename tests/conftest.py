"""Settings of every test process: threads per test worker, idle threads that sleep, the longest
test files first."""

import os

# The test workers and the training processes they launch share the machine's cores. An idle
# OpenMP thread then sleeps instead of spinning for the next parallel region (libgomp spins by
# default), which would take a core from another process: the files that launch training
# processes needed a tenth less CPU time with it, the whole suite a fifth less in one run. Set
# before torch loads libgomp, which reads it once; launched processes inherit it.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import torch  # noqa: E402

# Test workers share the machine's cores (``pytest -n``): each computes on its share of them.
_workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
if _workers > 1:
    torch.set_num_threads(max(1, (os.cpu_count() or 1) // _workers))


def pytest_collection_modifyitems(config, items):
    """Moves the files marked ``long`` (compiling, launching worker processes) to the front, so that
    parallel test workers start them first instead of one worker finishing them alone at the end
    (``--no-loadscope-reorder`` in pyproject.toml keeps pytest-xdist from reordering the files by
    their number of tests, which put the one-test ``test_compiled.py`` last)."""
    items.sort(key=lambda item: item.get_closest_marker("long") is None)  # stable: each file stays together
