"""The dry run (`artgen build --dry-run`): what a recipe would build and what it would
cost, with nothing written anywhere.

`dry_run` plans the recipe in a temporary folder (a procedural recipe from one object
of each spec, its counts scaled: seeds change sizes and looks, never joints), takes
the census of its objects (which target joints can be planned: each tried as a build's
worker would, `artgen.builder.census`), and calibrates its renderer on real jobs for
the time and bytes (`artgen.builder.cost`). The `DryRun` record holds it all; its
`report` is what the command prints.
"""
from __future__ import annotations

import dataclasses
import tempfile
from dataclasses import dataclass

from artgen.builder.census import Census
from artgen.builder.cost import CALIBRATION_JOBS, Calibration, Cost, Expected, censused, \
    expect, forecast, timed_plan
from artgen.builder.jobs import BuildPlan, check_variant_count
from artgen.builder.recipe import Recipe
from artgen.host import MEMORY_SHARE, fits_memory, human_bytes, machine


@dataclass(kw_only=True)
class DryRun:
    """A planned build's counts, memory, census and cost. `scale`: the plan holds one
    of every `scale` procedural objects of each spec; `census` and `calibration` are
    None where they were not made (no objects to check, a machine without the memory
    to render the recipe)."""

    recipe: Recipe
    plan: BuildPlan
    workers: int
    scale: int
    fits: bool                        # whether this machine has a worker's memory
    census: Census | None
    census_dir: str | None
    expected: Expected
    calibration: Calibration | None = None
    cost: Cost | None = None

    @property
    def split_variants(self) -> dict[str, float]:
        """Split -> the variants the build is expected to make (census-weighted)."""
        return {k: self.scale * self.expected.variants([j for j in self.plan.jobs
                                                        if j.split == k])
                for k in self.plan.summary()["variants_per_split"]}

    def report(self) -> str:
        """The dry run as the command prints it."""
        from artgen.qa.census_report import census_table
        from artgen.text import table
        recipe, plan, lines = self.recipe, self.plan, []
        if self.census is not None:
            lines.append(f"census of {len(self.census.rows)} objects with this recipe's plan "
                         "settings" + (f" (rows of {self.census_dir} are reused, new ones "
                                       "kept there)" if self.census_dir else
                                       "; pass --census DIR to keep it for the next dry run "
                                       "of these settings"))
            if recipe.objects.source == "partnet":
                lines += ["", census_table(self.census)]
            lines += ["", self.expected.counts.sentence()]
        if recipe.objects.source != "partnet":
            rows = [{"name": o.name, "category": o.category or "-", "split": o.split,
                     "joints": ",".join(o.joints) or "-", "note": (o.error or o.note)[:60]}
                    for o in plan.objects]
            lines += ["", table(rows, [("name", "object"), ("category", "category"),
                                       ("split", "split"), ("joints", "target joints"),
                                       ("note", "problem")])]
        info, scale, views_per = plan.summary(), self.scale, recipe.plan.total_views
        split_variants = self.split_variants
        variants = sum(split_variants.values())
        if scale > 1:
            lines += ["", f"(planned from 1 object of each spec; the recipe makes {scale} of "
                      "each, so the counts below are scaled; splits are then drawn over "
                      "all of them)"]
        lines += ["", f"{info['objects'] * scale} objects ({info['unusable_objects'] * scale}"
                  f" unusable), {info['joints'] * scale} target joints, about {variants:.0f} "
                  f"variants ({', '.join(f'{k} {v:.0f}' for k, v in split_variants.items())}), "
                  f"{variants * views_per:.0f} views of {recipe.plan.camera.width}x"
                  f"{recipe.plan.camera.height} on {recipe.render.backend}"]
        lines += self._dominant()
        need = recipe.plan.variant_bytes
        lines.append(f"memory: a worker holds about {human_bytes(need)} per variant while it "
                     f"renders, so it needs {human_bytes(need / MEMORY_SHARE)} or more; this "
                     f"machine ({machine()}) {'has that' if self.fits else 'has not'}")
        return "\n".join(lines + self._cost_lines())

    def _dominant(self, top: int = 3) -> list[str]:
        """The objects whose target joints take the largest shares of the views."""
        by_object: dict[str, float] = {}
        joints: dict[str, set] = {}
        for j in self.plan.jobs:
            by_object[j.object] = by_object.get(j.object, 0.0) + self.expected.weight[j.key]
            joints.setdefault(j.object, set()).add(j.joint)
        total = sum(by_object.values())
        if not total or len(by_object) < 2:
            return []
        category = {o.name: o.category or "-" for o in self.plan.objects}
        largest = sorted(by_object, key=lambda o: (-by_object[o], o))[:top]
        return ["largest shares of the views: " + ", ".join(
            f"{o} ({category.get(o, '-')}, {len(joints[o])} target joints) "
            f"{by_object[o] / total:.0%}" for o in largest)
            + " (joints.max_per_object caps target joints per object)"]

    def _cost_lines(self) -> list[str]:
        from artgen.render import backend_class
        if not self.expected.measurable:
            return []
        if not self.fits:
            return ["no census and no calibration: this machine cannot render the recipe; "
                    "run the dry run on a machine like the farm's workers"]
        cal, cost, recipe = self.calibration, self.cost, self.recipe
        lines = [f"calibration skipped {key}: {why}" for key, why in cal.skipped]
        if cost is None:
            return lines + ["no calibration: no job of the recipe could be rendered here "
                            "(see above)"]
        backend, views_per = recipe.render.backend, recipe.plan.total_views
        category = {o.name: o.category or "-" for o in self.plan.objects}
        names = ", ".join(f"{m.object} ({category.get(m.object, '-')})" for m in cal.measured)
        gpu = backend_class(backend).needs_gpu
        return lines + [
            f"calibration: {len(cal.measured)} jobs measured ({names}), each with its "
            f"{views_per} views on {backend}; per view {cal.view_s.text(1e3)} ms and "
            f"{cal.bytes_per_view.text(1e-3)} kB (mean, and the lowest-highest job); a "
            f"worker starts in {cal.startup_s:.1f} s",
            f"this machine ({machine()}): about {cost.minutes(self.workers).text(fmt='.1f')} "
            f"min with {self.workers} worker(s), {cost.shards:.0f} shards, "
            f"{cost.bytes.text(show=human_bytes)}",
            f"for a farm: {cost.views:.0f} views, {human_bytes(cost.bytes.mean)}, about "
            f"{cost.core_hours.text()} CPU core-hours on {backend} "
            + ("(a GPU renders it)" if gpu else
               "(GPU-hours: measure on a GPU machine with benchmarks/gpu.sh)"),
            self._refusals_line()]

    def _refusals_line(self) -> str:
        """What the plans a build refuses cost it (the census's measure of them)."""
        refused = len(self.plan.jobs) - self.expected.variants(self.plan.jobs)
        spent = self.scale * self.expected.refusing_s
        share = spent / self.cost.cpu_seconds.mean if self.cost.cpu_seconds.mean else 0.0
        return (f"refused at plan time: about {self.scale * refused:.0f} variants, "
                f"{spent:.1f} CPU s ({share:.1%} of the build's CPU)")


