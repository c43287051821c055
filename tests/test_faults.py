"""Fault injection: artgen used as a careless, unlucky or hostile user would use it.

Each test is one case of docs/promises.md and asserts the promise itself: the build
stops on a full disk and finishes on the rerun with nothing recorded as failed; one
build at a time holds a folder; nothing is written or deleted outside the folder the
user named; a checkpoint runs no code; a corrupt shard, member or checkpoint is
named, never trained on; bad input ends in one line naming the file (exit 2), the
machine's problems in exit 3, and bugs still show their traceback.
"""
import json
import os
import pickle
import shutil
import subprocess
import sys
import tarfile
import time
from pathlib import Path

import numpy as np
import pytest

from artgen.builder import Build, load_recipe
from artgen.shards.folder import BuildFolder
from artgen.shards.staging import Staging
from artgen.cli.main import main
from artgen.errors import AssetError, DataError, SpecError
from artgen.shards.tar import read_tar, sample_sha256, write_tar
from helpers import tiny_recipe

def recipe_file(tmp_path, specs=("table",), per_joint=1, extra="") -> Path:
    return tiny_recipe(tmp_path / "r.toml", specs, per_joint, name="faults",
                       test_share=0.0, extra=extra)


def fresh_copy(built: Path, tmp_path: Path) -> Path:
    """A test's own copy of a build made once (its recipe beside it): tests here break
    builds on purpose, and copying is far cheaper than rendering again."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    for recipe in built.parent.glob("*.toml"):
        shutil.copy2(recipe, tmp_path / recipe.name)
    shutil.copytree(built, tmp_path / built.name, symlinks=True)
    return tmp_path / built.name


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("faults")
    out = root / "build"
    Build(load_recipe(recipe_file(root, ("table", "trash_can"))), out).run(progress=False)
    return out


@pytest.fixture()
def build(built, tmp_path) -> Path:
    return fresh_copy(built, tmp_path)


@pytest.fixture(scope="module")
def scenes_built(tmp_path_factory) -> Path:
    """One sample LVSM's export takes: 27 cameras at the one state q=0."""
    root = tmp_path_factory.mktemp("scenes")
    path = recipe_file(root).read_text().replace(
        "views = 2", 'mode = "paired"\nviews = 27\nstates = [0.0]')
    (root / "r.toml").unlink()
    (root / "s.toml").write_text(path)
    out = root / "scenes"
    Build(load_recipe(root / "s.toml"), out).run(progress=False)
    return out


@pytest.fixture()
def scene_build(scenes_built, tmp_path) -> Path:
    return fresh_copy(scenes_built, tmp_path)


def outside_files(root: Path, inside: Path) -> set[Path]:
    return {p for p in root.rglob("*") if not p.is_relative_to(inside)}


def error_of(capsys, argv) -> tuple[int, str]:
    code = main(argv)
    return code, capsys.readouterr().err


# -- data loss --------------------------------------------------------------------------
@pytest.fixture()
def small_disk(tmp_path):
    """A 400 kB tmpfs at tmp_path/disk (root only: CI runs as root)."""
    disk = tmp_path / "disk"
    disk.mkdir()
    if os.geteuid() != 0 or subprocess.run(
            ["mount", "-t", "tmpfs", "-o", "size=400k", "tmpfs", str(disk)],
            capture_output=True).returncode:
        pytest.skip("mounting a small tmpfs needs root (the full-disk case)")
    yield disk
    subprocess.run(["umount", "-l", str(disk)], check=False)


def test_a_full_disk_stops_the_build_and_the_rerun_finishes_every_sample(
        small_disk, tmp_path, capsys):
    path = recipe_file(tmp_path, ("table", "trash_can", "safe", "microwave"), per_joint=3)
    out = small_disk / "b"
    code, err = error_of(capsys, ["build", str(path), "--out", str(out), "--no-progress"])
    assert code == 3 and err.startswith(f"artgen: error: no space left on device: {out}")
    assert "Traceback" not in err
    assert BuildFolder(out).failures() == []              # nothing blamed on a variant
    manifest = out / "manifest.json"
    assert not manifest.exists() or not json.loads(manifest.read_text())["complete"]
    subprocess.run(["mount", "-o", "remount,size=64m", str(small_disk)], check=True)
    assert main(["build", str(path), "--out", str(out), "--no-progress"]) == 0
    done = json.loads(manifest.read_text())
    assert done["complete"] and done["missing"] == 0 and done["failures"] == 0
    assert done["samples"] == done["planned"] == len(BuildFolder(out).index())
    assert main(["shards", "verify", str(out)]) == 0


def test_a_read_only_output_folder_is_named_not_a_traceback(small_disk, tmp_path, capsys):
    subprocess.run(["mount", "-o", "remount,ro", str(small_disk)], check=True)
    code, err = error_of(capsys, ["build", str(recipe_file(tmp_path)), "--out",
                                  str(small_disk / "b"), "--no-progress"])
    assert code == 3 and "read-only file system" in err and str(small_disk) in err
    assert "Traceback" not in err and "TypeError" not in err


def test_a_second_build_of_a_folder_is_refused_naming_the_first(tmp_path, capsys):
    out = tmp_path / "b"
    out.mkdir()
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from artgen.shards.staging import Staging\n"
         "with Staging(sys.argv[1]).lock():\n    print('held', flush=True)\n"
         "    time.sleep(60)", str(out)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        code, err = error_of(capsys, ["build", str(recipe_file(tmp_path)), "--out", str(out),
                                      "--no-progress"])
        assert code == 3 and f"{out} is being built by process {holder.pid}" in err
        assert not (out / "index.jsonl").exists()          # the second build wrote nothing
    finally:
        holder.kill()
        holder.wait()
    assert main(["build", str(recipe_file(tmp_path)), "--out", str(out),
                 "--no-progress"]) == 0                    # the kernel dropped the lock


def test_stale_temporaries_of_a_killed_build_are_cleaned_on_the_rerun(build):
    stale = [build / ".train-000000.tar.tmp-99999", build / ".manifest.json.tmp-99999"]
    (build / ".partial" / "train-000000.tar").mkdir(parents=True)
    stale.append(build / ".partial" / "train-000000.tar" / ".x_000.tar.tmp-99999")
    for p in stale:
        p.write_bytes(b"half written")
    Build(load_recipe(build.parent / "r.toml"), build).run(progress=False)
    assert not any(p.exists() for p in stale)


