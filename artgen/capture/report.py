"""A capture's report, for a person deciding whether to trust it: ``report.html`` with
the photos posed per state, the reprojection error, the warnings, a contact sheet of
every photo with its mask over it (``report/photos.png``: the background dimmed; a
green frame on the inputs, orange on blurred photos, red on photos not posed or whose
mask the points disagree with) and the recovered cameras with the object's points
(``report/scene.png``, as `artgen view CAPTURE` shows them)."""
from __future__ import annotations

import html
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from artgen.capture.checks import MASK_AGREEMENT, PhotoCheck
from artgen.capture.photos import Photo
from artgen.capture.poses import Poses
from artgen.pictures import fitted, html_page, mask_image

TILE = 160                # pixels of a photo's tile, its longer side
COLUMNS = 8
LABEL = 26                # pixels under a tile: two lines of text
INPUT, BLURRED, BAD = (40, 180, 60), (240, 150, 0), (220, 30, 30)


def _tile(photo: Photo, mask: np.ndarray | None) -> Image.Image:
    rgb = np.asarray(photo.image().convert("RGB"))
    shown = mask_image(rgb, mask, np.zeros_like(mask)) if mask is not None else rgb // 3
    scale = TILE / max(rgb.shape[:2])
    size = (max(1, round(rgb.shape[1] * scale)), max(1, round(rgb.shape[0] * scale)))
    return Image.fromarray(shown).resize(size, Image.BILINEAR)


def photo_sheet(poses: Poses, masks: dict[str, np.ndarray], checks: list[PhotoCheck],
                inputs: set[str]) -> Image.Image:
    """Every photo of the capture, a row of tiles per state (see the module docstring)."""
    by_name = {c.name: c for c in checks}
    posed = {p.photo.name: p for p in poses.posed}
    photos = sorted([p.photo for p in poses.posed] + list(poses.unposed),
                    key=lambda p: (p.q, p.name))
    rows: list[list[Photo]] = []
    for q in sorted({p.q for p in photos}):
        mine = [p for p in photos if p.q == q]
        rows += [mine[i:i + COLUMNS] for i in range(0, len(mine), COLUMNS)]
    width = COLUMNS * (TILE + 4)
    sheet = Image.new("RGB", (width, len(rows) * (TILE + LABEL + 4)), (40, 40, 40))
    draw, font = ImageDraw.Draw(sheet), ImageFont.load_default()
    for r, row in enumerate(rows):
        for c, photo in enumerate(row):
            x, y = c * (TILE + 4) + 2, r * (TILE + LABEL + 4) + 2
            check = by_name.get(photo.name)
            tile = _tile(photo, masks.get(photo.name))
            sheet.paste(tile, (x, y))
            frame, second = None, f"q={photo.q:.2f}"
            if photo.name not in posed:
                frame, second = BAD, "not posed"
            else:
                error = posed[photo.name].reprojection_px
                second += f"  {error:.2f} px" if error is not None else ""
                if check.mask_agreement is not None and check.mask_agreement < MASK_AGREEMENT:
                    frame, second = BAD, f"mask {check.mask_agreement:.0%} of points"
                elif check.blurred:
                    frame, second = BLURRED, second + "  blurred"
                elif photo.name in inputs:
                    frame, second = INPUT, second + "  input"
            if frame:
                draw.rectangle([x - 2, y - 2, x + tile.width + 1, y + tile.height + 1],
                               outline=frame, width=3)
            draw.text((x, y + TILE + 2), fitted(photo.name, TILE, font), fill=(230, 230, 230),
                      font=font)
            draw.text((x, y + TILE + 13), fitted(second, TILE, font), fill=frame or
                      (180, 180, 180), font=font)
    return sheet


def scene_picture(folder: Path) -> np.ndarray:
    """The recovered cameras and the object's points, seen from far enough to hold
    every camera."""
    from artgen.capture.scene import capture_scene
    from artgen.view.glyphs import EYE
    from artgen.view.screenshot import picture
    scene = capture_scene(folder)
    reach = max(float(np.linalg.norm(c.camera.c2w[:3, 3])) for c in scene.cameras)
    eye = np.asarray(EYE) * max(1.0, 2.4 * reach / float(np.linalg.norm(EYE)))
    return picture(scene, eye=tuple(eye))


def write_report(folder: Path, poses: Poses, masks: dict[str, np.ndarray],
                 checks: list[PhotoCheck], inputs: set[str], warnings: list[str],
                 named: Path | None = None) -> None:
    """``report.html`` and its pictures in the capture folder `folder` (being written:
    the page names it `named`, where it will be)."""
    named = named or folder
    (folder / "report").mkdir()
    photo_sheet(poses, masks, checks, inputs).save(folder / "report" / "photos.png")
    Image.fromarray(scene_picture(folder)).save(folder / "report" / "scene.png")
    e = html.escape
    by_name = {c.name: c for c in checks}
    rows = []
    for q in sorted({p.photo.q for p in poses.posed} | {p.q for p in poses.unposed}):
        mine = poses.of_state(q)
        errors = [p.reprojection_px for p in mine if p.reprojection_px is not None]
        blurred = sum(by_name[p.photo.name].blurred for p in mine)
        missing = [p.name for p in poses.unposed if p.q == q]
        median = f"{np.median(errors):.2f}" if errors else "-"
        rows.append(f"<tr><td>{q:.2f}</td><td>{len(mine)}</td><td>{len(missing)}</td>"
                    f"<td>{blurred}</td><td>{median}</td></tr>")
    error = (f"{poses.reprojection_px:.2f} px mean reprojection error over the scene's "
             f"{len(poses.points):,} points" if poses.reprojection_px is not None else
             "no reprojection error (the poses came without points)")
    if poses.seconds:
        error += "; " + ", ".join(f"{k} {v:.0f} s" for k, v in poses.seconds.items())
    listed = "".join(f"<li class=warn>{e(w)}</li>" for w in warnings) or \
        "<li class=ok>none</li>"
    points = ("the object's points from structure from motion (magenta: outside the "
              "sphere)" if len(poses.points) else "no points (the poses came without them)")
    (folder / "report.html").write_text(html_page("artgen capture", f"""
<h1>Capture {e(named.name)}</h1>
<p>{len(poses.posed)} photos posed by {e(poses.source)}, {len(poses.unposed)} not;
{error}.</p>
<table><tr><th>state</th><th>posed</th><th>not posed</th><th>blurred</th>
<th>median reprojection (px)</th></tr>{''.join(rows)}</table>
<h2>Warnings</h2><ul>{listed}</ul>
<h2>Photos and masks</h2>
<p>Each photo with its mask (the background dimmed): a green frame on the model's
inputs, orange on blurred photos (never inputs), red on photos not posed or whose mask
holds under {MASK_AGREEMENT:.0%} of the object's points.</p>
<img src="report/photos.png" alt="every photo with its mask">
<h2>Cameras and the object's points</h2>
<p>Every posed photo's camera in the object's frame, the object's sphere (blue) and
{points}. Turn it in <code>artgen view {e(str(named))}</code>.</p>
<img src="report/scene.png" alt="the recovered cameras">
"""))
