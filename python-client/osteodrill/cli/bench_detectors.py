"""``bench-detectors``: the built-in breakthrough detectors on seeded bones, with plots."""

from __future__ import annotations

import concurrent.futures
import functools
import json
import pathlib
import time

from ..core.server import Server
from ..eval.detectors import BUILTIN, SITES
from .common import count, names, needing_extras, plot, ray_arg, ray_flag

#: The unit a configuration key's suffix names, longest suffix first (the model's keys carry their units).
UNITS = (
    ("_n_s_per_m", "N·s/m"),
    ("_j_per_m3", "J/m³"),
    ("_rad_s", "rad/s"),
    ("_m_s", "m/s"),
    ("_nm", "N·m"),
    ("_hz", "Hz"),
    ("_kg", "kg"),
    ("_pa", "Pa"),
    ("_rad", "rad"),
    ("_mm", "mm"),
    ("_m", "m"),
    ("_s", "s"),
    ("_n", "N"),
    ("_a", "A"),
    ("_w", "W"),
    ("_c", "°C"),
)


def _number(v) -> str:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return str(v).lower() if isinstance(v, bool) else str(v)
    return f"{v:.4g}"


def config_lines(table: dict, name: str) -> list[str]:
    """A configuration table as ``name.key = value unit`` lines, aligned: numbers to 4
    significant digits, an interval as ``[low, high]``, the unit from the key's suffix."""
    keys = [f"{name}.{k}" for k in table]
    width = max(map(len, keys), default=0)
    lines = []
    for key, (k, v) in zip(keys, table.items()):
        value = f"[{', '.join(map(_number, v))}]" if isinstance(v, (list, tuple)) else _number(v)
        unit = next((u for suffix, u in UNITS if k.endswith(suffix)), "")
        lines.append(f"{key:<{width}} = {value} {unit}".rstrip())
    return lines


def bench_detectors(args) -> int:
    from ..eval import detectors as det

    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    names = args.detectors or list(BUILTIN)
    sites = args.sites or list(SITES)
    start = time.monotonic()
    with Server() as server:
        result = det.benchmark(
            names,
            episodes=args.episodes,
            seed=args.seed,
            sites=sites,
            osteoporotic=not args.no_osteoporotic,
            stop_latency_s=args.latency,
            server=server,
            progress=True,
            ray=ray_arg(args),
        )
        print(
            f"\n{args.episodes} episodes per detector ({result.settings['episodes_per_variant']} per variant: "
            f"{', '.join(result.settings['variants'])}), seed {args.seed}, stop latency {args.latency * 1e3:.0f} ms, "
            f"{time.monotonic() - start:.0f} s\n"
        )
        print(result.table())
        # The plunge runs on the server while the box plot is drawn here (it needs only the
        # benchmark): on two cores the drawing's second of Python overlaps the simulation.
        with concurrent.futures.ThreadPoolExecutor(1) as pool:
            plunge_of = pool.submit(det.plunge_distribution, episodes=min(500, args.episodes), seed=args.seed, server=server)
            overshoot = out / "overshoot.png"
            drew_overshoot = plot(functools.partial(det.plot_overshoot, result, overshoot), overshoot)
            plunge = plunge_of.result()
        print(
            f"\nplunge without a detector (generic bone, critical structure out of reach, {plunge['episodes']} hands): "
            f"p5 {plunge['p5_mm']:.1f}, p50 {plunge['p50_mm']:.1f}, p95 {plunge['p95_mm']:.1f}, max {plunge['max_mm']:.1f} mm; "
            f"{plunge['within_5_13_mm'] * 100:.0f} % within the measured 5–13 mm"
        )
        print("the hand that gives it ([low, high]: each hand drawn between them):")
        print("\n".join(f"  {line}" for line in config_lines(plunge["hand"], "hand")))
        (out / "detectors.json").write_text(json.dumps({**json.loads(result.to_json()), "plunge": plunge}, indent=2))
        print()
        written = [out / "detectors.json"]
        if args.records:
            from ..eval import replay

            written.append(replay.write(args.records, result.replayable()))
        if drew_overshoot:
            written.append(overshoot)
        trace = out / "trace.png"
        if plot(functools.partial(det.plot_trace, names, trace, seed=args.seed, stop_latency_s=args.latency, server=server), trace):
            written.append(trace)
    # Only what this run wrote: a figure left by an earlier run is not this run's.
    print(f"wrote {', '.join(map(str, written))}")
    return 0


def add(sub) -> None:
    b = sub.add_parser("bench-detectors", help="benchmark breakthrough detectors on seeded bones")
    b.add_argument("--episodes", type=count(1), default=1000, help="episodes per detector, split over the site variants (default: 1000)")
    b.add_argument("--seed", type=int, default=0, help="first seed (default: 0)")
    b.add_argument("--detectors", type=names(BUILTIN), default=None, help=f"comma-separated built-ins (default: all: {','.join(BUILTIN)})")
    b.add_argument("--sites", type=names(SITES), default=None, help=f"comma-separated site presets (default: all: {','.join(SITES)})")
    b.add_argument("--no-osteoporotic", action="store_true", help="leave out the osteoporotic variants")
    b.add_argument("--latency", type=float, default=0.01, help="stop latency after an alarm, s (default: 0.01, robotic)")
    b.add_argument("--out", default="out/detectors", help="directory for JSON and plots (default: out/detectors)")
    b.add_argument("--records", default=None, metavar="FILE", help="also write every episode's record here, for `replay FILE --episode K`")
    ray_flag(b)
    b.set_defaults(func=needing_extras(bench_detectors))
