"""Builds: recipe validation, executors agree bit for bit, failures are recorded, a
killed build resumes without rendering anything twice."""
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from artgen.builder import Build, load_recipe, parse_recipe
from artgen.errors import SpecError
from artgen.shards import read_tar, sample_sha256
from artgen.shards.folder import BuildFolder
from helpers import tiny_recipe


def tiny(tmp_path, specs=("table", "storage_furniture"), per_joint=2, extra="",
         name="tiny.toml", views=2, size=48):
    return load_recipe(tiny_recipe(tmp_path / name, specs, per_joint, seed=3, views=views,
                                   size=size, per_shard=3, extra=extra))


def index_of(out):
    return BuildFolder(out).index()


@pytest.mark.parametrize("table, field", [
    ({"name": "x", "sede": 1}, "sede"),
    ({"objects": {"source": "shapenet"}}, "objects.source"),
    ({"variants": {"per_joint": "eight"}}, "variants.per_joint"),
    ({"variants": {"scale_range": [2.0, 1.0]}}, "variants.scale_range"),
    ({"joints": {"types": ["planar"]}}, "joints.types"),
    ({"render": {"backend": "povray"}}, "render.backend"),
    ({"plan": {"views": 0}}, "plan"),
    ({"plan": {"camera": {"fov_deg": [10, 200]}}}, "plan"),
    ({"plan": {"camera": {"widht": 64}}}, "plan.camera.widht"),
    ({"split": {"test_share": 1.5}}, "split.test_share"),
    ({"split": {"test_share": 0.5, "val_share": 0.6}}, "split.val_share"),
    ({"joints": {"max_per_object": -1}}, "joints.max_per_object"),
])
def test_bad_recipes_name_the_field(table, field):
    with pytest.raises(SpecError) as err:
        parse_recipe(table, "r.toml")
    assert err.value.field == field and "r.toml" in str(err.value)


def test_a_cap_on_target_joints_per_object_keeps_the_same_ones_every_run(tmp_path):
    """joints.max_per_object: an object with more target joints keeps that many, drawn
    from the seed (the same every plan, another draw for another seed)."""
    from artgen.builder.jobs import plan_build
    every = plan_build(tiny(tmp_path, specs=("storage_furniture",)), tmp_path / "a")
    (obj,) = every.objects
    assert len(obj.joints) >= 2
    capped = [plan_build(tiny(tmp_path, specs=("storage_furniture",),
                              extra="[joints]\nmax_per_object = 1\n"), tmp_path / d)
              for d in ("b", "c")]
    kept = [c.objects[0].joints for c in capped]
    assert kept[0] == kept[1] and len(kept[0]) == 1 and set(kept[0]) < set(obj.joints)
    assert [j for j in obj.joints if j in kept[0]] == kept[0]          # the object's order
    assert {j.joint for j in capped[0].jobs} == set(kept[0])
    draws = {tuple(plan_build(parse_recipe({**{"seed": s}, "objects": {
        "specs": ["storage_furniture"]}, "joints": {"max_per_object": 1}}, "r.toml"),
        tmp_path / f"s{s}").objects[0].joints) for s in range(6)}
    assert len(draws) > 1                                              # the seed draws


def test_a_table_parsed_twice_gives_the_same_recipe_and_is_left_alone():
    """parse_recipe popped the camera out of the caller's table: a recipe dict parsed a
    second time (a benchmark's 1, 2, 4 workers) silently rendered at the default 256 px."""
    import copy
    table = {"plan": {"views": 4, "camera": {"width": 96, "height": 96}},
             "objects": {"specs": ["safe"]}}
    before = copy.deepcopy(table)
    first, second = parse_recipe(table, "r.toml"), parse_recipe(table, "r.toml")
    assert table == before and first.record() == second.record()
    assert second.plan.camera.width == 96


