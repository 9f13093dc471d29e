"""The ``rvop-dist`` console script: ``cli.main``, and one line for a Ctrl-C while it is imported.

Importing the command line pulls in numpy and YAML (and a command then torch, MuJoCo or Ray);
a Ctrl-C in that second would otherwise print a KeyboardInterrupt traceback.
"""

from __future__ import annotations

import sys


def main() -> int:
    try:
        from rvop_dist.cli import main as cli_main

        return cli_main()
    except KeyboardInterrupt:  # cli_main answers the ones during a command itself
        print("rvop-dist: interrupted", file=sys.stderr)
        return 130
