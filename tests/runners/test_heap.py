import os
import platform
import subprocess
import sys

import pytest

from runners.heap import keep_freed_memory

# Steps of an eager dual world batch, the page faults of each counted before and after the call
FAULTS = """
import resource, torch, multipick
from runners.heap import keep_freed_memory
env = multipick.make_vec_env("dual", num_envs=1024, seed=0)
generator = torch.Generator().manual_seed(0)
def faults_per_step(steps):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(steps):
        env.step({agent: torch.rand(1024, env.action_dim, generator=generator) * 2 - 1 for agent in env.agents})
    return (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / steps
faults_per_step(3)
default = faults_per_step(5)
environ = {}
applied = keep_freed_memory(environ)
faults_per_step(5)  # the heap grows once to hold a step's tensors
# the fewest of three windows: a window where a scene draw grows the heap once more still faults
print(default, min(faults_per_step(10) for _ in range(3)), applied, sorted(environ))
"""


def test_the_users_own_malloc_settings_are_left_alone():
    for environ in (
        {"MALLOC_MMAP_THRESHOLD_": "131072"},
        {"MALLOC_TRIM_THRESHOLD_": "0"},
        {"GLIBC_TUNABLES": "glibc.malloc.mmap_threshold=131072"},
    ):
        before = dict(environ)
        assert keep_freed_memory(environ) is False
        assert environ == before


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="the settings are glibc's")
def test_a_step_stops_faulting_in_fresh_pages_and_children_inherit_the_settings():
    env = {key: value for key, value in os.environ.items() if not key.startswith("MALLOC_") and key != "GLIBC_TUNABLES"}
    done = subprocess.run([sys.executable, "-c", FAULTS], capture_output=True, text=True, timeout=120, env=env)
    assert done.returncode == 0, done.stderr
    default, kept, applied, names = done.stdout.strip().split(" ", 3)
    assert float(default) > 500  # glibc's defaults: fresh mapped pages at every step
    assert float(kept) < 100  # 0–15 here: none in steady state
    assert applied == "True" and names == str(["MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_"])

