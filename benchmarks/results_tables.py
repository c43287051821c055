"""The measured tables of docs/benchmarks.md (and the README's lines on the mixed
build), made from the committed results in docs/results/ (each written by the benchmark
named in its table's caption).

    .venv/bin/python benchmarks/results_tables.py            # rewrite the tables
    .venv/bin/python benchmarks/results_tables.py --check    # exit 1 if one is stale

Each table sits between ``<!-- results:NAME -->`` and ``<!-- /results:NAME -->``; a
table whose results file is not committed yet says which command writes it.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from evidence_tables import _head, _row, fill, stale  # noqa: E402

from artgen.host import human_bytes  # noqa: E402

RESULTS = ROOT / "docs" / "results"
DOC = ROOT / "docs" / "benchmarks.md"


def _table(head: list[str], rows: list[list]) -> list[str]:
    return _head(head) + [_row(row) for row in rows]


def _load(name: str) -> dict | None:
    path = RESULTS / f"{name}.json"
    return json.loads(path.read_text()) if path.is_file() else None


def _missing(script: str) -> list[str]:
    return [f"_No committed results yet: run `.venv/bin/python benchmarks/{script}`._"]


def plan_table() -> list[str]:
    r = _load("plan")
    if r is None:
        return _missing("plan.py")
    return _table(["objects", "jobs", "shards", "plan s", "ms/object", "full load ms/object",
                   "full load / plan"],
                  [[f"{r['objects']:,}", f"{r['jobs']:,}", f"{r['shards']:,}",
                    r["plan_seconds"], r["plan_ms_per_object"], r["full_load_ms_per_object"],
                    f"{r['full_load_over_plan']}x"]])


def depth_table() -> list[str]:
    r = _load("depth_pixels")
    if r is None:
        return _missing("depth_pixels.py")
    groups: dict[tuple, list[dict]] = {}
    for row in r["rows"]:
        groups.setdefault((row["renderer"], row["size"]), []).append(row)
    rows = []
    for (renderer, size), items in sorted(groups.items()):
        rows.append([renderer, size, len(items), sum(i["views"] for i in items),
                     sum(i["bad_pixels"] for i in items), sum(i["ties"] for i in items),
                     sum(i["cracks"] for i in items),
                     f"{max(i['worst'] for i in items):.3g}",
                     sum(i["fg_only"] for i in items)])
    return _table(["renderer", "px", "joints", "views", f"pixels off > {r['tolerance']}",
                   "of them ties", "of them cracks", "largest difference",
                   "seen by one only"], rows)


def depth_timing_table() -> list[str]:
    r = _load("depth_pixels")
    if r is None:
        return _missing("depth_pixels.py")
    return _table(["px", "bare colour s/view", "artgen s/view", "ratio",
                   "without edge rays s/view", "ratio"],
                  [[t["size"], t["bare_s_per_view"], t["edge_rays_s_per_view"],
                    t["ratio_edge_rays"], t["no_edge_rays_s_per_view"],
                    t["ratio_no_edge_rays"]] for t in r["timing_microwave_32_views"]])


def census_table() -> list[str]:
    r = _load("census")
    if r is None:
        return _missing("census.py")
    rows = []
    for run in r["runs"]:
        t = run["per_object_seconds"]
        bound = run["object_passes_bound"]
        rows.append([f"{bound} passes" if bound else "none", run["objects"],
                     run["wall_seconds"], t["median"], t["p95"], t["max"],
                     max(x["label_passes"] for x in run["rows"]),
                     sum(x["checked"] for x in run["rows"]),
                     sum(x["unchecked"] for x in run["rows"])])
    return _table(["bound per object", "objects", "wall s", "median s", "p95 s", "max s",
                   "most passes", "joints checked", "left unchecked"], rows)


def ray_table() -> list[str]:
    r = _load("ray_scaling")
    if r is None:
        return _missing("ray_scaling.py")
    return _table(["nodes x 1 worker", "samples", "views", "wall s", "views/s", "speed-up",
                   "driver CPU s", "driver share"],
                  [[x["workers"], x["samples"], x["views"], x["wall_s"], x["views_per_s"],
                    f"{x['speedup']}x", x["driver_cpu_s"], f"{x['driver_share']:.1%}"]
                   for x in r["rows"]])


def object_storage_table() -> list[str]:
    r = _load("object_storage")
    if r is None:
        return _missing("object_storage.py")
    lost, t, up = r["with_a_node_lost"], r["throughput"], r["upload"]
    rows = [["3 nodes to the URL, one removed after "
             f"{r['node_removed_after_s']} s", lost["samples"], lost["failures"],
             lost["seconds"], lost["views_per_s"], "-"],
            ["rerun of it", r["rerun"]["samples"], r["rerun"]["failures"],
             r["rerun"]["seconds"], "-", "-"]]
    for where in ("folder", "url"):
        runs = t["runs"][where]
        rows.append([f"2 nodes to a {'local folder' if where == 'folder' else 'URL'} "
                     f"({len(runs)} runs, median)", runs[0]["samples"], runs[0]["failures"],
                     " / ".join(str(x["seconds"]) for x in runs), t["views_per_s"][where],
                     "1.0" if where == "folder" else f"{t['url_over_folder']:.2f}"])
    return _table(["build of asset_specs/demo.toml", "samples", "failed", "wall s",
                   "views/s", "views/s against the folder"], rows) + [
        "", f"Verify by URL: {r['verify']['samples']} samples, "
        f"{r['verify']['bytes_read'] / 1e6:.1f} MB read, "
        f"{'ok' if r['verify']['ok'] else 'problems'}; two DDP ranks by URL: "
        f"{' and '.join(map(str, r['ddp_ranks']['samples']))} samples. One shard's upload "
        f"({up['shard_bytes'] / 1e6:.1f} MB): {up['upload_s']} s against "
        f"{up['render_s']} s to render its views on one worker ({up['share']:.2%})."]


def dry_run_table() -> list[str]:
    r = _load("dry_run")
    if r is None:
        return _missing("dry_run.py")
    rows = []
    for x in sorted(r["rows"].values(), key=lambda x: (x["case"] != "shared", x["size"],
                                                       x["backend"] != "pyrender")):
        p, b = x["predicted"], x["built"]
        rows.append([x["case"], f"{x['size'][0]} x {x['size'][1]} px", x["backend"],
                     x["load_average"], f"{p['variants']:g} / {b['samples']}",
                     f"{p['views']} / {b['views']}", f"{p['shards']:g} / {b['shards']}",
                     f"{p['cpu_s'][0]} ({p['cpu_s'][1]}-{p['cpu_s'][2]}) / {b['cpu_s']}",
                     f"{x['cpu_ratio']:.2f}",
                     f"{p['bytes'][0] / 1e6:.2f} ({p['bytes'][1] / 1e6:.2f}-"
                     f"{p['bytes'][2] / 1e6:.2f}) / {b['bytes'] / 1e6:.2f}",
                     f"{x['bytes_ratio']:.2f}", len(p["jobs_measured"]), len(p["skipped"]),
                     _share(b.get("refused_share")), _ratio(x.get("view_cost_ratio")),
                     len(b["part_visible_failed"]) if "part_visible_failed" in b else "-"])
    return _table(["case", "views x size", "backend", "load", "variants: dry run / build",
                   "views", "shards", "CPU s: dry run (range) / build", "CPU ratio",
                   "MB: dry run (range) / build", "bytes ratio", "jobs measured",
                   "skipped", "CPU on refusals", "CPU per view / calibration",
                   "QA part_visible fails"], rows)


def _share(x: float | None) -> str:
    """A share as a percentage; "-" in rows measured before it was."""
    return "-" if x is None else f"{x:.1%}"


def _ratio(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def visibility_table() -> list[str]:
    r = _load("visibility")
    if r is None:
        return _missing("visibility.py")
    rows = []
    for x in r["rows"].values():
        c, refused = x["cpu_s"], x["refused_cpu_s"]
        rows.append([x["case"], f"{x['size'][0]} x {x['size'][1]} px", x["joints"],
                     f"{x['planned']['search']} / {x['planned']['map']}",
                     f"{x['same_outcome']} of {x['joints']}",
                     f"{x['same_plan']} of {x['planned']['search']}",
                     f"{c['search']} / {c['map']}", f"{c['search'] / c['map']:.1f}x",
                     f"{refused['search']} / {refused['map']}",
                     f"{x['label_passes']['search']} / {x['label_passes']['map']}"])
    return _table(["case", "views x size", "joints", "planned: search / map",
                   "same outcome", "same plan", "CPU s: search / map", "speed-up",
                   "CPU s on refusals", "label passes"], rows)


def infinigen_table() -> list[str]:
    r = _load("infinigen")
    if r is None:
        return _missing("infinigen.py")
    rows = []
    for factory, f in r["factories"].items():
        made = [x for x in r["rows"] if x["factory"] == factory and x["ok"]]
        med = (lambda k: int(np.median([x[k] for x in made])) if made else "-")
        rows.append([factory, f["category"], f["objects"], f["failed"],
                     f["median_seconds"] if f["median_seconds"] is not None else "-",
                     f["objects_per_hour_per_core"] or "-", med("faces"), med("links"),
                     med("revolute"), med("prismatic"), med("textures")])
    return _table(["factory", "category", "seeds", "failed", "median s", "objects/h/core",
                   "faces", "links", "revolute", "prismatic", "texture images"], rows)


def mixed_table() -> list[str]:
    r = _load("mixed_sources")
    if r is None:
        return _missing("mixed_sources.py")
    return _table(["source", "objects", "categories", "target joints", "per object",
                   "revolute", "prismatic", "plannable", "median faces",
                   "median texture images"],
                  [[x["source"], x["objects"], len(x["categories"]), x["targets"],
                    x["targets_per_object"], x["revolute"], x["prismatic"],
                    f"{x['plannable']}/{x['checked']}", f"{x['median_faces']:,}",
                    x["median_textures"]] for x in r["sources"]])


def farm_table() -> list[str]:
    r = _load("farm")
    if r is None:
        return _missing("farm.py")
    def hours(x):
        lo, hi = x["core_hours_range"]
        return f"{x['core_hours']:,} ({lo:,}-{hi:,})"
    return _table(["root", "folders", "objects in the recipe", "target joints", "variants",
                   "views", "s/view (wall, here)", "shards", "core-hours (range)",
                   "core-hours per object", "MB per object"],
                  [[x["root"], f"{x['folders']:,}", f"{x['objects_in_recipe']:,}",
                    f"{x['target_joints']:,}", f"{x['variants']:,}", f"{x['views']:,}",
                    r["seconds_per_view"], human_bytes(x["bytes"]), hours(x),
                    x["core_hours_per_object_in_recipe"],
                    round(x["bytes_per_object_in_recipe"] / 1e6)] for x in r["roots"]])


def farm_readme() -> list[str]:
    """The README's line on what the paper recipe costs."""
    r = _load("farm")
    if r is None:
        return _missing("farm.py")
    shared, big = r["roots"]
    lo, hi = (round(x, -1) for x in big["core_hours_range"])
    return [f"`--dry-run` prints views, bytes and core-hours from a calibration of "
            f"{len(r['calibrated_on'])} of the recipe's jobs on this machine: the paper's "
            f"recipe ({r['backend']}, {r['size'][0]} px, {r['views_per_variant']} views per "
            f"variant) came to {shared['core_hours_per_object_in_recipe']} core-hours and "
            f"{round(shared['bytes_per_object_in_recipe'] / 1e6)} MB of shards per object in "
            f"its categories; a PartNet-Mobility-sized root of {big['folders']:,} folders "
            f"(copies of the shared objects, {big['objects_in_recipe']:,} in the recipe's "
            f"categories) about {round(big['core_hours'], -1):,.0f} core-hours "
            f"({lo:,.0f}-{hi:,.0f} over the calibrated jobs) and "
            f"{human_bytes(big['bytes'])} ([docs/benchmarks.md](docs/benchmarks.md#planning-a-farm-"
            "from-a-dry-run))."]


