"""``uavtraffic``: one entry point; each package registers its own subcommands.

A package's ``cli`` module exposes ``register(subparsers)`` which adds its subcommands,
each with ``set_defaults(func=handler)``; a handler returns the exit status.  Bad input
raises :class:`UsageError` (a handler builds its settings inside ``usage_errors()``, which
turns a ValueError from the user's input into one) and becomes one line on stderr and exit 2;
any other exception is a bug and shows its traceback (exit 1).
"""
from __future__ import annotations

import argparse
import importlib
import sys
from typing import Sequence

from logs.errors import UsageError, usage_errors  # noqa: F401  (re-exported for handlers)
from logs.startup import one_thread_per_library, quiet_gc

one_thread_per_library()          # before any command imports numpy

# The modules that register each subcommand, in order (tests/test_cli_lazy.py checks this
# against what the modules register): `uavtraffic sitl …` imports the SITL's command alone,
# not every command's dependencies (0.3 s less start-up for a SITL, 0.1 s for companions).
COMMANDS: dict[str, tuple[str, ...]] = {
    "sim": ("sim",), "evolve": ("evolve", "evolve_profile"), "scan": ("study",),
    "delay-study": ("study",), "sitl": ("sitl",), "companions": ("run",), "run": ("run",),
    "validate": ("validate",), "metrics": ("log",), "replay": ("log",), "plot": ("log",),
    "log": ("log",), "algorithms": ("algorithms",), "paramsets": ("paramsets",),
    "front": ("front",)}
COMMAND_MODULES = tuple(dict.fromkeys(f"uavtraffic.commands.{m}"       # every one, once
                                      for modules in COMMANDS.values() for m in modules))


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line naming the subcommand, exit 2
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The whole command line, or (``command``, a key of COMMANDS) that subcommand's alone."""
    modules = (COMMAND_MODULES if command not in COMMANDS
               else tuple(f"uavtraffic.commands.{m}" for m in COMMANDS[command]))
    parser = _Parser(prog="uavtraffic", description="MAVLink SITL testbed for dense, "
                     "self-organized multirotor traffic (CV, FIFO, MVP and plugin "
                     "algorithms).")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name in modules:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:
                continue
            raise
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    with quiet_gc():              # the command's imports: see logs.startup
        args = build_parser(argv[0] if argv else None).parse_args(argv)
    args.cli_argv = argv          # a command that starts copies of itself (`sitl --shards`)
    try:
        return int(args.func(args) or 0)
    except UsageError as exc:
        sys.stderr.write(f"uavtraffic {args.command}: error: {exc}\n")
        return 2
    except BrokenPipeError:  # e.g. `uavtraffic log info F | head`: not an error
        import os              # (before OSError, of which it is a subclass)

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except OSError as exc:    # a file the user named cannot be read or written
        if exc.filename is None:
            raise
        sys.stderr.write(f"uavtraffic {args.command}: error: {exc.filename}: {exc.strerror}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write(f"uavtraffic {args.command}: interrupted\n")
        return 130
