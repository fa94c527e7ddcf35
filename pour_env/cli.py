"""The ``pour`` console script: one entry point for every job of the project.

Each subcommand prints a human-readable result and, with ``--json PATH``,
writes a machine-readable one. Errors a user can fix print one line and exit
with status 2.
"""

from __future__ import annotations

import argparse
import os
import sys


class UserError(Exception):
    """A problem with the command line or its inputs: printed as one line, exit status 2."""


def check_outputs(folders=(), files=()) -> None:
    """Raise UserError for the first blocked output, before a command's run rather than after it has written its
    other outputs: of ``folders`` and ``files`` (each (option, path); a path of None is skipped), a folder that is,
    or is under, something other than a folder, or a file that is a folder or under something other than one."""
    from pour_env.files import not_a_folder

    for option, path in (*folders, *((o, p and os.path.dirname(p)) for o, p in files)):  # dirname '' is here
        if path is not None and (blocker := not_a_folder(path)) is not None:
            raise UserError(f"{option}: {blocker} is not a folder; nothing written")
    for option, path in files:
        if path is not None and os.path.isdir(path):
            raise UserError(f"{option}: {path} is a folder, not a file; nothing written")


def require_modules(option: str, extra: str, *modules: str) -> None:
    """Raise UserError naming ``option`` and the extra that installs them if any of ``modules`` is missing."""
    import importlib.util

    missing = [m for m in modules if importlib.util.find_spec(m) is None]
    if missing:
        raise UserError(
            f"{option} needs the {extra} extra ({', '.join(missing)} missing): pip install 'pour-env[{extra}]'"
        )


def finite(name):
    """argparse type: a finite number, the error naming the option."""

    def parse(text):
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if v != v or v in (float("inf"), float("-inf")):
            raise argparse.ArgumentTypeError(f"{name} must be a finite number, got {text!r}")
        return v

    return parse


def positive(name):
    """argparse type: a finite number > 0, the error naming the option."""
    as_finite = finite(name)

    def parse(text):
        v = as_finite(text)
        if not v > 0:
            raise argparse.ArgumentTypeError(f"{name} must be a finite number > 0, got {text!r}")
        return v

    return parse


def count(name: str, lo: int = 1):
    """argparse type: an integer >= lo, the error naming the option."""

    def parse(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer >= {lo}, got {text!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"{name} must be an integer >= {lo}, got {text!r}")
        return v

    return parse


COMMANDS = [
    "baselines.paper",
    "baselines.tune",
    "agents.train",
    "agents.evaluate",
    "agents.runs",
    "agents.zoo",
    "benchmarks.compare",
    "benchmarks.bench",
    "benchmarks.soak",
    "benchmarks.sweep",
]
"""Modules that each define ``add_command(subparsers)``: one per subcommand, in help order."""


def build_parser() -> argparse.ArgumentParser:
    import importlib

    from pour_env import __version__

    parser = argparse.ArgumentParser(prog="pour", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMANDS:
        importlib.import_module(name).add_command(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (UserError, OSError) as e:  # OSError: an output path that cannot be written, a missing input
        message = " ".join(str(e).split())  # one line, whatever the message
        print(f"pour {args.command}: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"pour {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # run as pour_env.cli's main, so UserError is this module's class
    from pour_env.cli import main as _main

    sys.exit(_main())
