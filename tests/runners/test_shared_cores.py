import os
import subprocess
import sys
import time

from runners.shared_cores import (
    is_multipick_command,
    own_processes,
    running_processes,
    share_busy_cores,
)

TRAINING = (4242, ["/venv/bin/python3.11", "/venv/bin/multipick", "train", "--task", "dual"])
SHELL = (17, ["bash", "-c", "echo multipick"])


def test_a_second_command_takes_one_sleeping_thread_and_says_so():
    environ = {"HOME": "/root"}
    notice = share_busy_cores([TRAINING, SHELL, (99, ["/venv/bin/multipick", "evaluate"])], {99}, environ)
    assert environ["OMP_NUM_THREADS"] == "1" and environ["OMP_WAIT_POLICY"] == "PASSIVE"
    assert "pid 4242" in notice and "\n" not in notice


def test_nothing_changes_when_alone_within_its_own_job_or_when_the_user_chose():
    for processes, own, environ in (
        ([SHELL, (99, ["/venv/bin/multipick", "evaluate"])], {99}, {}),  # no other multipick process
        ([TRAINING], {4242, 99}, {}),  # the launcher of this worker
        ([TRAINING], {99}, {"OMP_NUM_THREADS": "2"}),
        ([TRAINING], {99}, {"OMP_WAIT_POLICY": "ACTIVE"}),
    ):
        before = dict(environ)
        assert share_busy_cores(processes, own, environ) is None
        assert environ == before


def test_the_command_is_recognised_by_its_script_only():
    assert is_multipick_command(["/venv/bin/multipick", "bench"])
    assert is_multipick_command(["python3", "/usr/local/bin/multipick", "train"])
    assert not is_multipick_command(["python", "-m", "pytest", "tests/multipick"])
    assert not is_multipick_command(["vim", "multipick"])  # an argument, not the command
    assert not is_multipick_command(["/venv/bin/multipick", "replay", "logs/run", "--web"])  # no kernels of its own


def test_the_process_table_holds_this_process_and_its_parent():
    pids = {pid for pid, _ in running_processes()}
    own = own_processes()
    assert os.getpid() in own
    if sys.platform.startswith("linux"):
        assert os.getpid() in pids and os.getppid() in own
        child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
        try:
            for _ in range(100):  # its command line is empty until the exec is done
                argv = dict(running_processes()).get(child.pid, [])
                if argv and argv[-1].endswith("sleep(30)"):
                    break
                time.sleep(0.05)
            assert argv[0] == sys.executable and argv[-1].endswith("sleep(30)")
        finally:
            child.kill()
            child.wait()
