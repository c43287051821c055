"""Texture bank: images to swap onto materials, from a dataset, a folder, or generated.

The paper samples replacement textures from PartNet-Mobility's own texture images;
:meth:`TextureBank.from_dataset` gathers those (every ``images/`` folder under a root).
:func:`procedural_texture` draws deterministic material looks (wood, metal, plastic,
painted, stone, fabric, glass) from a seed, so everything runs without the dataset.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

from artgen.errors import DataError, UsageError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tga", ".tif", ".tiff", ".webp")
IMAGES_KEPT = 32      # texture images a process keeps (32 of 512 px: 25 MB)
LOOKS = ("wood", "metal", "plastic", "painted", "stone", "fabric", "glass")

PALETTES = {
    "wood": [(0.55, 0.36, 0.20), (0.70, 0.52, 0.33), (0.40, 0.25, 0.13), (0.80, 0.66, 0.47)],
    "metal": [(0.62, 0.63, 0.65), (0.45, 0.46, 0.48), (0.78, 0.78, 0.76), (0.30, 0.31, 0.33)],
    "plastic": [(0.92, 0.92, 0.90), (0.15, 0.15, 0.16), (0.75, 0.20, 0.18), (0.20, 0.40, 0.70)],
    "painted": [(0.85, 0.82, 0.74), (0.32, 0.45, 0.38), (0.60, 0.18, 0.20), (0.25, 0.30, 0.45)],
    "stone": [(0.70, 0.68, 0.64), (0.35, 0.34, 0.33), (0.82, 0.80, 0.78)],
    "fabric": [(0.50, 0.30, 0.30), (0.30, 0.40, 0.50), (0.55, 0.55, 0.45)],
    "glass": [(0.12, 0.14, 0.16), (0.20, 0.25, 0.28)],
}


def _smooth_noise(rng: np.random.Generator, size: int, cells: tuple[int, int]) -> np.ndarray:
    """Value noise in [0, 1]: a coarse random grid, bicubically upsampled."""
    grid = (rng.random(cells) * 255).astype(np.uint8)
    image = Image.fromarray(grid).resize((size, size), Image.BICUBIC)
    return np.asarray(image, dtype=np.float32) / 255.0


def procedural_texture(look: str, seed: int | np.random.SeedSequence,
                       size: int = 256) -> Image.Image:
    """A deterministic RGB texture of the given look (one of :data:`LOOKS`)."""
    if look not in LOOKS:
        raise UsageError(f"unknown texture look '{look}' (expected one of {', '.join(LOOKS)})")
    rng = np.random.default_rng(seed)
    palette = PALETTES[look]
    base = np.array(palette[rng.integers(len(palette))], dtype=np.float32)
    base = np.clip(base + rng.normal(0, 0.04, 3), 0, 1)
    y, x = np.mgrid[0:size, 0:size].astype(np.float32) / size
    fine = _smooth_noise(rng, size, (size // 4, size // 4))
    coarse = _smooth_noise(rng, size, (4, 4))
    if look == "wood":
        warp = _smooth_noise(rng, size, (6, 3)) * rng.uniform(3, 8)
        rings = 0.5 + 0.5 * np.sin((x * rng.uniform(20, 40) + warp) * 2 * np.pi / 4)
        shade = 0.75 + 0.25 * rings * (0.7 + 0.3 * fine)
    elif look == "metal":
        streaks = _smooth_noise(rng, size, (size // 2, 3))
        shade = 0.85 + 0.1 * streaks + 0.05 * coarse
    elif look == "plastic":
        shade = 0.95 + 0.05 * coarse
    elif look == "painted":
        shade = 0.9 + 0.06 * coarse + 0.04 * fine
    elif look == "stone":
        veins = np.abs(np.sin((x + y + _smooth_noise(rng, size, (8, 8))) * rng.uniform(6, 12)))
        shade = 0.7 + 0.2 * coarse + 0.1 * veins ** 0.3
    elif look == "fabric":
        period = int(rng.integers(6, 14))
        weave = ((np.arange(size)[:, None] // period + np.arange(size)[None] // period) % 2)
        shade = 0.85 + 0.1 * weave + 0.05 * fine
    else:  # glass: dark and smooth with a soft sheen
        shade = 0.8 + 0.4 * np.clip(1.0 - np.abs(x - y - 0.2) * 3, 0, 1) * 0.5
    rgb = np.clip(base[None, None, :] * shade[..., None], 0, 1)
    return Image.fromarray((rgb * 255 + 0.5).astype(np.uint8), "RGB")


@dataclass(frozen=True)
class TextureEntry:
    """A texture of the bank: an image file, or a procedural look with its seed."""

    source: str                    # "file" or "procedural"
    path: str = ""                 # for files
    look: str = ""                 # for procedural
    seed: int = 0

    def image(self, size: int = 256) -> Image.Image:
        """The texture's image (`size` a side, procedural ones), kept for the next
        variants that draw it (read only: meshes share it)."""
        return _image(self, size)

    def record(self) -> dict:
        if self.source == "file":
            return {"source": "file", "path": self.path}
        return {"source": "procedural", "look": self.look, "seed": self.seed}


@functools.lru_cache(maxsize=IMAGES_KEPT)
def _image(entry: TextureEntry, size: int) -> Image.Image:
    if entry.source == "file":
        with Image.open(entry.path) as im:
            return im.convert("RGB")
    return procedural_texture(entry.look, entry.seed, size)


@dataclass
class TextureBank:
    """An ordered list of textures to draw from (order is part of determinism)."""

    entries: list[TextureEntry] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.entries)

    def sample(self, rng: np.random.Generator) -> TextureEntry:
        if not self.entries:
            raise DataError("the texture bank is empty")
        return self.entries[int(rng.integers(len(self.entries)))]

    @classmethod
    def from_folder(cls, folder: str | Path, min_size: int = 64,
                    max_aspect: float = 4.0, pattern: str = "*") -> "TextureBank":
        """Every readable image under `folder` (recursively) that passes the filters.

        `min_size` is the smallest allowed side in pixels, `max_aspect` the largest
        allowed ratio of long to short side.
        """
        folder = Path(folder)
        if not folder.is_dir():
            raise FileNotFoundError(f"texture folder {folder} does not exist")
        entries = []
        for path in sorted(folder.rglob(pattern)):
            if path.suffix.lower() not in IMAGE_SUFFIXES or not path.is_file():
                continue
            try:
                with Image.open(path) as im:
                    w, h = im.size
            except OSError:
                continue
            if min(w, h) < min_size or max(w, h) / min(w, h) > max_aspect:
                continue
            entries.append(TextureEntry("file", path=str(path)))
        return cls(entries)

    @classmethod
    def from_dataset(cls, root: str | Path, **filters) -> "TextureBank":
        """The texture images of a PartNet-Mobility root (``<id>/images/*``)."""
        bank = cls()
        for images in sorted(Path(root).glob("*/images")):
            bank.entries += cls.from_folder(images, **filters).entries
        return bank

    @classmethod
    def procedural(cls, count: int = 64, seed: int = 0,
                   looks: tuple[str, ...] = LOOKS) -> "TextureBank":
        """`count` procedural textures cycling through `looks`, seeded from `seed`."""
        seeds = np.random.SeedSequence(seed).generate_state(count)
        return cls([TextureEntry("procedural", look=looks[i % len(looks)], seed=int(s))
                    for i, s in enumerate(seeds)])

    @classmethod
    def from_spec(cls, kind: str, seed: int = 0) -> "TextureBank | None":
        """'procedural', 'none' (None: no swaps), 'dataset:ROOT' or a folder of images."""
        if kind == "none":
            return None
        if kind == "procedural":
            return cls.procedural(64, seed)
        if kind.startswith("dataset:"):
            return cls.from_dataset(kind.split(":", 1)[1])
        return cls.from_folder(kind)