def mixed_readme() -> list[str]:
    """The README's lines on the mixed build."""
    r = _load("mixed_sources")
    if r is None:
        return _missing("mixed_sources.py")
    cats = sorted({c for cs in r["categories_per_source"].values() for c in cs})
    got = r["sources_of_samples"]
    lines = [f"- {x['source']}: {x['objects']} objects in {len(x['categories'])} categories, "
             f"{x['targets_per_object']} target joints per object, median "
             f"{x['median_faces']:,} faces and {x['median_textures']:g} texture images; "
             f"{got.get(x['source'], 0)} samples" for x in r["sources"]]
    return lines + [f"- together: {len(cats)} categories, {r['samples']} samples, "
                    f"{r['failures']} refused at plan time, {r['qa_failing']} failing QA"]


def joints_table() -> list[str]:
    r = _load("joints")
    if r is None:
        return _missing("joints.py")
    rows = r["rows"]
    seconds = sorted(x["seconds"] for x in rows)
    return _table(["object", "joint", "type", "chosen", "axis deg", "origin", "range error",
                   "s"],
                  [[x["object"], x["joint"], x["type"], x["chosen"], f"{x['axis_deg']:.2f}",
                    f"{x['origin']:.4f}" if x["type"] == "revolute" else "-",
                    f"{x['range_error']:.1%}", f"{x['seconds']:.0f}"] for x in rows]) + [
        "", f"{len(rows)} joints: type right {sum(x['type'] == x['chosen'] for x in rows)}, "
        f"within the test bar {sum(x['within_bar'] for x in rows)}; "
        f"{np.median(seconds):.0f} s per joint (median; {seconds[0]:.0f}-{seconds[-1]:.0f} s)."]


