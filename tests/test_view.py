"""`artgen view`: the 3D scene of a sample holds what the sample holds (every camera,
one point per foreground pixel where it lies, the joint of meta.json), flags what QA
would, is served on 127.0.0.1 to a real browser (headless Chromium's screenshot is no
blank page), refuses a busy port, stops and frees its port, and a bad sample or key
is one line while the viewer goes on."""
import json
import shutil
import subprocess

import numpy as np
import pytest

from artgen.cameras import Camera
from artgen.cli.main import main
from artgen.contract import decode, member
from artgen.errors import DataError, UsageError
from artgen.shards.folder import BuildFolder
from artgen.shards.tar import read_tar, write_tar
from artgen.view.glyphs import PART_COLOUR, rotate, sample_scene, scene_of
from helpers import free_port
from shared_builds import shared_build

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture(scope="module")
def paired(tmp_path_factory):
    return shared_build(tmp_path_factory, "paired")


def the_sample(build):
    b = BuildFolder(build)
    key = b.index()[0].key
    meta, members = b.sample(key)
    return b, key, meta, members


def test_the_scene_holds_every_camera_and_one_point_per_foreground_pixel(paired):
    _, key, meta, members = the_sample(paired)
    scene = sample_scene(meta, members)
    assert [c.index for c in scene.cameras] == list(range(len(meta["views"]))) == \
        list(range(40))
    counts = []
    for i, record in enumerate(meta["views"]):
        fg = decode(members, i, "fg") > 0
        depth, part = decode(members, i, "depth"), decode(members, i, "part") > 0
        at = scene.cloud.view == i
        counts.append(int((fg & (depth > 0)).sum()))
        assert at.sum() == counts[-1]
        assert scene.cloud.part[at].sum() == (fg & part & (depth > 0)).sum()
        # every point projects back onto the pixel it was lifted from, at its depth
        cam = Camera.from_record(record)
        uv, z = cam.project(scene.cloud.xyz[at].astype(np.float64))
        v, u = np.nonzero(fg & (depth > 0))
        np.testing.assert_allclose(uv, np.c_[u + 0.5, v + 0.5], atol=2e-3)
        np.testing.assert_allclose(z, depth[v, u], rtol=1e-5)
    assert len(scene.cloud.xyz) == sum(counts) and scene.states == [0, 0.25, 0.5, 0.75, 1]
    joint = scene.joint
    record = meta["target_joint"]
    np.testing.assert_allclose(joint.origin, record["origin"])
    np.testing.assert_allclose(joint.axis, np.asarray(record["axis"]) /
                               np.linalg.norm(record["axis"]))
    ends = joint.ends(1.0)
    np.testing.assert_allclose(ends.mean(0), record["origin"])
    # the arc: from the part's centre at q=0, at one distance from the axis, ending where
    # the joint's full range takes it
    low = (scene.cloud.q == 0) & scene.cloud.part
    np.testing.assert_allclose(joint.path[0], scene.cloud.xyz[low].mean(0), atol=1e-6)
    np.testing.assert_allclose(joint.path[-1], rotate(
        joint.path[:1], joint.origin, joint.axis, record["upper"] - record["lower"])[0],
        atol=1e-9)
    offaxis = joint.path - joint.origin
    radius = np.linalg.norm(offaxis - np.outer(offaxis @ joint.axis, joint.axis), axis=1)
    assert np.ptp(radius) < 1e-9 and not scene.cloud.outside.any() and scene.blind == []


def test_flags_a_point_outside_the_sphere_and_a_camera_that_sees_nothing(paired):
    from artgen.imageio import encode_exr, encode_png
    _, key, meta, members = the_sample(paired)
    members = dict(members)
    depth = decode(members, 3, "depth")
    v, u = np.argwhere(depth > 0)[0]
    depth[v, u] = 40.0                                    # one pixel far behind the object
    members[member(3, "depth")] = encode_exr({"Y": depth})
    members[member(5, "fg")] = encode_png(np.zeros_like(decode(members, 5, "fg")))
    scene = sample_scene(meta, members)
    assert scene.cloud.outside.sum() == 1 and scene.blind == [5]
    colours = scene.cloud.colours()
    assert (colours[scene.cloud.outside] == (255, 0, 255)).all()
    assert (colours[scene.cloud.part & ~scene.cloud.outside] == PART_COLOUR).all()
    members[member(7, "rgb")] = b"not a png"
    assert sample_scene(meta, members).problems[0].startswith("view 7: ")
    with pytest.raises(DataError, match="lacks 'views'"):
        sample_scene({k: v for k, v in meta.items() if k != "views"}, members)


def test_the_picture_draws_the_scene(paired, tmp_path):
    """...through the process's one GL context: a renderer of its own would tear down
    EGL under every other pyrender user of the process (the build's renderer)."""
    import pyrender
    from PIL import Image

    from artgen.render.gl import offscreen
    _, key, meta, members = the_sample(paired)
    before = offscreen(32, 32)
    out = tmp_path / "scene.png"
    assert main(["view", str(paired), key, "--screenshot", str(out), "--q", "1"]) == 0
    image = np.asarray(Image.open(out).convert("RGB"))
    drawn = (image < 250).any(-1)
    assert drawn.mean() > 0.01                              # not a blank page
    red = (np.abs(image.astype(int) - PART_COLOUR) < 30).all(-1)
    assert red.sum() > 50                                   # the part, in red
    assert offscreen(32, 32) is before
    probe = pyrender.Scene()                                # still a working context
    probe.add(pyrender.PerspectiveCamera(yfov=1.0))
    before.render(probe)


