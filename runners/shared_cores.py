"""Sharing a small machine's cores with another multipick process that is already running.

Every multipick process runs its kernels on all the cores, and by default their threads spin while
they wait for each other. Two such processes at once on two cores run 20–30 times slower than
either alone (docs/measured.md, *Two processes on the two cores*). So a command started while
another multipick process runs takes one thread that sleeps while it waits, unless the user chose
the thread settings (``OMP_NUM_THREADS`` or ``OMP_WAIT_POLICY``). Both must be set before torch is
imported, which is why the command line calls :func:`share_busy_cores` first.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, MutableMapping

THREAD_SETTINGS = ("OMP_NUM_THREADS", "OMP_WAIT_POLICY")
"""Environment variables that, when set, leave the thread settings to the user."""

LIGHT_COMMANDS = ("replay",)
"""Subcommands that do not count as a busy job: ``replay`` mostly hands recordings to the viewer, which may stay open for hours."""


def is_multipick_command(argv: list[str]) -> bool:
    """Whether a process's command line runs a ``multipick`` command that computes (its script,
    directly or through an interpreter, with any subcommand but those of :data:`LIGHT_COMMANDS`)."""
    if argv and os.path.basename(argv[0]).startswith("python"):
        argv = argv[1:]  # the script run by an interpreter
    subcommand = argv[1] if len(argv) > 1 else None
    return bool(argv) and os.path.basename(argv[0]) == "multipick" and subcommand not in LIGHT_COMMANDS


def share_busy_cores(
    processes: Iterable[tuple[int, list[str]]], own: set[int], environ: MutableMapping[str, str]
) -> str | None:
    """Gives this process one sleeping thread when another multipick process is running.

    Args:
        processes: ``(pid, argv)`` of the processes on the machine.
        own: This process and its ancestors (a launcher and its workers are one job).
        environ: The environment to set ``OMP_NUM_THREADS=1`` and ``OMP_WAIT_POLICY=PASSIVE`` in.

    Returns:
        The one-line notice to print, or None when nothing was changed.
    """
    if any(name in environ for name in THREAD_SETTINGS):
        return None
    others = sorted(pid for pid, argv in processes if pid not in own and is_multipick_command(argv))
    if not others:
        return None
    environ["OMP_NUM_THREADS"] = "1"
    environ["OMP_WAIT_POLICY"] = "PASSIVE"
    return (
        f"multipick: another multipick process is running (pid {others[0]}), so this one uses one thread "
        "that sleeps while it waits (OMP_NUM_THREADS=1, OMP_WAIT_POLICY=PASSIVE); set either to choose"
    )


def running_processes() -> list[tuple[int, list[str]]]:
    """``(pid, argv)`` of every process whose command line can be read (Linux ``/proc``; none elsewhere)."""
    processes = []
    try:
        entries = os.listdir("/proc")
    except OSError:
        return processes
    for entry in entries:
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/cmdline", "rb") as file:
                argv = [part.decode(errors="replace") for part in file.read().split(b"\0") if part]
        except OSError:
            continue
        processes.append((int(entry), argv))
    return processes


def own_processes() -> set[int]:
    """This process's id and its ancestors' (Linux ``/proc``; just this one elsewhere)."""
    own, pid = set(), os.getpid()
    while pid > 1 and pid not in own:
        own.add(pid)
        try:
            with open(f"/proc/{pid}/stat") as file:
                pid = int(file.read().rsplit(")", 1)[1].split()[1])  # the parent's pid follows the state
        except (OSError, ValueError, IndexError):
            break
    return own