# -- reaching outside --------------------------------------------------------------------
class Payload:
    """What a crafted checkpoint pickles: unpickling it would run a command."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


def test_a_checkpoint_that_would_run_code_is_refused_everywhere(build, tmp_path, capsys):
    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.pt"
    with open(evil, "wb") as f:
        pickle.dump({"model": Payload(marker)}, f)
    import torch
    torch.save({"format": "artgen-checkpoint-1", "state": Payload(marker)}, tmp_path / "z.pt")
    for ckpt in (evil, tmp_path / "z.pt"):
        code, err = error_of(capsys, ["larm", "infer", str(ckpt), "--build", str(build),
                                      "--key", BuildFolder(build).index()[0].key,
                                      "--out", str(tmp_path / "o")])
        assert code == 2 and str(ckpt) in err and "can load safely" in err
        code, err = error_of(capsys, ["eval", str(build / "objects" / "table-1"),
                                      "--checkpoint", str(ckpt), "--out", str(tmp_path / "e")])
        assert code == 2 and "can load safely" in err
    config = tmp_path / "c.toml"
    config.write_text('[model]\nwidth = 32\nlayers = 1\nheads = 2\n[data]\nsize = 32\n'
                      'inputs = 1\ntargets = 1\nworkers = 0\n[optim]\nsteps = 1\n'
                      'batch_size = 1\n')
    code, err = error_of(capsys, ["larm", "train", str(config), "--build", str(build),
                                  "--init-from", str(evil), "--out", str(tmp_path / "r")])
    assert code == 2 and "can load safely" in err
    (tmp_path / "r2" / "checkpoints").mkdir(parents=True)
    (tmp_path / "r2" / "checkpoints" / "step_00000009.pt").write_bytes(evil.read_bytes())
    code, err = error_of(capsys, ["larm", "train", str(config), "--build", str(build),
                                  "--out", str(tmp_path / "r2")])
    assert code == 2 and "none of the 1 checkpoints" in err
    assert not marker.exists()


def test_a_checkpoint_with_flipped_bytes_is_refused_and_resume_falls_back(build, tmp_path,
                                                                           caplog):
    from artgen.larm import checkpoint
    from artgen.larm.config import parse_config
    from artgen.larm.train import Trainer
    config = parse_config({"model": {"width": 32, "layers": 1, "heads": 2},
                           "data": {"build": str(build), "size": 32, "inputs": 1,
                                    "mode": "pretrain",
                                    "targets": 1, "workers": 0},
                           "optim": {"steps": 4, "batch_size": 1},
                           "log": {"checkpoint_every": 2, "samples_every": 0},
                           "loss": {"perceptual": 0.0}})
    Trainer(config, tmp_path / "run").run(progress=False)
    older, latest = checkpoint.checkpoints(tmp_path / "run" / "checkpoints")[-2:]
    data = bytearray(latest.read_bytes())
    data[len(data) // 2] ^= 0xFF                        # inside the tensors' bytes
    latest.write_bytes(bytes(data))
    with pytest.raises(DataError, match="does not match its checksum|can load safely"):
        checkpoint.load(latest)
    with caplog.at_level("WARNING"):
        resumed = Trainer(config, tmp_path / "run")
    assert resumed.step == 2 and str(latest) in caplog.text
    assert "resuming from the checkpoint before it" in caplog.text and older.exists()


def rewritten(build: Path, edit) -> tuple[str, dict]:
    """The build's first sample rewritten by `edit(key, members) -> (key, members)`,
    with its index entry (key and sha256) made to match, as a careful forger would."""
    folder = BuildFolder(build)
    entry = folder.index()[0]
    shard = folder.shard_path(entry.shard)
    samples = read_tar(shard)
    members = samples.pop(entry.key)
    key, members = edit(entry.key, members)
    write_tar(shard, [(key, members), *samples.items()])
    lines = [json.loads(line) for line in folder.index_path.read_text().splitlines()]
    lines[0].update(key=key, sha256=sample_sha256(members))
    folder.index_path.write_text("".join(json.dumps(e) + "\n" for e in lines))
    return key, members


def test_an_export_of_a_hostile_shard_reaches_nothing_outside_out(scene_build, tmp_path,
                                                                   capsys):
    out = tmp_path / "export"
    out.mkdir()
    (out / "mine.txt").write_text("a user's file")
    code, err = error_of(capsys, ["export", str(scene_build), "--format", "lvsm", "--out",
                                  str(out)])
    assert code == 2 and "not empty" in err                # a non-empty --out is refused
    # an object id that climbs: folders are named from keys, which are names
    key, _ = rewritten(scene_build, lambda k, m: (k, {**m, "meta.json": json.dumps(dict(
        json.loads(m["meta.json"]), object={"id": "../../escaped", "category": "x",
                                            "source": ""})).encode()}))
    before = outside_files(tmp_path, out)
    assert main(["export", str(scene_build), "--format", "lvsm", "--out", str(out),
                 "--overwrite"]) == 0
    assert outside_files(tmp_path, out) == before and not (tmp_path / "escaped").exists()
    assert (out / f"{key}_q0p00" / f"{key}_q0p00.json").is_file()
    # an empty key (a member named '.meta.json'): refused, nothing deleted
    rewritten(scene_build, lambda k, m: ("", m))
    for fmt in ("lvsm", "larm"):
        code, err = error_of(capsys, ["export", str(scene_build), "--format", fmt, "--out",
                                      str(out), "--overwrite"])
        assert code == 2 and "sample key '' is empty" in err
    assert (out / "mine.txt").read_text() == "a user's file"
    assert (out / f"{key}_q0p00" / f"{key}_q0p00.json").is_file()
    assert outside_files(tmp_path, out) == before


def test_an_export_of_a_corrupt_sample_stops_naming_it(scene_build, tmp_path):
    from artgen.shards.export import export
    shard = next(scene_build.glob("*.tar"))
    data = bytearray(shard.read_bytes())
    data[data.index(b"IDAT") + 40] ^= 0xFF              # inside the first PNG's pixels
    shard.write_bytes(bytes(data))
    with pytest.raises(DataError, match=rf"{shard}: sample .* differs from its checksum"):
        export(scene_build, "lvsm", tmp_path / "x")


def test_object_ids_that_are_paths_are_recipe_errors(tmp_path):
    for bad in ("/abs/path", "../up", "a/b"):
        path = tmp_path / "p.toml"
        path.write_text(f'[objects]\nsource = "partnet"\ndata_root = "{tmp_path}"\n'
                        f'ids = ["{bad}"]\n')
        with pytest.raises(SpecError, match=r"objects\.ids"):
            load_recipe(path)


def test_a_shard_that_crashes_its_worker_the_same_way_ends_as_a_recorded_failure(tmp_path):
    """A staged sample the worker cannot read kills it in every attempt while writing
    the shard: after `retries` the shard's variants are recorded, no endless respawn."""
    path = recipe_file(tmp_path, extra="\n[render]\nretries = 1\n")
    recipe = load_recipe(path)
    out = tmp_path / "b"
    out.mkdir()
    from artgen.builder.bookkeeping import claim
    claim(Staging(out), recipe, str(out))    # the folder is this recipe's build, begun
    from artgen.builder.jobs import plan_build
    plan = plan_build(recipe, out)
    shard, jobs = next(iter(plan.shards.items()))
    staging = BuildFolder(out).partial_dir(shard)
    staging.mkdir(parents=True)
    for job in jobs:                 # staged with its view count, so it counts as staged
        (staging / f"{job.key}.tar").write_bytes(b"not a tar at all" * 64)
        BuildFolder(out).views_path(shard, job.key).write_text('{"views": 2}')
    started = time.monotonic()
    summary = Build(recipe, out).run(progress=False)
    assert time.monotonic() - started < 120
    failures = BuildFolder(out).failures()
    assert summary.failures == len(jobs) and {f.key for f in failures} == {
        j.key for j in jobs}
    assert all("writing the shard" in f.error for f in failures)
    # the worker was lost, not the variants: a rerun tries them again and makes them
    assert all(f.retry for f in failures)
    again = Build(recipe, out).run(progress=False)
    assert again.failures == 0 and again.samples == summary.samples + len(jobs)
    assert BuildFolder(out).failures() == [] and BuildFolder(out).manifest().complete
    assert main(["shards", "verify", str(out)]) == 0


