"""Object storage: a build published at an fsspec URL (``s3://``, ``gs://``, ``az://``,
``memory://``, ...) instead of a local folder.

`locate` says whether a text names a local folder (a path, ``file://``) or a store
(any other ``scheme://``): the one place that decides it. `Store` is the few whole-object operations a build needs (read, write, upload,
download, list, an exclusive create for the lock), each a single object PUT or GET, so
on an object store a file appears whole or not at all (a multipart upload appears when
it completes). Credentials are the cloud SDKs' own (environment, profile, instance
role; ``AWS_ENDPOINT_URL`` for an S3 API of your own): never in a recipe or a log.
Writes that must not
race (the build's lease) are conditional: on S3 the store checks an object's ETag
(If-None-Match, If-Match); elsewhere the content is compared just before the write.
Whatever stops the storage (a bad URL, no credentials, no such bucket, refused reads
or writes, a store that cannot be reached) is a StorageError of one line naming the
URL, credentials masked (exit 3). ``file://`` URLs are local folders (`local_path`),
with the local folder's own promises.
"""
from __future__ import annotations

import errno
import functools
import hashlib
import os
import re
import uuid
from pathlib import Path
from urllib.parse import urlparse, urlsplit

from artgen.errors import StorageError, UsageError

#: where a build at a URL keeps its local working copy (bookkeeping, staged variants)
CACHE_ENV = "ARTGEN_CACHE"
_RAISE = object()           # `Store._call` without a value for a missing object


def _is_url(target: str | Path) -> bool:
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


def locate(target: str | Path) -> "Path | Store":
    """Where `target` is: a local path, or the `Store` at its URL."""
    return Store(str(target)) if _is_url(target) else local_path(target)


def shown(url: str) -> str:
    """`url` as messages and logs show it: a user:password (or any user part) before
    the host masked, so credentials written into a URL never reach a terminal."""
    return re.sub(r"^([A-Za-z][A-Za-z0-9+.-]*://)[^/@]*@", r"\1***@", str(url))


def _botocore_error(exc: BaseException, where: str, verb: str) -> StorageError | None:
    """The StorageError of a botocore exception (the S3 client's own), or None."""
    try:
        from botocore import exceptions as boto
    except ImportError:
        return None
    if isinstance(exc, (boto.NoCredentialsError, boto.PartialCredentialsError)):
        return StorageError(f"{where}: no credentials for it (give them as the cloud SDK "
                            "reads them: environment, profile or instance role)")
    if isinstance(exc, boto.ParamValidationError):
        return StorageError(f"{where}: not a bucket name or key the store accepts (S3 "
                            "bucket names are 3-63 lowercase letters, digits, dots and "
                            "hyphens)")
    if isinstance(exc, (boto.ConnectionError, boto.HTTPClientError)):
        endpoint = urlsplit(getattr(exc, "kwargs", {}).get("endpoint_url") or "")
        at = f"{shown(f'{endpoint.scheme}://{endpoint.netloc}')}: " if endpoint.netloc else ""
        return StorageError(f"{where}: the storage cannot be reached ({at}"
                            f"{type(exc).__name__}) while trying to {verb}")
    if isinstance(exc, boto.BotoCoreError):
        return StorageError(f"{where}: the storage client failed to {verb} "
                            f"({type(exc).__name__})")
    return None


def store_error(exc: BaseException, url: str, verb: str = "read/write"
                 ) -> StorageError | None:
    """The StorageError an exception of the storage client stands for, or None; `verb`
    is what was being done (read, write), as the message says it."""
    if isinstance(exc, StorageError):
        return exc
    where = shown(url)
    boto = _botocore_error(exc, where, verb)
    if boto is not None:
        return boto
    if isinstance(exc, FileNotFoundError):
        return StorageError(f"{where}: no such bucket or folder")
    if isinstance(exc, PermissionError):
        return StorageError(f"{where}: not authorised to {verb} (permission denied: check "
                            "the credentials and what they allow)")
    if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return StorageError(f"{where}: no space left (a quota or a full store)")
    if isinstance(exc, OSError):
        return StorageError(f"{where}: {type(exc).__name__} while trying to {verb}")
    return None


