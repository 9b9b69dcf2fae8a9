"""`python -m gvl` is the `gvl` command."""
import sys

from gvl.cli import main

sys.exit(main())
