"""`python -m artgen.cli` (what torchrun runs)."""
import sys

from artgen.cli.main import main

sys.exit(main())
