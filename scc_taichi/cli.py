"""The command line: ``scc-taichi --config configs/slump.json`` (installed by ``pip install .``), or
``python main.py --config configs/slump.json`` from the repository."""
import argparse
import json
import sys
from pathlib import Path


def _error(msg: str) -> int:
    print(f"error: {msg}", file=sys.stderr)
    return 2


def main(argv=None) -> int:
    from scc_taichi import __version__

    ap = argparse.ArgumentParser(prog="scc-taichi",
                                 description="2D ISPH of self-compacting concrete: slump flow and L-box tests")
    ap.add_argument("--version", action="version", version=f"scc-taichi {__version__}")
    ap.add_argument("--config", help="scene JSON file (see configs/)")
    ap.add_argument("--arch", choices=("cpu", "gpu"), default="cpu", help="Taichi backend (default cpu)")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="override a config value, e.g. --set numerics.cfl=0.1 (repeatable)")
    ap.add_argument("--out", default=None, help="folder under which the run folder is made (default run.output_dir)")
    ap.add_argument("--check", action="store_true", help="validate, print the resolved run and exit")
    ap.add_argument("--resume", metavar="RUN_DIR", default=None,
                    help="go on from the checkpoint of a stopped or interrupted run (its config.json is used; "
                         "only run.t_end may be --set), or finish a sweep folder's points that have no final row")
    ap.add_argument("--sweep", metavar="FILE", default=None,
                    help="run a sweep file's grid of runs on Dask (docs/sweeps.md); results.csv and maps in its folder")
    ap.add_argument("--fit", metavar="FILE", default=None,
                    help="fit tau_y and mu_p to measured values over a sweep's results (docs/sweeps.md)")
    ap.add_argument("--scheduler", metavar="ADDRESS", default=None,
                    help="with --sweep/--fit: the Dask scheduler to use, e.g. tcp://10.0.0.5:8786 (default: a "
                         "LocalCluster)")
    ap.add_argument("--workers", type=int, default=None, metavar="N",
                    help="with --sweep/--fit: LocalCluster worker processes (default one per core)")
    args = ap.parse_args(argv)
    if args.sweep or args.fit or (args.resume and (Path(args.resume) / "sweep.json").exists()):
        return _grid_command(args)

    from scc_taichi import config, resources

    try:
        if args.resume:
            run_dir = Path(args.resume)
            if args.config:
                raise config.ConfigError("--resume: the run folder's own config.json is used; leave out --config")
            bad = [s for s in args.set if not s.startswith("run.t_end=")]
            if bad:
                raise config.ConfigError(f"--set {bad[0]}: with --resume only run.t_end may be set")
            raw = config.read_json(run_dir / "config.json", "--resume")
            raw.pop("derived", None)
            for o in args.set:
                config.apply_override(raw, o)
            cfg = config.from_dict(raw, str(run_dir / "config.json"))
            from scc_taichi import checkpoint

            checkpoint.load(run_dir)  # fails here, before Taichi starts, if there is none
        else:
            if not args.config:
                raise config.ConfigError("--config: required (or --resume RUN_DIR)")
            cfg = config.load(args.config, args.set)
        need = resources.check_memory(cfg)  # from the fluid area, before any array is built
        from scc_taichi import scenes

        scene = scenes.build(cfg)
    except config.ConfigError as e:
        return _error(str(e))
    except ValueError as e:  # a checkpoint that cannot be read
        return _error(str(e))

    from scc_taichi import runtime

    runtime.init(args.arch, cfg.numerics.precision, cfg.run.threads)
    if args.check:
        from scc_taichi.solver import ISPH

        sim = ISPH(cfg, scene)
        derived = sim.describe()
        derived.update(resources.time_step_bounds(cfg, scene, sim), memory_estimate_bytes=need)
        print(json.dumps({"config": cfg.as_dict(), "derived": derived}, indent=2))
        return 0
    from scc_taichi import app

    result = app.run(cfg, args.out, resume_dir=args.resume)
    return app.exit_code(result)


def _grid_command(args) -> int:
    """--sweep FILE, --resume SWEEP_DIR and --fit FILE: 0 done, 130 stopped by SIGINT, 2 refused."""
    from scc_taichi import config

    try:
        if args.config or args.set or args.check:
            raise config.ConfigError("--sweep/--fit: the sweep file names the config and its settings; "
                                     "leave out --config, --set and --check")
        if args.workers is not None and (args.workers < 1 or args.scheduler):
            raise config.ConfigError("--workers: a number >= 1, for a LocalCluster (not with --scheduler)")
        if args.fit:
            from scc_taichi import fit

            if args.sweep or args.resume:
                raise config.ConfigError("--fit: the measured file names its sweep; leave out --sweep and --resume")
            return fit.command(args.fit, args.out, args.scheduler, args.workers)
        from scc_taichi import sweep

        if args.sweep and args.resume:
            raise config.ConfigError("--resume: the sweep folder's own sweep.json is used; leave out --sweep")
        sw = sweep.from_folder(args.resume) if args.resume else sweep.load(args.sweep)
        _, _, complete = sweep.run(sw, args.out, args.scheduler, args.workers, args.resume)
    except config.ConfigError as e:
        return _error(str(e))
    return 0 if complete else 130


if __name__ == "__main__":
    sys.exit(main())
