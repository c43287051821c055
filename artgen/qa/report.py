"""The pictures and the HTML page of a QA run.

Per checked sample (failing ones always, passing ones up to a limit) a contact sheet
with a fourth row that draws the stored joint axis on the RGB: for revolute joints the
axis line through the pivot with the pivot marked, for prismatic ones an arrow along
the axis from the part's centre. Dataset plots (matplotlib, PNG): views per q bin,
foreground and part coverage, samples per category and joint type. ``qa/index.html``
links everything, failing samples first.
"""
from __future__ import annotations

import html
import shlex
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from artgen.cameras import Camera
from artgen.pictures import contact_sheet, html_page


def axis_overlay(rgb: np.ndarray, depth: np.ndarray, part: np.ndarray, camera: Camera,
                 joint: dict) -> Image.Image:
    """The view's RGB with the stored joint axis drawn on it."""
    image = Image.fromarray(rgb).convert("RGB")
    draw = ImageDraw.Draw(image)
    axis = np.asarray(joint["axis"], dtype=float)
    if joint["type"] == "prismatic":
        pts = camera.unproject(np.where(part > 0, depth, 0))
        start = pts.mean(0) if len(pts) else np.zeros(3)
        ends = np.stack([start, start + 0.3 * axis])
    else:
        start = np.asarray(joint["origin"], dtype=float)
        # the point of the axis line nearest the object's centre, then +-0.5 along it
        start = start - (start @ axis) * axis
        ends = np.stack([start - 0.5 * axis, start + 0.5 * axis])
    uv, z = camera.project(ends)
    if np.all(z > 0):
        draw.line([tuple(uv[0]), tuple(uv[1])], fill=(255, 220, 0), width=2)
        (x, y) = uv[0] if joint["type"] == "prismatic" else camera.project(start[None])[0][0]
        draw.ellipse([x - 3, y - 3, x + 3, y + 3], outline=(255, 0, 0), width=2)
    return image


def sample_sheet(sample, max_views: int = 8) -> Image.Image:
    """Contact sheet of a decoded QA sample plus the axis-overlay row."""
    n = min(len(sample.rgb), max_views)
    sheet = contact_sheet(sample, max_views=n)
    joint = sample.meta["target_joint"]
    if joint is None:                              # static: no axis to draw
        return sheet
    h, w = sample.rgb[0].shape[:2]
    out = Image.new("RGB", (sheet.width, sheet.height + h), (40, 40, 40))
    out.paste(sheet, (0, 0))
    for i in range(n):
        out.paste(axis_overlay(sample.rgb[i], sample.depth[i], sample.part[i],
                               sample.camera(i), joint), (i * w, sheet.height))
    return out


def plots(stats: dict, folder: Path) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    folder.mkdir(parents=True, exist_ok=True)
    names = []
    fig, axes = plt.subplots(1, 3, figsize=(12, 3))
    axes[0].hist(stats["q"], bins=10, range=(0, 1), color="#4477aa")
    axes[0].set_title("views per q")
    axes[1].hist(stats["fg_share"], bins=20, range=(0, 1), color="#228833")
    axes[1].set_title("foreground share per view")
    axes[2].hist(stats["part_share"], bins=20, range=(0, 0.5), color="#ee6677")
    axes[2].set_title("part share per view")
    fig.tight_layout()
    fig.savefig(folder / "distributions.png", dpi=80)
    plt.close(fig)
    names.append("plots/distributions.png")
    fig, axes = plt.subplots(1, 2, figsize=(10, 3))
    for ax, key, title in ((axes[0], "categories", "samples per category"),
                           (axes[1], "joint_types", "samples per joint type")):
        items = sorted(stats[key].items())
        ax.bar([k for k, _ in items], [v for _, v in items], color="#66ccee")
        ax.set_title(title)
        ax.tick_params(axis="x", rotation=30)
    fig.tight_layout()
    fig.savefig(folder / "counts.png", dpi=80)
    plt.close(fig)
    names.append("plots/counts.png")
    return names


def view_command(folder: str, key: str) -> str:
    """The command that opens sample `key` of build `folder` in the 3D viewer."""
    return f"artgen view {shlex.quote(str(folder))} {shlex.quote(key)}"


def write_html(report: dict, plot_files: list[str], sheets: dict[str, str],
               path: Path) -> None:
    e = html.escape
    rows = "".join(
        f"<tr class={'bad' if s['failed'] else 'ok'}><td>{e(name)}</td><td>{s['passed']}</td>"
        f"<td>{s['failed']}</td><td>{s['worst']:.4g}</td><td>{s['tolerance']:.4g}</td></tr>"
        for name, s in report["summary"].items())
    parts = []
    for key, results in report["samples"].items():
        if key not in sheets:
            continue
        bad = [r for r in results if not r["passed"]]
        status = ("<b class=bad>FAIL</b> " + "; ".join(
            f"{e(r['check'])} {r['value']:.4g} &gt; {r['tolerance']:.4g} ({e(r['detail'])})"
            for r in bad)) if bad else "<span class=ok>pass</span>"
        look = (f"<p>In 3D (flagged points magenta, blind cameras red): "
                f"<code>{e(view_command(report['folder'], key))}</code></p>" if bad else "")
        parts.append(f"<h3>{e(key)}</h3><p>{status}</p>{look}<img src='{e(sheets[key])}'>")
    failures = report["stats"].get("build_failures", {})
    path.write_text(html_page("artgen QA", f"""<h1>QA of {e(report['folder'])}</h1>
<p>{report['samples_checked']} samples checked, {len(report['failing_samples'])} failing.
Build failures by stage: {e(str(failures) if failures else 'none')}.</p>
<table><tr><th>check</th><th>passed</th><th>failed</th><th>worst</th><th>tolerance</th></tr>
{rows}</table>
{''.join(f"<p><img src='{e(p)}'></p>" for p in plot_files)}
<h2>Samples (failing first)</h2>
{''.join(parts)}
"""))
