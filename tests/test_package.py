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


HEAVY = {"trimesh", "yourdfpy", "scipy", "pyrender", "bpy", "sapien", "open3d", "cv2"}
UPPER = ("artgen.render", "artgen.assets", "artgen.builder", "artgen.recon",
         "artgen.scoring", "artgen.qa", "artgen.view", "artgen.cli")


def _modules(package: str) -> list[str]:
    folder = REPO / Path(*package.split("."))
    return sorted(f"{package}.{p.stem}" for p in folder.glob("*.py") if p.stem != "__init__")


@pytest.mark.parametrize("package", ["artgen.shards", "artgen.larm"])
def test_every_module_of_the_loader_and_larm_stays_off_geometry_and_renderers(package):
    """Walks the package: every module, not chosen ones (a five-line PSNR import once
    pulled trimesh, scipy and assets into `larm test`)."""
    modules = _modules(package)
    assert len(modules) >= 4
    loaded = _imported("import " + ", ".join(modules))
    assert not HEAVY & loaded, sorted(HEAVY & loaded)
    assert not {m for m in loaded if m.startswith(UPPER)}


def test_the_loaders_stages_apart_from_decoding_need_no_torch():
    """Assigning, reading, shuffling and balancing are plain Python over shard names and
    bytes (webdataset's own stages are); only decoding makes tensors."""
    stages = ["artgen.shards.assign", "artgen.shards.read", "artgen.shards.shuffle",
              "artgen.shards.balance"]
    loaded = _imported("import " + ", ".join(stages))
    assert "torch" not in loaded


def test_the_builds_records_are_made_by_keyword():
    """A build record of eight strings and numbers made by position is where two fields
    swap unseen (an object for a joint, a shard for a split): the index line, the
    failure record, the manifest, the summary and the card take keywords only."""
    import dataclasses
    import inspect

    from artgen.builder.run import BuildSummary
    from artgen.shards.card import card_text
    from artgen.shards.records import FailureRecord, IndexEntry, Manifest
    for record in (IndexEntry, FailureRecord, Manifest, BuildSummary):
        assert all(f.kw_only for f in dataclasses.fields(record)), record.__name__
    for function in (card_text, FailureRecord.of):
        kinds = {p.kind for p in inspect.signature(function).parameters.values()}
        assert kinds == {inspect.Parameter.KEYWORD_ONLY}, function.__qualname__


def test_only_the_host_module_reads_the_machines_size():
    """Memory and cores are judged where the work runs (`artgen.host`, called by the
    worker that renders), never while a recipe is parsed."""
    offenders = [str(p.relative_to(REPO)) for p in (REPO / "artgen").rglob("*.py")
                 if "sysconf" in p.read_text() and p.name != "host.py"]
    assert not offenders


