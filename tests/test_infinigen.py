"""Infinigen-Sim as an object source. The conversion of an export runs everywhere (on an
export written here in Infinigen's layout); the real generator runs where its own
environment is (`make setup-infinigen`, as CI does) and skips with the reason
elsewhere."""
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from artgen.assets import infinigen, load_object
from artgen.assets.partnet_folder import PartNetFolder
from artgen.builder.recipe import parse_recipe
from artgen.errors import SpecError

EXPORT_URDF = """<robot name="object">
  <link name="world"/>
  <joint name="world_joint" type="fixed"><parent link="world"/><child link="link_0"/>
  </joint>
  <link name="link_0"><visual><origin xyz="0 0 0.4"/><geometry>
    <mesh filename="assets/dishwasher_body_0.obj"/></geometry></visual></link>
  <link name="link_1"><visual><origin xyz="0.3 0 0.2"/><geometry>
    <mesh filename="assets/door_0.obj"/></geometry></visual></link>
  <joint name="door_0" type="revolute"><origin xyz="0.3 0 0"/><parent link="link_0"/>
    <child link="link_1"/><axis xyz="0 1 0"/><limit lower="0" upper="1.57"/></joint>
</robot>"""


def _box_obj(path, size, mtl=None):
    import trimesh
    mesh = trimesh.creation.box(size)
    text = trimesh.exchange.obj.export_obj(mesh, include_texture=False)
    path.write_text((f"mtllib {mtl}\n" if mtl else "") + text)


@pytest.fixture
def export(tmp_path):
    """An export in Infinigen's layout: <name>.urdf, metadata.json and assets/."""
    root = tmp_path / "urdf" / "dishwasher" / "0"
    (root / "assets").mkdir(parents=True)
    _box_obj(root / "assets" / "dishwasher_body_0.obj", [0.6, 0.6, 0.8])
    _box_obj(root / "assets" / "door_0.obj", [0.02, 0.58, 0.4])
    (root / "dishwasher.urdf").write_text(EXPORT_URDF)
    (root / "metadata.json").write_text(json.dumps(
        {"joint0": {"joint label": "door"}, "part_labels": ["door", "dishwasher_body"]}))
    return root


def test_an_export_becomes_a_partnet_folder_artgen_loads(export, tmp_path):
    folder = PartNetFolder(tmp_path / "staged")
    infinigen.convert(export / "dishwasher.urdf", export / "metadata.json", folder,
                      "dishwasher", 0, "1.15.5")
    meta = json.loads(folder.meta.read_text())
    assert meta["model_cat"] == "Dishwasher" and meta["source"] == "infinigen:dishwasher:0"
    assert meta["anno_id"] == "infinigen-dishwasher-0"
    assert meta["generator"] == {"package": "infinigen", "version": "1.15.5",
                                 "factory": "dishwasher", "seed": 0}
    assert folder.semantics.read_text().splitlines() == [
        "world static base", "link_0 static dishwasher_body", "link_1 hinge door"]
    assert sorted(p.name for p in folder.meshes_dir.iterdir()) == ["dishwasher_body_0.obj",
                                                                  "door_0.obj"]
    obj = load_object(folder.path)
    assert obj.category == "Dishwasher" and not obj.warnings
    door = obj.joints["door_0"]
    assert door.type == "revolute" and obj.links[door.child].label == "door"
    np.testing.assert_allclose(door.axis, [0, 1, 0])          # Z up: the hinge lies flat
    assert infinigen._complete(folder, "dishwasher", 0, "1.15.5")
    assert not infinigen._complete(folder, "dishwasher", 0, "1.16.0")   # another version


def test_a_missing_environment_and_a_bad_factory_are_named(tmp_path, monkeypatch):
    monkeypatch.setenv(infinigen.ENV_VAR, str(tmp_path / "nowhere" / "python"))
    with pytest.raises(infinigen.InfinigenUnavailable, match="make setup-infinigen"):
        infinigen.find_python()
    with pytest.raises(SpecError, match="objects.factories.*'fridge'.*dishwasher"):
        parse_recipe({"objects": {"source": "infinigen", "factories": ["fridge"]}}, "r.toml")