def probe_of(recipe: Recipe) -> tuple[Recipe, int]:
    """The recipe a dry run plans and the scale of its counts: a procedural recipe of
    many objects per spec is planned from one of each (any allowed per_spec answers in
    seconds)."""
    o = recipe.objects
    if o.source in ("procedural", "static") and o.per_spec > 1 \
            and (o.source == "procedural" or o.specs):
        return dataclasses.replace(recipe, objects=dataclasses.replace(o, per_spec=1)), \
            o.per_spec
    return recipe, 1


def dry_run(recipe: Recipe, workers: int = 1, census_dir: str | None = None,
            object_passes: int | None = None, calibration_jobs: int = CALIBRATION_JOBS,
            progress: bool = True) -> DryRun:
    """The dry run of `recipe` with `workers` workers. `census_dir`: a census folder
    (`artgen assets census --out`) whose rows are reused when they were made with the
    same plan settings, and where new rows are kept; `object_passes` bounds each
    object's census (the joints left unchecked are estimated from the checked ones);
    `calibration_jobs`: jobs measured for the time and bytes. Generated objects go to a
    temporary folder, removed afterwards."""
    probe, scale = probe_of(recipe)
    with tempfile.TemporaryDirectory(prefix="artgen-dry-") as tmp:
        plan, planning_s = timed_plan(probe, tmp)
        check_variant_count(len(plan.jobs) * scale, recipe)
        fits = fits_memory(recipe.plan.variant_bytes)
        census, expected = expect(plan, workers, census_dir, object_passes, progress) \
            if fits and censused(plan) else (None, Expected.of(plan.jobs))
        run = DryRun(recipe=recipe, plan=plan, workers=workers, scale=scale, fits=fits,
                     census=census, census_dir=census_dir, expected=expected)
        if fits and expected.measurable:
            run.calibration, run.cost = forecast(plan, expected, workers, scale, planning_s,
                                                 calibration_jobs)
        return run
