"""Object storage: a build published at an fsspec URL (``s3://``, ``gs://``, ``az://``,
``memory://``, ...) instead of a local folder.

`Remote` is the few whole-object operations a build needs (read, write, upload,
download, list, an exclusive create for the lock), each a single object PUT or GET, so
on an object store a file appears whole or not at all (a multipart upload appears when
it completes). Credentials are the cloud SDKs' own (environment, profile, instance
role; ``AWS_ENDPOINT_URL`` for an S3 API of your own): never in a recipe or a log.
Whatever stops the storage (a bad URL, no credentials, no such bucket, refused writes)
is a StorageError of one line naming the URL (exit 3). ``file://`` URLs are local
folders (`local_path`), with the local folder's own promises.
"""
from __future__ import annotations

import errno
import functools
import hashlib
import os
import re
import uuid
from pathlib import Path
from urllib.parse import urlparse

from artgen.errors import StorageError, UsageError

#: where a build at a URL keeps its local working copy (bookkeeping, staged variants)
CACHE_ENV = "ARTGEN_CACHE"
_RAISE = object()           # `Remote._call` without a value for a missing object


def is_url(target: str | Path) -> bool:
    """Whether `target` names object storage: it starts with a scheme other than file
    and ``://`` (``pipe:curl http://...`` is a command, not a URL)."""
    m = re.match(r"([A-Za-z][A-Za-z0-9+.-]+)://", str(target))
    return bool(m) and m.group(1).lower() != "file"


def local_path(target: str | Path) -> Path:
    """`target` as a local path (a ``file://`` URL is its path)."""
    text = str(target)
    if text.startswith("file://"):
        return Path(urlparse(text).path)
    return Path(text)


def cache_folder(url: str, *parts: str) -> Path:
    """The local working folder of the build at `url` (under $ARTGEN_CACHE, default
    ~/.cache/artgen), one per URL; `parts` below it."""
    base = Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "artgen")
    return base.joinpath("builds", hashlib.sha256(url.rstrip("/").encode()).hexdigest()[:16],
                         *parts)


def remote_error(exc: BaseException, url: str) -> StorageError | None:
    """The StorageError an exception of the storage client stands for, or None."""
    if isinstance(exc, StorageError):
        return exc
    try:
        from botocore.exceptions import NoCredentialsError, PartialCredentialsError
        credentials = (NoCredentialsError, PartialCredentialsError)
    except ImportError:
        credentials = ()
    if credentials and isinstance(exc, credentials):
        return StorageError(f"{url}: no credentials for it (give them as the cloud SDK "
                            "reads them: environment, profile or instance role)")
    if isinstance(exc, FileNotFoundError):
        return StorageError(f"{url}: no such bucket or folder")
    if isinstance(exc, PermissionError):
        return StorageError(f"{url}: refuses writes (permission denied)")
    if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return StorageError(f"{url}: no space left (a quota or a full store)")
    if isinstance(exc, OSError):
        return StorageError(f"{url}: {type(exc).__name__}: {exc}".splitlines()[0])
    return None


