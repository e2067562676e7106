"""``python -m osteodrill``: one module per command, each adding its parser (``add``)."""

from __future__ import annotations

import argparse
import sys

from ..core.errors import OsteodrillError
from . import baselines, bench_detectors, compare, demo, describe, evaluate, replay, train, train_detector, validate
from .common import Version, missing_extra, versions

__all__ = ["main", "missing_extra", "versions"]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m osteodrill", description="osteodrill: bone-drilling RL environments")
    parser.add_argument("--version", action=Version)
    sub = parser.add_subparsers(dest="command", required=True)
    for command in (demo, describe, bench_detectors, evaluate, validate, replay, train, train_detector, compare, baselines):
        command.add(sub)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except OsteodrillError as e:
        # What the server refused (naming the field) or could not do, and a missing server
        # binary: the user's to fix, so a line, not a traceback.
        print(f"python -m osteodrill {args.command}: {e}", file=sys.stderr)
        return 2
