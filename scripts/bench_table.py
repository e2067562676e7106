#!/usr/bin/env python3
"""Prints criterion's results of one run as env-steps/s with ratios to the in-process batch.

cargo bench -p osteodrill-server --bench wire && python3 scripts/bench_table.py
"""

import json
import pathlib
import sys

root = pathlib.Path(__file__).resolve().parent.parent / "target" / "criterion"
group = sys.argv[1] if len(sys.argv) > 1 else "wire_step"
rows = {}
for est in (root / group).glob("*/*/new/estimates.json"):
    kind, n = est.parent.parent.parent.name, int(est.parent.parent.name)
    ns = json.loads(est.read_text())["median"]["point_estimate"]
    rows.setdefault(n, {})[kind] = n / (ns * 1e-9)
kinds = sorted({k for r in rows.values() for k in r}, key=lambda k: (k != "in_process", k))
print(
    "| envs | "
    + " | ".join(f"{k} env-steps/s" for k in kinds)
    + " | "
    + " | ".join(f"{k}/in_process" for k in kinds if k != "in_process")
    + " |"
)
print("|---" * (1 + 2 * len(kinds) - 1) + "|")
for n in sorted(rows):
    r = rows[n]
    base = r.get("in_process")
    cells = [f"{r[k]:,.0f}" if k in r else "-" for k in kinds]
    ratios = [f"{r[k] / base:.2f}" if base and k in r else "-" for k in kinds if k != "in_process"]
    print(f"| {n} | " + " | ".join(cells) + " | " + " | ".join(ratios) + " |")
