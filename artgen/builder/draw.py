"""The variant policy every variant goes through, in a build and in its census: which
variant of a joint, with the other joints at rest, drawn at random, or opened to reveal
the part (`artgen.builder.reveal`), and its plan."""
from __future__ import annotations

from artgen.augment import AugmentConfig, make_variant
from artgen.builder.reveal import reveal
from artgen.render import Measurer, plan_views
from artgen.render.plan import Plan, PlanConfig
from artgen.variant import STATIC, Variant


def draw_variant(obj, joint: str, index: int, seed: int, augment: AugmentConfig | None,
                 bank, others: str, config: PlanConfig, measurer: Measurer
                 ) -> tuple[Variant, Plan]:
    """Variant `index` of `obj`'s `joint` and its plan, as a build draws it: with the
    other joints as `others` says (rest | random | reveal, see :func:`reveal`).
    Raises a PlanError (a PartHiddenError when the part is not seen) when no plan
    can be drawn. The build's worker and the census
    both call this, so the census answers what the build will do."""
    if others == "reveal" and joint != STATIC:
        return reveal(obj, joint, index, seed, augment, bank, config, measurer)
    variant = make_variant(obj, joint, index, seed, augment, bank, others=others)
    return variant, plan_views(variant, config, measurer, source=obj)
