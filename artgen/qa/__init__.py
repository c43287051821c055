"""QA: checks that renders and labels agree, over a build's shards."""
from artgen.qa.checks import CHECKS, Result, check_sample

__all__ = ["CHECKS", "Result", "check_sample"]
