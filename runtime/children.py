"""Child processes that never outlive the process that started them (simulators, SITL)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys


def die_with_parent(new_group: bool = False):
    """A ``preexec_fn`` that has the kernel SIGTERM the child when the thread that started it
    dies — even by SIGKILL — so no simulator or SITL outlives a crashed runtime, test or
    bench (Linux ``PR_SET_PDEATHSIG``); ``new_group`` also puts the child in a process group
    of its own, so the whole group can be stopped. The libc function is looked up here, in
    the parent: the child only calls it. None where there is nothing to do."""
    prctl = None
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            prctl = ctypes.CDLL(None, use_errno=True).prctl
        except (OSError, AttributeError):
            prctl = None
    if prctl is None and not new_group:
        return None
    pr_set_pdeathsig = 1

    def hook():
        if new_group:
            os.setpgid(0, 0)
        if prctl is not None:
            prctl(pr_set_pdeathsig, int(signal.SIGTERM))
    return hook


def stop_process(proc: subprocess.Popen | None, timeout_s: float = 5.0) -> None:
    """SIGINT, then SIGKILL if it has not ended within ``timeout_s``; always reaped."""
    if proc is None or proc.poll() is not None:
        return
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