def recon_meshes_table() -> list[str]:
    r = _load("recon_meshes")
    if r is None:
        return _missing("recon_meshes.py")
    return _table(["object", "joints", "faces kept", "faces", "asset", "CD", "F@0.05",
                   "CD vis", "F vis", "App PSNR", "meshes s", "render s/view"],
                  [[x["object"], x["joints"], f"{x['keep_faces']:g}", f"{x['faces']:,}",
                    human_bytes(x["bytes"]), f"{x['chamfer_all']:.4f}",
                    f"{x['fscore_all']:.3f}", f"{x['chamfer_visible']:.4f}",
                    f"{x['fscore_visible']:.3f}", f"{x['appearance_psnr']:.2f}",
                    f"{x['meshes_s']:.1f}", f"{x['render_s_per_view']:.3f}"]
                   for x in r["rows"]])


def _eval_table(name: str, command: str) -> list[str]:
    """`artgen eval`'s summary table from its committed results.json, and the range of
    seconds per reconstruction and the worst joint errors."""
    from artgen.recon.evaluate import format_table
    r = _load(name)
    if r is None:
        return [f"_No committed results yet: run `{command}` and copy its results.json "
                f"to docs/results/{name}.json._"]
    seconds = [row["seconds"]["total"] for row in r["rows"]]
    parts = [(row["object"], p) for row in r["rows"] for p in row["parts"]]
    where, worst = max(parts, key=lambda x: x[1]["joint_errors"]["axis_angle"])
    mr = max(p["joint_errors"]["motion_range"] for _, p in parts)
    return ["```", format_table(r["table"]), "```", "",
            f"{len(parts)} joints from `{command}`; reconstruction (joint, meshes, asset) "
            f"took {min(seconds):.0f}-{max(seconds):.0f} s per row here (median "
            f"{np.median(seconds):.0f} s), the metrics more. The worst axis is "
            f"{np.degrees(worst['joint_errors']['axis_angle']):.2f} degrees off "
            f"({where}, {worst['joint']}); M_r is at most {mr:.3f}."]


