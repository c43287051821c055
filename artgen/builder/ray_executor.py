"""The Ray executor: one actor per worker, each rendering whole shards.

Without an address it starts a local Ray with `workers` CPUs; with ``--ray-address``
(``auto``, ``ray://host:10001``, ``host:6379``) it joins that cluster. Actors write
staged variants and finished shards straight to the output folder, which must be on
a filesystem every node mounts at the same path: each worker checks at start that it
sees a file the driver wrote there, and a node that does not ends the build with an
error naming it. A build at a URL needs no shared folder: each actor stages in a folder
of its node's own and uploads finished shards, and checks at start that it can write
the URL instead. The driver only collects index entries and owns the manifest. An actor whose shard runs past ``render.timeout_s`` per variant (plus a
start-up allowance), or that dies, is killed and replaced; its shard is queued again,
and after ``render.retries`` further attempts the variant it was on is recorded as
failed.
"""
from __future__ import annotations

import logging
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

from artgen.builder.local import STARTUP_S, Task
from artgen.builder.recipe import Recipe
from artgen.builder.shard_worker import ShardResult, count_lost_attempt, finish_shard
from artgen.builder.target import FolderTarget
from artgen.errors import BuildError, StorageError, storage_error

log = logging.getLogger(__name__)
READY_S = 60.0           # a replacement worker that no node takes in this time is dropped


class _ShardActor:
    def __init__(self, recipe: Recipe, target: FolderTarget):
        import ray
        from artgen.builder.shard_worker import ShardWorker
        self.target = target.for_node(ray.get_runtime_context().get_node_id())
        self.worker = ShardWorker(recipe, self.target)

    def ready(self, probe: str | None) -> tuple[str, str] | None:
        """Answers once the actor has a node and its worker is made: None when this node
        can write the build (`FolderTarget.node_sees`), else its address and why not."""
        import ray
        why = self.target.node_sees(probe)
        return None if why is None else (ray.util.get_node_ip_address(), why)

    def run_shard(self, shard, jobs, failed: dict[str, bytes] | None = None):
        """Render a shard; `failed`: its variants' failure records the driver holds
        (so a shard requeued on another node does not render them again)."""
        folder = self.worker.folder
        for key, record in (failed or {}).items():
            path = folder.failed_path(shard, key)
            if not path.exists():
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_bytes(record)
        started = []
        try:
            result = self.worker.run_shard(shard, jobs, started.append)
        except Exception as exc:
            full = storage_error(exc, self.worker.folder.path)
            if full is None:
                raise
            return full                      # the driver stops the build
        result.rendered = started
        return result


