"""A dataset census: what a recipe would make of every object under a root, before a
build (`artgen assets census ROOT`, and the numbers `artgen build --dry-run` uses).

Per object: whether it loads as it is, loads repaired (with the repairs) or not at all
(with the error); its joints by type; which joints the recipe targets and, for each,
whether a plan can be drawn at the recipe's camera ranges and resolution (and, if
not, the planner's reason: the part visible in too few camera slots, no camera
covering the object, ...); faces, texture images and size on disk. Objects are checked
in parallel worker processes (each with one pyrender renderer for the plans), and
every finished object is appended to ``census.jsonl`` in the output folder at once,
so a stopped census resumes where it was (for the same recipe). A kept row is reused
only for an object still under the root whose files are as they were (their names,
sizes and modification times), and only when it holds every field a census reads.
"""
from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import time
from dataclasses import dataclass
from pathlib import Path

from artgen.assets.partnet_folder import PartNetFolder
from artgen.builder.jobs import load_entry, provenance, target_joints, untargeted
from artgen.builder.recipe import Recipe
from artgen.files import append_jsonl, read_jsonl, write_bytes, write_json
from artgen.qa.census_report import census_page, census_table

JOINT_TYPES = ("revolute", "prismatic", "continuous", "fixed")
STATUSES = ("loads", "repaired", "fatal")


@dataclass(frozen=True)
class JointCounts:
    """What a census says of a recipe's target joints, in counts that add up:
    `plannable` + `refused` were checked (variant 0), `unchecked` were not (the work
    bound), and of those about `expected` are plannable (`Census.expected_plannable`);
    `variants_refused` of the `variants_checked` other variants were refused (a
    variant's own draws, its scale above all, decide whether its part can be seen)."""
    plannable: int
    refused: int
    unchecked: int
    expected: float
    variants_checked: int = 0
    variants_refused: int = 0

    @property
    def targets(self) -> int:
        return self.plannable + self.refused + self.unchecked

    def sentence(self) -> str:
        text = (f"{self.targets} target joints: {self.plannable} can be planned, "
                f"{self.refused} are refused (a build records them as plan failures)")
        if self.unchecked:
            text += (f", {self.unchecked} were not checked within the bound, of which about "
                     f"{self.expected:.0f} can be planned (estimated from the checked "
                     "joints of the same object and type, else of the same type)")
        if self.variants_checked:
            text += (f"; of {self.variants_checked} further variants checked, "
                     f"{self.variants_refused} are refused")
        return text


def _cpu(plan: dict) -> float:
    """A plan check's CPU seconds (wall seconds in rows kept before CPU was measured)."""
    return plan.get("cpu_seconds", plan.get("seconds", 0.0))


