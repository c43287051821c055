"""One build at a time at a URL: a lease object (``.lock``) the build creates, renews
and releases with conditional writes (`artgen.storage.Store.create`, ``replace``,
``delete_tagged``), so that only its holder can renew or release it.

A lease not renewed for `lease_seconds()` (120 s, or ``$ARTGEN_LEASE_S``) belongs to a
build that stopped (crashed, paused, cut off), and a new build takes it over with a
write conditional on the stale lease being unchanged. A holder whose conditional
renewal is refused has lost the lease: it stops with a `LeaseLost` and writes nothing
more at the URL (its workers check the lease before each upload). A holder that
cannot reach the store to renew for as long as a lease lasts stops the same way.
"""
from __future__ import annotations

import json
import logging
import math
import os
import socket
import threading
import time
import uuid
from contextlib import contextmanager
from typing import Iterator

from artgen.errors import FolderBusy, StorageError, UsageError
from artgen.storage import Store

log = logging.getLogger(__name__)
NAME = ".lock"
LEASE_ENV = "ARTGEN_LEASE_S"
DEFAULT_LEASE_S = 120.0


def lease_seconds() -> float:
    """How long a lease lasts unrenewed: ``$ARTGEN_LEASE_S`` (1 to 86,400), else 120."""
    text = os.environ.get(LEASE_ENV, "")
    if not text:
        return DEFAULT_LEASE_S
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and 1 <= value <= 86400):
        raise UsageError(f"{LEASE_ENV}={text!r}: expected seconds in [1, 86400]")
    return value


def _now() -> float:
    """Seconds on a clock that runs while the machine sleeps (a suspended laptop's
    lease runs out as anyone else sees it)."""
    return time.clock_gettime(getattr(time, "CLOCK_BOOTTIME", time.CLOCK_MONOTONIC))


class LeaseLost(StorageError):
    """This build no longer holds its URL (another took the lease over, or it could not
    be renewed in time): it stops and writes nothing more there; a rerun resumes."""


def holder_of(data: bytes | None) -> dict:
    """The lease record in `data` ({} when unreadable)."""
    try:
        record = json.loads(data or b"{}")
    except ValueError:
        return {}
    return record if isinstance(record, dict) else {}


def _named(holder: dict) -> str:
    return f"process {holder.get('pid', '?')} on {holder.get('host', '?')}"


def holds(store: Store, owner: str) -> bool:
    """Whether the lease at `store` is still `owner`'s (what a worker checks before it
    uploads a shard)."""
    return holder_of(store.read_bytes(NAME)).get("owner") == owner


class Lease:
    """The lease of the build at `store`; use `held()` around the build."""

    def __init__(self, store: Store, seconds: float | None = None):
        self.store = store
        self.seconds = lease_seconds() if seconds is None else seconds
        self.renew_s = self.seconds / 6
        self.owner = uuid.uuid4().hex
        self.tag: str | None = None         # the lease object as this build last wrote it
        self.renewed = 0.0                  # `_now()` of that write
        self.lost: str | None = None        # why this build no longer holds the URL
        self._write = threading.Lock()      # the renewing thread and the driver take turns

    def _record(self) -> bytes:
        return json.dumps({"owner": self.owner, "host": socket.gethostname(),
                           "pid": os.getpid(), "renewed": time.time(),
                           "lease_s": self.seconds}).encode()

    def acquire(self) -> None:
        """Create the lease, or take over one its holder stopped renewing; a FolderBusy
        naming the holder when it is renewed."""
        url = self.store.shown
        tag = self.store.create(NAME, self._record())
        if tag is None:
            held = self.store.read_tagged(NAME)
            if held is None:                      # released in between
                tag = self.store.create(NAME, self._record())
            else:
                holder = holder_of(held[0])
                try:
                    age = time.time() - float(holder.get("renewed", 0))
                except (TypeError, ValueError):
                    age = math.inf                # unreadable: no build renews it
                if age < self.seconds:
                    raise FolderBusy(f"{url} is being built by {_named(holder)} (lease "
                                     f"renewed {age:.0f} s ago)")
                log.warning("%s: taking over the lease of a build that stopped renewing "
                            "it %.0f s ago (%s)", url, age, _named(holder))
                tag = self.store.replace(NAME, self._record(), held[1])
            if tag is None:
                raise FolderBusy(f"{url}: another build took the lease first")
        self.tag, self.renewed = tag, _now()

    def renew(self) -> None:
        """Renew the lease if this build still holds it; a LeaseLost once it does not
        (or once it could not be renewed for as long as a lease lasts)."""
        with self._write:
            self.check_held()
            try:
                tag = self.store.replace(NAME, self._record(), self.tag)
            except StorageError as exc:
                unrenewed = _now() - self.renewed
                if unrenewed < self.seconds:
                    log.warning("%s: the lease was not renewed (%s); trying again",
                                self.store.shown, exc)
                    return
                self.lost = (f"{self.store.shown}: the build's lease could not be renewed "
                             f"for {unrenewed:.0f} s ({exc}); the build stops: rerun it "
                             "once the storage is back")
                raise LeaseLost(self.lost) from exc
            if tag is None:
                holder = holder_of(self.store.read_bytes(NAME))
                taker = _named(holder) if holder else "nobody (it was deleted)"
                self.lost = (f"{self.store.shown}: this build lost its lease to {taker} "
                             f"(it was paused or cut off for longer than {self.seconds:.0f}"
                             " s); it stops and writes nothing more there")
                raise LeaseLost(self.lost)
            self.tag, self.renewed = tag, _now()

    def check_held(self) -> None:
        """A LeaseLost when this build is known to have lost the lease."""
        if self.lost:
            raise LeaseLost(self.lost)

    def check(self) -> None:
        """What the driver calls between steps: a LeaseLost when the lease is lost,
        and a renewal now when the last one is overdue (after a pause, before the
        renewing thread has woken)."""
        self.check_held()
        if _now() - self.renewed > 1.5 * self.renew_s:
            self.renew()

    def release(self) -> None:
        """Delete the lease if this build still holds it (never another build's)."""
        with self._write:
            if self.lost or self.tag is None:
                return
            try:
                if not self.store.delete_tagged(NAME, self.tag):
                    log.warning("%s: the lease was no longer this build's when it ended",
                                self.store.shown)
            except StorageError as exc:
                log.warning("%s: the lease was not released (%s): the next build takes "
                            "it over after %.0f s", self.store.shown, exc, self.seconds)
            self.tag = None

    def _keep_renewing(self, stop: threading.Event) -> None:
        while not stop.wait(self.renew_s):
            try:
                self.renew()
            except LeaseLost:
                return                     # the driver stops at its next check
            except Exception as exc:  # noqa: BLE001 - said; the next renewal may succeed
                log.warning("%s: the lease was not renewed: %s", self.store.shown, exc)

    @contextmanager
    def held(self) -> Iterator["Lease"]:
        """Hold the lease around a build: acquired, renewed in a thread, released at
        the end however the build ends (a SIGTERM included)."""
        self.acquire()
        stop = threading.Event()
        thread = threading.Thread(target=self._keep_renewing, args=(stop,), daemon=True,
                                  name="artgen-lease")
        thread.start()
        try:
            yield self
        finally:
            stop.set()
            thread.join()
            self.release()
