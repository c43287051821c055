"""Builds on object storage: a real S3 API (moto in server mode on 127.0.0.1, started
and stopped here) through s3fs, as a farm with no shared folder uses it. The same
promises as a local folder: shards whole or not at all, resume, one build at a time,
the machine's problems in one line and exit 3, nothing half-written a rerun trusts;
then trainers and QA reading the build by URL."""
import json
import os
import subprocess
import sys
import time

import pytest

pytest.importorskip("s3fs")
pytest.importorskip("moto")

from artgen.builder import Build, load_recipe  # noqa: E402
from artgen.cli.main import main  # noqa: E402
from artgen.shards.folder import BuildFolder  # noqa: E402

RECIPE = """
name = "storage"
seed = 3
[objects]
source = "procedural"
specs = ["table", "storage_furniture"]
[variants]
per_joint = 2
[plan]
views = 4
endpoint_share = 0.25
[plan.camera]
width = 32
height = 32
[split]
test_share = 0.3
[shards]
samples_per_shard = 3
"""


@pytest.fixture(scope="module")
def recipe_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("recipe") / "r.toml"
    path.write_text(RECIPE)
    return path


@pytest.fixture(scope="module")
def local(recipe_path, tmp_path_factory):
    """The same recipe built into a local folder: what the URL build must equal."""
    out = tmp_path_factory.mktemp("local") / "b"
    Build(load_recipe(recipe_path), out).run(workers=2, progress=False)
    return out


@pytest.fixture(scope="module")
def built(s3, recipe_path, local):
    url = "s3://bkt/builds/demo"
    summary = Build(load_recipe(recipe_path), url).run(workers=2, progress=False)
    assert summary.out == url and summary.failures == 0
    return url


def checksums(index_lines) -> dict[str, str]:
    return {e["key"]: e["sha256"] for e in map(json.loads, index_lines)}


def test_a_build_at_an_s3_url_is_the_local_build_published_there(s3, built, local,
                                                                 tmp_path, monkeypatch):
    names = {p.rsplit("/", 1)[-1] for p in s3.ls(built)}
    shards = sorted(n for n in names if n.endswith(".tar"))
    assert {"build.json", "manifest.json", "index.jsonl", "README.md",
            "objects"} <= names and ".lock" not in names
    assert shards == sorted(p.name for p in local.glob("*.tar"))
    there = s3.cat_file(f"{built}/index.jsonl").decode().splitlines()
    assert checksums(there) == checksums((local / "index.jsonl").read_text().splitlines())
    for shard in shards:                     # the same bytes, shard for shard
        assert s3.cat_file(f"{built}/{shard}") == (local / shard).read_bytes()
    manifest = json.loads(s3.cat_file(f"{built}/manifest.json"))
    assert manifest["complete"] and manifest["shards"][shards[0]]["bytes"] == \
        (local / shards[0]).stat().st_size
    monkeypatch.chdir(tmp_path)            # the URL is never taken as a relative path
    assert not (tmp_path / "s3:").exists()


def test_a_rerun_renders_only_what_the_url_lacks_and_never_a_second_copy(s3, built,
                                                                        recipe_path):
    index = s3.cat_file(f"{built}/index.jsonl").decode().splitlines()
    shards = sorted({json.loads(x)["shard"] for x in index})

    def without(shard):
        kept = [x for x in index if json.loads(x)["shard"] != shard]
        s3.pipe_file(f"{built}/index.jsonl", "".join(x + "\n" for x in kept).encode())
        return len(index) - len(kept)
    # a worker uploaded a shard, then the driver died before indexing it: the rerun
    # takes the shard's samples back (nothing rendered) and replaces it by the same bytes
    before = s3.cat_file(f"{built}/{shards[0]}")
    without(shards[0])
    again = Build(load_recipe(recipe_path), built).run(workers=1, progress=False)
    assert again.rendered_now == 0 and again.samples == len(index)
    assert s3.cat_file(f"{built}/{shards[0]}") == before
    # a shard lost with its index lines: only its samples are rendered again
    s3.rm_file(f"{built}/{shards[1]}")
    lost = without(shards[1])
    again = Build(load_recipe(recipe_path), built).run(workers=1, progress=False)
    assert again.rendered_now == lost and again.failures == 0
    assert checksums(s3.cat_file(f"{built}/index.jsonl").decode().splitlines()) == \
        checksums(index)
    assert sorted(p.rsplit("/", 1)[-1] for p in s3.ls(built) if p.endswith(".tar")) == shards


