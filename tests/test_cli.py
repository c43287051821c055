import json
import re
import subprocess
import sys

import pytest

from artgen.cli.main import main


def run(*args):
    return subprocess.run([sys.executable, "-m", "artgen.cli", *args], capture_output=True,
                          text=True)


def test_help_lists_subcommands():
    out = run("--help")
    assert out.returncode == 0
    for command in ("assets", "variants", "demo"):
        assert command in out.stdout


def test_inspect_prints_joint_table(partnet_root, capsys):
    assert main(["assets", "inspect", str(partnet_root / "40147")]) == 0
    out = capsys.readouterr().out
    assert "StorageFurniture" in out and "warnings: 0" in out
    door = next(line for line in out.splitlines() if line.startswith("joint_0"))
    assert "revolute" in door and "[0, 1.571] rad" in door and "hinge/rotation_door" in door
    assert main(["assets", "inspect", "--json", str(partnet_root / "7128")]) == 0
    data = json.loads(capsys.readouterr().out)
    assert [j["name"] for j in data["joints"]][0] == "joint_5"
    assert data["summary"]["doubled_faces_removed"] > 0


def test_inspect_bad_urdf_exits_2_naming_the_file(tmp_path):
    (tmp_path / "mobility.urdf").write_text("<robot><link name='a'></robot>")
    out = run("assets", "inspect", str(tmp_path))
    assert out.returncode == 2
    assert "mobility.urdf" in out.stderr and "malformed XML" in out.stderr


