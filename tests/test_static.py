"""Static meshes: the messy cases real collections contain, each loaded or refused
with a clear error."""
import json

import numpy as np
import pytest
import trimesh

from artgen.assets.static import load_static
from artgen.errors import AssetError, DataError


def test_a_gltf_scene_of_many_nodes_is_flattened_and_turned_z_up(tmp_path):
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.creation.box((1, 1, 1)), node_name="a",
                       transform=trimesh.transformations.translation_matrix([0, 2, 0]))
    scene.add_geometry(trimesh.creation.box((1, 1, 1)), node_name="b",
                       transform=trimesh.transformations.translation_matrix([3, 0, 0]))
    path = tmp_path / "two.glb"
    scene.export(path)
    obj = load_static(path)
    assert obj.joints == {} and obj.root == "base" and len(obj.links["base"].parts) == 2
    centres = sorted(tuple(np.round(p.mesh.bounds.mean(0), 6))
                     for p in obj.links["base"].parts)
    assert centres == [(0.0, 0.0, 2.0), (3.0, 0.0, 0.0)]     # glTF +Y is our +Z
    assert obj.meta["kind"] == "static"


def test_obj_with_a_missing_texture_keeps_its_colour(tmp_path):
    (tmp_path / "m.mtl").write_text("newmtl red\nKd 0.8 0.1 0.1\nmap_Kd gone.png\n")
    (tmp_path / "m.obj").write_text("mtllib m.mtl\nusemtl red\nv 0 0 0\nv 1 0 0\nv 0 1 0\n"
                                    "vt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n")
    obj = load_static(tmp_path / "m.obj")
    mesh = obj.links["base"].parts[0].mesh
    assert len(mesh.faces) == 1
    colour = getattr(mesh.visual.material, "diffuse", None)
    assert colour is not None and colour[0] > 150 and colour[1] < 60


def test_non_manifold_soup_loads_and_empty_or_broken_files_are_refused(tmp_path):
    soup = trimesh.Trimesh(np.random.default_rng(0).random((30, 3)),
                           np.arange(30).reshape(10, 3), process=False)
    soup.export(tmp_path / "soup.ply")
    assert len(load_static(tmp_path / "soup.ply").links["base"].parts[0].mesh.faces) == 10
    trimesh.PointCloud(np.random.default_rng(0).random((20, 3))).export(tmp_path / "pts.ply")
    with pytest.raises(AssetError, match="pts.ply.*no triangle geometry"):
        load_static(tmp_path / "pts.ply")
    (tmp_path / "junk.glb").write_bytes(b"\x00garbage" * 40)
    with pytest.raises(AssetError, match="junk.glb.*cannot be read"):
        load_static(tmp_path / "junk.glb")
    with pytest.raises(AssetError, match="no such mesh file"):
        load_static(tmp_path / "absent.obj")


def test_meshes_over_the_face_budget_are_decimated_or_refused(tmp_path):
    sphere = trimesh.creation.icosphere(subdivisions=6)          # 81920 faces
    sphere.export(tmp_path / "big.ply")
    obj = load_static(tmp_path / "big.ply", face_budget=5000)
    faces = len(obj.links["base"].parts[0].mesh.faces)
    assert 2000 < faces <= 5000 and "decimated" in obj.warnings[0]
    radius = np.linalg.norm(obj.links["base"].parts[0].mesh.vertices, axis=1)
    assert np.allclose(radius, 1.0, atol=0.02)                   # still the sphere
    with pytest.raises(AssetError, match="81920 faces exceed the face budget of 5000"):
        load_static(tmp_path / "big.ply", face_budget=5000, decimate=False)


def test_a_static_mesh_renders_as_a_static_sample_and_passes_qa(tmp_path, pyrender_renderer):
    import json

    from artgen.augment import make_variant
    from artgen.qa import check_sample
    from artgen.render import plan_views
    from artgen.render.plan import CameraConfig, PlanConfig
    from artgen.shards.decode import choose_views, decode_sample
    from artgen.variant import STATIC
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.creation.box((1.0, 0.6, 0.4)))
    scene.add_geometry(trimesh.creation.icosphere(radius=0.3), transform=(
        trimesh.transformations.translation_matrix([0.0, 0.5, 0.0])))
    scene.export(tmp_path / "thing.glb")
    obj = load_static(tmp_path / "thing.glb")
    variant = make_variant(obj, STATIC, 0, seed=3)
    assert variant.key == "thing_static_000" and variant.is_static
    r = np.linalg.norm(variant.object.link_vertices("base"), axis=1)
    assert abs(r.max() - 0.5) < 1e-9                       # normalized to radius 0.5
    views = pyrender_renderer.render(variant, plan_views(
        variant, PlanConfig(views=6, camera=CameraConfig(64, 64)), pyrender_renderer))
    assert views.meta["kind"] == "static" and views.meta["target_joint"] is None
    assert all(views.q(i) == 0.0 for i in range(6)) and not views.part.any()
    assert (views.fg > 0).mean() > 0.05
    np.testing.assert_array_equal(views.fg > 0, views.depth > 0)
    members = views.all_members()
    results = check_sample(views.meta["key"], members)
    assert all(x.passed for x in results), [x for x in results if not x.passed]
    meta = json.loads(members["meta.json"])
    chosen = choose_views([v["q"] for v in meta["views"]], 3, 2,
                          np.random.default_rng(0), pretrain=True)
    sample = decode_sample(members, chosen, meta=meta)
    assert sample["rgb"].shape == (5, 3, 64, 64) and "joint" not in sample
    with pytest.raises(DataError, match="views at q=0"):
        choose_views([v["q"] for v in meta["views"]], 3, 2, np.random.default_rng(0))


