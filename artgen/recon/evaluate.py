"""Reconstruction and its evaluation (`artgen eval`): joint, meshes, asset, metrics.

For one target joint of one object (normalized as a variant without augmentation):
estimate the joint from the view source, fuse body and part meshes, write the
articulated asset, and score against the ground truth:

  * novel view and state synthesis: PSNR of the source's views against ground-truth
    renders at random cameras and states (model sources; the oracle is exact);
  * geometry: Chamfer distance and F-score at 0.05 between points sampled on the
    reconstruction (part moved by the estimated joint) and on the ground truth, at
    `metric_states` joint states, averaged. Reported against the whole ground-truth
    surface and against its visible part (points that some fusion camera sees at some
    fusion state): surfaces inside a closed cabinet cannot be reconstructed from any
    view, and the visible figures isolate what reconstruction can be blamed for.
    Body and part alone are scored in their rest pose against the ground truth some
    fusion view sees at some fusion state (a drawer's sides show only when open);
  * appearance: PSNR (and CLIP similarity, given a CLIP model) of renders of the
    reconstructed asset against renders of the ground truth, `appearance_views`
    random cameras per state;
  * joints: axis angle and origin errors, M_r, M_d and success at the paper's
    thresholds (artgen.recon.metrics).
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from artgen.augment import AugmentConfig, make_variant
from artgen.recon.fusion import FusionConfig, fuse_parts, fusion_cameras, motion
from artgen.recon.joints import EstimationError, JointEstimate, estimate_joint
from artgen.metrics import psnr
from artgen.recon.metrics import chamfer_fscore, joint_errors, sample_points, successes
from artgen.recon.sources import Observation, OracleSource, ViewSource, random_cameras
from artgen.recon.urdf_export import write_asset
from artgen.variant import Variant


@dataclass
class EvalConfig:
    states: int = 5                   # joint states queried for joint estimation
    matcher: str = "flow"
    metric_states: int = 5            # states geometry is scored at
    points: int = 100_000             # per mesh and state
    appearance_views: int = 8         # random cameras per state
    size: int = 256
    seed: int = 0
    joint_type: str = "auto"          # auto: estimated from the views; given: the truth's
    fusion: FusionConfig = field(default_factory=FusionConfig)


def _truth(variant: Variant):
    """The ground-truth joint of a variant (a Joint: type, axis, origin, range)."""
    return variant.object.joints[variant.joint]


def _split_mesh(obj, joints: list[str], q: dict | None = None
                ) -> tuple[trimesh.Trimesh, list[trimesh.Trimesh]]:
    """(body, [part of each joint]) of the ground truth posed at `q`; the body is what
    none of the joints moves."""
    mesh, face_link, names = obj.posed_mesh(q=q or {})
    link = np.array([names[k] for k in face_link])
    moved = [np.isin(link, obj.moved_links(j)) for j in joints]
    body = ~np.any(moved, axis=0)
    return (mesh.submesh([np.flatnonzero(body)], append=True),
            [mesh.submesh([np.flatnonzero(m)], append=True) for m in moved])


def visible(points: np.ndarray, observations: list[Observation], tol: float = 0.01
            ) -> np.ndarray:
    """Which points some observation sees: they project inside it onto a surface at
    their own depth (within `tol`)."""
    seen = np.zeros(len(points), bool)
    for o in observations:
        uv, z = o.camera.project(points)
        u, v = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
        inside = (z > 0) & (u >= 0) & (v >= 0) & (u < o.camera.width) & (v < o.camera.height)
        idx = np.flatnonzero(inside)
        d = o.depth[v[idx], u[idx]]
        seen[idx[(d > 0) & (np.abs(d - z[idx]) < tol)]] = True
    return seen


def reconstruction_variant(folder: Path, joint: str = "joint_0") -> Variant:
    """The written asset as a variant, in the frame it was reconstructed in."""
    from artgen.assets import load_object
    return Variant.as_is(load_object(folder), joint)


def _estimate(source: ViewSource, kind: str | None, c: EvalConfig) -> JointEstimate:
    """The joint estimated from `source`: of the true type `kind` (the paper's setup,
    ``joint_type = "given"``) or of the type the views show (``"auto"``, and always
    where no truth is known: `kind` None)."""
    try:
        return estimate_joint(source, kind if kind and c.joint_type == "given" else "auto",
                              states=c.states, matcher=c.matcher, seed=c.seed, size=c.size)
    except EstimationError as exc:     # scored as what it is: no motion found
        return JointEstimate(kind or "revolute", np.array([0.0, 0.0, 1.0]), np.zeros(3), 0.0,
                             details={"warning": f"joint estimation failed: {exc}",
                                      "failed": True})


@dataclass
class Reconstruction:
    """What reconstruction made of one object: a joint estimate and a part mesh per
    source, the body mesh, the seconds each step took; the asset under `out`/asset."""

    estimates: list[JointEstimate]
    body: trimesh.Trimesh
    parts: list[trimesh.Trimesh]
    seconds: dict[str, float]


def reconstruct(sources: list[ViewSource], out: str | Path, name: str, category: str,
                config: EvalConfig | None = None, kinds: list[str] | None = None
                ) -> Reconstruction:
    """Each source's joint (of the given `kinds`, else as the views show), the body
    and part meshes fused from the views, and the articulated asset (meshes and URDF)
    written to `out`/asset: what any view source gives, with or without a truth."""
    c = config or EvalConfig()
    t0 = time.perf_counter()
    estimates = [_estimate(s, k, c) for s, k in zip(sources, kinds or [None] * len(sources))]
    t1 = time.perf_counter()
    body, parts = fuse_parts(list(zip(sources, estimates)), c.fusion)
    write_asset(Path(out) / "asset", body, list(zip(parts, estimates)), name, category)
    t2 = time.perf_counter()
    return Reconstruction(estimates, body, parts,
                          {"joint": t1 - t0, "meshes": t2 - t1, "total": t2 - t0})


def evaluate(variant: Variant, source: ViewSource, out: str | Path,
             config: EvalConfig | None = None, renderer=None, nvs: bool = True,
             lpips=None, clip=None) -> dict:
    """Reconstruct `variant`'s target joint from `source` into `out` and score it."""
    return evaluate_parts([variant], [source], out, config, renderer, nvs, lpips, clip)


