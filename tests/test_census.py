"""The dataset census: every object of a root with its status, joints counted from the
URDF itself, the recipe's targets and whether they can be planned; resumed from its
log; the numbers a dry run uses."""
import dataclasses
import json
import re
import shutil
import time

import numpy as np
import pytest
from lxml import etree

from artgen.builder.census import run_census
from artgen.builder.recipe import parse_recipe
from artgen.cli.main import main

SMALL = {"objects": {"source": "partnet"}, "plan": {"views": 4, "camera": {
    "width": 64, "height": 64, "max_attempts": 10}}}


def urdf_joint_types(folder) -> dict[str, int]:
    """Joint types counted from the XML (comments are not joints), not by artgen."""
    out = {"revolute": 0, "prismatic": 0, "continuous": 0, "fixed": 0}
    for joint in etree.parse(str(folder / "mobility.urdf")).getroot().iter("joint"):
        out[joint.get("type")] += 1
    return out


@pytest.fixture(scope="module")
def census(partnet_root, tmp_path_factory):
    recipe = parse_recipe(SMALL, "small.toml")
    recipe.objects.data_root = str(partnet_root)
    out = tmp_path_factory.mktemp("census")
    return run_census(partnet_root, recipe, out, workers=2), out, recipe


def test_every_shared_object_appears_with_its_joints_and_targets(census, partnet_root):
    result, out, _ = census
    folders = sorted(p for p in partnet_root.iterdir() if (p / "mobility.urdf").is_file())
    assert [r["id"] for r in result.rows] == [p.name for p in folders] and len(folders) == 12
    for row, folder in zip(result.rows, folders):
        assert row["status"] in ("loads", "repaired") and row["faces"] > 0
        assert row["joints"] == urdf_joint_types(folder), row["id"]
        meta = json.loads((folder / "meta.json").read_text())
        assert row["category"] == meta["model_cat"]
        # the recipe's defaults target limited revolute and prismatic joints
        assert len(row["targets"]) == row["joints"]["revolute"] + row["joints"]["prismatic"]
        assert [p["joint"] for p in row["plans"]] == row["targets"]
    by_id = {r["id"]: r for r in result.rows}
    assert by_id["7128"]["joints"]["continuous"] == 3 and by_id["7128"]["targets"] == [
        "joint_0", "joint_1"]
    assert result.categories["all"]["objects"] == 12
    assert result.categories["Table"]["objects"] == 2
    for name in ("census.json", "census.txt", "index.html"):
        assert (out / name).is_file()
    assert "7128" in (out / "index.html").read_text()


def test_a_census_resumes_and_names_what_does_not_load(census, partnet_root, tmp_path,
                                                       monkeypatch):
    result, out, recipe = census
    import artgen.builder.census as module

    def refuse(*args):
        raise AssertionError("a finished object was checked again")

    monkeypatch.setattr(module, "census_object", refuse)
    again = run_census(partnet_root, recipe, out)             # everything from the log
    assert again.rows == result.rows
    monkeypatch.undo()
    root = tmp_path / "root"
    root.mkdir()
    shutil.copytree(partnet_root / "8877", root / "8877")
    shutil.copytree(partnet_root / "8877", root / "broken")
    (root / "broken" / "mobility.urdf").write_text("<robot><link name='a'></robot>")
    rows = {r["id"]: r for r in run_census(root, recipe, plan=False).rows}
    assert rows["broken"]["status"] == "fatal" and "malformed XML" in rows["broken"]["error"]
    assert rows["8877"]["status"] == "loads" and rows["8877"]["plans"] == []


def test_a_resumed_census_rechecks_changed_objects_and_forgets_removed_ones(
        partnet_root, tmp_path):
    recipe = parse_recipe(SMALL, "small.toml")
    root, out = tmp_path / "root", tmp_path / "out"
    for name in ("8877", "kept", "gone"):
        shutil.copytree(partnet_root / "8877", root / name)
    first = run_census(root, recipe, out, plan=False)
    assert [r["status"] for r in first.rows] == ["loads"] * 3
    (root / "kept" / "mobility.urdf").write_text("<robot><link name='a'></robot>")
    shutil.rmtree(root / "gone")
    log = out / "census.jsonl"
    rows = [json.loads(line) for line in log.read_text().splitlines()]
    mangled = {**next(r for r in rows if r["id"] == "8877"), "faces": "many"}
    log.write_text("".join(json.dumps(r) + "\n" for r in rows + [mangled]))
    again = {r["id"]: r for r in run_census(root, recipe, out, plan=False).rows}
    assert sorted(again) == ["8877", "kept"]                   # 'gone' is not counted
    assert again["kept"]["status"] == "fatal"                  # broken since: checked again
    assert again["8877"]["faces"] == first.rows[0]["faces"]    # the mangled row not taken