def _import_graph() -> dict[str, set[str]]:
    """artgen module -> the artgen modules it imports (at any depth of the code:
    an import inside a function closes a circle as surely as one at the top)."""
    import ast
    modules = {".".join(p.relative_to(REPO).with_suffix("").parts).removesuffix(".__init__"): p
               for p in (REPO / "artgen").rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        out = graph.setdefault(name, set())
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                targets = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            else:
                continue
            out.update(t for t in targets if t in modules and t != name)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one node (Tarjan)."""
    index, low, stack, on, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            part = []
            while True:
                w = stack.pop()
                on.discard(w)
                part.append(w)
                if w == v:
                    break
            if len(part) > 1:
                found.append(sorted(part))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def _floor(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def test_no_import_circle_between_modules_nor_between_folders():
    """No module reaches itself through imports (a package's `__init__` re-exporting
    its modules aside), and no two folders import each other: each is a floor."""
    graph = _import_graph()
    inits = {m for m in graph if (REPO / Path(*m.split(".")) / "__init__.py").is_file()}
    plain = {m: {t for t in ts if t not in inits} for m, ts in graph.items() if m not in inits}
    assert not _cycles(plain)
    floors: dict[str, set[str]] = {}
    for m, ts in graph.items():
        floors.setdefault(_floor(m), set()).update(_floor(t) for t in ts if _floor(t) != _floor(m))
    assert not _cycles(floors)


def test_no_library_module_imports_the_cli():
    offenders = [str(p.relative_to(REPO)) for p in (REPO / "artgen").rglob("*.py")
                 if "cli" not in p.relative_to(REPO / "artgen").parts
                 and "artgen.cli" in p.read_text()]
    assert not offenders


def test_the_contracts_file_names_are_spelled_once():
    """A sample's meta.json is `contract.META` (an object folder's is the layout's own
    `PartNetFolder.META`); a build folder's bookkeeping files are `BuildLayout`'s. A
    second spelling is where a rename would miss."""
    import re
    owners = {"meta.json": {"artgen/contract.py", "artgen/assets/partnet_folder.py"},
              "index.jsonl": {"artgen/shards/layout.py"},
              "manifest.json": {"artgen/shards/layout.py"},
              "failures.jsonl": {"artgen/shards/layout.py"}}
    for name, allowed in owners.items():
        spelled = {str(p.relative_to(REPO)) for p in (REPO / "artgen").rglob("*.py")
                   if re.search(rf"[\"']{re.escape(name)}[\"']", p.read_text())}
        assert spelled <= allowed, (name, sorted(spelled - allowed))


def _code_lines(path: Path, node) -> int:
    """Lines of code of a class: blank lines, comments and docstrings aside."""
    import ast
    text = path.read_text().splitlines()
    docs: set[int] = set()
    for n in ast.walk(node):
        body = getattr(n, "body", None)
        if isinstance(n, (ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and body \
                and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) \
                and isinstance(body[0].value.value, str):
            docs |= set(range(body[0].lineno, body[0].end_lineno + 1))
    return sum(1 for i in range(node.lineno, node.end_lineno + 1) if i not in docs
               and text[i - 1].strip() and not text[i - 1].strip().startswith("#"))


def test_no_class_of_the_builder_or_the_shards_grows_past_150_lines():
    """`Build` (257 lines) and `BuildFolder` (240, 35 methods) did: a class that does
    several jobs is split by job (target, bookkeeping; layout, staging, reading)."""
    import ast
    large = {}
    for folder in ("builder", "shards"):
        for path in (REPO / "artgen" / folder).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.ClassDef) and _code_lines(path, node) > 150:
                    large[f"{path.name}:{node.name}"] = _code_lines(path, node)
    assert not large


def test_a_folder_or_a_url_is_told_apart_in_one_place():
    """`artgen.storage.locate` alone asks whether a text is a URL; the builder's driver,
    workers and executors receive a target (`artgen.builder.target`) and never ask."""
    asking = {str(p.relative_to(REPO)) for p in (REPO / "artgen").rglob("*.py")
              if "is_url" in p.read_text()}
    assert asking == {"artgen/storage.py"}
    import ast
    for name in ("run.py", "shard_worker.py", "local.py", "ray_executor.py"):
        tree = ast.parse((REPO / "artgen" / "builder" / name).read_text())
        names = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)} | \
            {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)} | \
            {n.arg for n in ast.walk(tree) if isinstance(n, ast.arg)}
        modules = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
        assert "artgen.storage" not in modules, name
        assert not {n for n in names if "url" in n.lower() or n == "store"}, name


def test_each_word_means_one_thing():
    """The names that crossed rooms are gone: builder/plan.py beside render/plan.py,
    builder/estimate.py beside recon's joint estimates, the viewer's scene.py beside
    render/scene.py, view/picture.py beside pictures.py, storage.Remote beside Ray's
    .remote(), three functions called `evaluate` (recon's evaluation keeps the word)."""
    import ast
    for gone in ("builder/plan.py", "builder/estimate.py", "view/scene.py",
                 "view/picture.py"):
        assert not (REPO / "artgen" / gone).exists(), gone
    defined = {}
    for path in (REPO / "artgen").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.ClassDef, ast.FunctionDef)):
                defined.setdefault(node.name, set()).add(
                    str(path.relative_to(REPO / "artgen")))
    assert "Remote" not in defined and "Estimate" not in defined
    assert {p for p in defined.get("evaluate", ()) if not p.startswith("recon/")} == set()