class Store:
    """A folder at an fsspec URL: names are file names under it (a shard, or
    objects/NAME/mobility.urdf), never paths climbing out of it. `shown` is the URL as
    messages name it (credentials masked)."""

    def __init__(self, url: str):
        import fsspec
        self.url = url.rstrip("/")
        self.shown = shown(self.url)
        parts = urlsplit(self.url)
        if ":" in parts.netloc.rpartition("@")[0]:
            raise StorageError(f"{self.shown}: credentials in a URL are not read (and "
                               "would be logged): give them as the cloud SDK reads them "
                               "(environment, profile or instance role)")
        if any(seg in (".", "..") for seg in parts.path.split("/")):
            raise StorageError(f"{self.shown}: '.' and '..' are not folder names in a "
                               "storage URL (name the prefix itself)")
        try:
            # a client of its own: fsspec's cached one would keep the endpoint and
            # credentials the environment had when it was first made
            self.fs, self.root = fsspec.core.url_to_fs(self.url, skip_instance_cache=True)
        except ImportError as exc:         # a known protocol whose package is missing
            raise StorageError(f"{self.shown}: cannot be opened here: {exc}"
                               + (" (pip install 'artgen[s3]')"
                                  if self.url.startswith("s3://") else "")) from None
        except ValueError as exc:          # fsspec: "Protocol not known"
            raise StorageError(f"{self.shown}: not a storage URL fsspec opens ({exc})") \
                from None
        self.tags = S3Tags(self) if type(self.fs).__name__ == "S3FileSystem" \
            else ContentTags(self)

    def __reduce__(self):
        """Pickled as its URL (a worker process or a Ray actor opens its own client)."""
        return (Store, (self.url,))

    def cache(self, *parts: str) -> Path:
        """The local working folder of the build at this URL (under $ARTGEN_CACHE,
        default ~/.cache/artgen), one per URL; `parts` below it."""
        base = Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "artgen")
        return base.joinpath("builds", hashlib.sha256(self.url.encode()).hexdigest()[:16],
                             *parts)

    def path(self, name: str) -> str:
        if not name or name.startswith("/") or set(name.split("/")) & {"..", "."}:
            raise UsageError(f"{name!r}: not a name inside {self.shown}")
        return f"{self.root}/{name}"

    def uri(self, name: str) -> str:
        """The full URL of `name` (what a reader opens)."""
        return f"{self.url}/{name}"

    def _call(self, what, *args, missing=_RAISE, verb: str = "read", **kw):
        """`what(*args, **kw)`, the client's errors as StorageErrors naming the URL;
        `missing` is returned when the object or folder does not exist (if given)."""
        try:
            return what(*args, **kw)
        except FileNotFoundError as exc:
            if missing is not _RAISE:
                return missing
            raise store_error(exc, self.url, verb) from exc
        except Exception as exc:  # noqa: BLE001 - the client's own exception types
            error = store_error(exc, self.url, verb)
            if error is None:
                raise
            raise error from exc

    def read_bytes(self, name: str) -> bytes | None:
        """The object's bytes, None when there is none."""
        return self._call(self.fs.cat_file, self.path(name), missing=None)

    def write_bytes(self, name: str, data: bytes) -> None:
        self._call(self.fs.pipe_file, self.path(name), data, verb="write")

    def put(self, local: Path, name: str) -> None:
        """Upload a local file as `name` (replacing what is there, in one piece)."""
        self._call(self.fs.put_file, str(local), self.path(name), verb="write")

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
        return {name: size for name, (kind, size) in self.entries(folder).items()
                if kind == "file"}

    def entries(self, folder: str = "") -> dict[str, tuple[str, int]]:
        """Name -> (kind, bytes) of what lies directly under `folder`: files, and the
        folders (prefixes) that hold anything."""
        listed = self._call(self.fs.ls, self.path(folder) if folder else self.root,
                            detail=True, refresh=True, missing=[])
        return {item["name"].rstrip("/").rsplit("/", 1)[-1]:
                (item.get("type", "file"), int(item.get("size") or 0)) for item in listed}

    def tree_sizes(self, folder: str) -> dict[str, int]:
        """Name (below `folder`) -> bytes of every file under `folder`, at any depth."""
        base = self.path(folder)
        found = self._call(self.fs.find, base, detail=True, withdirs=False, missing={})
        return {name[len(base):].lstrip("/"): int(info.get("size") or 0)
                for name, info in found.items() if info.get("type") == "file"}

    def delete(self, name: str) -> None:
        self._call(self.fs.rm_file, self.path(name), missing=None, verb="write")

    def create(self, name: str, data: bytes) -> str | None:
        """Write `name` only if no object has that name; its tag (see `Tags`), None
        when one does."""
        return self._call(self.tags.create, self.path(name), data, verb="write")

    def read_tagged(self, name: str) -> tuple[bytes, str] | None:
        """The object's bytes and tag, None when there is none."""
        return self._call(self.tags.read, self.path(name), missing=None)

    def replace(self, name: str, data: bytes, tag: str) -> str | None:
        """Write `name` only if it is still the object of `tag`; the new tag, None when
        it was changed or deleted since."""
        return self._call(self.tags.replace, self.path(name), data, tag, verb="write")

    def delete_tagged(self, name: str, tag: str) -> bool:
        """Delete `name` only if it is still the object of `tag`; whether it was."""
        return self._call(self.tags.delete, self.path(name), tag, verb="write")

    def check_writable(self) -> None:
        """Write, read back and delete a probe object: a StorageError naming the URL
        and the problem when the storage cannot take a build."""
        name = f"{PROBE_PREFIX}{uuid.uuid4().hex}"
        self.write_bytes(name, b"artgen")
        if self.read_bytes(name) != b"artgen":
            raise StorageError(f"{self.shown}: a written object does not read back")
        self.delete(name)


