"""``python -m stlcbf_gym <command> [options]``: the package's command lines
(:data:`stlcbf_gym.cli.COMMANDS`); ``python -m stlcbf_gym --help`` lists them and
``python -m stlcbf_gym <command> --help`` shows a command's options."""
from __future__ import annotations

import importlib
import sys

from .cli import COMMANDS


def usage() -> str:
    """The list of commands, one a line, with the console script each is installed as."""
    width = max(map(len, COMMANDS))
    lines = ["usage: python -m stlcbf_gym <command> [options]   (or: stlcbf-<command> [options])", "", "commands:"]
    lines += [f"  {name:{width}s}  {summary} (stlcbf-{name})" for name, (_, summary) in COMMANDS.items()]
    lines += ["", "python -m stlcbf_gym <command> --help shows a command's options."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Dispatch to the command's ``main``; the exit status (2 for a missing or unknown command)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in ("-h", "--help"):
        print(usage())
        return 0
    if not argv or argv[0] not in COMMANDS:
        problem = "a command is required" if not argv else f"unknown command {argv[0]!r}"
        print(f"{usage()}\n\nerror: {problem}; choose from {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    name, rest = argv[0], argv[1:]
    module = importlib.import_module(f".cli.{COMMANDS[name][0]}", __package__)
    sys.argv[0] = f"python -m stlcbf_gym {name}"  # the name argparse puts in the command's messages
    return module.main(rest)


if __name__ == "__main__":
    sys.exit(main())