def eval_shared_table() -> list[str]:
    return _eval_table("eval_shared", "artgen eval ../shared/partnet_mobility/*/ --out OUT")


def eval_mixed_table() -> list[str]:
    return _eval_table("eval_mixed", "artgen eval ../shared/partnet_mobility/7128 "
                       "../shared/partnet_mobility/40147 asset_specs/objects/"
                       "{storage_furniture,table,refrigerator,safe}.toml --out OUT")


TABLES = {"plan": plan_table, "farm": farm_table, "infinigen": infinigen_table,
          "mixed_sources": mixed_table, "depth_pixels": depth_table,
          "depth_timing": depth_timing_table, "census": census_table, "ray_scaling": ray_table,
          "object_storage": object_storage_table, "dry_run": dry_run_table,
          "visibility": visibility_table,
          "joints": joints_table, "recon_meshes": recon_meshes_table,
          "eval_shared": eval_shared_table,
          "eval_mixed": eval_mixed_table}


def larm_official_table() -> list[str]:
    r = _load("larm_official")
    if r is None:
        return _missing("larm_official.py --larm-repo PATH")
    rows = [[x["size"], f"{x['width']} x {x['layers']}, MLP {x['mlp']}", f"{x['parameters']:,}",
             x["dtype"]] + [f"{x['outputs'][f'{w}_{k}']:.1e}" for w in ("target", "input")
                            for k in ("rgb", "depth", "fg", "part")]
            + [f"{max(v['relative'] for v in x['losses'].values()):.1e}",
               f"{x['tolerance']:g}", "yes" if x["within"] else "NO"] for x in r["rows"]]
    d = r["data"]
    return _table(["model", "size", "parameters", "dtype", "target rgb", "depth", "fg",
                   "part", "input rgb", "depth", "fg", "part", "loss terms", "bar",
                   "within"], rows) + [
        "", f"Largest absolute difference of each output (depth in scene units, masks as "
        f"logits) and largest relative difference of any loss term (MSE, perceptual on "
        f"LARM's VGG-19 with one MatConvNet weights file, fg, depth, part, part box, "
        f"total), LARM "
        f"{r['larm_commit']} against artgen at {r['image_size']} px. Back: "
        f"`artgen larm convert --to larm` of each converted model, loaded strict by "
        f"LARM's own model, differs from the original's outputs by at most "
        f"{max(x['outputs']['back_to_larm'] for x in r['rows']):g}. Data: "
        f"`data/data_mask.py` on `artgen export --format larm` gives the same masks "
        f"(difference {max(d['part'], d['fg']):g}), depth in /5 units on the "
        f"foreground ({d['depth_fg']:g}; background {d['depth_background'][0]:g} there, "
        f"0 here, both masked out), c2w ({d['c2w']:.0e}), fxfycxcy ({d['fxfycxcy']:g}) "
        f"and q ({d['q']:g}) for {len(d['views'])} views, and, under the official "
        f"config's `data.rgb = \"fg_on_white\"`, the same RGB on the foreground "
        f"({d['image_fg']:.0e}), the background ({d['image_background']:g}) and the "
        f"{d['fringe_pixels']} anti-aliased fringe pixels outside the foreground mask "
        f"({d['fringe_pixels'] / d['pixels']:.1%} of the pixels; {d['image_fringe']:g}), "
        f"which its loader turns white; artgen's default (`\"stored\"`) keeps them (up to "
        f"{d['image_fringe_stored']:.2f} apart)."]


