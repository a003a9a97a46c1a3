"""The ``vtrainer`` command line.

Each command lives in its own module under :mod:`flows.commands` and exposes
``add_parser(subparsers)``, which registers an ``argparse`` sub-parser whose ``func``
default takes the parsed arguments and returns an exit status. Command modules keep
heavy imports (prefect, dask, duckdb, matplotlib) inside the function that runs the
command, so ``vtrainer --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

__all__ = ["main", "COMMANDS"]

#: command modules in the order ``--help`` lists them
COMMANDS = (
    "ingest",
    "align",
    "recognize",
    "feedback",
    "nightly",
    "serve",
    "sql",
    "progress",
    "report",
    "site",
    "demo",
    "config",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vtrainer",
        description=(
            "Virtual Trainer: judge physiotherapy exercises from motion capture (BVH). "
            "Ingest recordings into a Parquet lake, recognise the exercise, align it to its "
            "template, measure deviations, phrase feedback and store it all in DuckDB."
        ),
        epilog="Run 'vtrainer COMMAND --help' for the options of one command.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"flows.commands.{name}").add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    from pipeline.errors import PipelineError

    try:
        return int(args.func(args) or 0)
    except PipelineError as exc:  # CommandError, WarehouseError, InboxError included
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except BrokenPipeError:  # e.g. `vtrainer align ... --json | head`
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except OSError as exc:
        print(f"error: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