@dataclass
class RayExecutor:
    recipe: Recipe
    target: FolderTarget
    workers: int = 1
    address: str | None = None
    attempts: dict[str, int] = field(default_factory=dict)
    starting: dict = field(default_factory=dict)    # ready ref -> (replacement, asked at)
    probe: str | None = None                        # what every node must find

    def _init(self):
        import ray
        if not ray.is_initialized():
            if self.address:
                try:
                    ray.init(address=self.address, log_to_driver=False)
                except (ConnectionError, ValueError, RuntimeError, TimeoutError) as exc:
                    first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
                    raise BuildError(f"ray: cannot join the cluster at {self.address} "
                                     f"({first[:300]})") from None
            else:
                ray.init(num_cpus=max(1, self.workers), include_dashboard=False,
                         log_to_driver=False)
        return ray

    def run(self, tasks: list[Task], on_result: Callable[[ShardResult], None],
            on_start: Callable[[str], None] = lambda key: None,
            on_tick: Callable[[], None] = lambda: None) -> None:
        ray = self._init()
        actor_cls = ray.remote(num_cpus=1, max_restarts=0)(_ShardActor)
        # an actor takes a CPU: more actors than the cluster has CPUs would never start
        # (a Ray this process started earlier with fewer CPUs, a small cluster)
        cpus = int(ray.cluster_resources().get("CPU", 1))
        if self.workers > cpus:
            log.warning("ray: %d workers asked for, the cluster has %d CPUs: using %d",
                        self.workers, cpus, cpus)
        n = max(1, min(self.workers, len(tasks), cpus))
        actors = [actor_cls.remote(self.recipe, self.target) for _ in range(n)]
        self.probe = self.target.node_probe()
        try:
            self._check_seen(ray.get([a.ready.remote(self.probe) for a in actors],
                                     timeout=READY_S))
        except ray.exceptions.GetTimeoutError:
            pass                        # a slow start: the workers are taken as they come
        idle = deque(actors)
        queue = deque(tasks)
        running: dict = {}                      # ref -> (actor, task, submitted at)
        self.starting.clear()
        try:
            while queue or running:
                on_tick()
                self._take_started(ray, idle, running, queue)
                while idle and queue:
                    actor, task = idle.popleft(), queue.popleft()
                    running[actor.run_shard.remote(*task, self._failed(task[0]))] = (
                        actor, task, time.monotonic())
                if not running:              # waiting for a replacement to start
                    time.sleep(0.5)
                    continue
                ready, _ = ray.wait(list(running), num_returns=1, timeout=1.0)
                for ref in ready:
                    actor, task, _ = running.pop(ref)
                    try:
                        result = ray.get(ref)
                    except Exception as exc:    # the actor died (crash, OOM, node lost)
                        self._replace(ray, actor_cls, actor, task, queue, on_result,
                                      f"worker died: {type(exc).__name__}")
                        continue
                    if isinstance(result, StorageError):
                        raise result
                    for key in result.rendered:
                        on_start(key)
                    on_result(result)
                    idle.append(actor)
                now = time.monotonic()
                for ref, (actor, task, since) in list(running.items()):
                    limit = self.recipe.render.timeout_s * len(task[1]) + STARTUP_S
                    if now - since > limit:
                        running.pop(ref)
                        self._replace(ray, actor_cls, actor, task, queue, on_result,
                                      f"timed out after {limit:.0f}s")
        finally:
            for actor in [*idle, *(a for a, _, _ in running.values()),
                          *(a for a, _ in self.starting.values())]:
                ray.kill(actor)
            self.target.end_probe(self.probe)

    def _failed(self, shard: str) -> dict[str, bytes]:
        """The failure records the driver's folder holds for `shard`'s variants."""
        return self.target.folder.failed_records(shard)

    def _check_seen(self, answers) -> None:
        unseen = sorted({tuple(a) for a in answers if a})
        if unseen:
            nodes = ", ".join(node for node, _ in unseen)
            raise BuildError(f"{self.target.where}: Ray node {nodes} {unseen[0][1]}")

    def _replace(self, ray, actor_cls, actor, task, queue, on_result, why: str) -> None:
        """Kill `actor`, count the attempt, queue the shard again (or finish it here
        once all its variants are recorded as failed), and ask for a fresh actor; it
        joins the workers once a node has taken it (`_take_started`)."""
        ray.kill(actor)
        shard, jobs = task
        folder = self.target.folder
        if count_lost_attempt(folder, shard, jobs, None, self.attempts,
                              self.recipe.render.retries, why):
            queue.appendleft(task)
        else:
            on_result(finish_shard(folder, shard, jobs))
        fresh = actor_cls.remote(self.recipe, self.target)
        self.starting[fresh.ready.remote(self.probe)] = (fresh, time.monotonic())

    def _take_started(self, ray, idle, running, queue) -> None:
        """Replacements that started join `idle`; one that no node takes within
        READY_S is dropped (a node was lost: the build goes on with the workers
        left). Shards left with no worker at all end the build with a clear error;
        a rerun finishes them."""
        if self.starting:
            ready, _ = ray.wait(list(self.starting), num_returns=len(self.starting),
                                timeout=0)
            for ref in ready:
                self._check_seen([ray.get(ref)])
                idle.append(self.starting.pop(ref)[0])
            for ref, (actor, since) in list(self.starting.items()):
                if time.monotonic() - since > READY_S:
                    log.warning("ray: no node took a replacement worker within %.0fs; "
                                "going on with the workers left", READY_S)
                    ray.kill(actor)
                    del self.starting[ref]
        if queue and not idle and not running and not self.starting:
            raise BuildError(f"the Ray cluster has no node left that runs a worker; "
                             f"{len(queue)} shards are not built (they resume when the "
                             "build is run again)")
