"""Structure from motion over a capture's photos, every state together (pycolmap).

The static body and the background tie the states into one frame; the moving part
is outlier to it (its matches across states fail geometric verification). One camera
for every photo (one phone), SIMPLE_RADIAL, its focal length started from the EXIF
35 mm equivalent where the photos have it; the photos are given to COLMAP as oriented
(EXIF orientation applied), so its cameras are the photos' as a person sees them. SIFT
on the CPU, then incremental mapping; the reconstruction that poses the most photos is
kept, and the photos it does not pose are listed.

Matching every pair costs the square of the photos (1,770 pairs for 60, most of the
time). A capture is a walk round the object, its photos named in the order shot (as
a phone names them), so beyond `EXHAUSTIVE_UP_TO` photos a photo is matched with its
`NEIGHBOURS` on either side in its state's walk (the walk closes, the last photo next
to the first) and with every `ACROSS`-th photo of each other state (whichever way
round that walk went): :func:`walk_pairs`. Should that leave photos unposed (a state
apart, a photo out of order), each of them is matched with every other photo and the
photos mapped again, so the shortcut never costs a photo.
"""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

from artgen.capture.photos import Photo
from artgen.capture.poses import Poses, colmap_poses
from artgen.errors import DataError

MAX_SIDE = 1600           # pixels: photos are given to SIFT at most this large
EXHAUSTIVE_UP_TO = 40     # photos: up to this many, every pair is matched
NEIGHBOURS = 5            # photos either side in a state's walk that a photo is matched with
ACROSS = 3                # and every this many-th photo of each other state


def walk_pairs(photos: list[Photo]) -> list[tuple[int, int]]:
    """Pairs of indices into `photos` (see the module docstring), each once."""
    states: dict[float, list[int]] = {}
    for k, photo in enumerate(photos):
        states.setdefault(photo.q, []).append(k)
    pairs = set()
    for walk in states.values():
        for i, a in enumerate(walk):
            for step in range(1, min(NEIGHBOURS, len(walk) // 2) + 1):
                pairs.add(tuple(sorted((a, walk[(i + step) % len(walk)]))))
    for q, walk in states.items():
        for other, theirs in states.items():
            if other != q:
                pairs |= {tuple(sorted((a, b))) for a in walk for b in theirs[::ACROSS]}
    return sorted(pairs)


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
        walk = len(photos) > EXHAUSTIVE_UP_TO
        if walk:
            matched_pairs = set(walk_pairs(photos))
            _match(database, names, matched_pairs, Path(tmp) / "walk.txt")
        else:
            pycolmap.match_exhaustive(database, device=pycolmap.Device.cpu)
        matched = time.perf_counter()
        best = _mapped(database, images, Path(tmp) / "sparse", threads)
        mapped = time.perf_counter()
        seconds = {"features": extracted - started, "matching": matched - extracted,
                   "mapping": mapped - matched}
        posed = {im.name for im in best.images.values() if im.has_pose} if best else set()
        unposed = [k for k, name in enumerate(names) if name not in posed]
        if walk and unposed:
            more = {tuple(sorted((u, k))) for u in unposed
                    for k in range(len(names)) if k != u} - matched_pairs
            _match(database, names, more, Path(tmp) / "unposed.txt")
            best = _mapped(database, images, Path(tmp) / "sparse_again", threads)
            seconds["unposed_again"] = time.perf_counter() - mapped
        if best is None:
            raise DataError("structure from motion posed no photo: too few features in "
                            "common (a textured background, more overlap, sharper photos)")
        renamed = {str(Path(p.name).with_suffix(".png")): p for p in photos}
        poses = colmap_poses(best, list(renamed.values()), "structure from motion", "sfm",
                             names=renamed)
    poses.seconds = seconds
    return poses


def _match(database: Path, names: list[str], pairs, listed: Path) -> None:
    """Match the photos' `pairs` (indices into `names`), listed in the file `listed`."""
    import pycolmap
    listed.write_text("".join(f"{names[a]} {names[b]}\n" for a, b in sorted(pairs)))
    pycolmap.match_image_pairs(database, pairing_options=pycolmap.ImportedPairingOptions(
        match_list_path=str(listed)), device=pycolmap.Device.cpu)


def _mapped(database: Path, images: Path, out: Path, threads: int):
    """The reconstruction of the database's matches that poses the most photos, or None."""
    import pycolmap
    options = pycolmap.IncrementalPipelineOptions()
    options.num_threads = threads
    models = pycolmap.incremental_mapping(database, images, out, options=options)
    return max(models.values(), key=lambda m: m.num_reg_images()) if models else None
