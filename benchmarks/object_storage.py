"""A build on object storage at the scale of this machine (issue 45):

    .venv/bin/python benchmarks/object_storage.py       # about 10 minutes on 2 cores

A simulated 3-node Ray cluster (`ray.cluster_utils.Cluster`: a head without CPUs and
three nodes of one CPU, each staging in a folder of its own: nothing shared but the
URL) builds asset_specs/demo.toml to an S3 API on 127.0.0.1 (moto in server mode,
started and stopped here). One node is removed after the first shard lands; the build
goes on with the nodes left, and a rerun completes every sample. Then two DDP ranks
read the build by URL (equal counts from the index) and `shards verify` checks it
there. Throughput: the same recipe on the same cluster into a local folder and to the
URL, each twice in alternation, as views per second and their ratio. Written to
docs/results/object_storage.json; benchmarks/results_tables.py makes the table of
docs/benchmarks.md.
"""
from __future__ import annotations

import json
import os
import platform
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from artgen.builder import Build, load_recipe  # noqa: E402
from artgen.files import write_json  # noqa: E402

RESULTS = ROOT / "docs" / "results" / "object_storage.json"
RECIPE = ROOT / "asset_specs" / "demo.toml"
for _name in ("LP_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_name, "1")      # one core per node, as ray_scaling.py


def s3_server(cache: Path) -> subprocess.Popen:
    """moto's S3 on a free port of 127.0.0.1, with the clients' environment set."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = subprocess.Popen([sys.executable, "-m", "moto.server", "-H", "127.0.0.1",
                               "-p", str(port)], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    os.environ.update(AWS_ENDPOINT_URL=f"http://127.0.0.1:{port}", AWS_ACCESS_KEY_ID="test",
                      AWS_SECRET_ACCESS_KEY="test", AWS_DEFAULT_REGION="us-east-1",
                      AWS_EC2_METADATA_DISABLED="true", ARTGEN_CACHE=str(cache))
    for _ in range(100):
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            return server
        except OSError:
            time.sleep(0.2)
    raise RuntimeError("moto's S3 server did not start")


def timed_build(out: str, address: str, workers: int, remove=None) -> dict:
    """Build the demo recipe into `out` on the cluster; with `remove` (a callable), a
    thread calls it once the first shard is written."""
    recipe = load_recipe(RECIPE)
    wall = time.perf_counter()
    summary = Build(recipe, out).run(workers=workers, executor="ray", ray_address=address,
                                     progress=False)
    wall = time.perf_counter() - wall
    views = summary.rendered_now * recipe.plan.total_views
    return {"samples": summary.samples, "failures": summary.failures,
            "rendered": summary.rendered_now, "seconds": round(wall, 2),
            "views_per_s": round(views / wall, 3)}


def upload_share(fs, bytes_per_view: float, views_per_s_per_worker: float) -> dict:
    """A shard's upload against its render: seconds to put a 1 MB-a-sample shard of 16
    samples, five times, as a share of the render time of the views it holds."""
    data = os.urandom(int(bytes_per_view * 16 * 16))        # 16 samples of 16 views
    seconds = []
    for k in range(5):
        t = time.perf_counter()
        fs.pipe_file(f"artgen/upload/{k}.tar", data)
        seconds.append(time.perf_counter() - t)
    upload = statistics.median(seconds)
    render = 16 * 16 / views_per_s_per_worker
    return {"shard_bytes": len(data), "upload_s": round(upload, 4),
            "render_s": round(render, 2), "share": round(upload / render, 4)}


def main() -> None:
    import ray
    import s3fs
    from ray.cluster_utils import Cluster

    from artgen.shards.loader import LarmShards
    from artgen.shards.verify import verify
    work = Path(tempfile.mkdtemp(prefix="artgen-os-"))
    server = s3_server(work / "cache")
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0})
    record: dict = {"recipe": "asset_specs/demo.toml", "nodes": 3,
                    "machine": f"{platform.machine()}, {os.cpu_count()} cores",
                    "load_average_at_start": os.getloadavg()[0]}
    try:
        fs = s3fs.S3FileSystem(skip_instance_cache=True)
        fs.mkdir("artgen")
        nodes = [cluster.add_node(num_cpus=1) for _ in range(3)]
        cluster.wait_for_nodes()
        ray.init(address=cluster.address, log_to_driver=False)
        url = "s3://artgen/demo"

        def lose_a_node():
            while not any(p.endswith(".tar") for p in fs.find(url)):
                time.sleep(0.2)
            cluster.remove_node(nodes[2])
            record["node_removed_after_s"] = round(time.perf_counter() - started, 1)
        started = time.perf_counter()
        fs.mkdir(url)
        threading.Thread(target=lose_a_node, daemon=True).start()
        record["with_a_node_lost"] = timed_build(url, cluster.address, 3)
        record["rerun"] = timed_build(url, cluster.address, 2)
        report = verify(url)
        record["verify"] = {"ok": report.ok, "samples": report.samples,
                            "bytes_read": report.bytes_read, "problems": report.problems[:5]}
        ranks = [sum(1 for _ in LarmShards(url, rank=r, world_size=2, inputs=3, targets=1,
                                           size=64)) for r in (0, 1)]
        record["ddp_ranks"] = {"samples": ranks, "from_index": True}
        runs: dict[str, list[dict]] = {"folder": [], "url": []}
        for k in range(2):                      # alternated: the machine's load shared
            folder = work / f"local{k}"
            runs["folder"].append(timed_build(str(folder), cluster.address, 2))
            runs["url"].append(timed_build(f"s3://artgen/throughput{k}", cluster.address, 2))
            shutil.rmtree(folder)
        rate = {k: statistics.median(r["views_per_s"] for r in v) for k, v in runs.items()}
        record["throughput"] = {"runs": runs, "views_per_s": rate,
                                "url_over_folder": round(rate["url"] / rate["folder"], 3)}
        record["upload"] = upload_share(fs, record["verify"]["bytes_read"] / (44 * 16),
                                        rate["folder"] / 2)
    finally:
        ray.shutdown()
        cluster.shutdown()
        server.terminate()
        shutil.rmtree(work, ignore_errors=True)
    write_json(RESULTS, record)
    print(json.dumps(record, indent=1))


if __name__ == "__main__":
    main()
