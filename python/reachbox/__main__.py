"""Command line: ``python -m reachbox demo [--out DIR]``."""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m reachbox", description="reachbox command line")
    sub = ap.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("demo", help="planar quadrotor tube: prints the final box, writes a PNG")
    d.add_argument("--out", default="out", help="directory for the figure (default: out)")
    d.add_argument("--trajectories", type=int, default=2000, help="Monte Carlo trajectories to check")
    args = ap.parse_args(argv)
    if args.cmd == "demo":
        from .demo import run

        run(args.out, trajectories=args.trajectories)
    return 0


if __name__ == "__main__":
    sys.exit(main())