def test_a_shard_named_text_file_in_a_build_is_rendered_again_not_respawned_forever(
        build):
    """A shard replaced by 19 bytes of text and missing from the index (a lost driver,
    a user's mistake): the rerun renders its samples again, within bounds."""
    index = BuildFolder(build).index()
    shard = build / index[0].shard
    whole = shard.read_bytes()
    shard.write_text("not a tar, 19 bytes")
    kept = [json.dumps(e.record()) for e in index if e.shard != shard.name]
    (build / "index.jsonl").write_text("".join(x + "\n" for x in kept))
    started = time.monotonic()
    again = Build(load_recipe(build.parent / "r.toml"), build).run(progress=False)
    assert time.monotonic() - started < 240
    assert again.failures == 0 and again.rendered_now == len(index) - len(kept)
    assert shard.read_bytes() == whole and main(["shards", "verify", str(build)]) == 0


def test_the_loader_reads_only_the_samples_the_index_names(build):
    """An intruder sample in a shard (written by someone else, never indexed) is not
    trained on: with an index at hand, the loader reads what it names."""
    pytest.importorskip("torch")
    from artgen.shards.loader import LarmShards
    index = BuildFolder(build).index()
    shard = build / index[0].shard
    samples = list(read_tar(shard).items())
    key, members = samples[0]
    intruder = "intruder__" + key
    write_tar(shard, samples + [(intruder, members)])
    seen = [s["key"] for s in LarmShards(build, inputs=1, targets=1, mode="pretrain",
                                         shuffle=False)]
    assert intruder not in seen and sorted(seen) == sorted(e.key for e in index)


def test_a_rerun_retries_a_lost_variant_and_keeps_its_shards_other_samples(build):
    """One variant of a written shard failed for the machine's reasons (its record says
    retry): the rerun renders that one alone, rewrites the shard with it, and the
    other samples keep their bytes (their index checksums hold)."""
    import json as _json
    folder = BuildFolder(build)
    entries = folder.index()
    shard = next(e.shard for e in entries if sum(x.shard == e.shard for x in entries) > 1)
    lost = next(e for e in entries if e.shard == shard)
    samples = read_tar(folder.shard_path(shard))
    write_tar(folder.shard_path(shard), [(k, m) for k, m in samples.items() if k != lost.key])
    folder.index_path.write_text("".join(_json.dumps(e.record()) + "\n" for e in entries
                                         if e.key != lost.key))
    with folder.failures_path.open("a") as f:
        f.write(_json.dumps({"key": lost.key, "object": lost.object, "joint": lost.joint,
                             "shard": shard, "stage": "render", "error": "xatlas died",
                             "detail": "", "traceback_tail": "", "stderr_tail": "",
                             "retry": True}) + "\n")
    summary = Build(load_recipe(build.parent / "r.toml"), build).run(progress=False)
    assert summary.rendered_now == 1 and summary.failures == 0
    assert read_tar(folder.shard_path(shard)) == samples           # bytes as before
    assert {e.key: e.sha256 for e in folder.index()} == {e.key: e.sha256 for e in entries}
    assert folder.failures() == [] and main(["shards", "verify", str(build)]) == 0


def test_a_staged_sample_carries_its_view_count_and_a_tar_without_one_is_not_staged(
        build, tmp_path):
    """Finishing a shard takes each sample's view count from beside its staged tar
    (no meta.json parsed); a staged tar whose count is missing is rendered again."""
    from artgen.builder.jobs import Job
    from artgen.builder.shard_worker import finish_shard
    source = BuildFolder(build)
    entry = source.index()[0]
    members = read_tar(source.shard_path(entry.shard))[entry.key]
    folder = Staging(tmp_path / "b")
    folder.partial_dir("train-000000.tar").mkdir(parents=True)
    folder.stage("train-000000.tar", entry.key, members, 5)    # a count the meta won't give
    assert folder.staged_views("train-000000.tar", entry.key) == 5
    job = Job(key=entry.key, shard="train-000000.tar", split=entry.split,
              object=entry.object, joint=entry.joint, index=entry.index, folder="",
              source="procedural")
    (written,) = finish_shard(folder, "train-000000.tar", [job]).index
    assert written.views == 5 and written.sha256 == entry.sha256
    folder.views_path("train-000000.tar", entry.key).unlink()
    assert folder.staged_views("train-000000.tar", entry.key) is None


