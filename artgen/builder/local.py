"""The local executor: N worker processes, each rendering whole shards.

The driver watches every worker: a worker reports the variant it starts, and one
that runs past the recipe's ``render.timeout_s`` on a variant, or dies, is killed and
replaced; its shard goes back on the queue (staged variants are kept), and after
``render.retries`` further attempts the variant is recorded as failed with the tail of
that worker's log. Workers are spawned (not forked): GL contexts and Blender do not
survive a fork.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from multiprocessing.connection import wait
from pathlib import Path
from typing import Callable

from artgen.builder.jobs import Job
from artgen.builder.recipe import Recipe
from artgen.builder.shard_worker import ShardResult, count_lost_attempt, finish_shard
from artgen.builder.target import FolderTarget
from artgen.errors import StorageError, storage_error

Task = tuple[str, list[Job]]
STARTUP_S = 300.0    # extra time a fresh worker gets before its first variant starts


def _worker_main(conn, recipe: Recipe, target: FolderTarget, log: str) -> None:
    fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    sys.stdout = open(1, "w", buffering=1, closefd=False)
    sys.stderr = open(2, "w", buffering=1, closefd=False)
    from artgen.builder.shard_worker import ShardWorker
    worker = ShardWorker(recipe, target)
    try:
        while True:
            task = conn.recv()
            if task is None:
                return
            shard, jobs = task
            try:
                result = worker.run_shard(shard, jobs, lambda key: conn.send(("start", key)))
            except Exception as exc:
                full = storage_error(exc, target.folder.path)
                if full is None:
                    raise
                conn.send(("storage", str(full)))   # the driver stops the build
                return
            conn.send(("done", result))
    except (EOFError, BrokenPipeError):
        return
    finally:
        worker.close()


@dataclass
class _Slot:
    number: int
    proc: mp.Process | None = None
    conn: object = None
    task: Task | None = None
    key: str | None = None          # the variant being rendered (None: not started yet)
    since: float = 0.0              # when that variant (or the task) started
    log: str = ""


@dataclass
class LocalExecutor:
    recipe: Recipe
    target: FolderTarget
    workers: int = 1
    attempts: dict[str, int] = field(default_factory=dict)

    def _start(self, slot: _Slot) -> None:
        ctx = mp.get_context("spawn")
        ours, theirs = ctx.Pipe()
        logs = self.target.folder.logs_dir()
        logs.mkdir(parents=True, exist_ok=True)
        slot.log = str(logs / f"worker-{slot.number}.log")
        slot.proc = ctx.Process(target=_worker_main, daemon=True,
                                args=(theirs, self.recipe, self.target, slot.log))
        slot.proc.start()
        theirs.close()
        slot.conn, slot.task, slot.key = ours, None, None

    def _log_tail(self, slot: _Slot, chars: int = 2000) -> str:
        try:
            return Path(slot.log).read_text(errors="replace")[-chars:]
        except OSError:
            return ""

    def _lost(self, slot: _Slot, why: str, queue: deque,
              on_result: Callable[[ShardResult], None]) -> None:
        """The worker hung or died: kill it, count the attempt, requeue the shard (or,
        once every variant of it is recorded as failed, finish it here)."""
        shard, jobs = slot.task
        if slot.proc.is_alive():
            slot.proc.kill()
        slot.proc.join()
        folder = self.target.folder
        if count_lost_attempt(folder, shard, jobs, slot.key, self.attempts,
                              self.recipe.render.retries, why, self._log_tail(slot)):
            queue.appendleft(slot.task)
        else:
            on_result(finish_shard(folder, shard, jobs))
        self._start(slot)

    def run(self, tasks: list[Task], on_result: Callable[[ShardResult], None],
            on_start: Callable[[str], None] = lambda key: None,
            on_tick: Callable[[], None] = lambda: None) -> None:
        queue = deque(tasks)
        slots = [_Slot(k) for k in range(max(1, min(self.workers, len(tasks))))]
        for slot in slots:
            self._start(slot)
        timeout = self.recipe.render.timeout_s
        try:
            while queue or any(s.task for s in slots):
                on_tick()
                for slot in slots:
                    if slot.task is None and queue:
                        slot.task = queue.popleft()
                        slot.key, slot.since = None, time.monotonic()
                        slot.conn.send(slot.task)
                busy = [s for s in slots if s.task is not None]
                ready = wait([s.conn for s in busy] + [s.proc.sentinel for s in busy],
                             timeout=min(1.0, max(0.02, timeout / 4)))
                now = time.monotonic()
                for slot in busy:
                    if slot.conn in ready:
                        try:
                            while slot.conn.poll():
                                kind, payload = slot.conn.recv()
                                if kind == "start":
                                    slot.key, slot.since = payload, now
                                    on_start(payload)
                                elif kind == "storage":
                                    raise StorageError(payload)
                                else:
                                    slot.task, slot.key = None, None
                                    on_result(payload)
                                    break
                        except (EOFError, OSError):
                            self._lost(slot, f"worker died (exit {slot.proc.exitcode})",
                                       queue, on_result)
                            continue
                    elif slot.proc.sentinel in ready and not slot.proc.is_alive():
                        self._lost(slot, f"worker died (exit {slot.proc.exitcode})", queue,
                                   on_result)
                    elif slot.task is not None and now - slot.since > (
                            timeout if slot.key else timeout + STARTUP_S):
                        self._lost(slot, f"timed out after {timeout:g}s", queue, on_result)
        except BaseException:             # a stopped build waits for no worker
            for slot in slots:
                if slot.proc is not None and slot.proc.is_alive():
                    slot.proc.kill()
            raise
        finally:
            for slot in slots:
                if slot.conn is not None:
                    try:
                        slot.conn.send(None)
                    except (OSError, BrokenPipeError):
                        pass
            for slot in slots:
                if slot.proc is not None:
                    slot.proc.join(timeout=30)
                    if slot.proc.is_alive():
                        slot.proc.kill()