def test_one_build_at_a_time_holds_a_url_and_a_crashed_builds_lease_is_taken_over(
        s3, built, recipe_path, capsys):
    lease = {"owner": "x", "host": "farm-7", "pid": 4242, "renewed": time.time()}
    s3.pipe_file(f"{built}/.lock", json.dumps(lease).encode())
    code = main(["build", str(recipe_path), "--out", built, "--no-progress"])
    err = capsys.readouterr().err
    assert code == 3 and f"{built} is being built by process 4242 on farm-7" in err
    assert err.count("\n") == 1
    lease["renewed"] = time.time() - 3600            # it stopped renewing an hour ago
    s3.pipe_file(f"{built}/.lock", json.dumps(lease).encode())
    assert main(["build", str(recipe_path), "--out", built, "--no-progress"]) == 0
    assert not s3.exists(f"{built}/.lock")


@pytest.mark.parametrize("url, says", [
    ("s3://no-such-bucket/x", "s3://no-such-bucket/x: no such bucket or folder"),
    ("nosuchproto://bkt/x", "nosuchproto://bkt/x: not a storage URL fsspec opens"),
])
def test_a_url_that_cannot_take_a_build_is_one_line_and_exit_3(s3, recipe_path, capsys,
                                                               url, says):
    code = main(["build", str(recipe_path), "--out", url, "--no-progress"])
    err = capsys.readouterr().err
    assert code == 3 and says in err and err.count("\n") == 1, err
    assert not s3.exists("no-such-bucket")


