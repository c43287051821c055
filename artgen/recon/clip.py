"""CLIP image similarity (the paper's appearance metric), from a local CLIP model.

CLIP weights cannot be downloaded here: give a Hugging Face CLIP folder fetched
elsewhere (``openai/clip-vit-base-patch32`` or any CLIP / CLIP-vision checkpoint with
``config.json`` and weights). Images are resized to the model's input size, normalized
with CLIP's mean and std, embedded by the vision tower with its projection; the score
is the cosine similarity of the two embeddings. Without a folder it is not computed,
and evaluation says so.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from artgen.errors import UsageError

MEAN = (0.48145466, 0.4578275, 0.40821073)
STD = (0.26862954, 0.26130258, 0.27577711)


class CLIPSimilarity:
    def __init__(self, folder: str | Path):
        folder = Path(folder)
        if not (folder / "config.json").is_file():
            raise FileNotFoundError(f"{folder}: no CLIP model folder (config.json missing)")
        try:
            from transformers import CLIPVisionModelWithProjection
        except ImportError:
            raise UsageError("CLIP similarity needs transformers (pip install "
                             "transformers)") from None
        self.model = CLIPVisionModelWithProjection.from_pretrained(str(folder)).eval()
        self.size = int(self.model.config.image_size)
        self.name = f"CLIP image similarity ({folder})"

    @torch.no_grad()
    def embed(self, images: list[np.ndarray]) -> torch.Tensor:
        x = torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).float() / 255
        x = F.interpolate(x, size=(self.size, self.size), mode="bicubic", align_corners=False)
        x = (x - torch.tensor(MEAN).view(1, 3, 1, 1)) / torch.tensor(STD).view(1, 3, 1, 1)
        return F.normalize(self.model(pixel_values=x).image_embeds, dim=-1)

    def images(self, a: list[np.ndarray], b: list[np.ndarray]) -> list[float]:
        """Cosine similarities of uint8 (H, W, 3) image pairs."""
        return [float(s) for s in (self.embed(a) * self.embed(b)).sum(-1)]