class Remote:
    """A folder at an fsspec URL: names are file names under it (a shard, or
    objects/NAME/mobility.urdf), never paths climbing out of it."""

    def __init__(self, url: str):
        import fsspec
        self.url = url.rstrip("/")
        try:
            self.fs, self.root = fsspec.core.url_to_fs(self.url)
        except ImportError as exc:         # a known protocol whose package is missing
            raise StorageError(f"{self.url}: cannot be opened here: {exc}"
                               + (" (pip install 'artgen[s3]')"
                                  if self.url.startswith("s3://") else "")) from None
        except ValueError as exc:          # fsspec: "Protocol not known"
            raise StorageError(f"{self.url}: not a storage URL fsspec opens ({exc})") from None

    def path(self, name: str) -> str:
        if not name or name.startswith("/") or ".." in name.split("/"):
            raise UsageError(f"{name!r}: not a name inside {self.url}")
        return f"{self.root}/{name}"

    def uri(self, name: str) -> str:
        """The full URL of `name` (what a reader opens)."""
        return f"{self.url}/{name}"

    def _call(self, what, *args, missing=_RAISE, **kw):
        """`what(*args, **kw)`, the client's errors as StorageErrors naming the URL;
        `missing` is returned when the object or folder does not exist (if given)."""
        try:
            return what(*args, **kw)
        except FileNotFoundError as exc:
            if missing is not _RAISE:
                return missing
            raise remote_error(exc, self.url) from exc
        except Exception as exc:  # noqa: BLE001 - the client's own exception types
            error = remote_error(exc, self.url)
            if error is None:
                raise
            raise error from exc

    def read_bytes(self, name: str) -> bytes | None:
        """The object's bytes, None when there is none."""
        return self._call(self.fs.cat_file, self.path(name), missing=None)

    def write_bytes(self, name: str, data: bytes) -> None:
        self._call(self.fs.pipe_file, self.path(name), data)

    def put(self, local: Path, name: str) -> None:
        """Upload a local file as `name` (replacing what is there, in one piece)."""
        self._call(self.fs.put_file, str(local), self.path(name))

    def get(self, name: str, local: Path) -> bool:
        """Download `name` to `local` (written whole: a temporary renamed); False when
        there is no such object."""
        data = self.read_bytes(name)
        if data is None:
            return False
        from artgen.files import write_bytes
        local.parent.mkdir(parents=True, exist_ok=True)
        write_bytes(local, data)
        return True

    def sizes(self, folder: str = "") -> dict[str, int]:
        """Name -> bytes of the files directly under `folder` (the top, by default)."""
        listed = self._call(self.fs.ls, self.path(folder) if folder else self.root,
                            detail=True, refresh=True, missing=[])
        return {item["name"].rstrip("/").rsplit("/", 1)[-1]: int(item.get("size") or 0)
                for item in listed if item.get("type") == "file"}

    def tree_sizes(self, folder: str) -> dict[str, int]:
        """Name (below `folder`) -> bytes of every file under `folder`, at any depth."""
        base = self.path(folder)
        found = self._call(self.fs.find, base, detail=True, withdirs=False, missing={})
        return {name[len(base):].lstrip("/"): int(info.get("size") or 0)
                for name, info in found.items() if info.get("type") == "file"}

    def delete(self, name: str) -> None:
        self._call(self.fs.rm_file, self.path(name), missing=None)

    def create(self, name: str, data: bytes) -> bool:
        """Write `name` only if no object has that name (S3's If-None-Match, a local
        exclusive open); False when one does."""
        def exclusive() -> bool:
            try:
                with self.fs.open(self.path(name), "xb") as f:
                    f.write(data)
                return True
            except FileExistsError:
                return False
        return self._call(exclusive)

    def check_writable(self) -> None:
        """Write, read back and delete a probe object: a StorageError naming the URL
        and the problem when the storage cannot take a build."""
        name = f".artgen-probe-{uuid.uuid4().hex}"
        self.write_bytes(name, b"artgen")
        if self.read_bytes(name) != b"artgen":
            raise StorageError(f"{self.url}: a written object does not read back")
        self.delete(name)


@functools.cache
def register_gopen() -> None:
    """Teach webdataset's `gopen` the fsspec schemes it has no handler of its own for
    (s3, gcs, az, memory, ...), through its dispatch table: shards at such URLs then
    stream as any webdataset URL does."""
    import fsspec
    from webdataset.gopen import gopen_schemes

    def fsspec_open(url, mode="rb", bufsize=8192, **kw):
        return fsspec.open(url, mode).open()
    for scheme in fsspec.available_protocols():
        if scheme not in ("file", "local") and scheme not in gopen_schemes:
            gopen_schemes[scheme] = fsspec_open
