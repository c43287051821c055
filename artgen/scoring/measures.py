"""The paired measures together: every paired sample loaded once for all of them."""
from __future__ import annotations

from artgen.larm.infer import Predictor
from artgen.scoring.paired import Paired
from artgen.scoring.regions import RegionPSNR
from artgen.scoring.response import StateResponse


def paired_scores(models: dict[str, Predictor], build: str, keys: list[str],
                  seed: int = 0, measures=(StateResponse, RegionPSNR)) -> dict:
    """Each of `measures` ({name: result}) over the paired samples `keys` of `build`,
    every sample loaded once for all of them."""
    size = next(iter(models.values())).state["config"]["data"]["size"]
    running = [measure(models) for measure in measures]
    for key in keys:
        sample = Paired.load(build, key, size, seed)
        for measure in running:
            measure.add(sample)
    return {measure.name: measure.result(build, size) for measure in running}
