"""``describe``: a task's reference page, the configuration reference or the version policy,
printed by the server binary (the pages are generated from its code: ``osteodrill-server
describe``), so a wheel user without the sources reads the same as the docs site."""

from __future__ import annotations

import subprocess
import sys

from ..core.server import find_server_binary


def describe_command(args) -> int:
    if args.configuration:
        what = ["--configuration"]
    elif args.versions:
        what = ["--versions"]
    elif args.task:
        what = [args.task]
    else:
        print("python -m osteodrill describe: name a task (osteodrill/FeedControl-v3), --configuration or --versions", file=sys.stderr)
        return 2
    done = subprocess.run([str(find_server_binary()), "describe", *what], capture_output=True, text=True)
    if done.returncode != 0:
        # The server's own one-line refusal (an unknown or retired version, naming the runnable ones).
        first = done.stderr.strip().splitlines()[0] if done.stderr.strip() else f"exit status {done.returncode}"
        print(f"python -m osteodrill describe: {first.removeprefix('osteodrill-server: ')}", file=sys.stderr)
        return 2
    sys.stdout.write(done.stdout)
    return 0


def add(sub) -> None:
    d = sub.add_parser(
        "describe",
        help="print a task's reference page (spaces, rewards, episode end, info, arguments, versions), the configuration reference or the version policy",
    )
    d.add_argument(
        "task",
        nargs="?",
        help="a Gymnasium id (osteodrill/FeedControl-v3) or task version (Breakthrough-v4); a bare name is its newest version",
    )
    d.add_argument("--configuration", action="store_true", help="every configuration table and field: default, valid range, unit, meaning")
    d.add_argument("--versions", action="store_true", help="the version policy and every version, runnable or retired")
    d.set_defaults(func=describe_command)
