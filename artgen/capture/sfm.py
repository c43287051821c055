"""Structure from motion over a capture's photos, every state together (pycolmap).

The static body and the background tie the states into one frame; the moving part
is outlier to it (its matches across states fail geometric verification). One camera
for every photo (one phone), SIMPLE_RADIAL, its focal length started from the EXIF
35 mm equivalent where the photos have it; the photos are given to COLMAP as oriented
(EXIF orientation applied), so its cameras are the photos' as a person sees them. SIFT
on the CPU, exhaustive matching, incremental mapping; the reconstruction that poses
the most photos is kept, and the photos it does not pose are listed.
"""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

from artgen.capture.photos import Photo
from artgen.capture.poses import Poses, colmap_poses
from artgen.errors import DataError

MAX_SIDE = 1600           # pixels: photos are given to SIFT at most this large


def structure_from_motion(photos: list[Photo], threads: int = -1, seed: int = 0) -> Poses:
    """:class:`Poses` of `photos` by pycolmap (see the module docstring)."""
    import pycolmap
    pycolmap.logging.minloglevel = 2            # COLMAP's progress lines: errors only
    pycolmap.set_random_seed(seed)              # its RANSAC (threads still vary a little)
    with tempfile.TemporaryDirectory(prefix="artgen-sfm-") as tmp:
        images, database = Path(tmp) / "images", Path(tmp) / "database.db"
        for photo in photos:
            target = images / photo.name
            target.parent.mkdir(parents=True, exist_ok=True)
            photo.image().convert("RGB").save(target.with_suffix(".png"))
        names = [str(Path(p.name).with_suffix(".png")) for p in photos]
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = "SIMPLE_RADIAL"
        prior = photos[0].focal_prior()
        if prior:
            reader.camera_params = f"{prior},{photos[0].width / 2},{photos[0].height / 2},0"
        extraction = pycolmap.FeatureExtractionOptions()
        extraction.num_threads = threads
        extraction.max_image_size = MAX_SIDE
        started = time.perf_counter()
        pycolmap.extract_features(database, images, image_names=names,
                                  camera_mode=pycolmap.CameraMode.SINGLE,
                                  reader_options=reader, extraction_options=extraction,
                                  device=pycolmap.Device.cpu)
        extracted = time.perf_counter()
        pycolmap.match_exhaustive(database, device=pycolmap.Device.cpu)
        matched = time.perf_counter()
        options = pycolmap.IncrementalPipelineOptions()
        options.num_threads = threads
        models = pycolmap.incremental_mapping(database, images, Path(tmp) / "sparse",
                                              options=options)
        seconds = {"features": extracted - started, "matching": matched - extracted,
                   "mapping": time.perf_counter() - matched}
        if not models:
            raise DataError("structure from motion posed no photo: too few features in "
                            "common (a textured background, more overlap, sharper photos)")
        best = max(models.values(), key=lambda m: m.num_reg_images())
        renamed = {str(Path(p.name).with_suffix(".png")): p for p in photos}
        poses = colmap_poses(best, list(renamed.values()), "structure from motion", "sfm",
                             names=renamed)
    poses.seconds = seconds
    return poses
