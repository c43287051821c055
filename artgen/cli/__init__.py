"""The ``artgen`` command: a subcommand per stage, one module per group (assets, build,
data, larm, recon, view) and `main` that puts them together. Nothing in the library imports
this package."""
