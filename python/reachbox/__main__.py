"""Command line.

    python -m reachbox list                      # the case studies
    python -m reachbox study NAME [--out DIR]    # run one: prints its numbers, writes its figures
                                                 # and DIR/NAME.json with every number it prints
    python -m reachbox demo [--out DIR]          # planar quadrotor tube in an interval wind
"""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    from .studies import STUDIES, run

    ap = argparse.ArgumentParser(prog="python -m reachbox", description="reachbox command line")
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("list", help="list the case studies")
    st = sub.add_parser("study", help="run a case study: prints its numbers, writes PNG figures")
    st.add_argument("name", choices=sorted(STUDIES), help="study name (see `list`)")
    st.add_argument("--out", default="out", help="directory for the figures and NAME.json (default: out)")
    st.add_argument("--trials", type=int, default=None, help="Monte Carlo trials (studies with a campaign)")
    st.add_argument("--executor", default=None,
                    help="where a study's campaign runs: serial, process, thread or dask (a LocalCluster)")
    st.add_argument("--overlap", default=None, choices=("area", "depth"),
                    help="eq. 5.9's overlap measure (quantile studies; default: depth, the thesis code's)")
    d = sub.add_parser("demo", help="planar quadrotor tube: prints the final box, writes a PNG")
    d.add_argument("--out", default="out", help="directory for the figure (default: out)")
    d.add_argument("--trajectories", type=int, default=2000, help="Monte Carlo trajectories to check")
    args = ap.parse_args(argv)
    if args.cmd == "list":
        for name, (_, doc) in sorted(STUDIES.items()):
            print(f"{name:24s} {doc}")
    elif args.cmd == "study":
        options = {k: v for k, v in (("trials", args.trials), ("executor", args.executor),
                                                  ("overlap", args.overlap)) if v is not None}
        try:
            run(args.name, args.out, **options)
        except ValueError as e:
            ap.error(str(e))
    elif args.cmd == "demo":
        from .demo import run

        run(args.out, trajectories=args.trajectories)
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except BrokenPipeError:  # output piped into e.g. `head`: stop quietly (Python docs' recipe)
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        sys.exit(1)
