"""Decimated reconstruction meshes against full ones: `python benchmarks/recon_meshes.py`.

`artgen eval`'s reconstruction (oracle view source) of a few objects, once with the
fused meshes as marching cubes gives them (`keep_faces = 1`) and once decimated to
the default share, in one run: faces, asset bytes, the geometry and appearance
metrics, the seconds of the meshes stage and of one render of the asset per view.
Written to docs/results/recon_meshes.json; the table in docs/benchmarks.md is made
from it by benchmarks/results_tables.py.
"""
from __future__ import annotations

import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from artgen.assets import builtin_specs, generate, load_object  # noqa: E402
from artgen.files import write_json  # noqa: E402
from artgen.recon.evaluate import (EvalConfig, evaluate_parts,  # noqa: E402
                                   reconstruction_variant, shared_variants)
from artgen.recon.fusion import FusionConfig  # noqa: E402
from artgen.recon.sources import OracleSource, random_cameras  # noqa: E402
from artgen.render.pyrender_backend import PyrenderRenderer  # noqa: E402

SHARED = ROOT.parent / "shared" / "partnet_mobility"
OUT = ROOT / "docs" / "results" / "recon_meshes.json"
METRICS = ("chamfer_all", "fscore_all", "chamfer_visible", "fscore_visible", "chamfer_part",
           "chamfer_body", "appearance_psnr")


def _asset(folder: Path, renderer) -> dict:
    """Faces, bytes and seconds per rendered view of a written asset."""
    variant = reconstruction_variant(folder)
    faces = sum(len(p.mesh.faces) for link in variant.object.links.values()
                for p in link.parts)
    source = OracleSource(variant, renderer)
    cams = random_cameras(np.random.default_rng(0), 8, 256)
    source.observe(cams[:1], [0.0])                       # upload outside the timing
    t0 = time.perf_counter()
    source.observe(cams, [0.5] * len(cams))
    return {"faces": faces,
            "bytes": sum(m.stat().st_size for m in (folder / "textured_objs").glob("*.obj")),
            "render_s_per_view": (time.perf_counter() - t0) / len(cams)}


def main() -> None:
    renderer = PyrenderRenderer()
    work = Path(tempfile.mkdtemp(prefix="artgen-recon-meshes-"))
    spec = next(s for s in builtin_specs() if s.name == "storage_furniture")
    objects = {"storage_furniture (procedural)": load_object(generate(spec, 0, work))}
    if SHARED.is_dir():
        objects["40147 (StorageFurniture)"] = load_object(SHARED / "40147")
    keep = FusionConfig().keep_faces
    rows = []
    for name, obj in objects.items():
        variants = shared_variants(obj)
        for share in (1.0, keep):
            config = EvalConfig(points=100_000, fusion=dataclasses.replace(FusionConfig(),
                                                                          keep_faces=share))
            out = work / f"{obj.name}_{share}"
            row = evaluate_parts(variants, [OracleSource(v, renderer) for v in variants],
                                 out, config, renderer)
            rows.append({"object": name, "joints": "+".join(v.joint for v in variants),
                         "keep_faces": share, **{k: row[k] for k in METRICS},
                         "meshes_s": row["seconds"]["meshes"],
                         **_asset(out / "asset", renderer)})
            print(rows[-1], flush=True)
    renderer.close()
    write_json(OUT, {"command": "python benchmarks/recon_meshes.py", "points": 100_000,
                     "rows": rows})
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