def larm_released_test_table() -> list[str]:
    r = _load("larm_released_test")
    if r is None:
        return _missing("larm_released_test.py")
    return _table(["model", "image", "tokens per target", "predictions", "per prediction",
                   "whole test", "samples scored", "stopped"],
                  [[f"released shape, {r['parameters']:,} parameters",
                    f"{r['image_size']} px", f"{r['tokens_per_target']:,}",
                    r["predictions"], f"{r['seconds_per_prediction']:.0f} s",
                    f"{r['test_seconds'] / 60:.1f} min", r["samples"],
                    r["stopped"] or "no"]]) + [
        "", f"`{r['command']}` on {r['machine']} (`benchmarks/larm_released_test.py`; the "
        f"bar's last line: `{r['progress_last']}`)."]


def capture_table() -> list[str]:
    r = _load("capture")
    if r is None:
        return _missing("capture.py")
    rows = []
    for name, x in r["rows"].items():
        iou = x.get("auto_mask_iou")
        rows.append([name, x["poses"], f"{x['photos_per_state']} x {x['size']} px"
                     + (", room" if x.get("room") else ""), f"{x['posed']:.0%}",
                     f"{x['rotation_deg']['median']:.2g} / {x['rotation_deg']['max']:.2g}",
                     f"{x['centre_error']['median']:.2g} / {x['centre_error']['max']:.2g}",
                     f"{x['up_deg']:.2f} ({x['up_from']}) / {x['front_deg']:.1f}",
                     f"{x['object_centre_error']:.0%} / {x['object_radius_error']:.0%}"
                     + (" (holds it)" if x["holds_object"] else " (LEAVES it)"),
                     "-" if iou is None else f"{iou['median']:.2f} (min {iou['min']:.2f})"
                     + (f"; first pass {first['median']:.2f} (min {first['min']:.2f})"
                        if (first := x.get("auto_mask_iou_first")) else ""),
                     x["capture_s"], " / ".join(f"{v:.0f}" for v in x["sfm_s"].values())
                     if x.get("sfm_s") else "-"])
    return _table(["case", "poses", "photos a state", "posed",
                   "rotation error deg: median / max", "centre error: median / max",
                   "up / front error deg", "sphere: centre / radius error", "auto mask IoU",
                   "capture s", "SfM s: features / matching / mapping"], rows)


