"""xatlas runs in a helper process (artgen.unwrap): its results are xatlas's own, and
a helper that hangs in xatlas::Destroy (a race in xatlas's thread pool) or dies costs
one helper, never a result or the caller."""
import signal
import sys

import numpy as np
import pytest
import trimesh
import xatlas

from artgen.errors import ArtgenError
from artgen.unwrap import Unwrapper

# artgen's own helper, stopped (SIGSTOP) once an atlas is destroyed and before it says
# it is ready: to the caller, a helper hung in xatlas::Destroy.
STOPS_BEFORE_READY = """
import os, signal, sys
from multiprocessing.connection import Connection
from artgen.unwrap import serve

class StopsBeforeReady(Connection):
    def send(self, obj):
        if isinstance(obj, str):
            os.kill(os.getpid(), signal.SIGSTOP)
        super().send(obj)

serve(StopsBeforeReady(int(sys.argv[1])))
"""

def _in_process(mesh):
    return xatlas.parametrize(mesh.vertices.astype(np.float32), mesh.faces.astype(np.uint32))


def test_the_helper_gives_xatlas_results_and_is_reused():
    unwrap = Unwrapper()
    try:
        pids = []
        for mesh in (trimesh.creation.box(), trimesh.creation.icosphere(3),
                     trimesh.creation.cylinder(0.3, 1.0, sections=40)):
            got = unwrap(mesh.vertices, mesh.faces)
            for ours, theirs in zip(got, _in_process(mesh)):
                np.testing.assert_array_equal(ours, theirs)
            pids.append(unwrap.proc.pid)
        assert len(set(pids)) == 1 and unwrap.replaced == 0
    finally:
        unwrap.close()


def test_a_helper_hung_before_destroy_is_replaced_and_its_result_kept(tmp_path):
    script = tmp_path / "helper.py"
    script.write_text(STOPS_BEFORE_READY)
    unwrap = Unwrapper(destroy_s=1.0, helper=[sys.executable, str(script)])
    mesh = trimesh.creation.icosphere(2)
    try:
        for calls in (1, 2):
            got = unwrap(mesh.vertices, mesh.faces)
            for ours, theirs in zip(got, _in_process(mesh)):
                np.testing.assert_array_equal(ours, theirs)
            assert unwrap.replaced == calls and unwrap.proc is None
    finally:
        unwrap.close()


def test_a_helper_killed_between_unwraps_is_restarted_and_a_crash_is_named():
    unwrap = Unwrapper()
    mesh = trimesh.creation.box()
    try:
        unwrap(mesh.vertices, mesh.faces)
        first = unwrap.proc
        first.send_signal(signal.SIGKILL)
        first.wait()
        got = unwrap(mesh.vertices, mesh.faces)
        np.testing.assert_array_equal(got[2], _in_process(mesh)[2])
        assert unwrap.proc.pid != first.pid
        # a helper that dies while unwrapping: a one-line error with the mesh and exit code
        unwrap.helper = [sys.executable, "-c", "import sys; sys.exit(3)"]
        unwrap.close()
        with pytest.raises(ArtgenError,
                           match=r"xatlas died unwrapping a mesh of 12 faces \(helper exit 3\)"):
            unwrap(mesh.vertices, mesh.faces)
    finally:
        unwrap.close()


def test_the_helper_imports_this_artgen_not_a_folder_of_that_name_in_the_cwd(
        tmp_path, monkeypatch):
    (tmp_path / "artgen").mkdir()
    (tmp_path / "artgen" / "__init__.py").write_text("raise SystemExit('a stranger')\n")
    monkeypatch.chdir(tmp_path)
    unwrap = Unwrapper()
    mesh = trimesh.creation.box()
    try:
        np.testing.assert_array_equal(unwrap(mesh.vertices, mesh.faces)[2],
                                      _in_process(mesh)[2])
    finally:
        unwrap.close()


def _gone(pid: int, within_s: float = 10.0) -> bool:
    """True once `pid` is no process (nor a zombie) any more."""
    import os
    import time
    end = time.monotonic() + within_s
    while time.monotonic() < end:
        try:
            with open(f"/proc/{pid}/stat") as f:
                if f.read().split(")")[-1].split()[0] == "Z":
                    return True
        except FileNotFoundError:
            return True
        time.sleep(0.05)
    return not os.path.exists(f"/proc/{pid}")


def test_a_helper_that_spins_on_a_mesh_is_stopped_and_named():
    """xatlas spun for good on a mesh with coordinates of 1e38: the caller waits
    `unwrap_s`, no longer, the helper is killed and the error names xatlas and the mesh."""
    spins = [sys.executable, "-c", "import time\nwhile True: time.sleep(1)"]
    unwrap = Unwrapper(helper=spins, unwrap_s=1.0)
    mesh = trimesh.creation.box()
    with pytest.raises(ArtgenError, match=r"xatlas did not unwrap a mesh of 12 faces "
                       r"\(coordinates up to 0\.5\) in 1 s"):
        unwrap(mesh.vertices, mesh.faces)
    assert unwrap.proc is None
    unwrap.close()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="parent-death signal")
def test_a_busy_helper_dies_with_the_process_that_started_it():
    """A helper busy in xatlas (here: spinning after artgen's own death wish) when its
    parent is killed does not live on at 100% CPU, parented to init."""
    import subprocess
    parent = subprocess.Popen([sys.executable, "-c", """
import os, sys, threading, time, trimesh
from artgen.unwrap import Unwrapper
spin = [sys.executable, "-c",
        "from artgen.unwrap import die_with_parent\\ndie_with_parent()\\nwhile True: pass"]
u = Unwrapper(helper=spin)
m = trimesh.creation.box()
threading.Thread(target=u, args=(m.vertices, m.faces), daemon=True).start()
while u.proc is None:
    time.sleep(0.01)
time.sleep(0.5)
print(u.proc.pid, flush=True)
os.kill(os.getpid(), 9)
"""], stdout=subprocess.PIPE, text=True)
    helper = int(parent.stdout.readline())
    parent.wait()
    assert parent.returncode == -signal.SIGKILL
    assert _gone(helper), "the xatlas helper outlived its parent"