def test_demo_builds_the_demo_recipe(tmp_path, capsys):
    from artgen import resources
    DEMO_RECIPE = resources.folder("asset_specs") / "demo.toml"
    text = DEMO_RECIPE.read_text()
    for old, new in (("per_joint = 4", "per_joint = 1"), ("views = 16", "views = 2"),
                     ("width = 192", "width = 64"), ("height = 192", "height = 64")):
        assert old in text
        text = text.replace(old, new)
    small = tmp_path / "demo.toml"
    small.write_text(text)
    out = tmp_path / "out"
    assert main(["demo", "--out", str(out), "--recipe", str(small), "--no-progress"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["complete"] and manifest["samples"] + manifest["failures"] == 11
    failures = [json.loads(l) for l in (out / "failures.jsonl").read_text().splitlines()] \
        if manifest["failures"] else []
    assert all(f["stage"] == "plan" for f in failures)   # knobs too small to see at 64 px
    categories = {o["category"] for o in manifest["objects"]}
    assert {"Microwave", "Oven", "Table", "TrashCan", "Safe", "Refrigerator",
            "StorageFurniture"} == categories
    assert manifest["splits"]["heldout"]["objects"] == ["oven-0"]
    assert (out / "overview.png").is_file()
    assert f"{manifest['samples']} samples" in capsys.readouterr().out


def test_render_command_writes_a_view_folder(tmp_path, capsys):
    from artgen.assets.specs import builtin_spec_dir
    from artgen.render import read_viewset
    out = tmp_path / "r"
    assert main(["render", str(builtin_spec_dir() / "safe.toml"), "--views", "3", "--size",
                 "48", "--mode", "paired", "--states", "0", "1", "--links", "--out",
                 str(out)]) == 0
    views = read_viewset(out)
    assert len(views) == 6 and [views.q(i) for i in range(2)] == [0.0, 1.0]
    assert (out / "sheet.png").is_file() and (out / "000.links.png").is_file()
    assert "6 views" in capsys.readouterr().out
    assert main(["render", str(builtin_spec_dir() / "safe.toml"), "--out", str(out)]) == 2
    assert "exists" in capsys.readouterr().err


@pytest.mark.parametrize("args, message", [
    (["--backend", "povray"], "unknown backend"),
    (["--views", "0"], "--views: 0: must be in 1..10000"),
    (["--mode", "paired", "--states", "0", "1.5"], "outside"),
    (["--set", "samples=4"], "samples"),
    (["--distance", "0.1", "0.2"], "in frame"),
])
def test_render_command_refuses_bad_input_and_writes_nothing(tmp_path, capsys, args,
                                                             message):
    from artgen.assets.specs import builtin_spec_dir
    out = tmp_path / "r"
    try:                                  # argparse refuses counts itself (SystemExit)
        code = main(["render", str(builtin_spec_dir() / "table.toml"), "--size", "32",
                     "--out", str(out), *args])
    except SystemExit as stop:
        code = stop.code
    assert code == 2
    assert message in capsys.readouterr().err
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_variants_for_a_spec_file(tmp_path, capsys):
    from artgen.assets.specs import builtin_spec_dir
    out = tmp_path / "v.jsonl"
    assert main(["variants", str(builtin_spec_dir() / "table.toml"), "--count", "2",
                 "--out", str(out)]) == 0
    assert len(out.read_text().splitlines()) == 2
    assert main(["variants", str(builtin_spec_dir() / "table.toml"), "--joint", "joint_9"]) == 2
    assert "'joint_9' is not a movable joint" in capsys.readouterr().err


def test_build_dry_run_plans_estimates_and_writes_nothing(tmp_path, capsys):
    from artgen import resources
    DEMO_RECIPE = resources.folder("asset_specs") / "demo.toml"
    out = tmp_path / "never"
    assert main(["build", str(DEMO_RECIPE), "--dry-run", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "7 objects" in text and "44 variants" in text and "704 views" in text
    assert "calibration: 4 jobs measured" in text and "per view" in text and "oven-0" in text
    assert "largest shares of the views: oven-0 (Oven, 3 target joints) 27%" in text
    assert not out.exists()
    assert main(["build", str(DEMO_RECIPE)]) == 2
    assert "--out" in capsys.readouterr().err


def test_a_dry_run_whose_joints_are_all_of_other_types_says_so(tmp_path, capsys):
    recipe = tmp_path / "cans.toml"
    recipe.write_text('name = "cans"\n[objects]\nsource = "procedural"\n'
                      'specs = ["trash_can"]\n[joints]\ntypes = ["prismatic"]\n'
                      '[plan]\nviews = 4\n')
    assert main(["build", str(recipe), "--dry-run", "--calibrate", "1"]) == 0
    row = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("trash_can-0"))
    assert row.rstrip().endswith("no prismatic joint (it has 1 revolute)"), row


def test_a_procedural_dry_run_checks_the_plans_it_counts(tmp_path, capsys):
    """The dry run counted every variant of a procedural recipe, and the build then
    refused some at plan time (an oven's knobs are too small to see at 48 px): now its
    census checks each job's plan, and the variants and shards it says are the
    build's."""
    recipe = tmp_path / "ovens.toml"
    recipe.write_text('name = "ovens"\n[objects]\nsource = "procedural"\n'
                      'specs = ["oven"]\n[variants]\nper_joint = 2\n[plan]\nviews = 8\n'
                      '[plan.camera]\nwidth = 48\nheight = 48\n[shards]\n'
                      'samples_per_shard = 2\n')
    assert main(["build", str(recipe), "--dry-run", "--calibrate", "1"]) == 0
    text = capsys.readouterr().out
    assert "3 target joints: 1 can be planned, 2 are refused" in text
    assert "of 3 further variants checked, 2 are refused" in text    # every job checked
    said = re.search(r"about (\d+) variants", text).group(1)
    shards = re.search(r"with 1 worker\(s\), (\d+) shards", text).group(1)
    out = tmp_path / "built"
    assert main(["build", str(recipe), "--out", str(out), "--no-progress"]) == 0
    index = (out / "index.jsonl").read_text().splitlines()
    failures = [json.loads(x) for x in (out / "failures.jsonl").read_text().splitlines()]
    assert len(index) == int(said) == 2 and len(failures) == 4
    assert {f["stage"] for f in failures} == {"plan"}
    assert len(list(out.glob("*.tar"))) == int(shards) == 1


def test_eval_joint_selectors_name_a_joint_of_every_object_or_of_one(procedural_dir,
                                                                     tmp_path, capsys):
    from artgen.assets import load_object
    from artgen.cli.recon import joints_of
    oven, safe = (load_object(procedural_dir / n) for n in ("oven-0", "safe-0"))
    picks = ["oven-0:joint_2", "joint_0"]
    assert joints_of(oven, picks) == ["joint_2", "joint_0"]
    assert joints_of(safe, picks) == ["joint_0"]
    assert joints_of(safe, ["oven-0:joint_2"]) is None       # none for it: every joint
    assert joints_of(safe, None) is None
    # a joint the object lacks, and a malformed selector, are refused by name
    code = main(["eval", str(procedural_dir / "safe-0"), "--joint", "safe-0:joint_9",
                 "--out", str(tmp_path / "e")])
    assert code == 2 and "'joint_9' is not a movable joint" in capsys.readouterr().err
    code = main(["eval", str(procedural_dir / "safe-0"), "--joint", "a:b:c",
                 "--out", str(tmp_path / "e")])
    assert code == 2 and "expected NAME or OBJECT:NAME" in capsys.readouterr().err