def evaluate_parts(variants: list[Variant], sources: list[ViewSource], out: str | Path,
                   config: EvalConfig | None = None, renderer=None, nvs: bool = True,
                   lpips=None, clip=None) -> dict:
    """Reconstruct an object with one movable part per variant (the variants share
    one normalized object and differ in their target joint), each part from its own
    source (paper section 4.6 for several), into `out`, and score it. Geometry and
    appearance are scored with each part moving in turn, the others at rest."""
    c = config or EvalConfig()
    out = Path(out)
    obj, joints = variants[0].object, [v.joint for v in variants]
    made = reconstruct(sources, out, obj.name, obj.category, c,
                       [_truth(v).type for v in variants])
    estimates, body, parts = made.estimates, made.body, made.parts
    row = {"object": obj.name, "category": obj.category, "joint": "+".join(joints),
           "type": "+".join(_truth(v).type for v in variants),
           "parts": score_joints(variants, estimates, c), "seconds": made.seconds}
    oracles = [s if isinstance(s, OracleSource) and s.variant is v  # its renders reused
               else OracleSource(v, renderer) for v, s in zip(variants, sources)]
    rng = np.random.default_rng(c.seed)
    row.update(score_geometry(variants, estimates, oracles, body, parts, c))
    row.update(score_appearance(variants, oracles, out / "asset", rng, c, clip))
    if nvs and not any(isinstance(s, OracleSource) for s in sources):
        row.update(score_views(sources, oracles, rng, c, lpips))
    if lpips is not None:
        row.update(temporal_lpips(sources, oracles, rng, c.size, lpips))
    else:
        row["lpips"] = "not computed: no LPIPS weights given"
    return row


def score_joints(variants: list[Variant], estimates: list[JointEstimate],
                 c: EvalConfig) -> list[dict]:
    """Per part: the estimate, its errors against the truth and the paper's successes."""
    out = []
    _, gt_parts = _split_mesh(variants[0].object, [v.joint for v in variants])
    for v, est, gt_part in zip(variants, estimates, gt_parts):
        errors = joint_errors(est, _truth(v), sample_points(gt_part, 10_000, c.seed))
        if est.details.get("failed"):       # a stand-in joint is no estimate at all
            errors = {k: float("inf") for k in errors}
        right_type = est.type == _truth(v).type and not est.details.get("failed")
        success = successes(errors)
        if not right_type:                  # a motion of another kind succeeds at nothing
            success = {k: False for k in success}
        out.append({"joint": v.joint, "estimate": est.record(), "joint_errors": errors,
                    "joint_success": {**success, "joint_type": right_type},
                    "type": {"true": _truth(v).type, "estimated": est.type,
                             "source": c.joint_type}})
    return out


