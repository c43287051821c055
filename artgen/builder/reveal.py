"""Parts the rest state hides: a drawer behind a closed door, a rack inside an oven.

With the other joints at rest such a part is seen from no camera, and its plan fails
("the moving part is visible in 0 of N camera slots"). :func:`reveal` finds the joints
whose parts cover it, from the label pass (the part's links drawn alone against the
whole scene, from cameras that see the object), and opens them to the smallest state
of a grid that lets the plan see the part. The variant records the states it holds
them at; the part mask stays the target joint's links.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from artgen.augment import AugmentConfig, make_variant
from artgen.render import Measurer, plan_views
from artgen.render.plan import PartHiddenError, Plan, PlanConfig
from artgen.variant import Variant

STEPS = 10            # the grid of states tried: 0.1, 0.2, ..., 1.0
COVER = 0.9           # open the joints that hide this share of the hidden part pixels
MAX_JOINTS = 3


def occluding_joints(variant: Variant, hidden: np.ndarray, names: list[str]) -> list[str]:
    """The movable joints that move the links hiding the part (`hidden`: part pixels
    per link), most hiding first, enough to cover COVER of them."""
    obj = variant.object
    owner = {j.child: j for j in obj.joints.values()}
    pixels: dict[str, int] = {}
    for k in np.flatnonzero(hidden):
        link = names[k]
        while link in owner and not owner[link].movable:      # up to a joint that moves
            link = owner[link].parent
        joint = owner.get(link)
        if joint is not None and joint.name != variant.joint:
            pixels[joint.name] = pixels.get(joint.name, 0) + int(hidden[k])
    ranked = sorted(pixels, key=lambda j: -pixels[j])
    total, chosen, covered = sum(pixels.values()), [], 0
    for name in ranked[:MAX_JOINTS]:
        if covered >= COVER * total:
            break
        chosen.append(name)
        covered += pixels[name]
    return chosen


def reveal(obj, joint: str, index: int, seed: int, augment: AugmentConfig | None,
           bank, config: PlanConfig, measurer: Measurer) -> tuple[Variant, Plan]:
    """A variant of `obj`'s `joint` and its plan, the other joints at rest, or, when
    that hides the part from the plan, with the joints that hide it opened just enough
    (the smallest of q = 0.1, 0.2, ..., 1 that lets the plan see the part)."""
    variant = make_variant(obj, joint, index, seed, augment, bank, others="reveal")
    try:
        return variant, plan_views(variant, config, measurer, source=obj)
    except PartHiddenError as exc:
        first = exc
    loose = dataclasses.replace(config, camera=dataclasses.replace(
        config.camera, part_visible_share=0.0))
    seen = plan_views(variant, loose, measurer)          # cameras that see the object
    scene = measurer.scene(variant)
    hidden = measurer.occlusion(scene, [v.camera for v in seen.views],
                                [v.q for v in seen.views])
    joints = occluding_joints(variant, hidden, scene.link_names)
    if not joints:
        raise still_hidden(first, "no movable part hides it (what covers it does not move)")
    for q in np.linspace(1 / STEPS, 1.0, STEPS):
        opened = make_variant(obj, joint, index, seed, augment, bank, others="reveal",
                              held={name: float(q) for name in joints})
        try:
            return opened, plan_views(opened, config, measurer)
        except PartHiddenError:
            pass
    raise still_hidden(first, f"opening {', '.join(joints)} fully does not show it")


def still_hidden(first: PartHiddenError, why: str) -> PartHiddenError:
    """The rest state's error, with why revealing did not help."""
    return PartHiddenError(f"{first.reason}; {why}", first.key, first.seen, first.views,
                           first.required)
