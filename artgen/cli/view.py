"""`artgen view`: a sample (or an object folder) in 3D, in the browser or as a picture."""
from __future__ import annotations

import sys
import time
from pathlib import Path

from artgen.cli.common import INTERRUPTED, whole
from artgen.errors import UsageError

HELP = """Look at a sample in 3D: its cameras as frusta with their views, its depth lifted
into a point cloud in the world frame (the movable part red, points outside the
object's sphere magenta), the joint's axis and path, and a q slider; served on
127.0.0.1 (open the printed address; Ctrl-C stops it). Give a build folder (and a
sample key, or pick one in the panel: QA verdicts beside the keys when qa/report.json
is there), an object folder (its meshes posed along a joint), or a capture folder
(`artgen capture`: every posed photo's camera, the object's points and its sphere).
--screenshot FILE.png draws the same scene headless instead (no browser, no server)."""


def _is_object(path: Path) -> bool:
    from artgen.assets.partnet_folder import PartNetFolder
    return PartNetFolder(path).is_object()


def cmd_view(args) -> int:
    source = Path(args.source)
    if not source.is_dir():
        raise UsageError(f"{source}: no such folder (a build folder or an object folder)")
    from artgen.capture.scene import CaptureScenes, is_capture
    if args.screenshot:
        from PIL import Image

        from artgen.view.screenshot import picture
        if _is_object(source):
            raise UsageError("--screenshot draws a build's sample or a capture: give a "
                             "build or capture folder")
        shot = Path(args.screenshot)
        if shot.suffix.lower() != ".png" or shot.is_dir():
            raise UsageError(f"--screenshot {shot}: expected a .png file name")
        if not shot.parent.is_dir():
            raise UsageError(f"--screenshot {shot}: no such folder {shot.parent}")
        if is_capture(source):
            from artgen.capture.report import scene_picture
            Image.fromarray(scene_picture(source)).save(shot)
            print(f"{source}: the capture's cameras -> {shot}")
            return 0
        from artgen.shards.folder import BuildFolder
        from artgen.view.glyphs import scene_of
        build = BuildFolder(source)
        key = args.key or build.require().index()[0].key
        scene = scene_of(build, key, args.stride)
        Image.fromarray(picture(scene, args.q)).save(shot)
        print(f"{key}: {len(scene.cameras)} cameras, {len(scene.cloud.xyz):,} points -> "
              f"{shot}")
        for problem in scene.problems:
            print(f"artgen: warning: {key}: not drawn: {problem}", file=sys.stderr)
        return 0
    from artgen.view.server import ObjectViewer, Viewer
    if _is_object(source):
        viewer = ObjectViewer(source, args.host, args.port)
    else:
        scenes = CaptureScenes(source) if is_capture(source) else source
        viewer = Viewer(scenes, args.key, args.host, args.port, args.stride)
    if INTERRUPTED.is_set():            # a Ctrl-C that the server's start swallowed
        viewer.stop()
        raise KeyboardInterrupt
    print(f"artgen view: {viewer.url} (Ctrl-C stops it)", flush=True)
    try:
        while not INTERRUPTED.is_set():
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        viewer.stop()
    return 0


def add_parsers(sub) -> None:
    p = sub.add_parser("view", help="a sample in 3D: cameras, depth points, part, joint",
                       description=HELP)
    p.add_argument("source", help="a build folder or an object folder")
    p.add_argument("key", nargs="?", help="a sample of the build (default: the first)")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default "
                   "127.0.0.1: this machine only)")
    p.add_argument("--port", type=whole(1, 65535), default=8080, help="default 8080")
    p.add_argument("--stride", type=whole(1, 64), default=1,
                   help="lift every N-th pixel in each direction (default 1: all)")
    p.add_argument("--screenshot", metavar="FILE.png", help="write a picture of the scene "
                   "instead of serving it")
    p.add_argument("--q", type=float, help="--screenshot: the state nearest this q only "
                   "(default: every state)")
    p.set_defaults(func=cmd_view)