def score_geometry(variants: list[Variant], estimates: list[JointEstimate],
                   oracles: list[OracleSource], body: trimesh.Trimesh,
                   parts: list[trimesh.Trimesh], c: EvalConfig) -> dict:
    """Chamfer and F-score: body and parts on their own, in their rest pose, against
    the ground truth that the fusion views see at some state (a drawer's sides show
    only when it is open); the whole object with each part moving in turn, against
    the whole and the visible ground truth. One oracle render of the fusion views per
    part and state serves both."""
    obj, joints = variants[0].object, [v.joint for v in variants]
    gt_body0, gt_parts0 = _split_mesh(obj, joints)
    cams = fusion_cameras(c.fusion)
    g_body = sample_points(gt_body0, c.points, c.seed)
    seen_body = np.zeros(len(g_body), bool)
    values, scores = [], {"all": [], "visible": []}
    metric_qs = [float(q) for q in np.linspace(0, 1, c.metric_states)]
    for k, (v, est, oracle, part, gt_part) in enumerate(
            zip(variants, estimates, oracles, parts, gt_parts0)):
        g = sample_points(gt_part, c.points, c.seed)
        seen = np.zeros(len(g), bool)
        for q in sorted(set(c.fusion.states) | set(metric_qs)):
            observed = oracle.observe(cams, [q] * len(cams))
            if q in c.fusion.states:
                seen_body |= visible(g_body, observed)
                m = obj.part_motion(v.joint, q)
                seen |= visible(g @ m[:3, :3].T + m[:3, 3], observed)
            if q in metric_qs:
                gt_body, gt_parts = _split_mesh(obj, joints, {v.joint: q})
                gt = sample_points(trimesh.util.concatenate([gt_body, *gt_parts]),
                                   c.points, c.seed)
                moved = [p.copy() for p in parts]
                moved[k].apply_transform(motion(est, q))
                pred = sample_points(trimesh.util.concatenate([body, *moved]), c.points,
                                     c.seed)
                scores["all"].append(chamfer_fscore(pred, gt))
                scores["visible"].append(chamfer_fscore(pred, gt[visible(gt, observed)]))
        values.append(chamfer_fscore(sample_points(part, c.points, c.seed), g[seen]))
    row = {}
    row["chamfer_part"], row["fscore_part"] = (float(x) for x in np.mean(values, 0))
    row["chamfer_body"], row["fscore_body"] = chamfer_fscore(
        sample_points(body, c.points, c.seed), g_body[seen_body])
    for name, got in scores.items():
        cd, f = np.mean(got, 0)
        row[f"chamfer_{name}"], row[f"fscore_{name}"] = float(cd), float(f)
    return row


def score_appearance(variants: list[Variant], oracles: list[OracleSource], asset: Path,
                     rng: np.random.Generator, c: EvalConfig, clip=None) -> dict:
    """PSNR (and CLIP similarity) of renders of the reconstructed asset against the
    ground truth, `appearance_views` random cameras per state."""
    row, values, similar = {}, [], []
    for k, (v, oracle) in enumerate(zip(variants, oracles)):
        try:
            rebuilt = OracleSource(reconstruction_variant(asset, f"joint_{k}"),
                                   oracle.renderer)
        except Exception as exc:  # noqa: BLE001 - an empty reconstruction draws nothing
            row["appearance_error"] = str(exc)
            values.append(float("nan"))
            continue
        for q in np.linspace(0, 1, c.metric_states):
            cams_q = random_cameras(rng, c.appearance_views, c.size)
            qs = [float(q)] * len(cams_q)
            ours, truth = rebuilt.observe(cams_q, qs), oracle.observe(cams_q, qs)
            values += [psnr(a.rgb, b.rgb) for a, b in zip(ours, truth)]
            if clip is not None:
                similar += clip.images([o.rgb for o in ours], [o.rgb for o in truth])
    row["appearance_psnr"] = float(np.mean(values))
    if clip is not None:
        row["appearance_clip"] = float(np.mean(similar)) if similar else float("nan")
    return row


def score_views(sources: list[ViewSource], oracles: list[OracleSource],
                rng: np.random.Generator, c: EvalConfig, lpips=None) -> dict:
    """Novel view and state synthesis: PSNR (and LPIPS) of the source's views against
    ground-truth renders at 16 random cameras and states per part."""
    pairs = []
    for source, oracle in zip(sources, oracles):
        cams_n = random_cameras(rng, 16, c.size)
        qs = list(rng.uniform(0, 1, len(cams_n)))
        pairs += zip(source.observe(cams_n, qs), oracle.observe(cams_n, qs))
    row = {"nvs_psnr": float(np.mean([psnr(a.rgb, b.rgb) for a, b in pairs]))}
    if lpips is not None:
        row["nvs_lpips"] = float(np.mean(lpips.images([a.rgb for a, _ in pairs],
                                                      [b.rgb for _, b in pairs])))
    return row