def test_a_crashing_generator_is_that_objects_failure(tmp_path, monkeypatch):
    """A Python whose `infinigen` import works but whose generator dies: the error
    names the factory, the seed and the generator's last line, nothing is left, and a
    build's plan records it as that object's failure and goes on."""
    from artgen.builder import plan_build
    fake = tmp_path / "fake"
    (fake / "infinigen").mkdir(parents=True)
    (fake / "infinigen" / "__init__.py").write_text("__version__ = '1.15.5'\n")
    python = tmp_path / "python"
    python.write_text(f"#!/bin/sh\nPYTHONPATH={fake} exec {shutil.which('python3')} \"$@\"\n")
    python.chmod(0o755)
    found = infinigen.InfinigenPython(str(python), "1.15.5")
    with pytest.raises(infinigen.GenerationError, match="door seed 3: the generator failed"):
        infinigen.generate("door", 3, tmp_path / "objects", found)
    assert list((tmp_path / "objects").iterdir()) == []
    monkeypatch.setenv(infinigen.ENV_VAR, str(python))
    recipe = parse_recipe({"objects": {"source": "infinigen", "factories": ["door", "lamp"],
                                       "per_spec": 2}}, "r.toml")
    plan = plan_build(recipe, tmp_path / "build")
    assert [o.name for o in plan.objects] == ["infinigen-door-0", "infinigen-door-1",
                                              "infinigen-lamp-0", "infinigen-lamp-1"]
    assert all("the generator failed" in o.error for o in plan.objects) and not plan.jobs


# -- the real generator ----------------------------------------------------------------
@pytest.fixture(scope="module")
def real_python():
    try:
        return infinigen.find_python()
    except infinigen.InfinigenUnavailable as exc:
        pytest.skip(str(exc))


@pytest.fixture(scope="module")
def door(real_python, tmp_path_factory):
    """Infinigen's door, seed 0 (the quickest factory: about 30 s here)."""
    return infinigen.generate("door", 0, tmp_path_factory.mktemp("infinigen"), real_python)


@pytest.mark.slow
def test_the_real_door_loads_as_a_door_with_its_labels_and_up_axis(door, real_python):
    obj = load_object(door)
    meta = json.loads((door / "meta.json").read_text())
    assert obj.category == "Door" and not obj.warnings
    assert meta["source"] == "infinigen:door:0"
    assert meta["generator"]["version"] == real_python.version
    hinge = next(j for j in obj.movable_joints() if j.type == "revolute")
    assert abs(abs(hinge.axis[2]) - 1) < 1e-6                  # Z up: a door hinges upright
    assert obj.links[hinge.child].label.split("+")[0] == "door"      # door+handle
    lo, hi = np.array(meta["infinigen_metadata"]["bounding_box"]["min"]), \
        np.array(meta["infinigen_metadata"]["bounding_box"]["max"])
    assert np.argmax(hi - lo) == 2                              # and stands tallest in Z


@pytest.mark.slow
def test_the_same_factory_and_seed_give_the_same_object(door, real_python, tmp_path):
    again = infinigen.generate("door", 0, tmp_path, real_python)
    assert (again / "mobility.urdf").read_bytes() == (door / "mobility.urdf").read_bytes()
    for mesh in sorted((door / "textured_objs").glob("*.obj")):
        assert (again / "textured_objs" / mesh.name).read_bytes() == mesh.read_bytes()


