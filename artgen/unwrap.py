"""UV unwrapping with xatlas, in a helper process.

xatlas's thread pool can miss its shutdown wake-up: ``xatlas::Destroy`` sets the flag
and notifies its worker without the worker's lock, and a worker that was just about
to wait then sleeps for good while Destroy joins it (xatlas-python issue 16; a build
worker hung so here). So the unwrap runs in a helper process that sends each result
before it destroys the atlas, then reports that it is ready again. A helper that does
not report within `destroy_s` is hung there: it is killed and the next unwrap starts
a new one, and no result is lost. The caller never waits on xatlas's shutdown, nor
longer than `unwrap_s` on one mesh (xatlas can spin for good on a degenerate one): the
helper is then killed and the failure names xatlas and the mesh. The helper dies with
the process that started it (Linux's parent-death signal), so none outlives a build.

    python -m artgen.unwrap FD      # the helper itself (started by `Unwrapper`)
"""
from __future__ import annotations

import atexit
import os
import socket
import subprocess
import sys
import threading
from multiprocessing.connection import Connection

import numpy as np

from artgen.errors import HelperLost

DESTROY_S = 10.0     # xatlas::Destroy takes milliseconds; past this the helper is hung
UNWRAP_S = 600.0     # one mesh's unwrap (a 500k-face part takes about a minute)
READY = "ready"


class Unwrapper:
    """(vmapping, faces, uvs) of xatlas for a mesh, from a long-lived helper (the
    command `helper`, given the helper's end of a socket pair as its last argument)."""

    def __init__(self, destroy_s: float = DESTROY_S, helper: list[str] | None = None,
                 unwrap_s: float = UNWRAP_S):
        self.destroy_s, self.unwrap_s = destroy_s, unwrap_s
        # -P: the helper imports the artgen this process runs, never a folder of the
        # same name in the working directory
        self.helper = helper or [sys.executable, "-P", "-m", "artgen.unwrap"]
        self.proc: subprocess.Popen | None = None
        self.conn: Connection | None = None
        self.replaced = 0                 # helpers killed after hanging in Destroy
        self._lock = threading.Lock()     # one request at a time on the connection
        atexit.register(self.close)       # no helper outlives its process

    def _start(self) -> None:
        ours, theirs = socket.socketpair()
        self.proc = subprocess.Popen([*self.helper, str(theirs.fileno())],
                                     pass_fds=(theirs.fileno(),), stdin=subprocess.DEVNULL)
        theirs.close()
        self.conn = Connection(ours.detach())

    def _kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        if self.conn is not None:
            self.conn.close()
        self.proc = self.conn = None

    def __call__(self, vertices: np.ndarray, faces: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        with self._lock:
            return self._unwrap(vertices, faces)

    def _unwrap(self, vertices, faces):
        if self.proc is None or self.proc.poll() is not None:
            self._kill()
            self._start()
        try:
            self.conn.send((np.asarray(vertices, np.float32), np.asarray(faces, np.uint32)))
            if not self.conn.poll(self.unwrap_s):
                self._kill()
                extent = float(np.abs(np.asarray(vertices)).max(initial=0))
                raise HelperLost(f"xatlas did not unwrap a mesh of {len(faces)} faces "
                                  f"(coordinates up to {extent:.3g}) in {self.unwrap_s:g} s; "
                                  "its helper was stopped")
            result = self.conn.recv()
        except (EOFError, OSError) as exc:
            proc = self.proc
            self._kill()
            code = proc.returncode
            raise HelperLost(f"xatlas died unwrapping a mesh of {len(faces)} faces "
                              f"(helper exit {code})") from exc
        try:
            ready = self.conn.poll(self.destroy_s) and self.conn.recv() == READY
        except (EOFError, OSError):
            ready = False
        if not ready:                     # hung (or died) in xatlas::Destroy: the result
            self.replaced += 1            # is whole, the next unwrap starts a new helper
            self._kill()
        return result

    def close(self) -> None:
        self._kill()


def die_with_parent() -> None:
    """Ask Linux to kill this process when its parent dies (elsewhere: nothing)."""
    if sys.platform.startswith("linux"):
        import ctypes
        import signal
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL)             # PR_SET_PDEATHSIG
        if os.getppid() == 1:                     # the parent died before the call
            os._exit(1)


def serve(conn: Connection) -> None:
    """The helper: unwrap each mesh sent until the connection closes."""
    import xatlas
    while True:
        try:
            vertices, faces = conn.recv()
        except EOFError:
            return
        atlas = xatlas.Atlas()
        atlas.add_mesh(vertices, faces)
        atlas.generate()
        conn.send(atlas[0])
        del atlas                         # xatlas::Destroy, where a hang would be
        conn.send(READY)


if __name__ == "__main__":
    die_with_parent()
    serve(Connection(int(sys.argv[1])))
