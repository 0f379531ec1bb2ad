"""python -m scc_taichi: the command line (scc_taichi/cli.py)."""
import sys

from .cli import main

sys.exit(main())