def test_static_builds_from_the_demo_recipe_and_from_a_mesh_folder(tmp_path):
    from artgen import resources
    from artgen.builder import Build, load_recipe
    DEMO_RECIPE = resources.folder("asset_specs") / "demo.toml"
    from artgen.qa.run import run_qa
    from artgen.shards.loader import LarmShards
    text = (DEMO_RECIPE.parent / "static_demo.toml").read_text()
    text = text.replace("views = 16", "views = 4").replace("width = 128", "width = 48") \
        .replace("height = 128", "height = 48").replace("per_joint = 2", "per_joint = 1")
    (tmp_path / "s.toml").write_text(text)
    out = tmp_path / "demo"
    summary = Build(load_recipe(tmp_path / "s.toml"), out).run(progress=False)
    assert summary.samples == 7 and summary.failures == 0
    assert not run_qa(out)["failing_samples"]
    sample = next(iter(LarmShards(out, mode="pretrain", inputs=2, targets=1)))
    assert sample["rgb"].shape[0] == 3 and "_static_" in sample["key"]
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    # the messy cases of a real collection, through one build: what can be drawn is,
    # the rest is recorded as a load failure naming the file
    trimesh.creation.box().export(meshes / "cube.glb")
    trimesh.creation.icosphere().export(meshes / "ball.ply")
    trimesh.Trimesh(np.random.default_rng(0).random((30, 3)) - 0.5,
                    np.arange(30).reshape(10, 3), process=False).export(meshes / "soup.ply")
    trimesh.creation.icosphere(subdivisions=4).export(meshes / "big.ply")   # 5120 faces
    (meshes / "broken.obj").write_text("this is not an obj\n")
    (meshes / "empty.glb").write_bytes(b"")
    trimesh.PointCloud(np.random.default_rng(0).random((20, 3))).export(meshes / "pts.ply")
    recipe = tmp_path / "m.toml"
    lines = [line for line in text.splitlines() if not line.startswith(("specs", "   "))]
    recipe.write_text("\n".join(lines).replace('source = "static"', 'source = "static"\n'
                                                f'data_root = "{meshes}"\nface_budget = 2000'))
    summary = Build(load_recipe(recipe), tmp_path / "m").run(progress=False)
    assert summary.samples == 4 and summary.failures == 3
    failed = [json.loads(x) for x in (tmp_path / "m" / "failures.jsonl").read_text().splitlines()]
    assert sorted(f["object"] for f in failed) == ["broken", "empty", "pts"]
    assert {f["stage"] for f in failed} == {"load"}
    assert all(f["object"] in f["error"] for f in failed)
    big = next(s for s in LarmShards(tmp_path / "m", mode="pretrain", inputs=2, targets=1)
               if s["key"].startswith("big"))
    assert big["fg"].any()
    (tmp_path / "p.toml").write_text((DEMO_RECIPE.parent / "static_pretrain.toml").read_text())
    with pytest.raises(Exception, match="mesh folder"):
        load_recipe(tmp_path / "p.toml")
    assert load_recipe(tmp_path / "p.toml", data_root=str(meshes)).plan.views == 32


def test_untextured_nodes_of_one_colour_draw_as_one_part_and_vertex_colours_render(
        tmp_path, pyrender_renderer):
    from artgen.augment import make_variant
    from artgen.cameras import orbit_camera
    from artgen.render.plan import Plan, PlanConfig, View
    from artgen.render.scene import build_scene
    from artgen.variant import STATIC
    scene = trimesh.Scene()
    for i in range(40):                    # 40 grey boxes and one red one
        box = trimesh.creation.box((0.05, 0.05, 0.05))
        box.visual.face_colors = [200, 200, 200, 255] if i else [255, 0, 0, 255]
        scene.add_geometry(box, node_name=f"n{i}",
                           transform=trimesh.transformations.translation_matrix(
                               [0.0, (i % 8) * 0.1, (i // 8) * 0.1]))
    scene.export(tmp_path / "nodes.glb")
    variant = make_variant(load_static(tmp_path / "nodes.glb"), STATIC, 0, seed=0)
    built = build_scene(variant)
    assert len(built.parts) == 1          # GLB face colours load as vertex colours
    assert len(built.parts[0].faces) == 40 * 12
    red = built.parts[0].vertex_colours[:, 1] < 0.5
    assert red.sum() == len(built.parts[0].vertices) / 40          # one box's worth
    # a mesh coloured per vertex (what fusion makes): red left half, blue right half
    plane = trimesh.creation.box((0.02, 1.0, 1.0))
    colours = np.where(plane.vertices[:, 1:2] < 0, [[255, 0, 0, 255]], [[0, 0, 255, 255]])
    plane.visual = trimesh.visual.ColorVisuals(plane, vertex_colors=colours.astype(np.uint8))
    plane.export(tmp_path / "plane.ply")
    variant = make_variant(load_static(tmp_path / "plane.ply"), STATIC, 0, seed=0)
    cam = orbit_camera(0, 0, 1.6, 40, 64, 64)
    views = pyrender_renderer.render(variant, Plan([View(cam, 0.0, 0)], PlanConfig(views=1)))
    rgb = views.rgb[0].astype(int)
    front = variant.object.link_vertices("base")[:, 0].min()      # the face we look at
    uv, _ = cam.project(np.array([[front, -0.4, 0.0], [front, 0.4, 0.0]]))
    red, blue = (rgb[int(v), int(u)] for u, v in uv)
    assert red[0] > red[2] + 50 and blue[2] > blue[0] + 50, (red, blue)