def test_meshes_outside_the_object_folder_are_refused_like_textures(procedural_dir,
                                                                    tmp_path):
    import shutil

    from artgen.assets import load_object
    folder = tmp_path / "obj"
    shutil.copytree(procedural_dir / "storage_furniture-0", folder)
    outside = tmp_path / "outside.obj"
    shutil.copy(folder / "textured_objs" / "original-1.obj", outside)
    (folder / "textured_objs" / "link.obj").symlink_to(outside)
    urdf = folder / "mobility.urdf"
    text = urdf.read_text()
    names = sorted({line.split('filename="')[1].split('"')[0] for line in
                    text.splitlines() if 'filename="' in line})
    assert len(names) >= 4                    # three go outside, the rest stay
    escapes = ["../outside.obj", str(outside), "textured_objs/link.obj"]
    for old, new in zip(names, escapes):
        text = text.replace(f'filename="{old}"', f'filename="{new}"')
    urdf.write_text(text)
    obj = load_object(folder)
    refused = [w for w in obj.warnings if "outside the object folder" in w]
    assert len(refused) == 3 and all("refused" in w for w in refused)
    assert {e for e in escapes if any(e in w for w in refused)} == set(escapes)
    sources = {p.source for link in obj.links.values() for p in link.parts}
    assert sources and not sources & set(escapes)


