"""The plain PPO a new user tries on Breakthrough's defaults, for several seeds: SB3's PPO with
`n_steps=256, batch_size=4096` on 64 default envs for 2 M steps (torch on one thread), then
`benchmark([model, "kalman"], episodes=200, seed=0)`. Prints one line per seed and a table.

    .venv/bin/python python-client/benchmarks/plain_ppo.py --seeds 0 1 2     # ~4 min a seed on 2 cores
"""

import argparse
import json
import time

import torch
from osteodrill.envs.sb3 import OsteodrillVecEnv
from osteodrill.eval.detectors import benchmark
from stable_baselines3 import PPO


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--timesteps", type=int, default=2_000_000)
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--json", help="write the rows here")
    args = ap.parse_args()
    torch.set_num_threads(1)
    rows = []
    for seed in args.seeds:
        t0 = time.perf_counter()
        env = OsteodrillVecEnv("Breakthrough", num_envs=64, seed=seed)
        model = PPO("MlpPolicy", env, n_steps=256, batch_size=4096, seed=seed).learn(args.timesteps)
        train_s = time.perf_counter() - t0
        env.close()
        s = benchmark([model, "kalman"], episodes=args.episodes, seed=0).summary
        ppo = next(v for k, v in s.items() if k != "kalman")
        row = {"seed": seed, "train_s": round(train_s, 1), "ppo": ppo, "kalman": s["kalman"]}
        rows.append(row)
        print(
            f"seed {seed}: {train_s:.0f} s; ppo detection {ppo['detection_rate']:.3f} false alarms {ppo['false_alarm_rate']:.3f} "
            f"misses {ppo['miss_rate']:.3f} overshoot {ppo['overshoot_mean_mm']:.2f} mm; kalman detection {s['kalman']['detection_rate']:.3f}",
            flush=True,
        )
    print(
        "\n| seed | train s | PPO detection | false alarms | misses | overshoot mean mm | kalman detection |\n|---|---|---|---|---|---|---|"
    )
    for r in rows:
        p = r["ppo"]
        print(
            f"| {r['seed']} | {r['train_s']:.0f} | {p['detection_rate']:.3f} | {p['false_alarm_rate']:.3f} | {p['miss_rate']:.3f} | {p['overshoot_mean_mm']:.2f} | {r['kalman']['detection_rate']:.3f} |"
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
