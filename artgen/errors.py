"""artgen's own errors: each says what is wrong and where (the file, the element).

The command prints them as one line and exits with their `exit_code`: 2 for input
that cannot be used, 3 for a machine that cannot do the work (a full disk, a folder
another build holds). Anything else that escapes is a bug and shows its traceback.
"""
from __future__ import annotations

import errno
from pathlib import Path


class ArtgenError(Exception):
    """Base class of artgen's own errors."""

    exit_code = 2


class AssetError(ArtgenError):
    """An asset (URDF, mesh, spec) that cannot be used, with where the problem is.

    `path` is the file, `element` a short description of the element (for example
    ``<joint name="joint_0">``), `line` the source line when known.
    """

    def __init__(self, path: str | Path, problem: str, element: str | None = None,
                 line: int | None = None):
        self.path = str(path)
        self.problem = problem
        self.element = element
        self.line = line
        where = self.path + (f":{line}" if line else "")
        what = f" {element}:" if element else ""
        super().__init__(f"{where}:{what} {problem}")


class SpecError(ArtgenError):
    """A declarative spec or recipe with a bad field; names the file and the field."""

    def __init__(self, path: str | Path, field: str, problem: str):
        self.path = str(path)
        self.field = field
        self.problem = problem
        super().__init__(f"{path}: field '{field}': {problem}")


class DataError(ArtgenError):
    """A build folder, shard, sample or weights file that cannot be used; names the
    file and why."""


class UsageError(ArtgenError):
    """A request that cannot be carried out as asked: a joint the object does not
    have, options that contradict each other, a target the model cannot draw."""


class HelperLost(ArtgenError):
    """A helper process (xatlas's, Blender's) died or hung on a piece of work: the
    machine's trouble, not the input's, so a rerun of the build tries that work again."""


class BuildError(ArtgenError):
    """A build that cannot go on as asked: another recipe's folder, a folder that is not
    a build, an executor left without workers."""


class StorageError(ArtgenError):
    """The machine cannot store what is written: no space left, a quota, a read-only
    or unwritable folder. Not the fault of the data being written: a build stops, records
    nothing as failed, and a rerun once the cause is gone finishes the work."""

    exit_code = 3


class MemoryShort(StorageError):
    """The machine a worker renders on cannot hold a variant's views in memory: as with
    a full disk, the build stops before anything is allocated, records nothing as
    failed, and a rerun on workers with more memory finishes the work."""


#: errno values that mean "this machine cannot store it", not "this input is bad"
STORAGE_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM}
_MESSAGES = {errno.ENOSPC: "no space left on device", errno.EDQUOT: "disk quota exceeded",
             errno.EROFS: "read-only file system", errno.EACCES: "permission denied",
             errno.EPERM: "permission denied"}


def storage_error(exc: BaseException, folder: str | Path | None = None) -> StorageError | None:
    """The StorageError an OSError stands for, or None. Space and quota errors count
    anywhere (a full scratch disk stops a render too); permission and read-only errors
    only on `folder` (the output; elsewhere they are a problem of the input)."""
    if isinstance(exc, StorageError):
        return exc
    if not isinstance(exc, OSError) or exc.errno not in STORAGE_ERRNOS:
        return None
    where = exc.filename or folder
    if exc.errno not in (errno.ENOSPC, errno.EDQUOT):
        if folder is None or where is None:
            return None
        inside = Path(where).resolve().is_relative_to(Path(folder).resolve())
        if not inside:
            return None
    shown = folder if folder is not None else where
    return StorageError(f"{_MESSAGES[exc.errno]}: {shown}"
                        + (f" (writing {exc.filename})" if exc.filename and
                           str(exc.filename) != str(shown) else ""))


class FolderBusy(ArtgenError):
    """A folder another process is writing (a build holds its output folder's lock)."""

    exit_code = 3


class Terminated(KeyboardInterrupt):
    """SIGTERM (``timeout``, Slurm, Kubernetes) taken as Ctrl-C is: whatever a command
    holds (a build's lease, its workers) is given back on the way out."""
