"""SAPIEN: the camera-axis conversion (runs anywhere) and renders where Vulkan exists."""
import numpy as np
import pytest

from artgen.cameras import look_at
from artgen.render import BackendUnavailable, get_renderer, plan_views
from artgen.render.plan import CameraConfig, PlanConfig
from artgen.render.sapien_backend import sapien_pose_matrix

pytest.importorskip("sapien")


def test_opencv_pose_maps_to_sapien_axes():
    c2w = look_at([-1.5, -0.4, 0.9], [0.1, 0.0, 0.0])
    m = sapien_pose_matrix(c2w)
    np.testing.assert_allclose(m[:3, 0], c2w[:3, 2])        # forward
    np.testing.assert_allclose(m[:3, 1], -c2w[:3, 0])       # left
    np.testing.assert_allclose(m[:3, 2], -c2w[:3, 1])       # up
    np.testing.assert_allclose(m[:3, 3], c2w[:3, 3])
    assert np.linalg.det(m[:3, :3]) == pytest.approx(1.0)


@pytest.fixture(scope="module")
def sapien_renderer():
    try:
        renderer = get_renderer("sapien")
    except BackendUnavailable as exc:
        pytest.skip(str(exc))
    yield renderer
    renderer.close()


@pytest.mark.gpu
def test_sapien_labels_agree_with_pyrender(box_variant, sapien_renderer):
    plan = plan_views(box_variant, PlanConfig(views=4, camera=CameraConfig(width=128,
                                                                           height=128)))
    a = get_renderer("pyrender").render(box_variant, plan)
    b = sapien_renderer.render(box_variant, plan)
    np.testing.assert_array_equal(b.fg > 0, b.depth > 0)
    for i in range(len(plan)):
        for x, y in ((a.fg[i] > 0, b.fg[i] > 0), (a.part[i] > 0, b.part[i] > 0)):
            assert (x & y).sum() / max(1, (x | y).sum()) >= 0.98
        both = (a.fg[i] > 0) & (b.fg[i] > 0)
        assert np.median(np.abs(a.depth[i][both] - b.depth[i][both])) < 1e-3
