"""The ``pour`` console script: one entry point for every job of the project.

Each subcommand prints a human-readable result and, with ``--json PATH``,
writes a machine-readable one. Errors a user can fix print one line and exit
with status 2.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time


class UserError(Exception):
    """A problem with the command line or its inputs: printed as one line, exit status 2."""


def _positive(name):
    def parse(text):
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not v > 0 or v != v or v == float("inf"):
            raise argparse.ArgumentTypeError(f"{name} must be a finite number > 0, got {text!r}")
        return v
    return parse


def cmd_paper(args) -> int:
    from baselines import paper
    from pour_env.files import write_json

    out = pathlib.Path(args.out)
    t0 = time.perf_counter()
    run = paper.run(gains=args.gains, t_end=args.t_end, control_period=args.control_period)
    wall = time.perf_counter() - t0
    summary = paper.summary(run)
    summary["wall_time_s"] = wall
    paths = paper.write_figures(run, out)
    json_path = pathlib.Path(args.json) if args.json else out / "paper.json"
    write_json(json_path, summary)
    for k in ("h_s_final", "m_p_final", "eta_dot_min", "q_l_abs_max", "arm_deviation_max",
              "q_t_settling_time", "outflow_interruptions"):
        print(f"{k:22s} {summary[k]}")
    rep = summary["paper_reported"]
    print(f"paper reports h_s_final {rep['h_s_final']} m, m_p_final {rep['m_p_final']} kg")
    print(f"simulated {summary['t_end']:.1f} s in {wall:.3f} s; wrote {len(paths)} figures to {out}, summary to {json_path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pour", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("paper", help="reproduce the paper's Section 4 (Figures 3-12 and a JSON summary)")
    p.add_argument("--out", default="out/paper", help="folder for the figures (default: out/paper)")
    p.add_argument("--json", help="path of the JSON summary (default: OUT/paper.json)")
    p.add_argument("--t-end", type=_positive("--t-end"), default=30.0, help="simulated time [s] (default 30)")
    p.add_argument("--gains", type=float, nargs=3, metavar=("F1", "F2", "F3"), default=None,
                   help="PID gains f1 f2 f3 (default: the paper's 1.8566 2.4191 0.5634)")
    p.add_argument("--control-period", type=_positive("--control-period"), default=None,
                   help="sample the PID every this many seconds, as Pour-v0 does (default: continuous PID)")
    p.set_defaults(func=cmd_paper)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "gains", "absent") is None:
        from pour_env.control import PAPER_GAINS

        args.gains = PAPER_GAINS
    try:
        return args.func(args)
    except UserError as e:
        print(f"pour {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"pour {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