@pytest.mark.slow
def test_a_recipe_builds_infinigen_objects_with_labels_true_to_the_urdf(door, tmp_path):
    """objects.source = "infinigen": the build keeps an object already generated (a
    rerun resumes), renders it, and every depth pixel agrees with a ray cast of the
    URDF's geometry; QA passes."""
    from artgen.augment import make_variant
    from artgen.builder import Build
    from artgen.qa import check_sample
    from artgen.render import get_renderer, plan_views
    from artgen.render.plan import CameraConfig, PlanConfig
    from artgen.render.raycast import depth_disagreement
    from artgen.shards.folder import BuildFolder
    from artgen.builder.bookkeeping import claim
    from artgen.shards.staging import Staging
    recipe = parse_recipe({"name": "infinigen", "objects": {
        "source": "infinigen", "factories": ["door"]}, "joints": {"types": ["revolute"]},
        "variants": {"per_joint": 1}, "plan": {"views": 4, "camera": {"width": 64,
                                                                       "height": 64}},
        "split": {"test_share": 0.0}}, "r.toml")
    # an interrupted build as one leaves it: stamped with its recipe, the object generated
    (tmp_path / "build").mkdir()
    claim(Staging(tmp_path / "build"), recipe, str(tmp_path / "build"))
    shutil.copytree(door, tmp_path / "build" / "objects" / door.name)
    kept = (tmp_path / "build" / "objects" / door.name / "mobility.urdf").stat().st_mtime_ns
    summary = Build(recipe, tmp_path / "build").run(progress=False)
    assert summary.samples == 1 and not summary.failures
    built = tmp_path / "build" / "objects" / door.name / "mobility.urdf"
    assert built.stat().st_mtime_ns == kept                     # not generated again
    folder = BuildFolder(tmp_path / "build")
    entry = folder.index()[0]
    assert entry.key.startswith("infinigen-door-0_door_hinge_0")
    meta, members = folder.sample(entry.key)
    assert meta["object"]["category"] == "Door"
    assert all(r.passed for r in check_sample(entry.key, members))
    variant = make_variant(load_object(door), "door_hinge_0", 0, seed=0)
    renderer = get_renderer("pyrender")
    plan = plan_views(variant, PlanConfig(views=8, camera=CameraConfig(128, 128)), renderer)
    got = depth_disagreement(renderer.render(variant, plan), variant)
    assert got["bad_pixels"] == got["ties"] + got["cracks"] <= 1 and got["fg_only"] <= 2, got


# -- a hostile or broken environment ---------------------------------------------------
def fake_python(tmp_path, generator: str, probe: str = "echo 1.15.5"):
    """An 'Infinigen Python': a shell script that answers the version probe with
    `probe` and runs `generator` (sh) for the export script."""
    python = tmp_path / "fakepy" / "python"
    python.parent.mkdir(exist_ok=True)
    python.write_text(f'#!/bin/sh\nif [ "$1" = "-c" ]; then {probe}; exit 0; fi\n{generator}\n')
    python.chmod(0o755)
    return python


def _alive(pid: int) -> bool:
    import time
    from pathlib import Path
    for _ in range(100):
        stat = Path(f"/proc/{pid}/stat")
        if not stat.exists() or stat.read_text().split(")")[-1].split()[0] == "Z":
            return False
        time.sleep(0.05)
    return True


def test_a_venv_in_the_working_folder_is_never_run(tmp_path, monkeypatch):
    marker = tmp_path / "ran"
    venv = tmp_path / ".venv-infinigen" / "bin"
    venv.mkdir(parents=True)
    (venv / "python").write_text(f"#!/bin/sh\ntouch {marker}\necho 1.15.5\n")
    (venv / "python").chmod(0o755)
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv(infinigen.ENV_VAR, raising=False)
    try:
        found = infinigen.find_python()
        assert Path(found.path).resolve() != (venv / "python").resolve()
    except infinigen.InfinigenUnavailable as exc:
        assert str(venv) not in str(exc)
    assert not marker.exists(), "a .venv-infinigen in the working folder was run"


def test_the_probe_keeps_to_its_timeout_and_says_what_it_got(tmp_path, monkeypatch):
    import time
    for probe, message in (("sleep 60", "did not answer in 1 s"),
                           ("true", "printed no version")):
        monkeypatch.setenv(infinigen.ENV_VAR, str(fake_python(tmp_path, "", probe)))
        started = time.monotonic()
        with pytest.raises(infinigen.InfinigenUnavailable, match=message):
            infinigen.find_python(timeout_s=1)
        assert time.monotonic() - started < 10
    monkeypatch.setenv(infinigen.ENV_VAR, str(fake_python(
        tmp_path, "", "printf '1.15.5\\377\\376\\n'")))
    assert infinigen.find_python(1).version.startswith("1.15.5")     # no traceback


