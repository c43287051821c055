"""Infinigen-Sim as an object source: its procedural articulated generators, run in
their own environment, exported to PartNet-format folders artgen loads like any other.

Infinigen 1.15 pins bpy 4.2 and numpy<2, so it cannot share artgen's environment (bpy
4.5); `make setup-infinigen` makes one (``.venv-infinigen`` in artgen's checkout),
found there or through ``ARTGEN_INFINIGEN_PYTHON``, never in the working folder (a
folder of that name there is nobody's promise). Each object is generated once by
``blender_scripts/infinigen_export.py`` in that Python (in a session of its own with a
timeout, stopped whole with everything it started: a crash, a hang or a malformed
result is that object's failure, never the build's), then converted:

- ``mobility.urdf`` is Infinigen's URDF with its mesh paths moved from ``assets/`` to
  ``textured_objs/`` (the meshes, MTLs and baked textures move together, so the MTLs'
  relative texture paths hold). Infinigen's frame is Blender's: Z up, metres, which is
  the contract's world frame (the URDF root frame, Z up) as it is.
- ``meta.json``: the category under PartNet-Mobility's name (``FACTORIES``), the
  provenance ``infinigen:<factory>:<seed>`` with the package version, and Infinigen's
  own metadata (part labels, bounding box).
- ``semantics.txt``: each link labelled by the part label its meshes are named after
  (Infinigen writes ``<label>_<k>.obj``: ``door``, ``door_frame``, ``handle``; several
  joined by ``+``), with ``hinge``/``slider``/``static`` from its joint.

A folder already complete for the same factory, seed and version is kept (reruns
resume); one is written whole or not at all (generated and converted beside it, then
renamed).
"""
from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from lxml import etree

from artgen import resources
from artgen.assets.partnet_folder import PartNetFolder
from artgen.errors import ArtgenError
from artgen.processes import check_timeout, run_bounded

#: Infinigen-Sim's sim-ready factories and their PartNet-Mobility category names
FACTORIES = {"door": "Door", "toaster": "Toaster", "dishwasher": "Dishwasher",
             "singlefridge": "Refrigerator", "doublefridge": "Refrigerator",
             "multifridge": "Refrigerator", "multidoublefridge": "Refrigerator",
             "lamp": "Lamp"}
VERSION = "1.15.5"                    # the release `make setup-infinigen` installs
TIMEOUT_S = 1200.0                    # seconds one object's generation may take
PROBE_S = 300.0                       # seconds `import infinigen` may take, at most
MAX_SEED = 2**32 - 1                  # Infinigen seeds numpy with it
ENV_VAR = "ARTGEN_INFINIGEN_PYTHON"
SETUP = (f"objects.source \"infinigen\" needs Infinigen-Sim {VERSION} in its own "
         f"environment: run `make setup-infinigen` in artgen's checkout, or set {ENV_VAR} "
         "to a Python where `import infinigen` works")
KINDS = {"revolute": "hinge", "continuous": "hinge", "prismatic": "slider"}


class InfinigenUnavailable(ArtgenError):
    """No Python with Infinigen-Sim was found (the message says how to make one)."""


class GenerationError(ArtgenError):
    """One object's generator crashed, hung or wrote nothing usable."""


@dataclass(frozen=True)
class InfinigenPython:
    path: str
    version: str


def object_name(factory: str, seed: int) -> str:
    return f"infinigen-{factory}-{seed}"


def find_python(timeout_s: float = PROBE_S) -> InfinigenPython:
    """The Python of Infinigen-Sim's environment: ``$ARTGEN_INFINIGEN_PYTHON``, else
    ``.venv-infinigen`` in artgen's own checkout; asked its Infinigen version within
    `timeout_s` seconds (at most PROBE_S)."""
    timeout_s = min(check_timeout(timeout_s), PROBE_S)
    candidates = [os.environ[ENV_VAR]] if os.environ.get(ENV_VAR) else [
        str(resources.folder("blender_scripts").parent / ".venv-infinigen" / "bin" / "python")]
    for path in candidates:
        if not Path(path).is_file():
            continue
        probe = run_bounded([path, "-c", "import infinigen; print(infinigen.__version__)"],
                            timeout_s)
        if probe.timed_out:
            raise InfinigenUnavailable(f"{path}: `import infinigen` did not answer in "
                                       f"{timeout_s:g} s (stopped); {SETUP}")
        if probe.returncode != 0:
            raise InfinigenUnavailable(f"{path}: `import infinigen` fails "
                                       f"({_last_line(probe.stderr)}); {SETUP}")
        version = _last_line(probe.stdout)
        if version == "no output":
            raise InfinigenUnavailable(f"{path}: `import infinigen` printed no version; "
                                       f"{SETUP}")
        return InfinigenPython(path, version)
    raise InfinigenUnavailable(f"{SETUP} (looked for {', '.join(candidates)})")


def check_seed(seed: int) -> None:
    if not 0 <= seed <= MAX_SEED:
        raise ArtgenError(f"seed {seed}: Infinigen takes seeds in 0..{MAX_SEED} (numpy's "
                          "range)")


def check_factory(factory: str) -> None:
    if factory not in FACTORIES:
        raise ArtgenError(f"'{factory}' is not an Infinigen-Sim factory "
                          f"(known: {', '.join(FACTORIES)})")


