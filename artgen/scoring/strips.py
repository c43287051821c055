"""A picture of one paired sample: its inputs, then each model's RGB and masks at a
row of joint states beside the truth's (`artgen larm test --strips`)."""
from __future__ import annotations

import numpy as np

from artgen.errors import DataError
from artgen.larm.infer import Predictor, inputs_from_build
from artgen.scoring.paired import STRIP_STATES, cameras_at


def strip(models: dict[str, Predictor], build: str, key: str, states=STRIP_STATES,
          seed: int = 0) -> np.ndarray:
    """A picture of one paired sample: the 6 inputs on top; then, under a line naming
    each column's state, at the camera where the part moves most (one that is no
    input's, where there is one), two rows per model, its RGB and its foreground (grey)
    and part (red) probabilities at `states`, and the truth's two rows last."""
    from artgen.pictures import label_rows, probability_image
    size = next(iter(models.values())).state["config"]["data"]["size"]
    given = inputs_from_build(build, key, size=size, seed=seed)
    every = given.sample
    seen = list(cameras_at(every["meta"]["views"], states).values())
    if not seen:
        raise DataError(f"{key}: no camera seen at every state of {list(states)} "
                        "(strips need a paired build)")
    first, last = round(states[0], 6), round(states[-1], 6)

    def rank(views: dict[float, int]):
        moved = every["part"][views[first]] ^ every["part"][views[last]]
        return (not set(views.values()) & set(every["inputs"]), int(moved.sum()))
    chosen = [max(seen, key=rank)[round(q, 6)] for q in states]
    rows = {"inputs": np.concatenate(list(given.rgb.permute(0, 2, 3, 1).numpy()), 1),
            "q": [f"{q:g}" for q in states]}
    for label, predictor in models.items():
        pred = predictor(given, [every["cameras"][i] for i in chosen], list(states))
        rows[label] = np.concatenate([p["rgb"] for p in pred], 1)
        rows[f"{label} parts"] = np.concatenate([probability_image(p["fg"], p["part"])
                                                 for p in pred], 1)
    rows["truth"] = np.concatenate([every["rgb"][i].permute(1, 2, 0).numpy()
                                    for i in chosen], 1)
    rows["truth parts"] = np.concatenate([probability_image(
        every["fg"][i, 0].numpy(), every["part"][i, 0].numpy()) for i in chosen], 1)
    return label_rows(rows, column_width=size)