def temporal_lpips(sources, oracles, rng, size: int, lpips, frames: int = 9) -> dict:
    """Mean LPIPS between consecutive frames of a q = 0..1 sweep at one random camera
    per part: for the source, and for the ground truth (the motion's own share)."""
    qs = list(np.linspace(0, 1, frames))
    ours, truth = [], []
    for source, oracle in zip(sources, oracles):
        cam = random_cameras(rng, 1, size) * frames
        for got, out in ((source.observe(cam, qs), ours), (oracle.observe(cam, qs), truth)):
            out += lpips.images([o.rgb for o in got[:-1]], [o.rgb for o in got[1:]])
    return {"temporal_lpips": float(np.mean(ours)),
            "temporal_lpips_truth": float(np.mean(truth))}


def shared_variants(obj, joints: list[str] | None = None) -> list[Variant]:
    """One unaugmented variant per target joint, all on the same normalized object
    (that of the first joint), for multi-part reconstruction."""
    first, *rest = variants_of(obj, joints)
    return [first] + [dataclasses.replace(first, joint=v.joint) for v in rest]


def variants_of(obj, joints: list[str] | None = None) -> list[Variant]:
    """Unaugmented variants of the object's target joints (limited revolute/prismatic)."""
    names = joints or [j.name for j in obj.movable_joints()
                       if j.limited and j.type in ("revolute", "prismatic")]
    return [make_variant(obj, n, 0, 0, AugmentConfig(augment=False)) for n in names]


COLUMNS = [("nvs_psnr", "PSNR", "{:.2f}"), ("nvs_lpips", "LPIPS", "{:.3f}"),
           ("temporal_lpips", "tLPIPS", "{:.3f}"), ("chamfer_all", "CD", "{:.4f}"),
           ("fscore_all", "F@0.05", "{:.3f}"), ("chamfer_visible", "CD vis", "{:.4f}"),
           ("fscore_visible", "F vis", "{:.3f}"), ("appearance_psnr", "App PSNR", "{:.2f}"),
           ("appearance_clip", "CLIP", "{:.3f}"),
           ("type_accuracy", "Type", "{:.2f}"),
           ("axis_angle", "Ang(rad)", "{:.4f}"), ("axis_origin", "Orig", "{:.4f}"),
           ("motion_range", "Mr", "{:.3f}"), ("motion_direction", "Md", "{:.3f}")]


def summary(rows: list[dict]) -> dict:
    """Per category means, then the average over categories (the paper's layout)."""
    def flat(r):
        errors = [p["joint_errors"] for p in r["parts"]]
        mean = {k: float(np.mean([e[k] for e in errors if k in e]))
                for k in {k for e in errors for k in e}}
        types = [p["joint_success"]["joint_type"] for p in r["parts"]
                 if "joint_type" in p["joint_success"]]
        if types:
            mean["type_accuracy"] = float(np.mean(types))
        return {**{k: r[k] for k, _, _ in COLUMNS if k in r}, **mean}
    by_cat: dict[str, list[dict]] = {}
    for r in rows:
        by_cat.setdefault(r["category"] or "-", []).append(flat(r))
    table = {}
    for cat, items in sorted(by_cat.items()):
        keys = {k for i in items for k in i}
        table[cat] = {k: float(np.mean([i[k] for i in items if k in i])) for k in keys}
        table[cat]["n"] = len(items)
    keys = {k for v in table.values() for k in v if k != "n"}
    table["average"] = {k: float(np.mean([v[k] for v in table.values() if k in v]))
                        for k in keys}
    table["average"]["n"] = len(rows)
    success = [p["joint_success"] for r in rows for p in r["parts"]]
    table["success_rate"] = {k: float(np.mean([s[k] for s in success if k in s]))
                             for k in {k for s in success for k in s}}
    return table


def format_table(table: dict) -> str:
    """The summary as text, without the columns no row has (the oracle has no NVS)."""
    rows = {cat: values for cat, values in table.items() if cat != "success_rate"}
    columns = [c for c in COLUMNS if any(c[0] in values for values in rows.values())]
    head = ["category", "n"] + [t for _, t, _ in columns]
    lines = ["  ".join(f"{h:>9s}" for h in head)]
    for cat, values in rows.items():
        cells = [f"{cat[:9]:>9s}", f"{values['n']:>9d}"]
        cells += [f"{fmt.format(values[k]):>9s}" if k in values else f"{'-':>9s}"
                  for k, _, fmt in columns]
        lines.append("  ".join(cells))
    rates = table.get("success_rate", {})
    lines.append("success: " + ", ".join(f"{k} {v:.0%}" for k, v in sorted(rates.items())))
    return "\n".join(lines)