def test_partnet_recipe_needs_a_root_and_shipped_recipes_parse(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text('[objects]\nsource = "partnet"\n')
    with pytest.raises(SpecError, match="data_root"):
        load_recipe(path)
    assert load_recipe(path, data_root=str(tmp_path)).objects.data_root == str(tmp_path)
    from artgen import resources
    DEMO_RECIPE = resources.folder("asset_specs") / "demo.toml"
    paper = load_recipe(DEMO_RECIPE.parent / "larm_paper.toml", data_root=str(tmp_path))
    assert paper.plan.views == 32 and paper.plan.camera.width == 512
    assert paper.variants.per_joint == 8 and "Oven" in paper.split.held_out_categories
    assert load_recipe(DEMO_RECIPE).objects.source == "procedural"


def test_one_and_two_workers_write_identical_shards(tmp_path):
    recipe = tiny(tmp_path)
    one = Build(recipe, tmp_path / "one").run(workers=1, progress=False)
    two = Build(recipe, tmp_path / "two").run(workers=2, progress=False)
    assert one.samples == two.samples == 6 and one.failures == two.failures == 0
    shards = sorted(p.name for p in (tmp_path / "one").glob("*.tar"))
    assert shards == sorted(p.name for p in (tmp_path / "two").glob("*.tar"))
    for name in shards:
        assert (tmp_path / "one" / name).read_bytes() == (tmp_path / "two" / name).read_bytes()
    entries = index_of(tmp_path / "one")
    assert sorted(e.key for e in entries) == sorted(e.key for e in index_of(tmp_path / "two"))
    for e in entries:                                  # the index matches the shards
        members = read_tar(tmp_path / "one" / e.shard)[e.key]
        assert sample_sha256(members) == e.sha256
        meta = json.loads(members["meta.json"])
        assert meta["split"] == e.split and len(meta["views"]) == 2
    manifest = json.loads((tmp_path / "one" / "manifest.json").read_text())
    assert manifest["complete"] and manifest["samples"] == 6
    train, test = manifest["splits"]["train"]["objects"], manifest["splits"]["test"]["objects"]
    assert len(train) == len(test) == 1 and not set(train) & set(test)   # split by object
    again = Build(recipe, tmp_path / "one").run(progress=False)             # nothing to do
    assert again.rendered_now == 0 and again.samples == 6
    other = tiny(tmp_path, per_joint=1, name="other.toml")
    with pytest.raises(Exception, match="another recipe .variants.per_joint: 2 in the folder, 1"):
        Build(other, tmp_path / "one").run(progress=False)
    # a folder built by an artgen without a newer setting resumes while it is at its default
    stamp = tmp_path / "one" / "build.json"
    record = json.loads(stamp.read_text())
    del record["recipe"]["plan"]["camera"]["small_parts"]
    stamp.write_text(json.dumps(record))
    assert Build(recipe, tmp_path / "one").run(progress=False).rendered_now == 0
    recipe.plan.camera.small_parts = "aim"
    with pytest.raises(Exception, match="small_parts = 'aim' is new"):
        Build(recipe, tmp_path / "one").run(progress=False)
    # where the objects are read from is no part of what the build is
    recipe.plan.camera.small_parts = "refuse"
    recipe.objects.data_root = str(tmp_path / "elsewhere")
    assert Build(recipe, tmp_path / "one").run(progress=False).rendered_now == 0


def test_broken_objects_are_recorded_and_the_build_goes_on(tmp_path, partnet_root):
    root = tmp_path / "root"
    shutil.copytree(partnet_root / "40147", root / "40147")
    (root / "99999").mkdir()
    (root / "99999" / "mobility.urdf").write_text("<robot name='x'><link name='a'>")
    path = tmp_path / "p.toml"
    path.write_text('[objects]\nsource = "partnet"\n[variants]\nper_joint = 1\n'
                    '[plan]\nviews = 2\n[plan.camera]\nwidth = 48\nheight = 48\n')
    summary = Build(load_recipe(path, data_root=str(root)), tmp_path / "out").run(
        progress=False)
    assert summary.samples == 2 and summary.failures == 1
    failure = json.loads((tmp_path / "out" / "failures.jsonl").read_text())
    assert failure["object"] == "99999" and failure["stage"] == "load"
    assert "mobility.urdf" in failure["error"]


def test_a_render_past_its_timeout_is_retried_then_recorded(tmp_path):
    recipe = tiny(tmp_path, specs=("table",), per_joint=1, views=32, size=256,
                  extra="[render]\ntimeout_s = 0.2\nretries = 1\n")
    summary = Build(recipe, tmp_path / "out").run(progress=False)
    assert summary.samples == 0 and summary.failures == 1
    failure = json.loads((tmp_path / "out" / "failures.jsonl").read_text())
    assert "timed out" in failure["error"] and "2 attempts" in failure["error"]
    assert failure["stage"] == "render"


@pytest.mark.slow
def test_a_killed_build_resumes_and_renders_nothing_twice(tmp_path):
    recipe_path = tiny(tmp_path, specs=("storage_furniture", "refrigerator", "table"),
                       per_joint=4).path
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "artgen.cli", "build", recipe_path, "--out", str(out),
           "--workers", "2", "--no-progress"]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:      # kill once some work is finished, not all
        try:
            staged = list(out.glob(".partial/*/*.tar"))
        except FileNotFoundError:           # a shard's staging removed as it was listed
            staged = []
        index = out / "index.jsonl"
        if (index.exists() and index.stat().st_size) or len(staged) >= 3:
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)     # the driver and its workers, no clean-up
    proc.wait()
    indexed = {e.key for e in index_of(out)} if (out / "index.jsonl").exists() else set()
    staged = {p.stem for p in out.glob(".partial/*/*.tar")}
    finished_before = indexed | staged
    assert 0 < len(finished_before) < 20
    summary = Build(load_recipe(recipe_path), out).run(workers=2, progress=False)
    assert summary.samples == 20 and summary.failures == 0
    assert summary.rendered_now == 20 - len(finished_before)     # nothing rendered twice
    entries = index_of(out)
    assert sorted(e.key for e in entries) == sorted({e.key for e in entries})
    for e in entries:
        assert sample_sha256(read_tar(out / e.shard)[e.key]) == e.sha256
    on_disk = [k for p in out.glob("*.tar") for k in read_tar(p)]
    assert sorted(on_disk) == sorted(e.key for e in entries)   # no duplicate, no extra
    assert not (out / ".partial").exists() and not list(out.glob(".*.tmp*"))


