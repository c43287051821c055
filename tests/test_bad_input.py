"""Bad input: fatal problems name the file and element; repairs are warned."""
import re
import shutil
import numpy as np

import pytest

from artgen.assets import load_object
from artgen.errors import AssetError


@pytest.fixture()
def cabinet(procedural_dir, tmp_path):
    folder = tmp_path / "cabinet"
    shutil.copytree(procedural_dir / "storage_furniture-0", folder)
    return folder


def edit_urdf(folder, old, new, count=1):
    path = folder / "mobility.urdf"
    text = path.read_text()
    assert old in text, old
    path.write_text(text.replace(old, new, count))
    return path


def test_malformed_xml_names_file_and_line(cabinet):
    path = edit_urdf(cabinet, "</robot>", "</robt>")
    with pytest.raises(AssetError, match=r"mobility\.urdf:\d+: malformed XML") as e:
        load_object(cabinet)
    assert e.value.path == str(path) and e.value.line


@pytest.mark.parametrize("old,new,message", [
    ('type="revolute"', 'type="hinge"', r'<joint name="joint_0">: unknown joint type .hinge.'),
    ('type="revolute"', 'type="floating"', r'<joint name="joint_0">: .* not supported'),
    ('<child link="link_0"/>', '<child link="link_9"/>', r"child link 'link_9' does not exist"),
    ('<parent link="link_2"/>', "", r"joint_0.*missing <parent"),
    # the body becomes a child of the door: link_2 -> link_0 -> link_2
    ('<child link="link_2"/>\n    <parent link="base"/>',
     '<child link="link_2"/>\n    <parent link="link_0"/>', "kinematic cycle"),
    ('lower="0"', 'lower="5"', r"<joint name=\"joint_0\">: limit lower=5.0 > upper"),
])
def test_fatal_urdf_problems_name_the_element(cabinet, old, new, message):
    path = edit_urdf(cabinet, old, new)
    with pytest.raises(AssetError, match=message) as e:
        load_object(cabinet)
    assert e.value.path == str(path)


def test_non_numeric_limit(cabinet):
    text = (cabinet / "mobility.urdf").read_text()
    upper = re.search(r'upper="([^"]+)"', text).group(1)
    edit_urdf(cabinet, f'upper="{upper}"', 'upper="half_pi"')
    with pytest.raises(AssetError, match=r'<joint name="joint_0">: limit upper=.half_pi. is '
                                         r'not a number') as e:
        load_object(cabinet)
    assert e.value.line is not None


def test_revolute_without_limit(cabinet):
    text = (cabinet / "mobility.urdf").read_text()
    limit = re.search(r"<limit [^>]*/>", text).group(0)
    edit_urdf(cabinet, limit, "")
    with pytest.raises(AssetError, match="revolute joint without <limit"):
        load_object(cabinet)


def test_missing_mesh_is_dropped_with_a_warning(cabinet):
    (cabinet / "textured_objs" / "original-2.obj").unlink()
    obj = load_object(cabinet)
    assert any("original-2.obj" in w and "does not exist" in w and "dropped" in w
               for w in obj.warnings)
    assert all(p.source != "textured_objs/original-2.obj"
               for link in obj.links.values() for p in link.parts)
    assert obj.links["link_0"].parts or obj.links["link_1"].parts


def test_unparseable_mesh_is_dropped_with_a_warning(cabinet):
    (cabinet / "textured_objs" / "original-2.obj").write_bytes(b"v 1 2\nf 1 2 3 nonsense\n")
    obj = load_object(cabinet)
    assert any("original-2.obj" in w and "dropped" in w for w in obj.warnings)


def test_missing_texture_keeps_colour_with_a_warning(cabinet):
    for image in (cabinet / "images").iterdir():
        image.unlink()
    obj = load_object(cabinet)
    assert any("texture_0.png" in w and "not found" in w for w in obj.warnings)
    assert sum(len(l.parts) for l in obj.links.values()) > 0


def test_no_geometry_at_all_is_fatal(cabinet):
    shutil.rmtree(cabinet / "textured_objs")
    with pytest.raises(AssetError, match="no visual geometry"):
        load_object(cabinet)


def test_missing_urdf(tmp_path):
    with pytest.raises(AssetError, match=r"mobility\.urdf: file does not exist"):
        load_object(tmp_path)


def test_texture_outside_object_folder_is_refused(cabinet, tmp_path):
    secret = tmp_path / "elsewhere.png"
    shutil.copy(next((cabinet / "images").iterdir()), secret)
    mtl = next(p for p in (cabinet / "textured_objs").glob("*.mtl") if "map_Kd" in p.read_text())
    mtl.write_text(re.sub(r"map_Kd \S+", "map_Kd ../../elsewhere.png", mtl.read_text()))
    obj = load_object(cabinet)
    assert any("elsewhere.png" in w for w in obj.warnings)


def test_a_tiny_object_keeps_its_faces_and_a_huge_one_is_refused(tmp_path):
    """The doubled-face check works at the mesh's own scale (a 2 µm sphere kept whole,
    its doubled copy dropped), and coordinates no object has (1e38: xatlas spun on
    them) are refused naming the file."""
    import trimesh

    from artgen.assets.meshes import load_mesh_file
    sphere = trimesh.creation.icosphere(2, radius=1e-6)
    doubled = trimesh.Trimesh(sphere.vertices, np.vstack([sphere.faces, sphere.faces[:, ::-1]]),
                              process=False)
    path = tmp_path / "tiny.obj"
    path.write_text(trimesh.exchange.obj.export_obj(doubled, include_texture=False,
                                                    digits=15))
    loaded = load_mesh_file(path, tmp_path)
    assert sum(len(p.faces) for p in loaded.pieces) == len(sphere.faces) == 320
    assert loaded.doubled_faces_removed == 320
    huge = tmp_path / "huge.obj"
    huge.write_text(trimesh.exchange.obj.export_obj(trimesh.creation.box([1e38] * 3),
                                                    include_texture=False))
    with pytest.raises(AssetError, match=r"huge.obj.*coordinates up to 5e\+37"):
        load_mesh_file(huge, tmp_path)
