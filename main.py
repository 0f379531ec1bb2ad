"""scc-taichi command line: python main.py --config configs/slump.json"""
import argparse
import json
import sys


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="2D ISPH of self-compacting concrete: slump flow and L-box tests")
    ap.add_argument("--config", required=True, help="scene JSON file (see configs/)")
    ap.add_argument("--arch", choices=("cpu", "gpu"), default="cpu", help="Taichi backend (default cpu)")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="override a config value, e.g. --set numerics.cfl=0.1 (repeatable)")
    ap.add_argument("--out", default=None, help="folder under which the run folder is made (default run.output_dir)")
    ap.add_argument("--check", action="store_true", help="validate, print the resolved run and exit")
    args = ap.parse_args(argv)

    from scc_taichi import config

    try:
        cfg = config.load(args.config, args.set)
    except config.ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2

    from scc_taichi import runtime

    runtime.init(args.arch, cfg.numerics.precision, cfg.run.threads)
    if args.check:
        from scc_taichi import scenes
        from scc_taichi.solver import ISPH

        sim = ISPH(cfg, scenes.build(cfg))
        print(json.dumps({"config": cfg.as_dict(), "derived": sim.describe()}, indent=2))
        return 0
    from scc_taichi import app

    result = app.run(cfg, args.out)
    return 0 if result.ok else 1


if __name__ == "__main__":
    sys.exit(main())
