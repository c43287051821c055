"""Dataset builds: recipes, the job plan, executors (local processes, Ray), resume."""
from artgen.builder.jobs import BuildPlan, plan_build
from artgen.builder.recipe import Recipe, load_recipe, parse_recipe
from artgen.builder.run import Build, BuildError, BuildSummary

__all__ = ["Build", "BuildError", "BuildPlan", "BuildSummary", "Recipe", "load_recipe",
           "parse_recipe", "plan_build"]