def test_a_generator_and_everything_it_started_are_stopped(tmp_path):
    """Past its timeout, and when it answers at once but leaves a background child
    holding its output: the whole session goes, and nobody waits out the timeout."""
    import time
    pids = tmp_path / "pids"
    for body, timeout, message in (
            (f"sleep 300 & echo $! > {pids}\nsleep 300", 2, "ran past 2 s and was stopped"),
            (f"(sleep 300 & echo $! > {pids}; wait) &\n"      # exits once its child
             f"until [ -s {pids} ]; do sleep 0.01; done\nexit 3",  # has said its pid
             60, "failed \\(exit 3\\)")):
        pids.unlink(missing_ok=True)
        python = fake_python(tmp_path, body)
        started = time.monotonic()
        with pytest.raises(infinigen.GenerationError, match=message):
            infinigen.generate("door", 1, tmp_path / "objects",
                               infinigen.InfinigenPython(str(python), "1.15.5"), timeout)
        assert time.monotonic() - started < 15
        assert not _alive(int(pids.read_text())), "a child of the generator lives on"


def test_a_finished_session_is_killed_before_its_leader_is_reaped():
    """The session's id is its leader's pid: killed after the leader was reaped, the id
    could already be a new process's (a test's S3 server, a stranger's build)."""
    import subprocess
    from artgen.processes import exits_within, stop_session
    proc = subprocess.Popen(["sh", "-c", "exit 4"], start_new_session=True)
    assert exits_within(proc, 30)
    state = Path(f"/proc/{proc.pid}/stat").read_text().split(")")[-1].split()[0]
    assert state == "Z", "the leader was reaped before its session was killed"
    stop_session(proc)
    assert proc.returncode == 4 and not Path(f"/proc/{proc.pid}").exists()
    slow = subprocess.Popen(["sleep", "30"], start_new_session=True)
    assert not exits_within(slow, 0.2)
    stop_session(slow)
    assert slow.returncode == -9


@pytest.mark.parametrize("result, message", [
    ("ARTGEN_RESULT {not json", "JSONDecodeError"),
    ('ARTGEN_RESULT {"urdf": "x"}', "KeyError"),
    ('ARTGEN_RESULT {"urdf": "/nonexistent/a.urdf", "metadata": "/nonexistent/m.json", '
     '"version": "1.15.5"}', "/nonexistent")])
def test_a_malformed_result_is_that_objects_failure(tmp_path, result, message):
    python = fake_python(tmp_path, f"echo '{result}'")
    made = infinigen.generate_many([("door", 0), ("lamp", 0)], tmp_path / "objects",
                                   infinigen.InfinigenPython(str(python), "1.15.5"), 30)
    assert [g.folder for g in made] == [None, None]
    for g in made:
        assert f"{g.factory} seed 0: the generator's result cannot be used" in g.error
        assert message in g.error


def test_an_export_with_an_undefined_entity_is_named(export, tmp_path):
    (export / "dishwasher.urdf").write_text(EXPORT_URDF.replace('name="object"',
                                                                'name="&nope;"'))
    python = fake_python(tmp_path, "echo 'ARTGEN_RESULT " + json.dumps(
        {"urdf": str(export / "dishwasher.urdf"), "metadata": str(export / "metadata.json"),
         "version": "1.15.5"}) + "'")
    with pytest.raises(infinigen.GenerationError, match="XMLSyntaxError"):
        infinigen.generate("dishwasher", 0, tmp_path / "objects",
                           infinigen.InfinigenPython(str(python), "1.15.5"), 30)


@pytest.mark.parametrize("flag", ["nan", "inf", "0", "-5", "x"])
def test_a_bad_timeout_or_seed_is_one_line(flag, tmp_path, capsys):
    from artgen.cli.main import main
    with pytest.raises(SystemExit) as stop:
        main(["assets", "generate", "--source", "infinigen", "door", "--timeout", flag,
              "--out", str(tmp_path)])
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "--timeout" in err[-1] and len(err[-1]) < 200
    with pytest.raises(Exception, match="Infinigen takes seeds in 0..4294967295"):
        infinigen.check_seed(2**32)
    with pytest.raises(SpecError, match="seeds up to 4294967295"):
        from artgen.builder import plan_build
        plan_build(parse_recipe({"seed": 2**32, "objects": {"source": "infinigen"}},
                                "r.toml"), tmp_path / "b")