@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed")
def test_the_viewer_serves_a_page_a_browser_draws_and_stops(paired, tmp_path):
    from PIL import Image

    from artgen.view.server import Viewer, port_free
    b, key, meta, members = the_sample(paired)
    port = free_port()
    viewer = Viewer(paired, key, port=port)
    try:
        assert viewer.url == f"http://127.0.0.1:{port}/"
        shown = viewer.shown
        assert len(shown.frusta) == len(meta["views"]) and not shown.error
        scene = scene_of(b, key)
        assert sum(shown.points.values()) == len(scene.cloud.xyz)
        np.testing.assert_allclose(shown.axis.mean(0), meta["target_joint"]["origin"])
        # the slider shows the views and points of the nearest state only
        viewer.q.value = 0.3
        viewer._refresh()
        visible = [i for i, h in viewer.shown.frusta.items() if h.visible]
        assert visible == [i for i, v in enumerate(meta["views"]) if v["q"] == 0.25]
        assert [s for s, h in viewer.shown.clouds.items() if h.visible] == [0.25]
        with pytest.raises(UsageError, match=f"127.0.0.1:{port} is in use"):
            Viewer(paired, key, port=port)
        shot = tmp_path / "page.png"
        subprocess.run([CHROMIUM, "--headless=new", "--no-sandbox", "--disable-gpu",
                        "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                        "--window-size=1000,700", "--virtual-time-budget=20000",
                        f"--screenshot={shot}", viewer.url],
                       capture_output=True, timeout=180, check=True)
        page = np.asarray(Image.open(shot).convert("RGB")).astype(int)
        # the 3D canvas (left of the panel) holds the object's colours, not a blank page
        canvas = page[150:650, 100:800]
        assert (np.abs(canvas - 255).sum(-1) > 60).mean() > 0.003
        assert len(np.unique(canvas.reshape(-1, 3) // 16, axis=0)) > 20
    finally:
        viewer.stop()
    assert port_free("127.0.0.1", port)


def test_a_bad_key_a_half_written_build_and_a_corrupt_sample_are_one_line(paired, tmp_path,
                                                                          capsys):
    from artgen.view.server import Viewer
    build = tmp_path / "b"
    shutil.copytree(paired, build)
    port = free_port()
    code = main(["view", str(build), "nope", "--port", str(port)])
    assert code == 2 and "no sample 'nope'" in capsys.readouterr().err
    from artgen.view.server import port_free
    assert port_free("127.0.0.1", port)                     # a refused key holds no port
    b = BuildFolder(build)
    shard = b.shard_path(b.index()[0].shard)
    samples = read_tar(shard)
    key = next(iter(samples))
    broken = dict(samples[key])
    meta = json.loads(broken["meta.json"])
    del meta["views"]
    broken["meta.json"] = json.dumps(meta).encode()
    write_tar(shard, [(k, broken if k == key else m) for k, m in samples.items()])
    # the index's checksum no longer matches: the viewer names the sample and goes on
    viewer = Viewer(build, port=free_port())
    try:
        assert viewer.shown.error and "cannot be shown" in viewer.status.content
    finally:
        viewer.stop()
    (build / "index.jsonl").unlink()                        # a build before its first shard
    code = main(["view", str(build), "--port", str(free_port())])
    assert code == 2 and "index.jsonl" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["x.xyz", "a_folder", "missing/x.png"])
def test_a_screenshot_name_that_is_no_png_file_is_one_line(paired, tmp_path, capsys, name):
    (tmp_path / "a_folder").mkdir()
    code = main(["view", str(paired), "--screenshot", str(tmp_path / name)])
    err = capsys.readouterr().err
    assert code == 2 and f"--screenshot {tmp_path / name}" in err and err.count("\n") == 1
    assert not (tmp_path / "missing").exists()


def test_a_screenshot_names_the_views_it_could_not_draw(paired, tmp_path, capsys):
    build = tmp_path / "b"
    shutil.copytree(paired, build)
    b = BuildFolder(build)
    shard = b.shard_path(b.index()[0].shard)
    samples = read_tar(shard)
    key = next(iter(samples))
    broken = dict(samples[key])
    broken[member(1, "depth")] = b"not an EXR"
    write_tar(shard, [(k, broken if k == key else m) for k, m in samples.items()])
    out = tmp_path / "shot.png"
    assert main(["view", str(build), key, "--screenshot", str(out)]) == 0
    err = capsys.readouterr().err
    assert out.is_file() and f"artgen: warning: {key}: not drawn: view 1:" in err, err


def test_ctrl_c_while_the_viewer_starts_is_one_line_and_frees_the_port(paired):
    """Ctrl-C half a second into `artgen view` (loading the sample, starting the
    server): "artgen: interrupted", exit 130, no traceback, the port free."""
    import sys

    from artgen.view.server import port_free
    port = free_port()
    code = ("import os, signal, sys, threading\n"
            "from artgen.cli.main import main\n"
            "threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGINT)).start()\n"
            f"sys.exit(main(['view', {str(paired)!r}, '--port', '{port}']))\n")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 130 and run.stderr.strip() == "artgen: interrupted", \
        run.stderr[-2000:]
    assert "artgen view: http" not in run.stdout and port_free("127.0.0.1", port)


def test_an_object_folder_is_posed_along_its_joint(procedural_dir):
    from artgen.view.server import ObjectViewer
    viewer = ObjectViewer(procedural_dir / "storage_furniture-0", port=free_port())
    try:
        assert viewer.joints and viewer.shown.axis is not None
        joint = viewer.object.joints[viewer.joint.value]
        np.testing.assert_allclose(np.cross(np.diff(viewer.shown.axis, axis=0)[0],
                                            joint.axis), 0, atol=1e-9)
    finally:
        viewer.stop()
