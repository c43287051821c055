"""Dataset builds: recipes, the job plan, executors (local processes, Ray), resume."""
from artgen.build.plan import BuildPlan, plan_build
from artgen.build.recipe import Recipe, load_recipe, parse_recipe
from artgen.build.run import Build, BuildError, BuildSummary

__all__ = ["Build", "BuildError", "BuildPlan", "BuildSummary", "Recipe", "load_recipe",
           "parse_recipe", "plan_build"]
