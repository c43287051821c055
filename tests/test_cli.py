import json
import subprocess
import sys

from artgen.cli import main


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


def test_demo_writes_variant_records(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--variants", "1"]) == 0
    records = [json.loads(l) for l in (tmp_path / "variants.jsonl").read_text().splitlines()]
    categories = {r["category"] for r in records}
    assert {"Microwave", "Oven", "Table", "TrashCan", "Safe", "Refrigerator",
            "StorageFurniture"} <= categories
    assert all(len(r["scale"]) == 3 and r["normalization"]["scale"] > 0 for r in records)
    assert "variants in" in capsys.readouterr().out


def test_variants_for_a_spec_file(tmp_path, capsys):
    from artgen.assets.specs import builtin_spec_dir
    out = tmp_path / "v.jsonl"
    assert main(["variants", str(builtin_spec_dir() / "table.toml"), "--count", "2",
                 "--out", str(out)]) == 0
    assert len(out.read_text().splitlines()) == 2
    assert main(["variants", str(builtin_spec_dir() / "table.toml"), "--joint", "joint_9"]) == 2
    assert "'joint_9' is not a movable joint" in capsys.readouterr().err
