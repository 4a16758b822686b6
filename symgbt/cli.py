"""The ``symgbt`` command."""

from __future__ import annotations

import argparse
import sys

from ._version import __version__


def build_parser():
    """The argument parser of the ``symgbt`` command."""
    parser = argparse.ArgumentParser(
        prog="symgbt",
        description="Continuous-time Gaussian belief trees for motion planning under uncertainty.",
    )
    parser.add_argument("--version", action="version", version=f"symgbt {__version__}")
    parser.add_subparsers(dest="command", metavar="COMMAND")
    return parser


def main(argv=None):
    """Entry point of the ``symgbt`` console script.

    Parameters
    ----------
    argv : list of str, optional
        Arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        The exit status.
    """
    parser = build_parser()
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    if args.command is None:
        parser.print_help()
        return 0
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
