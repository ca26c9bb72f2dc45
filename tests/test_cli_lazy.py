"""`uavtraffic CMD` builds CMD's parser alone (cli.COMMANDS): the table must name, for every
subcommand the command modules register, the module that registers it, and the one-command
parser must read a command line exactly as the whole parser does."""
from __future__ import annotations

import argparse
import importlib

import pytest

from uavtraffic import cli


def _owners() -> dict[str, str]:
    """Subcommand -> the command module (short name) that added it."""
    sub = argparse.ArgumentParser().add_subparsers(dest="command")
    owners: dict[str, str] = {}
    for name in cli.COMMAND_MODULES:
        importlib.import_module(name).register(sub)
        owners.update({c: name.rsplit(".", 1)[1] for c in sub.choices if c not in owners})
    return owners


def _read(parser: argparse.ArgumentParser, argv: list[str]) -> dict:
    args = vars(parser.parse_args(argv))
    return {**args, "func": args["func"].__qualname__}


def _flags(parser: argparse.ArgumentParser) -> list:
    """Every argument of a parser and of its subcommands, as comparable data."""
    out = []
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            out += [(name, _flags(p)) for name, p in a.choices.items()]
        else:
            out.append((a.option_strings, a.dest, repr(a.default), a.nargs,
                        None if a.choices is None else list(a.choices)))
    return out


def test_every_subcommand_is_in_the_table_with_the_module_that_registers_it():
    owners = _owners()
    assert set(cli.COMMANDS) == set(owners)
    assert {cmd: modules[0] for cmd, modules in cli.COMMANDS.items()} == owners


def test_each_subcommand_alone_has_every_flag_of_the_whole_parser():
    """A module that extends another's command (evolve_profile adds evolve --profile) must
    be in the table too: the one-command parser is compared flag by flag."""
    whole = {name: flags for name, flags in _subcommands(cli.build_parser())}
    for cmd in cli.COMMANDS:
        assert dict(_subcommands(cli.build_parser(cmd)))[cmd] == whole[cmd], cmd


def _subcommands(parser: argparse.ArgumentParser) -> list:
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return [(name, _flags(p)) for name, p in sub.choices.items()]


@pytest.mark.parametrize("argv", [
    ["evolve", "--profile", "default", "--generations", "2", "--seed", "4"],  # evolve_profile
    ["evolve", "--algo", "fifo", "--objective", "v_eff", "--max-collisions", "2"],
    ["sitl", "--n", "3", "--flavour", "ardupilot"], ["companions", "--n", "2"], ["plot", "x.mcap"],
    ["log", "info", "x.mcap"], ["sim", "--n", "20"], ["delay-study"], ["validate", "cv"]])
def test_one_command_parser_reads_as_the_whole_parser(argv):
    assert _read(cli.build_parser(argv[0]), argv) == _read(cli.build_parser(), argv)


def test_sim_without_a_log_imports_neither_pymavlink_nor_the_mcap_writer():
    """`sim` starts faster without them (≈ 50 ms of a 0.6 s run); `--log` brings them in."""
    import subprocess
    import sys
    probe = ("import sys; from uavtraffic.cli import main; rc = main(sys.argv[1:]); "
             "print(rc, 'pymavlink' in sys.modules, 'logs.mcap_log' in sys.modules)")
    args = ["sim", "--n", "4", "--mfp", "30", "--duration", "31", "--json"]
    r = subprocess.run([sys.executable, "-c", probe, *args], capture_output=True, text=True,
                       timeout=240)
    assert r.stdout.strip().splitlines()[-1] == "0 False False", (r.stdout, r.stderr)