@dataclass
class Census:
    rows: list[dict]                   # one per object, sorted by id
    categories: dict[str, dict]        # per category totals, and "all"

    def record(self) -> dict:
        return {"objects": self.rows, "categories": self.categories}

    def plannable(self) -> tuple[set, set]:
        """(object id, joint) pairs: those whose plan was found, and those not checked
        within the census's work bound (a build plans them or records the failure)."""
        ok = {(r["id"], p["joint"]) for r in self.rows for p in r["plans"] if p["ok"]}
        unchecked = {(r["id"], j) for r in self.rows for j in r.get("unchecked", [])}
        return ok, unchecked

    def expected_plannable(self) -> dict[tuple[str, str], float]:
        """(object id, joint) -> the chance an unchecked joint can be planned: the share
        of the object's checked joints of its type that could, else the share over
        every object's checked joints of that type, else 1 (nothing to go by: as a
        build would try it)."""
        def share(plans):
            return sum(p["ok"] for p in plans) / len(plans) if plans else None
        kind = {(r["id"], j): r.get("kinds", {}).get(j, "") for r in self.rows
                for j in r["targets"]}
        by_type: dict[str, list] = {}
        for r in self.rows:
            for p in r["plans"]:
                by_type.setdefault(kind[r["id"], p["joint"]], []).append(p)
        out = {}
        for r in self.rows:
            for j in r.get("unchecked", []):
                k = kind[r["id"], j]
                mine = share([p for p in r["plans"] if kind[r["id"], p["joint"]] == k])
                out[r["id"], j] = next(s for s in (mine, share(by_type.get(k, [])), 1.0)
                                       if s is not None)
        return out

    def joint_counts(self) -> JointCounts:
        plans = [p for r in self.rows for p in r["plans"]]
        more = [p for r in self.rows for p in r.get("more_variants", [])]
        expected = self.expected_plannable()
        return JointCounts(sum(p["ok"] for p in plans), sum(not p["ok"] for p in plans),
                           len(expected), sum(expected.values()), len(more),
                           sum(not p["ok"] for p in more))

    def job_chances(self, jobs) -> tuple[dict[str, float], float]:
        """Each job's chance that a build plans it, and the CPU seconds a build is
        expected to spend on the plans it refuses. A job whose variant the census
        checked: as the census found it (and as long as its try took). Another variant
        of a checked joint: the share of that joint's checked variants that planned
        (and their refusals' mean time). A joint not checked within the bound: from
        `expected_plannable` (and the mean of every refusal)."""
        tries: dict[tuple, dict[int, dict]] = {}
        for r in self.rows:
            for p in [*r["plans"], *r.get("more_variants", [])]:
                tries.setdefault((r["id"], p["joint"]), {})[p.get("variant", 0)] = p
        every = [_cpu(p) for t in tries.values() for p in t.values() if not p["ok"]]
        mean_all = sum(every) / len(every) if every else 0.0
        unchecked = self.expected_plannable()
        chance, refusing = {}, 0.0
        for j in jobs:
            checked = tries.get((j.object, j.joint), {})
            if j.index in checked:
                p = checked[j.index]
                chance[j.key], cost = float(p["ok"]), 0.0 if p["ok"] else _cpu(p)
            elif checked:
                refused = [_cpu(p) for p in checked.values() if not p["ok"]]
                chance[j.key] = 1 - len(refused) / len(checked)
                cost = (1 - chance[j.key]) * (sum(refused) / len(refused) if refused
                                              else mean_all)
            else:
                chance[j.key] = unchecked.get((j.object, j.joint), 1.0)
                cost = (1 - chance[j.key]) * mean_all
            refusing += cost
        return chance, refusing


def object_folders(root: str | Path) -> list[Path]:
    """Every PartNet-format object folder directly under `root`, sorted by name."""
    return [f.path for f in PartNetFolder.under(root)]


