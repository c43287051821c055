"""Paired samples (one camera set at every joint state) as the state measures read
them: which samples are paired, and one such sample's inputs, views and predictions."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from artgen.larm.infer import Inputs, Predictor, inputs_from_build
from artgen.shards.folder import BuildFolder

STRIP_STATES = (0.0, 0.25, 0.5, 0.75, 1.0)


def cameras_at(views: list[dict], states) -> dict[int, dict[float, int]]:
    """camera_index -> {q: view} of the cameras seen at every one of `states`."""
    by_camera: dict[int, dict[float, int]] = {}
    for i, v in enumerate(views):
        by_camera.setdefault(v["camera_index"], {})[round(v["q"], 6)] = i
    return {c: seen for c, seen in by_camera.items()
            if all(round(q, 6) in seen for q in states)}


def paired_keys(build: str, split: str, states=STRIP_STATES, limit: int | None = None
                ) -> list[str]:
    """Samples of `split` with a camera seen at every one of `states` (paired plans)."""
    folder, found = BuildFolder(build), []
    for entry in folder.index(split):
        if limit is not None and len(found) == limit:
            break
        if cameras_at(folder.sample(entry.key)[0]["views"], states):
            found.append(entry.key)
    return found


@dataclass
class Paired:
    """One paired sample as the measures below read it: the loader's inputs, every
    view's RGB as floats in [0, 1] and its true foreground."""
    given: Inputs
    rgb: np.ndarray          # (V, H, W, 3) float32
    fg: np.ndarray           # (V, H, W) bool

    @classmethod
    def load(cls, build: str, key: str, size: int, seed: int = 0) -> "Paired":
        given = inputs_from_build(build, key, size=size, seed=seed)
        return cls(given, given.sample["rgb"].float().permute(0, 2, 3, 1).numpy() / 255,
                   given.sample["fg"][:, 0].numpy().astype(bool))

    def cameras(self, states) -> list[dict[float, int]]:
        """{q: view} of each camera seen at every one of `states`, none of them an
        input view."""
        inputs = set(self.given.sample["inputs"])
        return [seen for seen in cameras_at(self.given.sample["meta"]["views"],
                                             states).values()
                if not {seen[round(q, 6)] for q in states} & inputs]

    def predict(self, predictor: Predictor, views: list[int], qs: list[float]
                ) -> np.ndarray:
        """The predictor's RGB at each of `views`' cameras at the matching q of `qs`,
        (N, H, W, 3) float."""
        cameras = [self.given.sample["cameras"][v] for v in views]
        return np.stack([p["rgb"] for p in predictor(self.given, cameras, list(qs))]
                        ).astype(np.float32) / 255
