"""The `hannes` command. Thin: it parses, calls the library and prints.

The commands are registered by each package's `commands.py` (the root package's for the
top-level modules); this module only assembles them.

Bad input (a `HannesError`) is reported as one `error:` line, or one line per problem, with
exit code 2; Ctrl-C exits with 130.
"""

from __future__ import annotations

import argparse
import sys

from . import __version__
from . import commands as top_commands
from .baselines import commands as baselines_commands
from .control import commands as control_commands
from .data import commands as data_commands
from .errors import HannesError, InvalidStoreError
from .policy import commands as policy_commands
from .sim import commands as sim_commands
from .sim import require_renderer

EXIT_BAD_INPUT = 2

# In the order `hannes --help` lists them.
REGISTER = (
    top_commands.register_pipeline,  # demo, reproduce
    data_commands.register,  # dataset ...
    policy_commands.register,  # import-checkpoint
    top_commands.register_training,  # train, validate
    sim_commands.register,  # sim ...
    top_commands.register_bench,  # bench, export
    baselines_commands.register,  # baseline ...
    control_commands.register,  # record, deploy
    top_commands.register_eval,  # eval
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hannes", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"hannes-imitation {__version__}")
    commands = parser.add_subparsers(dest="command", required=True)
    for register in REGISTER:
        register(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        require_renderer()
        return args.func(args)
    except InvalidStoreError as exc:
        print(f"error: {exc.path} is not a valid dataset store:", file=sys.stderr)
        for problem in exc.problems:
            print(f"  - {problem}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except HannesError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
