"""Run by scripts/release_check.py with the Python of a fresh venv where only the package (and
its base dependencies) is installed, from the local index's wheel or built from the sdist,
from a directory outside the checkout, with no cargo on PATH and no OSTEODRILL_SERVER: what a
user gets from `pip install osteodrill`.
Not collected by pytest (no test_ prefix)."""

import os
import pathlib
import subprocess
import sys

import gymnasium
import numpy as np
import osteodrill

assert "OSTEODRILL_SERVER" not in os.environ
package = pathlib.Path(osteodrill.__file__).parent
binary = osteodrill.find_server_binary()
assert binary == package / "bin" / "osteodrill-server", f"the server came from {binary}, not the wheel"

env = gymnasium.make("osteodrill/FeedControl-v3")
obs, _ = env.reset(seed=0)
obs, reward, *_ = env.step(np.array([-0.2, 0.0], dtype=np.float32))
assert obs.shape == (22,) and np.isfinite(reward)
assert env.unwrapped._backend.client.server_info().server_version == osteodrill.__version__
env.close()
print(f"wheel: osteodrill {osteodrill.__version__}, server {binary}: make/reset/step ok")


def run(*args):
    r = subprocess.run([sys.executable, "-m", "osteodrill", *args], capture_output=True, text=True, timeout=900)
    assert "Traceback" not in r.stdout + r.stderr, r.stdout + r.stderr
    return r


# Every command from the base install: a table, or one line naming the extra.
r = run("evaluate", "constant_feed", "--episodes", "8")
assert r.returncode == 0 and "success_rate" in r.stdout, r.stdout + r.stderr
r = run("bench-detectors", "--episodes", "10", "--detectors", "none,kalman", "--out", "bench")
assert r.returncode == 0 and "kalman" in r.stdout, r.stdout + r.stderr
assert "no bench/overshoot.png: matplotlib is not installed (pip install 'osteodrill[plot]')" in r.stdout, r.stdout
assert pathlib.Path("bench/detectors.json").exists()
# Off a terminal, progress is a few lines, not a redrawn bar.
assert len(r.stderr.splitlines()) <= 12 and "\r" not in r.stderr, r.stderr
for command in (["train", "--timesteps", "64"], ["train-detector", "--episodes", "10"]):
    r = run(*command)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and "pip install 'osteodrill[sb3]'" in lines[0], r.stdout + r.stderr
for command in (
    ["bench-detectors", "--episodes", "10", "--ray"],
    ["evaluate", "constant_feed", "--ray"],
    ["train", "--backend", "rllib", "--timesteps", "64"],
):
    r = run(*command)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and "pip install 'osteodrill[ray]'" in lines[0], r.stdout + r.stderr
r = run("validate", "--bones", "4", "--out", "validation")
assert r.returncode == 0 and "published rows inside" in r.stdout, r.stdout + r.stderr
assert pathlib.Path("validation/report.md").read_text().startswith("# osteodrill validation report")
r = run("demo", "--eval-episodes", "8", "--out", "demo")
assert r.returncode == 0 and "constant_feed" in r.stdout and "osteodrill[sb3]" in r.stdout, r.stdout + r.stderr
print("wheel: evaluate, bench-detectors, validate, demo run from the base install; train, train-detector and --ray name their extra")

# Beside a folder named ray (Ray's session folder in the temp directory) with Ray not installed,
# `import ray` makes a namespace package of the folder, as a library probing for Ray (TorchRL)
# does: the envs still work, and --ray still names the extra.
beside = pathlib.Path("beside-ray")
(beside / "ray").mkdir(parents=True)
probe = (
    "import ray, gymnasium, osteodrill\n"
    "envs = gymnasium.make_vec('osteodrill/FeedControl-v3', num_envs=4)\n"
    "envs.reset(seed=0)\nenvs.close()\nprint(ray.__file__)"
)
r = subprocess.run([sys.executable, "-c", probe], cwd=beside, capture_output=True, text=True, timeout=300)
assert r.returncode == 0 and r.stdout.strip() == "None", r.stdout + r.stderr
r = subprocess.run(
    [sys.executable, "-m", "osteodrill", "evaluate", "constant_feed", "--ray"], cwd=beside, capture_output=True, text=True, timeout=300
)
lines = r.stderr.strip().splitlines()
assert r.returncode == 2 and len(lines) == 1 and "pip install 'osteodrill[ray]'" in lines[0], r.stdout + r.stderr
print("wheel: beside a folder named ray (a namespace package, not Ray), envs run and --ray names its extra")