@pytest.mark.slow
def test_ray_executor_writes_the_same_shards_as_local(tmp_path):
    pytest.importorskip("ray")
    recipe = tiny(tmp_path)
    recipe.render.timeout_s = 30
    Build(recipe, tmp_path / "local").run(workers=2, progress=False)
    first = Build(recipe, tmp_path / "ray1").run(workers=1, executor="ray", progress=False)
    # the same process's Ray has 1 CPU now: 2 workers must not wait for a second one
    summary = Build(recipe, tmp_path / "ray").run(workers=2, executor="ray", progress=False)
    import ray
    ray.shutdown()
    assert first.samples == 6
    assert summary.samples == 6 and summary.rendered_now == 6 and summary.failures == 0
    names = sorted(p.name for p in (tmp_path / "local").glob("*.tar"))
    assert names == sorted(p.name for p in (tmp_path / "ray").glob("*.tar"))
    for name in names:
        assert (tmp_path / "local" / name).read_bytes() == (tmp_path / "ray" / name).read_bytes()


@pytest.mark.slow
def test_a_ray_build_on_two_nodes_survives_losing_one_and_ends_when_all_are_gone(
        tmp_path, monkeypatch):
    """A simulated cluster (`ray.cluster_utils.Cluster`: a head without CPUs, two
    worker nodes of one CPU, the output folder shared as a real cluster's must be). A
    node removed mid-build costs its shard's time: the shard runs again on the node
    left, no sample is lost. With every node gone the build ends within a bounded time
    with a clear error, and the rerun on a new node finishes it."""
    ray = pytest.importorskip("ray")
    import threading

    from artgen.builder import BuildError
    from artgen.builder import ray_executor
    from artgen.shards.verify import verify
    from ray.cluster_utils import Cluster
    monkeypatch.setattr(ray_executor, "READY_S", 5.0)
    recipe = tiny(tmp_path, specs=("table", "trash_can", "safe", "storage_furniture"),
                  per_joint=3)
    recipe.shards.samples_per_shard, recipe.render.timeout_s = 2, 60
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0})
    try:
        nodes = [cluster.add_node(num_cpus=1) for _ in range(2)]
        cluster.wait_for_nodes()
        ray.init(address=cluster.address, log_to_driver=False)

        def remove_after_first_shard(out, which):
            while not list(out.glob("*.tar")):
                time.sleep(0.1)
            for node in which:
                cluster.remove_node(node)

        out = tmp_path / "lost"
        threading.Thread(target=remove_after_first_shard, args=(out, nodes[1:]),
                         daemon=True).start()
        summary = Build(recipe, out).run(workers=2, executor="ray", progress=False)
        assert summary.samples == 15 and summary.failures == 0 and verify(out).ok
        out = tmp_path / "gone"
        threading.Thread(target=remove_after_first_shard, args=(out, nodes[:1]),
                         daemon=True).start()
        started = time.monotonic()
        with pytest.raises(BuildError, match="no node left"):
            Build(recipe, out).run(workers=1, executor="ray", progress=False)
        assert time.monotonic() - started < 300     # it ends, not hangs (even when loaded)
        cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        summary = Build(recipe, out).run(workers=1, executor="ray", progress=False)
        assert summary.samples == 15 and verify(out).ok
    finally:
        ray.shutdown()
        cluster.shutdown()


