"""Regenerate tests/data/fit_grid.csv and fit_truth.csv: real solver output for tests/test_fit.py.

    python -m benchmarks.fit_fixture [--workers 2]

Runs the sweep tests/data/fit_sweep.json (the axisymmetric slump flow at 3 mm to rest or 30 s, a 4 x 4
grid over tau_y 35-80 Pa and mu_p 25-70 Pa s, three realisations a mix: 48 runs, 21 min on 2 workers
of the 2-core VM) and tests/data/fit_truth.json (tau_y 57 Pa, mu_p 48 Pa s, off the grid's nodes,
three realisations), then copies their results.csv files into tests/data/ (the run_dir column
emptied: the run folders stay under outputs/)."""
import argparse
import csv
from pathlib import Path

from scc_taichi import sweep

DATA = Path(__file__).resolve().parents[1] / "tests" / "data"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=None)
    args = ap.parse_args(argv)
    for name, out in (("fit_truth.json", "fit_truth.csv"), ("fit_sweep.json", "fit_grid.csv")):
        folder, rows, complete = sweep.run(sweep.load(DATA / name), "outputs/sweeps", workers=args.workers)
        assert complete, "interrupted"
        with open(folder / "results.csv", newline="") as f:
            table = list(csv.DictReader(f))
        for r in table:
            r["run_dir"] = ""
        with open(DATA / out, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(table[0]), lineterminator="\n")
            w.writeheader()
            w.writerows(table)
        print(f"wrote {DATA / out} ({len(table)} rows)")


if __name__ == "__main__":
    main()