# -- silent corruption -----------------------------------------------------------------
def test_the_loader_names_an_empty_cut_or_corrupt_shard_or_skips_and_counts(build):
    pytest.importorskip("torch")
    from artgen.shards.loader import LarmShards

    def loader(source, **kw):
        return LarmShards(source, inputs=1, targets=1, mode="pretrain", **kw)

    shards = sorted(build.glob("train-*.tar"))
    assert sum(1 for _ in loader(build)) == len(BuildFolder(build).index())
    empty, cut = build / "empty.tar", build / "cut.tar"
    empty.write_bytes(b"")
    cut.write_bytes(shards[0].read_bytes()[: shards[0].stat().st_size // 2])
    for bad in (empty, cut):
        with pytest.raises(DataError, match=str(bad)):
            list(loader([str(bad)]))
        skipping = loader([str(bad), str(shards[-1])], on_error="skip", shuffle=False)
        assert len(list(skipping)) >= 1 and skipping.skipped == 1
    # a member that does not decode: the error names the shard, the sample, the member
    key, members = next(iter(read_tar(shards[0]).items()))
    broken = dict(members)
    for name in broken:
        if name.endswith(".rgb.png"):
            broken[name] = b"\x89PNG not really"
    write_tar(build / "broken.tar", [(key, broken)])
    with pytest.raises(DataError, match=rf"broken\.tar: sample {key}: "):
        list(loader([str(build / "broken.tar")]))


# -- bad input that hangs or eats the machine ----------------------------------------------
def test_huge_recipes_are_refused_at_once_with_an_estimate(tmp_path, capsys):
    for extra, field, says in (
            ("views = 1000000000\n", "plan", "would need about"),
            ("[variants]\nper_joint = 1000000000\n", "variants.per_joint", "must lie in")):
        path = tmp_path / "big.toml"
        text = recipe_file(tmp_path).read_text()
        if extra.startswith("views"):
            text = text.replace("views = 2\n", extra)
        else:
            text = text.replace("per_joint = 1\n", extra.split("\n")[1] + "\n")
        path.write_text(text)
        started = time.monotonic()
        code, err = error_of(capsys, ["build", str(path), "--dry-run"])
        assert code == 2 and f"field '{field}'" in err and says in err
        assert time.monotonic() - started < 60
    from artgen.builder.jobs import MAX_VARIANTS, plan_build
    recipe = load_recipe(recipe_file(tmp_path, per_joint=100_000))
    recipe.objects.per_spec = 1 + MAX_VARIANTS // 100_000          # tables of 1 joint
    with pytest.raises(SpecError, match="more than one build plans"):
        plan_build(recipe, tmp_path / "p")


def test_memory_is_judged_by_the_machine_that_renders_not_the_one_that_parses(
        tmp_path, capsys):
    """10,000 views of 4096x4096 (about 3.4 TB a variant): a valid recipe for a farm of
    big workers, so it parses; the dry run names this machine and says it cannot; a
    worker here refuses before it allocates (exit 3, nothing recorded as failed)."""
    import socket
    path = recipe_file(tmp_path)
    path.write_text(path.read_text().replace("views = 2", "views = 10000")
                    .replace("width = 40\nheight = 40", "width = 4096\nheight = 4096"))
    recipe = load_recipe(path)
    assert recipe.plan.variant_bytes == 10_000 * 4096 * 4096 * 20
    assert main(["build", str(path), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert f"this machine ({socket.gethostname()}," in out and "has not" in out
    assert "no calibration" in out
    started = time.monotonic()
    code, err = error_of(capsys, ["build", str(path), "--out", str(tmp_path / "b"),
                                  "--no-progress"])
    assert code == 3 and "would need about 3.36 TB of memory per variant" in err, err
    assert socket.gethostname() in err and err.count("\n") == 1
    assert time.monotonic() - started < 60
    assert BuildFolder(tmp_path / "b").failures() == []


def test_a_10000_link_chain_loads_and_inspects(tmp_path, capsys):
    links = ['<link name="l0"><visual><geometry><box size="0.1 0.1 0.1"/></geometry>'
             '</visual></link>']
    joints = []
    for i in range(1, 10_000):
        links.append(f'<link name="l{i}"/>')
        joints.append(f'<joint name="j{i}" type="revolute"><parent link="l{i - 1}"/>'
                      f'<child link="l{i}"/><origin xyz="0 0 0.01"/><axis xyz="0 0 1"/>'
                      f'<limit lower="0" upper="1"/></joint>')
    (tmp_path / "mobility.urdf").write_text("<robot name='c'>" + "".join(links + joints)
                                            + "</robot>")
    assert main(["assets", "inspect", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert out.count(" revolute ") == 9_999 and "(9999 links)" in out


def test_nan_vertices_are_dropped_naming_the_mesh_and_absurd_ranges_refused(
        procedural_dir, tmp_path):
    import shutil

    from artgen.assets import load_object
    folder = tmp_path / "obj"
    shutil.copytree(procedural_dir / "table-0", folder)
    mesh = sorted((folder / "textured_objs").glob("*.obj"))[0]
    lines = mesh.read_text().splitlines()
    first = next(i for i, line in enumerate(lines) if line.startswith("v "))
    lines[first] = "v nan 0 inf"
    mesh.write_text("\n".join(lines) + "\n")
    obj = load_object(folder)
    assert any(mesh.name in w and "NaN or infinite" in w for w in obj.warnings)
    assert all(np.isfinite(p.mesh.vertices).all() for link in obj.links.values()
               for p in link.parts)
    urdf = folder / "mobility.urdf"
    text = urdf.read_text()
    joint = text.split('type="prismatic"')[0].rsplit('name="', 1)[1].split('"')[0]
    upper = text.split('type="prismatic"')[1].split('upper="')[1].split('"')[0]
    urdf.write_text(text.replace(f'upper="{upper}"', 'upper="1e300"', 1))
    with pytest.raises(AssetError, match=rf'<joint name="{joint}">: prismatic limits'):
        load_object(folder)


def test_errors_say_what_and_where(build, tmp_path, capsys, procedural_dir):
    import shutil
    # a meta.json without views: QA names the field, no bare KeyError
    rewritten(build, lambda k, m: (k, {**m, "meta.json": json.dumps(
        {x: v for x, v in json.loads(m["meta.json"]).items() if x != "views"}).encode()}))
    code = main(["qa", str(build), "--no-progress"])
    out = capsys.readouterr().out
    assert code == 1 and "lacks 'views'" in out
    # semantics.txt that is not UTF-8: repaired, with a warning naming it
    folder = tmp_path / "obj"
    shutil.copytree(procedural_dir / "table-0", folder)
    (folder / "semantics.txt").write_bytes(b"link_0 slider drawer\xff\xfe\n")
    from artgen.assets import load_object
    warnings = load_object(folder).warnings
    assert any("semantics.txt" in w and "not UTF-8" in w for w in warnings)
    # seed -1, a billion-pixel-wide image, an --out that is a file
    for old, new, says in (("seed = 1", "seed = -1", "field 'seed'"),
                           ("width = 40", "width = 1000000000", "beyond 16384 pixels")):
        (tmp_path / "e.toml").write_text(recipe_file(tmp_path).read_text()
                                         .replace(old, new))
        code, err = error_of(capsys, ["build", str(tmp_path / "e.toml"), "--dry-run"])
        assert code == 2 and says in err and "e.toml" in err
    (tmp_path / "afile").write_text("x")
    code, err = error_of(capsys, ["build", str(recipe_file(tmp_path)), "--out",
                                  str(tmp_path / "afile")])
    assert code == 2 and "afile exists and is not a folder" in err


def test_a_bug_is_not_dressed_up_as_a_user_error(monkeypatch):
    from artgen.cli import data
    monkeypatch.setattr(data, "cmd_shards_verify", lambda args: {}["a key a bug forgot"])
    with pytest.raises(KeyError):                         # a traceback, not "error: ..."
        main(["shards", "verify", "."])


def test_the_staged_tar_reader_rejects_a_corrupt_header(build):
    from artgen.shards.tar import ShardError, iter_shard
    shard = next(build.glob("*.tar"))
    data = bytearray(shard.read_bytes())
    data[10] ^= 0x01                              # the first member header's name
    bad = build / "hdr.tar"
    bad.write_bytes(bytes(data))
    with pytest.raises((ShardError, tarfile.TarError)):
        list(iter_shard(str(bad)))


# -- integrity, round two: the folder's own files, names, half-written builds, counts --
def test_a_lock_or_log_that_is_a_symlink_is_refused_and_its_target_untouched(
        built, tmp_path, capsys):
    precious = tmp_path / "precious.txt"
    for name in (".lock", "index.jsonl", "failures.jsonl"):
        precious.write_text("keep me\nand me")        # no newline at the end: a "torn" line
        out = fresh_copy(built, tmp_path / name.strip("."))
        (out / name).unlink(missing_ok=True)
        (out / name).symlink_to(precious)
        code, err = error_of(capsys, ["build", str(out.parent / "r.toml"), "--out", str(out),
                                      "--no-progress"])
        assert code == 2 and f"{out / name}: is a symbolic link" in err, err
        assert "Traceback" not in err and err.count("\n") == 1
        assert precious.read_text() == "keep me\nand me"


@pytest.mark.parametrize("name", ["../../X", "/tmp/abs", "a/b"])
def test_a_spec_name_that_is_a_path_is_a_spec_error_and_writes_nothing(name, tmp_path,
                                                                      capsys):
    from artgen.assets.specs import builtin_spec_dir
    text = (builtin_spec_dir() / "table.toml").read_text()
    spec = tmp_path / "s.toml"
    spec.write_text(text.replace('name = "table"', f'name = "{name}"', 1))
    out = tmp_path / "deep" / "gen"
    code, err = error_of(capsys, ["assets", "generate", str(spec), "--out", str(out)])
    assert code == 2 and f"{spec}: field 'name'" in err
    recipe = recipe_file(tmp_path, (str(spec),))
    code, err = error_of(capsys, ["build", str(recipe), "--out", str(tmp_path / "b"),
                                  "--no-progress"])
    assert code == 2 and "field 'name'" in err
    assert not list(tmp_path.rglob("mobility.urdf"))


def test_two_objects_of_one_name_are_refused_or_named_apart(tmp_path, capsys):
    import trimesh
    from artgen.assets.specs import builtin_spec_dir
    twin = tmp_path / "twin.toml"                       # another spec named "microwave"
    twin.write_text((builtin_spec_dir() / "microwave.toml").read_text())
    recipe = recipe_file(tmp_path, ("microwave", str(twin)))
    code, err = error_of(capsys, ["build", str(recipe), "--out", str(tmp_path / "b"),
                                  "--no-progress"])
    assert code == 2 and "two specs are named 'microwave'" in err
    assert not (tmp_path / "b" / "index.jsonl").exists()
    meshes = tmp_path / "meshes"
    for sub in ("sub1", "sub2"):
        (meshes / sub).mkdir(parents=True)
        trimesh.creation.box().export(meshes / sub / "box.obj")
    static = tmp_path / "m.toml"
    static.write_text(recipe_file(tmp_path, ()).read_text().replace(
        'source = "procedural"\nspecs = []', f'source = "static"\ndata_root = "{meshes}"'))
    summary = Build(load_recipe(static), tmp_path / "m").run(progress=False)
    assert summary.samples == 2 and summary.failures == 0
    assert sorted(e.object for e in BuildFolder(tmp_path / "m").index()) == ["sub1_box",
                                                                              "sub2_box"]


def test_verify_fails_a_build_that_is_unfinished_and_the_loader_warns(built, tmp_path,
                                                                     caplog):
    from artgen.shards.loader import LarmShards
    from artgen.shards.verify import verify
    out = fresh_copy(built, tmp_path)
    (out / "manifest.json").unlink()                    # killed before its first manifest
    report = verify(out)
    assert not report.ok and any("manifest.json: missing" in p and "samples indexed" in p
                                 for p in report.problems)
    manifest = json.loads((built / "manifest.json").read_text())
    manifest.update(complete=False, missing=3, planned=manifest["planned"] + 3)
    (out / "manifest.json").write_text(json.dumps(manifest))
    report = verify(out)
    assert not report.ok and any(f"{manifest['samples']} samples indexed, "
                                 f"{manifest['planned']} planned" in p for p in report.problems)
    with caplog.at_level("WARNING"):
        for _ in range(2):
            LarmShards(out, mode="pretrain", inputs=1, targets=1)
    assert caplog.text.count("reading an incomplete build") == 1


def _with_members(build: Path, change) -> Path:
    """The first shard rewritten with `change(samples)` applied to its sample list."""
    shard = sorted(build.glob("train-*.tar"))[0]
    samples = list(read_tar(shard).items())
    write_tar(shard, change(samples))
    return shard


def test_a_sample_stored_twice_or_without_meta_is_caught_by_every_reader(build):
    from artgen.qa.run import run_qa
    from artgen.shards.loader import LarmShards
    from artgen.shards.verify import verify
    original = list(read_tar(sorted(build.glob("train-*.tar"))[0]).items())
    shard = _with_members(build, lambda s: s + s[:1])           # the first sample again
    report = verify(build)
    assert not report.ok and any("stored twice" in p for p in report.problems)
    with pytest.raises(DataError, match="stored twice"):
        list(LarmShards([str(shard)], mode="pretrain", inputs=1, targets=1, shuffle=False))
    skipping = LarmShards([str(shard)], mode="pretrain", inputs=1, targets=1, shuffle=False,
                          on_error="skip")
    keys = [s["key"] for s in skipping]
    assert len(keys) == len(set(keys)) and skipping.skipped == 1
    assert run_qa(build, pictures=0)["failing_samples"]
    write_tar(shard, [(k, {n: b for n, b in m.items() if n != "meta.json"}) if i == 0
                      else (k, m) for i, (k, m) in enumerate(original)])
    with pytest.raises(DataError, match="has no meta.json"):
        list(LarmShards([str(shard)], mode="pretrain", inputs=1, targets=1, shuffle=False))
    skipping = LarmShards([str(shard)], mode="pretrain", inputs=1, targets=1, shuffle=False,
                          on_error="skip")
    assert len(list(skipping)) == 1 and skipping.skipped == 1


def test_a_folder_that_is_not_a_build_is_refused_unless_asked(tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / ".notes.tmp-1").write_text("a user's own file")
    (out / "README.md").write_text("my notes")          # a card would overwrite it
    (out / "backup.tar").write_bytes(b"not a shard")
    recipe = recipe_file(tmp_path)
    code, err = error_of(capsys, ["build", str(recipe), "--out", str(out), "--no-progress"])
    assert code == 2 and "holds no artgen build" in err and "--allow-nonempty" in err
    assert main(["build", str(recipe), "--out", str(out), "--no-progress",
                 "--allow-nonempty"]) == 0
    assert (out / ".notes.tmp-1").read_text() == "a user's own file"
    assert (out / "README.md").read_text() == "my notes"
    assert main(["shards", "verify", str(out)]) == 0    # backup.tar is not a shard


def test_a_rerun_keeps_a_card_the_user_edited_and_refreshes_its_own(tmp_path, caplog):
    from artgen.shards.card import is_own_card
    recipe, out = recipe_file(tmp_path), tmp_path / "out"
    assert main(["build", str(recipe), "--out", str(out), "--no-progress"]) == 0
    card = (out / "README.md").read_text()
    assert is_own_card(card)
    (out / "README.md").write_text("edited")                 # deleted, then rerun: written
    (out / "README.md").unlink()
    assert main(["build", str(recipe), "--out", str(out), "--no-progress"]) == 0
    assert (out / "README.md").read_text() == card
    (out / "README.md").write_text(card.replace("license:", "license: mine\n#"))
    assert main(["build", str(recipe), "--out", str(out), "--no-progress"]) == 0
    assert "license: mine" in (out / "README.md").read_text()
    assert "edited since artgen wrote it" in caplog.text


def test_corrupt_bookkeeping_is_one_line_naming_file_and_line(build, capsys):
    index = build / "index.jsonl"
    lines = index.read_text().splitlines()
    index.write_text("\n".join([lines[0], "{not json", *lines[1:]]) + "\n")
    for argv in (["shards", "verify", str(build)], ["shards", "stats", str(build)],
                 ["qa", str(build)], ["build", str(build.parent / "r.toml"), "--out",
                                      str(build), "--no-progress"]):
        code, err = error_of(capsys, argv)
        assert code == 2 and f"{index}:2: not valid JSON" in err, (argv, err)
        assert "Traceback" not in err
    index.write_text("\n".join(lines) + "\n")
    (build / "manifest.json").write_text('{"samples": 3, "pla')
    code, err = error_of(capsys, ["shards", "stats", str(build)])
    assert code == 2 and f"{build / 'manifest.json'}: not valid JSON" in err
    (build / "build.json").write_text("[1, 2")
    code, err = error_of(capsys, ["build", str(build.parent / "r.toml"), "--out",
                                  str(build), "--no-progress"])
    assert code == 2 and f"{build / 'build.json'}: not valid JSON" in err


def test_deep_nesting_and_files_that_never_end_are_refused_before_parsing(build, tmp_path,
                                                                          capsys):
    import time as clock
    from artgen.shards.loader import LarmShards
    from artgen.shards.verify import verify
    deep = tmp_path / "deep.toml"
    deep.write_text("a = " + "[" * 2000 + "]" * 2000 + "\n")
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    for path in (deep, fifo, Path("/dev/zero")):
        for argv in (["build", str(path), "--out", str(tmp_path / "o")],
                     ["larm", "train", str(path), "--build", str(build), "--out",
                      str(tmp_path / "r")]):
            started = clock.monotonic()
            code, err = error_of(capsys, argv)
            assert code == 2 and str(path) in err and clock.monotonic() - started < 10
            assert "nested deeper" in err or "not a regular file" in err
    shard = _with_members(build, lambda s: [(k, dict(m, **{"meta.json": b"[" * 100_000}))
                                            if i == 0 else (k, m) for i, (k, m) in enumerate(s)])
    with pytest.raises(DataError, match="nested deeper than"):
        list(LarmShards([str(shard)], mode="pretrain", inputs=1, targets=1, shuffle=False))
    skipping = LarmShards([str(shard)], mode="pretrain", inputs=1, targets=1,
                          shuffle=False, on_error="skip")
    assert len(list(skipping)) == 1 and skipping.skipped == 1
    assert any("nested deeper" in p for p in verify(build).problems)
    code, err = error_of(capsys, ["export", str(build), "--format", "lvsm", "--out",
                                  str(tmp_path / "x")])
    assert code == 2 and "Traceback" not in err


def test_a_mesh_past_the_size_cap_is_refused_before_it_is_read(tmp_path):
    from artgen.assets.meshes import MAX_MESH_BYTES
    from artgen.assets.static import load_static
    huge = tmp_path / "huge.ply"
    with open(huge, "wb") as f:                         # sparse: costs no disk
        f.truncate(MAX_MESH_BYTES + 1)
    with pytest.raises(AssetError, match="larger than the 512 MB"):
        load_static(huge)


def test_a_dry_run_of_the_largest_allowed_recipe_answers_fast_and_leaves_nothing(
        tmp_path, capsys, monkeypatch):
    import time as clock
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setenv("TMPDIR", str(scratch))
    import tempfile
    monkeypatch.setattr(tempfile, "tempdir", None)
    recipe = recipe_file(tmp_path).read_text().replace('specs = ["table"]',
                                                       'specs = ["table"]\nper_spec = 10000')
    (tmp_path / "big.toml").write_text(recipe)
    started = clock.monotonic()
    assert main(["build", str(tmp_path / "big.toml"), "--dry-run"]) == 0
    assert clock.monotonic() - started < 60
    assert "10000 objects" in capsys.readouterr().out
    assert not list(scratch.iterdir())
    (tmp_path / "more.toml").write_text(recipe.replace("per_spec = 10000", "per_spec = 10001"))
    code, err = error_of(capsys, ["build", str(tmp_path / "more.toml"), "--dry-run"])
    assert code == 2 and "objects.per_spec" in err


@pytest.mark.parametrize("extra,field", [
    ("texture_size = 0", "variants.texture_size"), ("texture_size = -5", "variants.texture_size"),
    ("texture_size = 1000000", "variants.texture_size"),
    ("scale_range = [1, inf]", "variants.scale_range"),
    ('textures = "/no/such/folder"', "variants.textures")])
def test_every_numeric_and_path_field_of_a_recipe_is_checked(extra, field, tmp_path):
    from artgen.builder.recipe import parse_recipe
    import tomllib
    text = recipe_file(tmp_path).read_text().replace("[variants]\n", f"[variants]\n{extra}\n")
    with pytest.raises(SpecError, match=field.replace(".", r"\.")):
        parse_recipe(tomllib.loads(text), "r.toml")


@pytest.mark.parametrize("extra,field", [
    ("[render]\nsettings = {shininess = 3}", "render.settings"),
    ("[render]\ntimeout_s = nan", "render.timeout_s")])
def test_render_settings_and_timeouts_are_checked(extra, field, tmp_path):
    with pytest.raises(SpecError, match=field.replace(".", r"\.")):
        load_recipe(recipe_file(tmp_path, extra="\n" + extra + "\n"))


@pytest.mark.parametrize("table,field", [
    ({"optim": {"lr": float("nan")}}, "optim.lr"), ({"optim": {"lr": float("inf")}}, "optim.lr"),
    ({"optim": {"betas": [2.0, -1.0]}}, "optim.betas"),
    ({"optim": {"weight_decay": -5.0}}, "optim.weight_decay"),
    ({"model": {"width": 1_000_000}}, "model.width"),
    ({"model": {"layers": 1_000_000}}, "model.layers")])
def test_every_numeric_field_of_a_larm_config_is_checked(table, field):
    from artgen.larm.config import parse_config
    with pytest.raises(SpecError, match=field.replace(".", r"\.")):
        parse_config(table)


def test_a_full_disk_at_a_checkpoint_save_names_the_folder(small_disk):
    import torch
    from artgen.errors import StorageError
    from artgen.larm import checkpoint
    with pytest.raises(StorageError, match=f"no space left on device: {small_disk}"):
        checkpoint.save(small_disk / "checkpoints" / "step_1.pt",
                        {"w": torch.zeros(1_000_000)})


def test_crafted_checkpoints_are_one_line_errors(build, tmp_path, capsys):
    import torch
    from artgen.larm import checkpoint
    from artgen.larm.model import LARM
    from artgen.larm.config import ModelConfig
    no_state = tmp_path / "no_state.pt"
    torch.save({"format": checkpoint.FORMAT, "sha256": ""}, no_state)
    small = ModelConfig(width=32, layers=1, heads=2)
    wrong = tmp_path / "wrong.pt"            # says 64 wide, holds a 32-wide model
    checkpoint.save(wrong, {"config": {"model": dict(small.record(), width=64)},
                            "model": LARM(small).state_dict(), "step": 1})
    key = BuildFolder(build).index()[0].key
    for ckpt, why in ((no_state, "without its state"), (wrong, "do not fit")):
        for argv in (["larm", "infer", str(ckpt), "--build", str(build), "--key", key,
                      "--out", str(tmp_path / "o")],
                     ["larm", "test", str(ckpt), "--build", str(build), "--split", "train",
                      "--out", str(tmp_path / "t")]):
            code, err = error_of(capsys, argv)
            assert code == 2 and why in err and str(ckpt) in err and "Traceback" not in err


@pytest.mark.parametrize("argv", [
    ["qa", "B", "--sample", "0"], ["qa", "B", "--sample", "-1"],
    ["variants", "S", "--count", "0"], ["variants", "S", "--count", "1000000000"],
    ["build", "R", "--workers", "0"], ["build", "R", "--workers", "-3"],
    ["assets", "generate", "--count", "0"], ["larm", "train", "C", "--steps", "-1"],
    ["larm", "infer", "K", "--sweep", "-2"], ["larm", "infer", "K", "--orbit", "-1"],
    ["larm", "infer", "K", "--view", "-1"]])
def test_every_cli_count_and_index_has_a_range(argv, capsys):
    with pytest.raises(SystemExit) as stop:
        main(argv)
    err = capsys.readouterr().err
    assert stop.value.code == 2 and "must be" in err and "Traceback" not in err


def test_a_view_past_the_samples_views_is_a_usage_error(tmp_path, capsys):
    from artgen.larm import checkpoint
    recipe = recipe_file(tmp_path).read_text().replace("views = 2",
                                                       "views = 8\nendpoint_share = 0.375")
    (tmp_path / "v.toml").write_text(recipe)
    build = tmp_path / "b"
    Build(load_recipe(tmp_path / "v.toml"), build).run(progress=False)
    from artgen.larm.config import ModelConfig
    from artgen.larm.model import LARM
    small = ModelConfig(width=32, layers=1, heads=2)
    ckpt = tmp_path / "c.pt"
    checkpoint.save(ckpt, {"config": {"model": small.record(), "data": {"size": 32}},
                           "model": LARM(small).state_dict(), "step": 1})
    code, err = error_of(capsys, ["larm", "infer", str(ckpt), "--build", str(build), "--key",
                                  BuildFolder(build).index()[0].key, "--view", "99",
                                  "--out", str(tmp_path / "o")])
    assert code == 2 and "--view 99: the sample has views 0..7" in err


def test_a_texture_that_is_not_an_image_warns_like_a_missing_one(tmp_path):
    from artgen.assets import load_object
    from artgen.assets.specs import builtin_spec_dir, load_spec
    from artgen.assets import generate
    folder = generate(load_spec(builtin_spec_dir() / "table.toml"), 0, tmp_path)
    image = next((folder / "images").iterdir())
    image.write_bytes(b"this is not a png")
    obj = load_object(folder)
    assert any(f"texture '{image.name}' is not a readable image" in w for w in obj.warnings)


def test_a_full_disk_in_export_and_qa_names_the_folder(scene_build, small_disk, capsys):
    filler = small_disk / "filler"
    with open(filler, "wb") as f:             # leave the tmpfs a few kB
        try:
            f.write(b"\0" * (400 << 10))
        except OSError:
            pass
    out = small_disk / "x"
    code, err = error_of(capsys, ["export", str(scene_build), "--format", "lvsm", "--out",
                                  str(out)])
    assert code == 3 and f"no space left on device: {out}" in err and "Traceback" not in err


@pytest.mark.parametrize("address", ["host:xx", "host", ":80", "host:0", "host:70000"])
def test_a_malformed_ray_address_is_one_line(address, tmp_path, capsys):
    with pytest.raises(SystemExit) as stop:
        main(["build", str(recipe_file(tmp_path)), "--out", str(tmp_path / "o"),
              "--executor", "ray", "--ray-address", address])
    err = capsys.readouterr().err.strip().splitlines()
    assert stop.value.code == 2 and f"'{address}': expected auto, HOST:PORT" in err[-1]
    assert not (tmp_path / "o").exists()


def test_careless_arguments_get_one_line_each(build, tmp_path, capsys, caplog):
    """An empty recipe, a flag that does not apply, a bool for a count, keys that
    match nothing (or only some)."""
    from artgen.errors import UsageError
    from artgen.shards.loader import LarmShards
    empty = tmp_path / "empty.toml"
    empty.write_text("")
    code, err = error_of(capsys, ["build", str(empty), "--out", str(tmp_path / "o")])
    assert code == 2 and "the recipe is empty" in err and not (tmp_path / "o").exists()
    code, err = error_of(capsys, ["export", str(build), "--format", "lvsm", "--resolution",
                                  "7", "--out", str(tmp_path / "x")])
    assert code == 2 and "--resolution is for --format larm" in err
    with pytest.raises(UsageError, match="shuffle_buffer True"):
        LarmShards(build, shuffle_buffer=True)
    with pytest.raises(DataError, match="none of the 2 keys asked for is in split 'train'"):
        LarmShards(build, keys=["nope", "neither"])
    key = BuildFolder(build).index("train")[0].key
    assert len(list(LarmShards(build, keys=[key, "nope"], inputs=1, mode="pretrain"))) == 1
    assert "1 of the 2 keys asked for are not in split 'train'" in caplog.text


def test_stats_of_a_half_built_folder_say_what_is_there(build, capsys):
    from artgen.shards.stats import stats
    whole = stats(build)
    (build / "manifest.json").unlink()                   # as before the first shard ends
    half = stats(build)
    assert half["samples"] == whole["samples"] and half["bytes"] == whole["bytes"]
    assert half["complete"] is False and whole["complete"] is True
    assert main(["shards", "stats", str(build)]) == 0
    assert "the build is not complete" in capsys.readouterr().out