def disk_files(folder: Path) -> tuple[int, str]:
    """(bytes on disk, a digest of relative names, sizes and mtimes) of the files of an
    object folder, from one walk of it."""
    h, total = hashlib.sha256(), 0
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            st = p.stat()
            total += st.st_size
            h.update(f"{p.relative_to(folder)}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return total, h.hexdigest()[:16]


#: the fields of a census row and their types (a kept row lacking one is checked again)
ROW_FIELDS = {"id": str, "category": str, "source": str, "status": str, "error": str,
              "repairs": list, "joints": dict, "targets": list, "plans": list,
              "unchecked": list, "kinds": dict, "faces": int, "textures": int,
              "bytes": int, "files": str}


def _well_formed(row) -> bool:
    return isinstance(row, dict) and all(isinstance(row.get(k), t)
                                         for k, t in ROW_FIELDS.items()) \
        and row["status"] in STATUSES and all(
            isinstance(p, dict) and isinstance(p.get("joint"), str)
            and isinstance(p.get("ok"), bool) for p in row["plans"])


#: label passes of plan checks per object before its other target joints are left
#: unchecked: a bound in work, so what a census checks is the same on an idle and a
#: loaded machine (a joint the visibility map refuses costs none; a plan of 8 views
#: at 64 px about 8 to 30)
OBJECT_PASSES = 5000


def census_object(folder: Path, recipe: Recipe, measurer=None,
                  passes: int | None = OBJECT_PASSES, variants: int = 1) -> dict:
    """One object's row; with a `measurer` (a renderer that measures), a plan is drawn
    for variant 0 of every target joint, until the measurer has drawn `passes` label
    passes on the object (None: no bound); the joints left are listed under
    "unchecked". With `variants` > 1, variants 1 to `variants` - 1 of each joint are
    then checked too, within the same bound ("more_variants")."""
    started = time.perf_counter()
    row = {"id": folder.name, "category": "", "source": "", "status": "fatal", "error": "",
           "repairs": [], "joints": {t: 0 for t in JOINT_TYPES}, "targets": [],
           "plans": [], "unchecked": [], "kinds": {}, "passes_bound": passes,
           "more_variants": [], "variants_checked": variants,
           "faces": 0, "textures": 0}
    row["bytes"], row["files"] = disk_files(folder)
    try:
        obj = load_entry(folder, recipe)
    except Exception as exc:                # a broken object is a row, not a stop
        text = str(exc)
        row["error"] = text.splitlines()[0] if text else type(exc).__name__
        row["seconds"] = time.perf_counter() - started
        return row
    from artgen.assets.meshes import has_texture, material_key
    pieces = [p for link in obj.links.values() for p in link.parts]
    row.update(category=obj.category, source=provenance(obj, folder.name,
                                                        "partnet-mobility:").split(":")[0],
               status="repaired" if obj.warnings else "loads",
               repairs=list(obj.warnings), faces=int(sum(len(p.mesh.faces) for p in pieces)),
               textures=len({material_key(p.mesh) for p in pieces if has_texture(p.mesh)}))
    for j in obj.joints.values():
        row["joints"][j.type] = row["joints"].get(j.type, 0) + 1
    row["targets"] = target_joints(obj, recipe)
    row["untargeted"] = untargeted(obj, recipe)
    row["kinds"] = {j: obj.joints[j].type for j in row["targets"]}
    if measurer is not None:
        first = measurer.passes

        def late() -> bool:
            return passes is not None and measurer.passes - first >= passes
        for j in row["targets"]:
            if late():
                row["unchecked"].append(j)
            else:
                row["plans"].append({"joint": j, **_timed(obj, j, 0, recipe, measurer)})
        for v in range(1, variants):
            for j in row["targets"]:
                if j not in row["unchecked"] and not late():
                    row["more_variants"].append({"joint": j, "variant": v,
                                                 **_timed(obj, j, v, recipe, measurer)})
    row["seconds"] = time.perf_counter() - started
    row["label_passes"] = 0 if measurer is None else measurer.passes - first
    return row


def _timed(obj, joint: str, index: int, recipe: Recipe, measurer) -> dict:
    t, c = time.perf_counter(), time.process_time()
    found = _plannable(obj, joint, index, recipe, measurer)
    return {**found, "seconds": round(time.perf_counter() - t, 3),
            "cpu_seconds": round(time.process_time() - c, 3)}


def _plannable(obj, joint: str, index: int, recipe: Recipe, measurer) -> dict:
    """Whether the build could plan variant `index` of `joint` (as its worker would)."""
    from artgen.builder.draw import draw_variant
    from artgen.render.plan import PlanError
    try:
        variant, _ = draw_variant(obj, joint, index, recipe.seed,
                                  recipe.variants.augment_config(), None,
                                  recipe.joints.others, recipe.plan, measurer)
    except PlanError as exc:
        return {"ok": False, "why": exc.reason}
    held = {h["joint"]: round(h["q"], 3) for h in variant.held_states() if h["q"] > 0}
    return {"ok": True, "why": "", "held": held}


# -- workers --------------------------------------------------------------------------
_WORKER: dict = {}


def _start_worker(recipe: Recipe, plan: bool, passes: int | None, variants: int) -> None:
    from artgen.render import get_renderer
    _WORKER.update(recipe=recipe, passes=passes, variants=variants,
                   measurer=get_renderer("pyrender") if plan else None)


def _work(folder: str) -> dict:
    return census_object(Path(folder), _WORKER["recipe"], _WORKER["measurer"],
                         _WORKER["passes"], _WORKER["variants"])


def _reusable(row: dict, passes: int | None, variants: int) -> bool:
    """A kept row answers for this census unless it checked fewer variants, or left
    joints unchecked under a tighter bound than this one's."""
    if row.get("variants_checked", 1) < variants:
        return False
    if not row.get("unchecked"):
        return True
    bound = row.get("passes_bound")
    return passes is not None and bound is not None and bound >= passes


#: the recipe's parts a census row depends on: what loads, which joints are targets and
#: how variant 0 of each is drawn and planned (not the renderer, shards, splits or name)
PLAN_SETTINGS = ("seed", "objects", "joints", "variants", "plan")


def _recipe_hash(recipe: Recipe, plan: bool) -> str:
    """The key of census rows: a census made for another recipe with the same plan
    settings (say, another backend or more variants per joint) is reused."""
    record = recipe.record()
    settings = {k: record[k] for k in PLAN_SETTINGS}
    settings["variants"] = {k: v for k, v in settings["variants"].items()
                            if k != "per_joint"}             # the census plans variant 0
    return hashlib.sha256(json.dumps({"settings": settings, "plan": plan},
                                     sort_keys=True).encode()).hexdigest()[:16]


def run_census(root: str | Path, recipe: Recipe, out: str | Path | None = None,
               workers: int = 1, plan: bool = True, progress: bool = False,
               folders: list[Path] | None = None,
               passes: int | None = OBJECT_PASSES, variants: int = 1) -> Census:
    """The census of every object under `root` (or of `folders`), resumed from
    `out`/census.jsonl when it was made for the same recipe; writes census.json,
    census.txt and index.html to `out` when given. `passes` bounds each object's
    plan checks (None: every target joint is checked); `variants`: how many variants
    of each joint are checked (see `census_object`)."""
    from tqdm import tqdm
    folders = object_folders(root) if folders is None else sorted(map(Path, folders))
    tag = _recipe_hash(recipe, plan)
    done: dict[str, dict] = {}
    log = None
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        log = out / "census.jsonl"
        present = {f.name: f for f in folders}
        done = {r["id"]: r for r in read_jsonl(log, repair=True)
                if _well_formed(r) and r.get("tag") == tag and r["id"] in present
                and r["files"] == disk_files(present[r["id"]])[1]
                and _reusable(r, passes, variants)}
    todo = [str(f) for f in folders if f.name not in done]
    bar = tqdm(total=len(folders), initial=len(folders) - len(todo), unit="object",
               desc="census", disable=not progress)
    rows = dict(done)

    def keep(row: dict) -> None:
        rows[row["id"]] = row
        if log is not None:
            append_jsonl(log, [{**row, "tag": tag}])
        bar.update(1)

    try:
        if workers > 1 and len(todo) > 1:
            ctx = mp.get_context("spawn")
            with ctx.Pool(min(workers, len(todo)), _start_worker,
                          (recipe, plan, passes, variants)) as pool:   # no idle renderers
                for row in pool.imap_unordered(_work, todo):
                    keep(row)
        else:
            _start_worker(recipe, plan, passes, variants)
            for folder in todo:
                keep(_work(folder))
    finally:
        bar.close()
    census = Census(sorted(({k: v for k, v in r.items() if k != "tag"}
                            for r in rows.values()), key=lambda r: r["id"]), {})
    census.categories = summarize(census.rows)
    if out is not None:
        write_json(out / "census.json", census.record())
        write_bytes(out / "census.txt", (census_table(census) + "\n").encode())
        write_bytes(out / "index.html", census_page(census, str(root)).encode())
    return census


# -- summaries ------------------------------------------------------------------------
def summarize(rows: list[dict]) -> dict[str, dict]:
    """Totals per category and over all objects ("all")."""
    out: dict[str, dict] = {}
    for group, items in [*_by_category(rows).items(), ("all", rows)]:
        plans = [p for r in items for p in r["plans"]]
        out[group] = {
            "objects": len(items),
            **{s: sum(r["status"] == s for r in items) for s in STATUSES},
            "joints": {t: sum(r["joints"].get(t, 0) for r in items) for t in JOINT_TYPES},
            "targets": sum(len(r["targets"]) for r in items),
            "plannable": sum(p["ok"] for p in plans), "checked": len(plans),
            "unchecked": sum(len(r.get("unchecked", [])) for r in items),
            "faces": sum(r["faces"] for r in items),
            "bytes": sum(r["bytes"] for r in items)}
    return out


def _by_category(rows: list[dict]) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for r in rows:
        out.setdefault(r["category"] or "?", []).append(r)
    return dict(sorted(out.items()))
