"""Standard tar files in the WebDataset layout: member ``{key}.{name}`` per sample file.

Written with fixed metadata (mtime 0, uid/gid 0, mode 0644, members in a fixed order),
so the same samples always give the same bytes, and atomically: into a hidden
temporary file in the target folder, flushed to disk, then renamed. Read whole
(:func:`read_tar`) or streamed sample by sample, reading only the members wanted
(:func:`iter_shard`, what the loader uses).
"""
from __future__ import annotations

import hashlib
import io
import tarfile
from pathlib import Path
from typing import Callable, Iterable, Iterator

from artgen.contract import META
from artgen.errors import DataError
from artgen.files import atomic, parse_json


def sample_sha256(members: dict[str, bytes]) -> str:
    """Checksum of one sample: its member names and bytes, in sorted name order."""
    h = hashlib.sha256()
    for name in sorted(members):
        h.update(name.encode() + b"\0")
        h.update(len(members[name]).to_bytes(8, "little"))
        h.update(members[name])
    return h.hexdigest()


def tar_bytes(members: dict[str, bytes]) -> int:
    """Bytes these members take in a tar: a 512-byte header each and its data padded
    to 512 (a whole tar adds two zero blocks and pads to tarfile.RECORDSIZE)."""
    return sum(512 + -(-len(data) // 512) * 512 for data in members.values())


def write_tar(path: str | Path, samples: Iterable[tuple[str, dict[str, bytes]]]) -> Path:
    """Write `(key, members)` samples to `path` atomically; returns the path."""
    with atomic(path) as f:
        with tarfile.open(fileobj=f, mode="w", format=tarfile.USTAR_FORMAT) as tar:
            for key, members in samples:
                if "." in key:
                    raise ValueError(f"sample key '{key}' contains '.'")
                for name in sorted(members, key=_member_order):
                    data = members[name]
                    info = tarfile.TarInfo(f"{key}.{name}")
                    info.size, info.mtime, info.mode = len(data), 0, 0o644
                    tar.addfile(info, io.BytesIO(data))
    return Path(path)


def _member_order(name: str) -> tuple:
    """meta.json first, then views in index order, then by name."""
    return (name != META, name)


def read_tar(path: str | Path, stream=None) -> dict[str, dict[str, bytes]]:
    """Samples of a tar, in file order: ``{key: {name: bytes}}``; read from `stream`
    (a binary file object, read once from start to end) when given, `path` naming it.

    Raises tarfile.ReadError (or EOFError) on a truncated or corrupt file, and a
    ShardError for a sample stored twice (a dict would silently keep one copy)."""
    out: dict[str, dict[str, bytes]] = {}
    last = None
    opened = tarfile.open(path, mode="r") if stream is None else \
        tarfile.open(fileobj=stream, mode="r|")
    with opened as tar:
        for info in tar:
            if not info.isfile():
                continue
            base = info.name.rsplit("/", 1)[-1]
            key, _, name = base.partition(".")
            if (key != last and key in out) or name in out.get(key, {}):
                raise ShardError(f"{path}: sample {key} is stored twice")
            out.setdefault(key, {})[name] = tar.extractfile(info).read()
            last = key
    return out


def read_whole(path: str | Path) -> dict[str, tuple[dict, dict[str, bytes]]]:
    """Every sample of a shard artgen wrote, ``{key: (meta, members)}``, only if the
    shard is whole: a ShardError naming it when it is cut short, corrupt, not a USTAR
    tar or holds a sample without a usable meta.json (what a rerun may take back
    without rendering must be exactly what was written)."""
    out = {}
    try:
        with open(path, "rb") as stream:
            for key, meta, members in _ustar_samples(stream, lambda k, m: True, str(path)):
                if not isinstance(meta, dict) or not isinstance(meta.get("views"), list):
                    raise ShardError(f"{path}: sample {key}'s {META} lists no views")
                out[key] = (meta, members)
    except NotUstar:
        raise ShardError(f"{path}: not a shard artgen wrote (a member of another tar "
                         "format)") from None
    return out


#: want(key, meta) -> True (read every member), False (skip the sample) or a set of
#: member names to read.
Want = Callable[[str, dict], "bool | set[str]"]


def _skip(stream, n: int) -> None:
    if n and getattr(stream, "seekable", lambda: False)():
        stream.seek(n, 1)
    elif n:
        stream.read(n)


def _raise(message: str) -> None:
    raise ShardError(message)


def _ustar_samples(stream, want: Want, url: str = "<stream>", on_bad=_raise):
    """(key, meta, members) per wanted sample of a plain USTAR stream (what artgen
    writes). Each sample's meta.json comes first, so `want` can look at it; members not
    wanted are seeked over on seekable streams, so a sample costs the views it uses,
    not all of them. Headers are parsed directly (Python's tarfile costs as much as
    decoding the images), their checksums checked. Raises NotUstar at the first header
    of another kind, and ShardError for a stream that is cut short (it must end with
    the end-of-archive block: an empty or truncated file) or corrupt. A sample stored
    twice, one without meta.json and one whose meta.json is not JSON are passed to
    `on_bad` (a message naming them) and skipped; by default that raises a ShardError."""
    key, meta, members, wanted = None, None, {}, False
    seen: set[str] = set()
    while True:
        header = stream.read(512)
        if header == b"\0" * 512:
            break
        if len(header) < 512:
            raise ShardError(f"{url}: ends {'before any sample' if key is None else f'in sample {key}'}"
                             " without the end-of-archive block (empty or cut short)")
        if header[257:262] != b"ustar" or header[156:157] not in (b"0", b"\0"):
            raise NotUstar(header[:100].rstrip(b"\0").decode(errors="replace"))
        if not _checksum_ok(header):
            raise ShardError(f"{url}: a member header after sample {key} is corrupt "
                             "(its checksum does not match)")
        name = header[0:100].rstrip(b"\0").decode(errors="replace").rsplit("/", 1)[-1]
        size = int(header[124:136].rstrip(b"\0 ") or b"0", 8)
        pad = -size % 512
        k, _, member = name.partition(".")
        if k != key:
            yield from _finished(key, meta, members, wanted, url, on_bad)
            if key is not None:
                seen.add(key)
            key, meta, members, wanted = k, None, {}, False
            if k in seen:
                on_bad(f"{url}: sample {k} is stored twice")
                wanted = None             # read nothing more of it
        if wanted is None:
            _skip(stream, size + pad)
        elif member == META or wanted is True or (wanted is not False
                                                  and member in wanted):
            data = stream.read(size)
            if len(data) < size:
                raise ShardError(f"{url}: member {name} is cut short ({len(data)} of "
                                 f"{size} bytes)")
            _skip(stream, pad)
            if member == META:
                try:
                    meta = parse_json(data, f"{url}: {name}")
                except DataError as exc:
                    on_bad(str(exc))
                    wanted = None
                    continue
                wanted = want(k, meta)
                if wanted is True:       # a whole sample: its meta.json bytes too
                    members[member] = data
            else:
                members[member] = data
        else:
            _skip(stream, size + pad)
    yield from _finished(key, meta, members, wanted, url, on_bad)


def _finished(key, meta, members, wanted, url: str, on_bad):
    """The sample just read, when it was wanted (`wanted` False: not wanted, or no
    meta.json came; None: refused)."""
    if wanted is not False and wanted is not None:
        yield key, meta, members
    elif key is not None and meta is None and wanted is False:
        on_bad(f"{url}: sample {key} has no {META}")


def _checksum_ok(header: bytes) -> bool:
    """The USTAR header checksum: the byte sum with the checksum field read as spaces."""
    try:
        stored = int(header[148:156].rstrip(b"\0 ") or b"-1", 8)
    except ValueError:
        return False
    return stored == sum(header[:148]) + 8 * 32 + sum(header[156:])


class ShardError(DataError):
    """A shard that cannot be read: empty, cut short or corrupt; names the file."""


class NotUstar(ValueError):
    """A tar member header artgen's direct reader does not handle."""


def iter_shard(url: str, want: Want = lambda key, meta: True, on_bad=_raise
               ) -> Iterator[tuple[str, dict, dict[str, bytes]]]:
    """(key, meta, members) of the wanted samples of a shard. The stream is opened by
    webdataset (any URL it understands); artgen's USTAR shards are parsed directly,
    other tars go through webdataset's reader (reading every member)."""
    from webdataset import gopen, tariterators

    from artgen.storage import register_gopen
    register_gopen()
    started = False
    try:
        with gopen(url, bufsize=1 << 18) as stream:
            for item in _ustar_samples(stream, want, url, on_bad):
                started = True
                yield item
        return
    except NotUstar:
        if started:
            raise
    streams = tariterators.url_opener([{"url": url}])
    seen: set[str] = set()
    for sample in tariterators.group_by_keys(tariterators.tar_file_expander(streams)):
        key = sample.pop("__key__")
        members = {k: v for k, v in sample.items() if not k.startswith("__")}
        if key in seen:
            on_bad(f"{url}: sample {key} is stored twice")
            continue
        seen.add(key)
        if META not in members:
            on_bad(f"{url}: sample {key} has no {META}")
            continue
        try:
            meta = parse_json(members[META], f"{url}: {key}.{META}")
        except DataError as exc:
            on_bad(str(exc))
            continue
        if want(key, meta) is not False:
            yield key, meta, members
