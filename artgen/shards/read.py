"""Reading: the samples one reader keeps, streamed from its shards, nothing decoded.

A sample is read only as far as the loader wants it: its meta.json first, then the
members of the views `choose` picks from it (see `artgen.shards.tar.iter_shard`).
Whatever cannot be read (an empty, cut-short or corrupt shard, a sample whose
meta.json is unusable) goes to `bad` with a message naming the shard and the sample.
"""
from __future__ import annotations

from typing import Callable, Iterator, NamedTuple

from artgen.contract import view_members
from artgen.errors import DataError
from artgen.shards.assign import Assignment
from artgen.shards.tar import ShardError, iter_shard


class Item(NamedTuple):
    """One sample as read: its shard, key, parsed meta.json, the members of its chosen
    views (encoded bytes) and those views."""
    url: str
    key: str
    meta: dict
    members: dict[str, bytes]
    views: list[int]


def read_items(assignment: Assignment, choose: Callable[[str, dict], list[int]],
               bad: Callable[[str, Exception], None],
               keys: set[str] | None = None) -> Iterator[Item]:
    """Every sample `assignment` keeps (of `keys`, when given), in shard order;
    `choose(key, meta)` gives a sample's views or raises a DataError (then the sample
    goes to `bad`)."""
    n, chosen, url = 0, {}, ""

    def want(key: str, meta: dict):
        nonlocal n
        if keys is not None and key not in keys:
            return False
        n += 1
        if (n - 1) % assignment.stride != assignment.offset:
            return False
        try:
            views = choose(key, meta)
        except DataError as exc:
            bad(f"{url}: sample {key}: {exc}", exc)
            return False
        chosen[key] = views
        return view_members(views)

    for url in assignment.urls:
        try:
            for key, meta, members in iter_shard(
                    url, want, lambda message: bad(message, ShardError(message))):
                yield Item(url, key, meta, members, chosen.pop(key))
        except (ShardError, OSError) as exc:    # empty, cut short, unreadable
            bad(str(exc) if isinstance(exc, ShardError) else f"{url}: {exc}", exc)