#: the write probe's name (artgen's own, never a user's object)
PROBE_PREFIX = ".artgen-probe-"


class S3Tags:
    """Conditional writes on S3's own terms: an object's tag is its ETag, a create is
    a PUT with If-None-Match, a replace or delete names the ETag in If-Match, so the
    store itself refuses a write whose object changed (one writer wins, atomically)."""

    atomic = True

    def __init__(self, remote: Store):
        self.fs = remote.fs

    def _split(self, path: str) -> dict:
        bucket, key, _ = self.fs.split_path(path)
        return {"Bucket": bucket, "Key": key}

    @staticmethod
    def _refused(exc: OSError) -> bool:
        """Whether the store refused a conditional request (412, or the object gone)."""
        cause = exc.__cause__
        status = getattr(cause, "response", {}).get("ResponseMetadata", {}) \
            .get("HTTPStatusCode") if cause is not None else None
        return isinstance(exc, FileNotFoundError) or status == 412

    def read(self, path: str) -> tuple[bytes, str]:
        tag = self.fs.info(path, refresh=True)["ETag"]     # the tag first: a write
        return self.fs.cat_file(path), tag                # between makes it stale, safely

    def create(self, path: str, data: bytes) -> str | None:
        try:
            out = self.fs.call_s3("put_object", Body=data, IfNoneMatch="*",
                                  **self._split(path))
        except FileExistsError:
            return None
        self.fs.invalidate_cache(path)
        return out["ETag"]

    def replace(self, path: str, data: bytes, tag: str) -> str | None:
        try:
            out = self.fs.call_s3("put_object", Body=data, IfMatch=tag, **self._split(path))
        except OSError as exc:
            if self._refused(exc):
                return None
            raise
        self.fs.invalidate_cache(path)
        return out["ETag"]

    def delete(self, path: str, tag: str) -> bool:
        try:
            self.fs.call_s3("delete_object", IfMatch=tag, **self._split(path))
        except OSError as exc:
            if self._refused(exc):
                return False
            raise
        self.fs.invalidate_cache(path)
        return True


class ContentTags:
    """Conditional writes where the store has none of its own (memory://, and any
    fsspec filesystem but S3's): the tag is the content's SHA-256, checked by reading
    the object just before the write. Not atomic: two writers within one round trip
    can both succeed (docs/promises.md says so)."""

    atomic = False

    def __init__(self, remote: Store):
        self.fs = remote.fs

    @staticmethod
    def tag_of(data: bytes) -> str:
        return hashlib.sha256(data).hexdigest()

    def read(self, path: str) -> tuple[bytes, str]:
        data = self.fs.cat_file(path)
        return data, self.tag_of(data)

    def _is(self, path: str, tag: str) -> bool:
        try:
            return self.tag_of(self.fs.cat_file(path)) == tag
        except FileNotFoundError:
            return False

    def create(self, path: str, data: bytes) -> str | None:
        try:
            with self.fs.open(path, "xb") as f:
                f.write(data)
        except FileExistsError:
            return None
        return self.tag_of(data)

    def replace(self, path: str, data: bytes, tag: str) -> str | None:
        if not self._is(path, tag):
            return None
        self.fs.pipe_file(path, data)
        return self.tag_of(data)

    def delete(self, path: str, tag: str) -> bool:
        if not self._is(path, tag):
            return False
        self.fs.rm_file(path)
        return True


@functools.cache
def register_gopen() -> None:
    """Teach webdataset's `gopen` the fsspec schemes it has no handler of its own for
    (s3, gcs, az, memory, ...), through its dispatch table: shards at such URLs then
    stream as any webdataset URL does (without fsspec there are none to add)."""
    try:
        import fsspec
    except ImportError:
        return
    from webdataset.gopen import gopen_schemes

    def fsspec_open(url, mode="rb", bufsize=8192, **kw):
        return fsspec.open(url, mode, skip_instance_cache=True).open()
    for scheme in fsspec.available_protocols():
        if scheme not in ("file", "local") and scheme not in gopen_schemes:
            gopen_schemes[scheme] = fsspec_open
