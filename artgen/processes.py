"""Child processes that cannot outlive the call that started them.

A generator (Infinigen-Sim's, in its own Python) may hang, or start children of its
own that keep running, or leave a background child holding its output open. So a
command runs in a session of its own with its output going to files (a grandchild
that keeps them open holds nobody up), and when it exits, runs past its time or the
caller is interrupted, the whole session is killed: nothing it started is left.
"""
from __future__ import annotations

import math
import os
import signal
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Finished:
    """What a bounded command did: its exit code (None when it ran past its time),
    and its output, decoded as UTF-8 with undecodable bytes replaced."""
    returncode: int | None
    stdout: str
    stderr: str

    @property
    def timed_out(self) -> bool:
        return self.returncode is None


def check_timeout(timeout_s: float, what: str = "timeout") -> float:
    """`timeout_s` as a float if it is a finite number of seconds > 0, else ValueError
    (a one-line message naming `what`)."""
    try:
        value = float(timeout_s)
    except (TypeError, ValueError):
        raise ValueError(f"{what} {timeout_s!r}: expected seconds, a number > 0") from None
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{what} {timeout_s!r}: expected a finite number of seconds > 0")
    return value


def exits_within(proc: subprocess.Popen, timeout_s: float) -> bool:
    """Whether `proc` exits within `timeout_s` seconds; it is left unreaped, so its pid,
    which is its session's and its group's id, cannot be given to a new process before
    `stop_session` has killed the group (killed after the reaping, the group's id
    could be a stranger's)."""
    deadline = time.monotonic() + timeout_s
    while os.waitid(os.P_PID, proc.pid, os.WEXITED | os.WNOHANG | os.WNOWAIT) is None:
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


def stop_session(proc: subprocess.Popen) -> None:
    """Kill every process of `proc`'s session (it leads it) and reap `proc`."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass                        # the session is gone already
    proc.wait()


def run_bounded(command: list[str], timeout_s: float, cwd: str | Path | None = None,
                env: dict | None = None) -> Finished:
    """Run `command` for at most `timeout_s` seconds (see the module docstring)."""
    timeout_s = check_timeout(timeout_s)
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        proc = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=out, stderr=err,
                                cwd=cwd, env=env, start_new_session=True)
        exited = False
        try:
            exited = exits_within(proc, timeout_s)
        finally:
            stop_session(proc)
        code = proc.returncode if exited else None
        texts = []
        for f in (out, err):
            f.seek(0)
            texts.append(f.read().decode("utf-8", errors="replace"))
    return Finished(code, *texts)
