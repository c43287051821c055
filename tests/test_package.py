"""The package as users install it: a wheel holds every module and shipped file, and a
plain (non-editable) install runs `artgen demo` from any folder."""
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest
from conftest import REPO

SHIPPED = ("asset_specs", "blender_scripts", "configs")


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """A wheel built from a copy of the source tree (the checkout stays untouched)."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(
        ".venv", ".git", "out", "runs", "build", "*.egg-info", "__pycache__", ".pytest_cache"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps",
                    "--no-build-isolation", "-q", "-w", str(tmp / "dist")],
                   check=True, capture_output=True)
    return next((tmp / "dist").glob("artgen-*.whl"))


def test_the_wheel_holds_every_module_and_shipped_file(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    modules = {p.relative_to(REPO).as_posix() for p in (REPO / "artgen").rglob("*.py")}
    assert modules and modules <= names, sorted(modules - names)
    shipped = {f"artgen/data/{p.relative_to(REPO).as_posix()}" for folder in SHIPPED
               for p in (REPO / folder).rglob("*") if p.is_file()
               and "__pycache__" not in p.parts}
    assert shipped and shipped <= names, sorted(shipped - names)


@pytest.mark.slow
def test_a_plain_install_runs_the_demo_from_any_folder(wheel, tmp_path):
    """A fresh venv with the wheel installed (not editable); the dependencies come from
    the test's own environment through a .pth file, so nothing is downloaded."""
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "-q",
                    "--no-deps", str(wheel)], check=True, capture_output=True)
    site = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig."
                           "get_paths()['purelib'])"], check=True, capture_output=True,
                          text=True).stdout.strip()
    (Path(site) / "artgen_test_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    where = subprocess.run(
        [str(python), "-c", "import artgen, artgen.resources as r; print(artgen.__file__); "
         "print(*(r.folder(f) for f in ('asset_specs', 'blender_scripts', 'configs')))"],
        cwd=elsewhere, check=True, capture_output=True, text=True).stdout.split()
    assert all(p.startswith(site) for p in where), where      # the wheel, not the checkout
    out = subprocess.run([str(venv / "bin" / "artgen"), "demo", "--out", "demo",
                          "--no-progress"], cwd=elsewhere, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    assert (elsewhere / "demo" / "overview.png").is_file()
    assert len(list((elsewhere / "demo").glob("*.tar"))) >= 5


def _imported(code: str) -> set[str]:
    out = subprocess.run([sys.executable, "-c", code + "\nimport sys\nprint(*sys.modules)"],
                         check=True, capture_output=True, text=True).stdout.split()
    return set(out)


def test_the_loader_imports_no_geometry_nor_renderer():
    loaded = _imported("import artgen.shards.loader")
    heavy = {"trimesh", "yourdfpy", "scipy", "pyrender", "bpy", "sapien", "open3d", "cv2"}
    assert not heavy & loaded
    assert not {m for m in loaded if m.startswith(("artgen.render", "artgen.assets",
                                                   "artgen.builder", "artgen.recon"))}


def test_larm_imports_nothing_of_the_builder_renderers_or_reconstruction():
    loaded = _imported("import artgen.larm.train, artgen.larm.infer, artgen.larm.checkpoint")
    assert not {m for m in loaded if m.startswith(("artgen.builder", "artgen.render",
                                                   "artgen.recon", "artgen.assets",
                                                   "artgen.cli"))}


def test_no_library_module_imports_the_cli():
    offenders = [str(p.relative_to(REPO)) for p in (REPO / "artgen").rglob("*.py")
                 if "cli" not in p.relative_to(REPO / "artgen").parts
                 and "artgen.cli" in p.read_text()]
    assert not offenders
