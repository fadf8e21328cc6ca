"""The ``sculpt`` command: one subcommand per stage, discovered from ``stages/``.

A stage module defines ``NAME`` (the subcommand), ``SUMMARY`` (one line for
``sculpt --help``), ``ORDER`` (its place in the pipeline), ``configure(parser)``
(its options, each with default and unit in the help) and ``run(args)``.
Modules whose name starts with ``_`` are helpers, not stages.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

import stages
from sculpt import __version__
from sculpt.core import log
from sculpt.core.errors import UserError


class _Formatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    pass


class _Parser(argparse.ArgumentParser):
    """A parser whose usage errors are one line, like every other error (exit 2)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def stage_modules(only: str | None = None) -> list:
    """The stage modules in pipeline order; with ``only`` (a subcommand's name), just that one
    when it is a stage: each imports its libraries (toppra, pinocchio, numba kernels), seconds
    a process that runs one stage need not spend."""
    names = [info.name for info in pkgutil.iter_modules(stages.__path__)
             if not info.name.startswith("_") and info.name != "cli"]
    if only is not None and only.replace("-", "_") in names:
        names = [only.replace("-", "_")]
    mods = []
    for name in names:
        mod = importlib.import_module(f"stages.{name}")
        if hasattr(mod, "NAME") and hasattr(mod, "run"):
            mods.append(mod)
    return sorted(mods, key=lambda m: (getattr(m, "ORDER", 100), m.NAME))


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The command's parser; ``only``: see :func:`stage_modules`."""
    parser = _Parser(
        prog="sculpt",
        description="Stylized robotic clay sculpting: a triangle mesh and a sculptor's style choices "
                    "to a collision-free, time-parameterised UR5 program. Each stage reads and writes "
                    "versioned artefacts; run 'sculpt <stage> --help' for its options.",
        formatter_class=_Formatter,
    )
    parser.add_argument("--version", action="version", version=f"sculpt {__version__}")
    sub = parser.add_subparsers(dest="stage", metavar="<stage>", title="stages")
    for mod in stage_modules(only):
        p = sub.add_parser(mod.NAME, help=mod.SUMMARY, description=(mod.__doc__ or mod.SUMMARY).strip(),
                           formatter_class=_Formatter)
        mod.configure(p)
        g = p.add_argument_group("messages")
        g.add_argument("-v", "--verbose", action="count", default=0, help="more detail on stderr (-vv: debug)")
        g.add_argument("-q", "--quiet", action="store_true", help="no progress messages, errors only")
        p.set_defaults(_run=mod.run)
    return parser


def _subparsers(parser: argparse.ArgumentParser) -> argparse._SubParsersAction:
    return next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    # the subcommand is the first word that is not an option (the top level takes no values)
    parser = build_parser(next((a for a in argv if not a.startswith("-")), None))
    args, extra = parser.parse_known_args(argv)
    if extra:  # said by the stage's parser, so that the line names the stage
        stage_parser = _subparsers(parser).choices.get(getattr(args, "stage", None), parser)
        stage_parser.error(f"unrecognized arguments: {' '.join(extra)}")
    if not getattr(args, "stage", None):
        parser.print_help()
        return 2
    log.set_level(-1 if args.quiet else args.verbose)
    try:
        rc = args._run(args)
    except UserError as e:
        print(f"sculpt {args.stage}: error: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print(f"sculpt {args.stage}: interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
