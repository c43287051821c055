"""`artgen capture`: photos of an object in two joint states -> posed model inputs."""
from __future__ import annotations

import argparse

from artgen.cli.common import whole

HELP = """Turn photos of one articulated object in two (or more) joint states into a
capture folder: the 3 + 3 posed inputs `artgen larm infer --images CAPTURE` takes, every
posed photo in the object's frame (poses.json), and with --format larm LARM's own
custom-inference layout (CAPTURE/larm). PHOTOS holds a folder per state named by its q
(state_0.00/ and state_1.00/, or q0/ and q1/). Poses come from --poses (a nerfstudio
transforms.json as phone capture apps export it, or a COLMAP sparse model folder), else
from structure from motion over the photos (pycolmap, on the CPU). Masks come from the
photos' alpha (default), --mask DIR (one mask file per photo) or --mask auto (GrabCut,
seeded by the object's points, then by the masks' visual hull). CAPTURE/report.html says
how well the photos were posed and masked (blurred photos, masks the points disagree
with, the object leaving its sphere); `artgen view CAPTURE` shows the cameras. See
docs/capture.md."""


def cmd_capture(args) -> int:
    from artgen.capture.run import make_capture
    capture = make_capture(args.photos, args.out, poses=args.poses, mask=args.mask,
                           size=args.size, inputs=args.inputs,
                           chosen=args.input_photos.split(",") if args.input_photos else None,
                           larm=args.format == "larm", seed=args.seed)
    print(capture.summary())
    return 0


def add_parsers(sub) -> None:
    p = sub.add_parser("capture", help="real photos of an object in two states -> posed "
                       "model inputs", description=HELP,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("photos", help="a folder of state folders (state_0.00/, state_1.00/)")
    p.add_argument("--out", required=True, help="the capture folder to write (new or empty)")
    p.add_argument("--poses", help="a transforms.json (nerfstudio) or a COLMAP sparse model "
                   "folder; default: structure from motion over the photos")
    p.add_argument("--mask", default="alpha", metavar="alpha|DIR|auto",
                   help="the photos' alpha channel (default), a folder of mask files "
                   "(DIR/<state folder>/<photo stem>.png or DIR/<photo stem>.png), or auto "
                   "(GrabCut seeded by the object's points and their visual hull: needs "
                   "structure from motion)")
    p.add_argument("--size", type=whole(16, 4096), default=512,
                   help="the inputs' square size in pixels (default %(default)s, the "
                   "released model's)")
    p.add_argument("--inputs", type=whole(1, 32), default=3,
                   help="input views per state (default %(default)s, as LARM takes them)")
    p.add_argument("--input-photos", metavar="NAMES", help="comma-separated photos to use as "
                   "the inputs (state folder/file), instead of K-means over the cameras")
    p.add_argument("--format", choices=("artgen", "larm"), default="artgen",
                   help="larm: also write LARM's custom-inference layout in CAPTURE/larm")
    p.add_argument("--seed", type=int, default=0, help="the K-means seed (default 0)")
    p.set_defaults(func=cmd_capture)
