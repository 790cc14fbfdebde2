"""``marineformer`` command line: eval, compare, plot-episode, bench, train, distill, bag-eval, sweep.

Each subcommand lives in the module that implements it; that module exposes
``register_cli(subparsers)`` which adds its parser and sets ``func``.
"""

from __future__ import annotations

import argparse
import importlib
import sys

__all__ = ["main", "build_parser"]

_COMMAND_MODULES = (
    "marineformer.evaluation.episodes",
    "marineformer.evaluation.plots",
    "marineformer.evaluation.density",
    "marineformer.evaluation.bench",
    "marineformer.train.cli",
    "marineformer.evaluation.bag_eval",
    "marineformer.train.sweep",
    "marineformer.train.forecaster",
)


def build_parser() -> argparse.ArgumentParser:
    from importlib.metadata import PackageNotFoundError, version

    parser = argparse.ArgumentParser(
        prog="marineformer",
        description="Learned USV navigation in strong currents: evaluate, train and compare policies "
        "(marineformer COMMAND --help for each command).",
    )
    try:
        ver = version("marineformer")
    except PackageNotFoundError:  # a source tree on sys.path, not installed
        ver = "unknown (not installed)"
    parser.add_argument("--version", action="version", version=f"marineformer {ver}")
    sub = parser.add_subparsers(dest="command", required=True)
    for name in _COMMAND_MODULES:  # every one exists: a missing module is an error, not a dropped command
        importlib.import_module(name).register_cli(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from marineformer.errors import MarineFormerError, RunInterrupted

    try:
        return int(args.func(args) or 0)
    except RunInterrupted as exc:
        print(f"marineformer {args.command}: interrupted: {exc}", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print(f"marineformer {args.command}: interrupted (nothing was saved)", file=sys.stderr)
        return 130
    except MarineFormerError as exc:
        print(f"marineformer {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