def check_trainer_figures(out, info):
    """The stats a trainer asks for against the decoded samples themselves."""
    from artgen.contract import decode
    for split, figures in info["splits"].items():
        rgb, depth, qs, types = [], [], [], []
        for key, members in BuildFolder(out).samples(split):
            meta = json.loads(members["meta.json"])
            types.append(meta["target_joint"]["type"])
            for i, view in enumerate(meta["views"]):
                rgb.append(decode(members, i, "rgb").reshape(-1, 3) / 255.0)
                d = decode(members, i, "depth")
                depth.append(d[d > 0])
                qs.append(view["q"])
        rgb, depth = np.concatenate(rgb), np.concatenate(depth)
        np.testing.assert_allclose(figures["rgb_mean"], rgb.mean(0), atol=1e-4)
        np.testing.assert_allclose(figures["rgb_std"], rgb.std(0), atol=1e-4)
        assert figures["depth_range"] == pytest.approx([depth.min(), depth.max()])
        assert figures["q_histogram"] == np.histogram(qs, 10, (0, 1))[0].tolist()
        assert sum(figures["joint_types"].values()) == figures["samples"] == len(types)


def test_verify_finds_truncation_corruption_and_strays(tmp_path, capsys):
    from artgen.cli.main import main
    from artgen.shards.stats import stats
    from artgen.shards.verify import verify
    out = tmp_path / "out"
    Build(tiny(tmp_path), out).run(progress=False)
    assert verify(out).ok and verify(out).samples == 6
    info = stats(out)
    assert info["samples"] == 6 and sum(s["objects"] for s in info["splits"].values()) == 2
    check_trainer_figures(out, info)
    assert main(["shards", "verify", str(out)]) == 0
    shards = sorted(out.glob("*.tar"))
    data = bytearray(shards[0].read_bytes())
    spot = data.find(b"PNG")                              # a byte inside an image
    data[spot + 40] ^= 0xFF
    shards[0].write_bytes(bytes(data))
    shards[1].write_bytes(shards[1].read_bytes()[:1000])  # truncated
    (out / "train-999999.tar").write_bytes(shards[2].read_bytes())
    problems = "\n".join(verify(out).problems)
    assert f"{shards[0].name}: " in problems and "checksum" in problems
    assert f"{shards[1].name}: " in problems
    assert "train-999999.tar: a shard the index does not list" in problems
    assert main(["shards", "verify", str(out)]) == 1
    assert "problems" in capsys.readouterr().out