def test_the_census_command_and_a_dry_run_use_it(partnet_root, tmp_path, capsys):
    root = tmp_path / "root"
    root.mkdir()
    for pid in ("40147", "8877"):
        shutil.copytree(partnet_root / pid, root / pid)
    assert main(["assets", "census", str(root), "--no-progress", "--no-plan"]) == 0
    out = capsys.readouterr().out
    assert "40147" in out and "StorageFurniture" in out and "all" in out
    recipe = tmp_path / "r.toml"
    recipe.write_text('[objects]\nsource = "partnet"\n[plan]\nviews = 4\n'
                      '[plan.camera]\nwidth = 64\nheight = 64\n')
    assert main(["build", str(recipe), "--data-root", str(root), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "3 target joints: 3 can be planned, 0 are refused" in out and "calibration" in out
    # a census kept with --census is reused by a dry run whose plan settings match,
    # though its renderer, variants per joint and shards differ
    kept = tmp_path / "kept"
    assert main(["build", str(recipe), "--data-root", str(root), "--dry-run",
                 "--census", str(kept)]) == 0
    first = (kept / "census.jsonl").read_text().splitlines()
    other = tmp_path / "other.toml"
    other.write_text(recipe.read_text() + '[variants]\nper_joint = 2\n[render]\n'
                     'backend = "cycles"\n[shards]\nsamples_per_shard = 3\n')
    assert main(["build", str(other), "--data-root", str(root), "--dry-run",
                 "--census", str(kept)]) == 0
    assert (kept / "census.jsonl").read_text().splitlines() == first    # nothing redone
    assert "3 target joints: 3 can be planned, 0 are refused" in capsys.readouterr().out
    moved = tmp_path / "moved.toml"                      # other cameras: planned again
    moved.write_text(recipe.read_text().replace("views = 4", "views = 6"))
    assert main(["build", str(moved), "--data-root", str(root), "--dry-run",
                 "--census", str(kept)]) == 0
    assert len((kept / "census.jsonl").read_text().splitlines()) == 2 * len(first)


def test_long_target_lists_are_folded_so_every_line_reads(census):
    """A keyboard's 115 keys made every census.txt line over 1,000 characters wide: the
    list is counted and cut, in the text and in index.html."""
    from artgen.builder.census import Census
    from artgen.qa.census_report import census_page, census_table
    census = census[0]
    row = dict(census.rows[0], id="keyboard-with-a-long-name-" * 3, targets=[
        f"joint_{k}" for k in range(115)],
        plans=[{"joint": f"joint_{k}", "ok": k % 2 == 0, "why": "hidden", "held": {}}
               for k in range(115)])
    text = census_table(Census(census.rows + [row], census.categories))
    assert "115 joints: joint_0, joint_1, joint_2, ..." in text
    assert max(len(line) for line in text.splitlines()) < 300
    page = census_page(Census([row], census.categories), "root")
    assert "<summary>115 joints, 58 plannable</summary>" in page


def test_an_object_of_many_small_parts_is_bounded_in_work(remote_folder, tmp_path):
    """The census's bound is label passes, not seconds: under a bound of 1 the first
    of the remote's 57 buttons is checked and the rest are listed as unchecked, in the
    row, the table and the totals, whatever the machine's load. A kept row is reused
    by a census with the same or a tighter bound only."""
    from artgen.qa.census_report import census_table
    root = tmp_path / "root"
    root.mkdir()
    (root / remote_folder.name).symlink_to(remote_folder)
    recipe = parse_recipe(SMALL, "small.toml")
    result = run_census(root, recipe, tmp_path / "out", passes=1)
    row = result.rows[0]
    assert [p["joint"] for p in row["plans"]] == row["targets"][:1]
    assert row["unchecked"] == row["targets"][1:] and row["label_passes"] >= 1
    assert len(row["targets"]) == 57 and result.categories["all"]["unchecked"] == 56
    assert "(56 unchecked)" in census_table(result)
    assert "--object-passes" in census_table(result)
    from artgen.builder import census as module
    assert module._reusable(row, 1, 1) and not module._reusable(row, 2, 1)
    assert not module._reusable(row, None, 1)
    # a row that checked one variant of each joint does not answer for a census of two
    assert not module._reusable(row, 1, 2)


def test_a_part_too_small_for_any_view_is_refused_before_any_redraw(remote_folder):
    """At 32 px a 1 cm button covers at most a few pixels from the nearest camera of
    the ranges: the bound says so without drawing a camera for the part."""
    from artgen.augment import make_variant
    from artgen.builder.jobs import load_entry
    from artgen.render import get_renderer
    from artgen.render.plan import CameraConfig, PartHiddenError, PlanConfig, make_plan
    recipe = parse_recipe(SMALL, "small.toml")
    obj = load_entry(remote_folder, recipe)
    variant = make_variant(obj, "joint_2", 0, seed=0)
    renderer, measured = get_renderer("pyrender"), []

    def measure(cameras, states):
        measured.append(len(cameras))
        return renderer.measure(renderer.scene(variant), cameras, states)

    config = PlanConfig(views=8, camera=CameraConfig(width=32, height=32))
    with pytest.raises(PartHiddenError, match="covers at most .* pixels") as err:
        make_plan(variant, config, measure)
    assert err.value.required == 4
    refused, measured[:] = sum(measured), []
    # the same slots with any part pixel enough: the cover pass alone, nothing redrawn
    make_plan(variant, dataclasses.replace(config, camera=dataclasses.replace(
        config.camera, min_part_pixels=0)), measure)
    assert refused == sum(measured) < 8 * 50


def test_census_workers_are_capped_to_the_objects(partnet_root, tmp_path, monkeypatch):
    """--workers 8 over 2 objects starts 2 worker processes (each holds a renderer)."""
    import multiprocessing as mp

    import artgen.builder.census as module
    started = []
    real = mp.get_context

    class Counting:
        def __init__(self, method):
            self.ctx = real(method)

        def Pool(self, processes, *args):
            started.append(processes)
            return self.ctx.Pool(processes, *args)

    monkeypatch.setattr(module.mp, "get_context", Counting)
    root = tmp_path / "root"
    for name in ("a", "b"):
        shutil.copytree(partnet_root / "8877", root / name)
    rows = run_census(root, parse_recipe(SMALL, "small.toml"), workers=8, plan=False).rows
    assert [r["id"] for r in rows] == ["a", "b"] and started == [2]


def test_unchecked_joints_are_estimated_from_the_checked_ones_and_the_counts_add_up():
    from artgen.builder.census import Census
    from artgen.builder.jobs import Job

    def row(id, kinds, plans, unchecked, more=()):
        return {"id": id, "targets": list(kinds), "kinds": kinds, "unchecked": unchecked,
                "plans": [{"joint": j, "ok": ok, "cpu_seconds": 1.0 if ok else 4.0}
                          for j, ok in plans],
                "more_variants": [{"joint": j, "variant": v, "ok": ok,
                                   "cpu_seconds": 1.0 if ok else 2.0} for j, v, ok in more]}
    keys = {f"k{i}": "prismatic" for i in range(10)}
    census = Census([
        # a keyboard: 4 keys checked, 1 plannable; 6 left unchecked; its lid plannable
        # at variant 0, refused at variant 1 (its scale draw hides it)
        row("kb", {**keys, "lid": "revolute"},
            [("k0", True), ("k1", False), ("k2", False), ("k3", False), ("lid", True)],
            [f"k{i}" for i in range(4, 10)], [("lid", 1, False)]),
        # a cabinet: its one door unchecked (none of its own revolutes checked: the
        # share over every object's revolutes, 1 of 1)
        row("cab", {"door": "revolute", "d": "prismatic"}, [("d", True)], ["door"])], {})
    expected = census.expected_plannable()
    assert expected[("kb", "k5")] == 0.25 and expected[("cab", "door")] == 1.0
    counts = census.joint_counts()
    assert (counts.plannable, counts.refused, counts.unchecked) == (3, 3, 7)
    assert counts.targets == 13 and counts.expected == 6 * 0.25 + 1.0
    assert (counts.variants_checked, counts.variants_refused) == (1, 1)
    assert counts.sentence().startswith(
        "13 target joints: 3 can be planned, 3 are refused (a build records them as plan "
        "failures), 7 were not checked within the bound, of which about 2 can be planned")
    assert counts.sentence().endswith("; of 1 further variants checked, 1 are refused")
    # per job: a checked variant as found; another variant of a checked joint at its
    # checked variants' share; an unchecked joint at its estimate
    jobs = [Job(key=f"{o}_{j}_{i}", object=o, joint=j, index=i, folder="", split="train")
            for o, j, i in [("kb", "k1", 0), ("kb", "k1", 1), ("kb", "lid", 1),
                            ("kb", "lid", 2), ("kb", "k5", 0), ("cab", "door", 0)]]
    chance, refusing = census.job_chances(jobs)
    assert list(chance.values()) == [0.0, 0.0, 0.0, 0.5, 0.25, 1.0]
    # the refused variant 0 of k1 (4 s), its variant 1 at k1's refusals' time (4 s),
    # lid's variant 1 as it took (2 s), its variant 2 at half of its refusal (1 s),
    # k5 at 0.75 of the mean of every refusal ((3 x 4 + 2) / 4 = 3.5 s)
    assert refusing == pytest.approx(4 + 4 + 2 + 0.5 * 2 + 0.75 * 3.5)


def test_a_job_the_plan_refuses_is_skipped_by_the_calibration(partnet_root, remote_folder,
                                                            tmp_path):
    """The dry run calibrated on the first job and stopped when the plan refused it (a
    remote's button): now it is said, and the next object's job measured instead."""
    from artgen.builder import load_recipe, plan_build
    from artgen.builder.cost import SHARD_TAIL_BYTES, Work, calibrate
    jobs, categories = [], {}
    for root, pid in ((remote_folder.parent, remote_folder.name), (partnet_root, "40147")):
        path = tmp_path / f"{pid}.toml"
        path.write_text(f'[objects]\nsource = "partnet"\nids = ["{pid}"]\n[variants]\n'
                        'per_joint = 1\n[plan]\nviews = 4\n[plan.camera]\nwidth = 48\n'
                        'height = 48\n')
        recipe = load_recipe(path, data_root=str(root))
        plan = plan_build(recipe, tmp_path / pid)
        jobs.append(plan.jobs[0])
        categories.update({o.name: o.category for o in plan.objects})
    cal = calibrate(recipe, jobs, categories, n=2)
    assert [k for k, _ in cal.skipped] == [jobs[0].key]
    assert re.search(r"the moving part is visible in (at most )?0 of", cal.skipped[0][1])
    (m,) = cal.measured
    assert m.key == jobs[1].key and m.views == 4 and m.load_s > 0
    assert m.view_s > 0 and m.bytes_per_view > 0 and m.cpu_view_s > 0
    # a worker's start is measured by starting one, as a build does
    assert 0 < cal.startup_s and 0 < cal.cpu_startup_s
    est = cal.cost(Work(loads=2, variants=10, views_per_variant=4, workers=3, shards=2,
                            other_s=5.0))
    assert est.seconds.low <= est.seconds.mean <= est.seconds.high and est.jobs == 1
    assert est.bytes.mean == pytest.approx(40 * m.bytes_per_view + 2 * SHARD_TAIL_BYTES)
    assert est.seconds.mean == pytest.approx(
        2 * m.load_s + 10 * (m.variant_s + 4 * m.view_s) + 3 * cal.startup_s + 5.0)


def test_the_bytes_a_dry_run_counts_are_what_a_shard_stores(tmp_path):
    """The calibration counted the members' lengths, 0.7x of the shards built: a tar
    stores a 512-byte header per member and pads each to 512 bytes."""
    import tarfile

    from artgen.builder.cost import SHARD_TAIL_BYTES
    from artgen.shards.tar import tar_bytes, write_tar
    rng = np.random.default_rng(0)
    samples = [(f"s{k}", {f"{v:04d}.rgb.png": rng.bytes(int(rng.integers(1, 3000)))
                          for v in range(5)} | {"meta.json": b"{}"}) for k in range(3)]
    size = write_tar(tmp_path / "a.tar", samples).stat().st_size
    content = sum(tar_bytes(m) for _, m in samples)
    assert content + 1024 <= size < content + 1024 + tarfile.RECORDSIZE
    assert abs(size - content - SHARD_TAIL_BYTES) <= tarfile.RECORDSIZE / 2


def test_cpu_time_counts_a_helper_that_is_still_running():
    """A Blender helper renders Cycles views in its own process and lives until the
    renderer closes: its CPU seconds count while it runs, not only once reaped."""
    import subprocess
    import sys

    from artgen.builder.cost import cpu_seconds
    before = cpu_seconds()
    helper = subprocess.Popen([sys.executable, "-c", "import time\nt = time.process_time()\n"
                               "while time.process_time() - t < 1.0: pass\n"
                               "time.sleep(60)"])
    try:
        deadline = time.monotonic() + 30
        while cpu_seconds() - before < 1.0 and time.monotonic() < deadline:
            time.sleep(0.1)
        assert cpu_seconds() - before >= 1.0 and helper.poll() is None
    finally:
        helper.kill()
        helper.wait()