def test_missing_credentials_are_one_line_naming_the_url(s3, recipe_path, tmp_path):
    env = {k: v for k, v in os.environ.items()
           if k not in ("AWS_ACCESS_KEY_ID", "AWS_SECRET_ACCESS_KEY")}
    env.update(AWS_SHARED_CREDENTIALS_FILE=str(tmp_path / "none"),
               AWS_CONFIG_FILE=str(tmp_path / "none"))
    out = subprocess.run([sys.executable, "-m", "artgen.cli", "build", str(recipe_path),
                          "--out", "s3://bkt/nocreds", "--no-progress"], env=env,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 3, out.stderr[-2000:]
    assert out.stderr.strip() == ("artgen: error: s3://bkt/nocreds: no credentials for it "
                                  "(give them as the cloud SDK reads them: environment, "
                                  "profile or instance role)")
    assert not s3.exists("bkt/nocreds")


def test_a_store_that_refuses_writes_stops_before_anything_renders(recipe_path, capsys):
    """An fsspec filesystem whose writes are refused (as a bucket policy refuses them)."""
    from fsspec import register_implementation
    from fsspec.implementations.memory import MemoryFileSystem

    class Refusing(MemoryFileSystem):
        protocol = "refusing"
        store, pseudo_dirs = {}, [""]

        def _open(self, path, mode="rb", **kw):
            if "r" not in mode:
                raise PermissionError(13, "Access Denied", path)
            return super()._open(path, mode, **kw)

        def pipe_file(self, path, value, **kw):
            raise PermissionError(13, "Access Denied", path)
    register_implementation("refusing", Refusing, clobber=True)
    code = main(["build", str(recipe_path), "--out", "refusing://bkt/x", "--no-progress"])
    err = capsys.readouterr().err
    assert code == 3 and "refusing://bkt/x: not authorised to write (permission denied" in err, err
    assert Refusing.store == {}


# -- reading a build by URL ---------------------------------------------------------------
def test_a_trainer_reads_the_build_by_url_as_it_reads_the_folder(s3, built, local):
    import torch

    from artgen.shards.loader import LarmShards
    by_url = list(LarmShards(built, inputs=1, targets=1, seed=4))
    by_folder = list(LarmShards(local, inputs=1, targets=1, seed=4))
    assert [s["key"] for s in by_url] == [s["key"] for s in by_folder]
    for a, b in zip(by_url, by_folder):
        assert torch.equal(a["rgb"], b["rgb"]) and torch.equal(a["depth"], b["depth"])
    # two DDP ranks: equal counts from the index (no pass over the shards first)
    ranks = [LarmShards(built, inputs=1, targets=1, rank=r, world_size=2) for r in (0, 1)]
    assert all(isinstance(r.counts, dict) and r.counts for r in ranks)
    keys = [[s["key"] for s in r] for r in ranks]
    assert len(keys[0]) == len(keys[1]) and set(keys[0]) | set(keys[1]) == \
        {s["key"] for s in by_folder}
    test = list(LarmShards(built, split="test", inputs=1, targets=1, shuffle=False))
    assert test and all(s["key"] in {x["key"] for x in
                                     LarmShards(local, split="test", inputs=1, targets=1)}
                        for s in test)


def test_verify_stats_qa_and_export_take_the_url(s3, built, local, tmp_path, capsys):
    from artgen.shards.verify import verify
    assert main(["shards", "verify", built]) == 0
    assert f"MB read from {built}): ok" in capsys.readouterr().out
    shards = sum(p.stat().st_size for p in local.glob("*.tar"))
    bookkeeping = sum((local / n).stat().st_size for n in ("index.jsonl", "manifest.json",
                                                          "build.json"))
    assert shards < verify(built).bytes_read <= shards + bookkeeping + 10_000
    assert main(["shards", "stats", built, "--json"]) == 0
    remote = json.loads(capsys.readouterr().out)
    assert main(["shards", "stats", str(local), "--json"]) == 0
    assert remote == json.loads(capsys.readouterr().out)
    assert main(["qa", built, "--no-progress"]) == 0
    assert "0 failing" in capsys.readouterr().out
    # export reads every sample's metadata at the URL: the same verdict as on the folder
    # (this mixed-plan build is no LARM layout), naming the URL
    larm = ["--format", "larm", "--resolution", "32"]
    assert main(["export", built, *larm, "--out", str(tmp_path / "x")]) == 2
    by_url = capsys.readouterr().err
    assert main(["export", str(local), *larm, "--out", str(tmp_path / "y")]) == 2
    assert by_url.replace(built, "BUILD") == capsys.readouterr().err.replace(str(local), "BUILD")
    assert f"export of {built} refused: 1 problem" in by_url
    # a sample corrupted at the URL is found by verify, which read it
    shard = sorted(p for p in s3.ls(built) if p.endswith(".tar"))[0]
    good = s3.cat_file(shard)
    middle = len(good) // 2
    s3.pipe_file(shard, good[:middle] + bytes([good[middle] ^ 0xFF]) + good[middle + 1:])
    try:
        assert main(["shards", "verify", built]) == 1
        assert shard.rsplit("/", 1)[-1] in capsys.readouterr().out
    finally:
        s3.pipe_file(shard, good)


def test_datasets_reads_the_url_build_through_its_data_files(s3, built, local):
    import datasets
    import torch

    from artgen.shards.hub import larm_sample, load_arguments
    from artgen.shards.loader import LarmShards
    arguments = load_arguments(built)
    files = arguments["data_files"]
    assert set(files) == {"train", "test"} and all(u.startswith(built) for u in files["train"])
    rows = datasets.load_dataset("webdataset", **arguments)
    local_rows = datasets.load_dataset(str(local))
    assert {s: len(rows[s]) for s in rows} == {s: len(local_rows[s]) for s in local_rows}
    ours = {s["key"]: s for s in LarmShards(local, inputs=1, targets=1, shuffle=False)}
    assert len(rows["train"]) == len(ours)
    for row in rows["train"]:
        theirs = larm_sample(row, inputs=1, targets=1)
        assert torch.equal(theirs["rgb"], ours[theirs["key"]]["rgb"])


@pytest.mark.slow
def test_a_ray_cluster_with_no_shared_folder_builds_to_the_url_and_survives_a_lost_node(
        s3, recipe_path, local, monkeypatch):
    """Two one-CPU nodes (`ray.cluster_utils.Cluster`) that share nothing but the URL:
    each stages in its own folder and fetches the generated objects from the URL; one
    node removed once the first shard lands; every sample made, the same bytes as the
    local build."""
    ray = pytest.importorskip("ray")
    import threading

    from ray.cluster_utils import Cluster

    from artgen.builder import ray_executor
    from artgen.shards.verify import verify
    from artgen.storage import Store
    monkeypatch.setattr(ray_executor, "READY_S", 5.0)
    url = "s3://bkt/builds/ray"
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0})
    try:
        nodes = [cluster.add_node(num_cpus=1) for _ in range(2)]
        cluster.wait_for_nodes()
        ray.init(address=cluster.address, log_to_driver=False)

        def lose_a_node():
            while not any(p.endswith(".tar") for p in s3.find(url)):
                time.sleep(0.1)
            cluster.remove_node(nodes[1])
        threading.Thread(target=lose_a_node, daemon=True).start()
        summary = Build(load_recipe(recipe_path), url).run(workers=2, executor="ray",
                                                            progress=False)
    finally:
        ray.shutdown()
        cluster.shutdown()
    assert summary.samples == 6 and summary.failures == 0 and verify(url).ok
    assert checksums(s3.cat_file(f"{url}/index.jsonl").decode().splitlines()) == \
        checksums((local / "index.jsonl").read_text().splitlines())
    staged = [p for p in Store(url).cache("nodes").iterdir() if p.is_dir()]
    assert staged and all((p / "objects").is_dir() and not list(p.glob("*.tar"))
                          for p in staged)           # fetched objects, shards uploaded


