"""The command-line modules: each ``register(subparsers)`` adds its subcommands
(:data:`uavtraffic.cli.COMMAND_MODULES`). Nothing below this package parses flags."""
