from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "partnet_mobility"


@pytest.fixture(scope="session")
def partnet_root() -> Path:
    if not (SHARED / "7128" / "mobility.urdf").is_file():
        pytest.skip(f"real PartNet-Mobility fixtures not found at {SHARED}")
    return SHARED


@pytest.fixture(scope="session")
def procedural_dir(tmp_path_factory) -> Path:
    """Every built-in spec generated once with seed 0."""
    from artgen.assets import builtin_specs, generate
    out = tmp_path_factory.mktemp("procedural")
    for spec in builtin_specs():
        generate(spec, 0, out)
    return out


def box_object():
    """A unit cube body (centred at the origin) with a lid hinged on its top back edge.

    Built by hand so tests know every surface analytically: the front face is the
    plane x = -0.5 of the body, the lid turns about the line x = 0.5, z = 0.5 along +Y.
    """
    import numpy as np
    import trimesh
    from artgen.assets.articulated import ArticulatedObject, Joint, Link, MeshPart
    body = trimesh.creation.box((1.0, 1.0, 1.0))
    lid = trimesh.creation.box((1.0, 1.0, 0.05),
                               trimesh.transformations.translation_matrix([0, 0, 0.525]))
    links = {"base": Link("base", "body", [MeshPart("body", body)]),
             "lid": Link("lid", "lid", [MeshPart("lid", lid)])}
    joint = Joint("hinge", "revolute", "base", "lid", np.array([0.0, -1.0, 0.0]),
                  np.array([0.5, 0.0, 0.5]), 0.0, 1.2)
    return ArticulatedObject("box", links, {"hinge": joint}, category="Box")


@pytest.fixture(scope="session")
def box_variant():
    from artgen.augment import AugmentConfig, make_variant
    return make_variant(box_object(), "hinge", 0, 0, AugmentConfig(augment=False))


@pytest.fixture(scope="session")
def pyrender_renderer():
    from artgen.render.pyrender_backend import PyrenderRenderer
    renderer = PyrenderRenderer()
    yield renderer
    renderer.close()