def test_a_url_build_deleted_and_begun_again_reuses_nothing_staged_for_the_old_one(
        s3, recipe_path):
    from artgen.storage import Store
    url = "s3://bkt/builds/again"
    Build(load_recipe(recipe_path), url).run(workers=1, progress=False)
    copy = BuildFolder(Store(url).cache())
    stale = copy.partial_dir("train-000000.tar")
    stale.mkdir(parents=True)
    (stale / "x.tar").write_bytes(b"staged for the deleted build")
    s3.rm(url, recursive=True)
    again = Build(load_recipe(recipe_path), url).run(workers=1, progress=False)
    assert again.rendered_now == again.samples == 6 and not stale.exists()


def test_a_store_reaches_the_endpoint_the_environment_names_now(s3, monkeypatch):
    """fsspec keeps one client per URL's settings, made with the environment of its
    day: a Store (and a reader's stream) opened after the endpoint changed reaches the
    new service, not the first one (seen as a module's builds refused by a server an
    earlier module had stopped)."""
    from helpers import S3Server
    from artgen.storage import Store
    Store("s3://bkt/ends").write_bytes("which.txt", b"first")
    other = S3Server()
    try:
        monkeypatch.setenv("AWS_ENDPOINT_URL", other.env["AWS_ENDPOINT_URL"])
        other.filesystem().mkdir("bkt")
        assert Store("s3://bkt/ends").read_bytes("which.txt") is None
        Store("s3://bkt/ends").write_bytes("which.txt", b"second")
        from artgen.storage import register_gopen
        register_gopen()
        from webdataset.gopen import gopen
        with gopen("s3://bkt/ends/which.txt") as stream:
            assert stream.read() == b"second"
    finally:
        other.stop()
