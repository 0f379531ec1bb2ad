"""scc-taichi command line: python main.py --config configs/slump.json (the same as the installed
command ``scc-taichi``; see scc_taichi/cli.py)."""
import sys

from scc_taichi.cli import main

if __name__ == "__main__":
    sys.exit(main())