def generate(factory: str, seed: int, out_dir: str | Path, python: InfinigenPython,
             timeout_s: float = TIMEOUT_S, image_res: int = 512) -> Path:
    """The folder ``out_dir/infinigen-<factory>-<seed>/`` (generated unless complete)."""
    check_factory(factory)
    check_seed(seed)
    timeout_s = check_timeout(timeout_s, "the generator's timeout")
    out_dir = Path(out_dir)
    folder = PartNetFolder(out_dir / object_name(factory, seed))
    if _complete(folder, factory, seed, python.version):
        return folder.path
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f".{folder.path.name}.", dir=out_dir) as tmp:
        tmp = Path(tmp)
        script = resources.folder("blender_scripts") / "infinigen_export.py"
        run = run_bounded([python.path, "-P", str(script), factory, str(seed),
                           str(tmp / "export"), str(image_res)], timeout_s, cwd=tmp)
        name = f"infinigen {factory} seed {seed}"
        if run.timed_out:
            raise GenerationError(f"{name}: the generator ran past {timeout_s:g} s and was "
                                  "stopped, with everything it started")
        result = [line for line in run.stdout.splitlines() if line.startswith("ARTGEN_RESULT ")]
        if run.returncode != 0 or not result:
            raise GenerationError(f"{name}: the generator failed (exit {run.returncode}): "
                                  f"{_last_line(run.stderr or run.stdout)}")
        staged = PartNetFolder(tmp / "object")
        try:
            made = json.loads(result[-1].split(" ", 1)[1])
            convert(Path(made["urdf"]), Path(made["metadata"]), staged, factory, seed,
                    str(made["version"]))
        except (ValueError, KeyError, TypeError, AttributeError, OSError,
                etree.XMLSyntaxError) as exc:
            raise GenerationError(f"{name}: the generator's result cannot be used "
                                  f"({type(exc).__name__}: {exc})") from None
        if folder.path.exists():             # an incomplete or older one: replaced whole
            shutil.rmtree(folder.path)
        os.replace(staged.path, folder.path)
    return folder.path


@dataclass(frozen=True)
class Generated:
    """One object of `generate_many`: its folder, or the error that stopped it."""
    factory: str
    seed: int
    folder: Path | None
    error: str
    seconds: float


def generate_many(wanted: list[tuple[str, int]], out_dir: str | Path,
                  python: InfinigenPython, timeout_s: float = TIMEOUT_S,
                  workers: int | None = None) -> list[Generated]:
    """`generate` each (factory, seed) of `wanted`, `workers` generators at once (one
    per core by default); a failure is that object's record, the others go on."""
    def one(item: tuple[str, int]) -> Generated:
        started = time.perf_counter()
        try:
            folder, error = generate(*item, out_dir, python, timeout_s), ""
        except ArtgenError as exc:
            folder, error = None, str(exc)
        return Generated(*item, folder, error, time.perf_counter() - started)

    workers = workers or os.cpu_count() or 1
    with ThreadPoolExecutor(max(1, min(workers, len(wanted)))) as pool:
        return list(pool.map(one, wanted))


def convert(urdf: Path, metadata: Path, folder: PartNetFolder, factory: str, seed: int,
            version: str) -> None:
    """Infinigen's URDF export (beside its ``assets/``) as a PartNet-format `folder`
    (staged under any name: meta.json names the object ``infinigen-<factory>-<seed>``)."""
    name = object_name(factory, seed)
    folder.path.mkdir(parents=True)
    shutil.copytree(urdf.parent / "assets", folder.meshes_dir)
    tree = etree.parse(str(urdf))
    for mesh in tree.iter("mesh"):
        mesh.set("filename", folder.mesh_ref(Path(mesh.get("filename", "")).name))
    info = json.loads(metadata.read_text())
    moved = {j.find("child").get("link"): j for j in tree.iter("joint")
             if j.find("child") is not None}
    semantics = []
    for link in tree.iter("link"):
        joint = moved.get(link.get("name"))
        kind = KINDS.get(joint.get("type"), "static") if joint is not None else "static"
        semantics.append((link.get("name"), kind, _label(link, joint, info)))
    meta = {"model_cat": FACTORIES[factory], "anno_id": name,
            "source": f"infinigen:{factory}:{seed}",
            "generator": {"package": "infinigen", "version": version, "factory": factory,
                          "seed": seed},
            "infinigen_metadata": info}
    folder.write(etree.tostring(tree, pretty_print=True, xml_declaration=True,
                                encoding="utf-8"), meta, semantics)


def _label(link, joint, info: dict) -> str:
    """A link's part label: the part labels its meshes are named after (Infinigen writes
    ``<label>_<k>.obj``), in order, joined by ``+`` (a dishwasher's door link holds
    ``rotation_body+rotation_door+handle``); else its joint's label (``door_hinge_0`` ->
    ``door_hinge``); else ``base`` (the meshless root)."""
    labels = set(info.get("part_labels", []))
    named = [re.sub(r"_\d+$", "", Path(m.get("filename", "")).stem) for m in link.iter("mesh")]
    named = list(dict.fromkeys(n for n in named if n in labels))
    if named:
        return "+".join(named)
    return re.sub(r"_\d+$", "", joint.get("name")) if joint is not None else "base"


def _complete(folder: PartNetFolder, factory: str, seed: int, version: str) -> bool:
    if not (folder.is_object() and folder.meta.is_file() and folder.semantics.is_file()):
        return False
    try:
        generator = json.loads(folder.meta.read_text()).get("generator", {})
    except (OSError, json.JSONDecodeError):
        return False
    return generator == {"package": "infinigen", "version": version, "factory": factory,
                         "seed": seed}


def _last_line(text: str) -> str:
    lines = [line.strip() for line in (text or "").splitlines() if line.strip()]
    return lines[-1][:300] if lines else "no output"