@pytest.mark.parametrize("share, test_objects", [(0.0, 0), (0.5, 3), (0.9, 5), (1.0, 6)])
def test_splits_are_by_object_and_share_one_holds_every_object_out(tmp_path, share,
                                                                   test_objects):
    from artgen.builder.jobs import plan_build
    recipe = tiny(tmp_path, specs=("table", "safe", "trash_can"),
                  extra=f"[split]\ntest_share = {share}\n")
    recipe.objects.per_spec = 2
    plan = plan_build(recipe, tmp_path / "out")
    by_object = {}
    for job in plan.jobs:
        by_object.setdefault(job.object, set()).add(job.split)
    assert len(by_object) == 6 and all(len(s) == 1 for s in by_object.values())
    assert sum(s == {"test"} for s in by_object.values()) == test_objects


@pytest.mark.parametrize("test, val, counts", [(0.2, 0.0, (1, 0)), (0.2, 0.2, (1, 1)),
                                               (0.5, 0.5, (3, 3)), (0.0, 0.01, (0, 1))])
def test_a_val_share_takes_objects_from_train_and_leaves_test_as_it_was(tmp_path, test, val,
                                                                        counts):
    from artgen.builder.jobs import plan_build

    def splits(val_share):
        recipe = tiny(tmp_path, specs=("table", "safe", "trash_can"),
                      extra=f"[split]\ntest_share = {test}\nval_share = {val_share}\n")
        recipe.objects.per_spec = 2
        return {j.object: j.split for j in plan_build(recipe, tmp_path / "out").jobs}
    plain, with_val = splits(0.0), splits(val)
    got = [sum(s == name for s in with_val.values()) for name in ("test", "val")]
    assert tuple(got) == counts
    assert {o for o, s in plain.items() if s == "test"} == \
        {o for o, s in with_val.items() if s == "test"}
    assert all(plain[o] == "train" for o, s in with_val.items() if s == "val")
    if test + val < 1:
        assert "train" in with_val.values()


@pytest.mark.slow
def test_a_ray_node_that_does_not_see_the_output_folder_ends_the_build_naming_it(
        tmp_path, monkeypatch):
    """Every Ray worker checks at start that it sees a file the driver wrote into the
    build folder. A node on another filesystem (here: a check file that is nowhere)
    stops the build with its address and the requirement, before any shard is run."""
    ray = pytest.importorskip("ray")
    from artgen.builder import BuildError
    from artgen.builder.target import FolderTarget
    real = FolderTarget(tmp_path / "out2").node_probe()    # the real one: in the build
    assert Path(real).is_file() and Path(real).parent == \
        BuildFolder(tmp_path / "out2").partial_dir()
    monkeypatch.setattr(FolderTarget, "node_probe",
                        lambda self: str(tmp_path / "elsewhere" / "node-check"))
    recipe = tiny(tmp_path, specs=("table",), per_joint=1)
    try:
        with pytest.raises(BuildError, match=r"Ray node [\d.]+ does not see the output"):
            Build(recipe, tmp_path / "out").run(workers=1, executor="ray", progress=False)
    finally:
        ray.shutdown()
    assert not list((tmp_path / "out").glob("*.tar"))


def test_a_root_mixing_sources_records_where_each_object_came_from(partnet_root, tmp_path):
    """One root of PartNet-format folders: a real object and a procedural one. Each
    job's source (a sample's `object.source`) is its folder's own provenance."""
    from artgen.assets import builtin_specs, generate
    from artgen.builder import plan_build
    from artgen.builder.recipe import parse_recipe
    root = tmp_path / "root"
    root.mkdir()
    (root / "7128").symlink_to(partnet_root / "7128")
    made = generate(next(s for s in builtin_specs() if s.name == "safe"), 0, root)
    recipe = parse_recipe({"objects": {"source": "partnet", "data_root": str(root)},
                           "variants": {"per_joint": 1}}, "r.toml")
    sources = {j.object: j.source for j in plan_build(recipe, tmp_path / "out").jobs}
    assert sources == {"7128": "partnet-mobility:7128",
                       made.name: f"artgen-procedural:{made.name}"}