def capture_checks_table() -> list[str]:
    r = _load("capture")
    if r is None:
        return _missing("capture.py")
    rows = []
    for name, x in r["rows"].items():
        c = x.get("checks")
        if c is None:
            continue

        def num(v, fmt="{:.0f}"):
            return "-" if v is None else fmt.format(v)
        rows.append([name, f"{x['photos_per_state']} x {x['size']} px",
                     c["shaken"], c["flagged"], c["both"],
                     num(c["sharpness_shaken_max"]), num(c["sharpness_sharp_min"]),
                     num(c["mask_agreement_min"], "{:.2f}"),
                     num(c["moved_mask_agreement_max"], "{:.2f}")])
    return _table(["case", "photos a state", "shaken", "flagged blurred", "both",
                   "sharpness: shaken max", "sharp min", "true masks' agreement: min",
                   "a moved mask's agreement: max"], rows)


def larm_capture_reader_table() -> list[str]:
    r = _load("larm_capture_reader")
    if r is None:
        return _missing("larm_capture_reader.py")
    return _table(["LARM", "inputs read", "images: largest difference",
                   "c2w: largest difference", "fx fy cx cy: largest difference", "q"],
                  [[r["larm_commit"], f"{r['inputs_read']} at {r['size']} px",
                    f"{r['image_max_diff']:.1e}", f"{r['c2w_max_diff']:.1e}",
                    f"{r['fxfycxcy_max_diff']:.1e}", "same" if r["q_agree"] else "DIFFER"]])


CAPTURE_DOC = ROOT / "docs" / "capture.md"
CAPTURE_TABLES = {"capture": capture_table, "capture_checks": capture_checks_table,
                  "larm_capture_reader": larm_capture_reader_table}
LARM_DOC = ROOT / "docs" / "larm.md"
LARM_TABLES = {"larm_official": larm_official_table,
               "larm_released_test": larm_released_test_table}
README = ROOT / "README.md"
README_TABLES = {"mixed_readme": mixed_readme, "farm_readme": farm_readme}
DOCS = ((DOC, TABLES), (README, README_TABLES), (LARM_DOC, LARM_TABLES),
        (CAPTURE_DOC, CAPTURE_TABLES))


def tables(which: dict | None = None) -> dict[str, str]:
    return {name: "\n".join(make()) for name, make in (which or TABLES).items()}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true")
    args = parser.parse_args()
    failed = False
    for doc, which in DOCS:
        text, made = doc.read_text(), tables(which)
        if args.check:
            bad = stale(text, made, "results")
            failed |= bool(bad)
            print(f"{doc}: " + (f"tables not made from docs/results/: {', '.join(bad)} "
                                "(run benchmarks/results_tables.py)" if bad else
                                f"{len(made)} tables agree with docs/results/"))
        else:
            doc.write_text(fill(text, made, "results"))
            print(f"{doc}: {len(made)} tables written")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
