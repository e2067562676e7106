"""Training: a short PPO run improves on the untrained policy; baselines are reproducible."""

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
from osteodrill.eval import baselines  # noqa: E402
from osteodrill.eval.evaluation import evaluate  # noqa: E402
from osteodrill.train import sb3 as training  # noqa: E402

SEEDS = range(training.HELD_OUT_SEED, training.HELD_OUT_SEED + 32)


@pytest.mark.slow
def test_short_training_improves_the_mean_return(server, tmp_path):
    import gymnasium

    space = gymnasium.make("osteodrill/FeedControl-v3", server=server).unwrapped
    obs_space = space.observation_space
    space.close()
    import torch

    torch.set_num_threads(1)
    env = training.make_env(64, 0, server)
    # Short updates and a larger step size than `train`'s, so that ~1.5 M steps (about a
    # minute and a half) show learning: on v2's bones 0.5 M steps did not (the untrained
    # policy's −78 held), where `train` itself starts to succeed near 1 M.
    model = training.ppo(env, 0, None, n_steps=64, batch_size=1024, n_epochs=10, learning_rate=1e-3)
    before = evaluate(training.ScaledPolicy(model, obs_space), "FeedControl", SEEDS, num_envs=32, server=server).summary["mean_return"]
    model.learn(total_timesteps=1_500_000)
    after = evaluate(training.ScaledPolicy(model, obs_space), "FeedControl", SEEDS, num_envs=32, server=server).summary["mean_return"]
    env.close()
    # The untrained policy plunges into the critical structure (about −90 with the overshoot
    # penalty); a million and a half steps must lift the mean return well above seed noise.
    assert after > before + 20.0, (before, after)


@pytest.mark.slow
@pytest.mark.parametrize("task", ["FeedControl", "Breakthrough"])
def test_training_is_reproducible_from_its_seed(server, task):
    import torch

    torch.set_num_threads(1)

    def weights(seed):
        env = training.make_env(16, seed, server, task=task)
        model = training.ppo(env, seed, None, task=task, n_steps=64, batch_size=256, n_epochs=2)
        model.learn(total_timesteps=2048)
        env.close()
        return {k: v.clone() for k, v in model.policy.state_dict().items()}

    a, b, c = weights(3), weights(3), weights(4)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], c[k]) for k in a)


def test_baselines_are_reproducible(server):
    for cls in (baselines.ConstantFeedBaseline, baselines.ForceLimitedBaseline):
        a = evaluate(cls(16), "FeedControl", SEEDS, num_envs=16, server=server)
        b = evaluate(cls(16), "FeedControl", SEEDS, num_envs=16, server=server)
        assert json.dumps(a.records, sort_keys=True) == json.dumps(b.records, sort_keys=True)


#: The docs/model.md default bone (5 mm cortices, 10 mm cancellous, no texture), no sensor noise.
DEFAULT_BONE = {"bone": {"randomize": False}, "sensors": {"noise_scale": 0.0}}


def test_constant_feed_baseline_stops_a_reaction_time_after_the_thrust_vanishes(server):
    # Past the exit the lip's width in cortex, hence the thrust, falls linearly over the cone
    # (h = 1.6 mm): a period's mean is below 8 % of the peak once its middle is past
    # 0.92·h = 1.472 mm, i.e. at its end 1.482 mm; 20 more periods of 0.02 mm (0.2 s at
    # 2 mm/s) and the stop: 1.882 mm past the exit, 0.28 mm past completion (± a period).
    r = evaluate(baselines.ConstantFeedBaseline(1), "FeedControl", [0], num_envs=1, server=server, **DEFAULT_BONE).records[0]
    assert r["success"]
    assert 0.28e-3 - 0.04e-3 < r["overshoot_m"] < 0.28e-3 + 0.04e-3, r["overshoot_m"]


def test_force_limited_baseline_stops_after_the_torque_drop(server):
    # Torque is power over speed, and the power the part of the lip still in cortex:
    # ∝ R² − (e·tan κ)², so the torque falls to 8 % at e = h·√0.92 = 1.535 mm (a period's
    # middle; its end 1.540 mm at 1 mm/s); 30 more periods of 0.01 mm: 1.84 mm past the exit,
    # 0.24 mm past completion. The thrust meanwhile never passes the 200 N safe limit.
    r = evaluate(baselines.ForceLimitedBaseline(1), "FeedControl", [0], num_envs=1, server=server, **DEFAULT_BONE).records[0]
    assert r["success"]
    assert 0.24e-3 - 0.04e-3 < r["overshoot_m"] < 0.24e-3 + 0.04e-3, r["overshoot_m"]
    assert r["peak_thrust_n"] < 200.0, r["peak_thrust_n"]


def test_scale_observation_maps_bounds_to_unit_box(server):
    env = training.make_env(2, 0, server)
    low, high = env.venv.observation_space.low, env.venv.observation_space.high
    np.testing.assert_allclose(env.scale(low[None])[0], -1.0, atol=1e-6)
    np.testing.assert_allclose(env.scale(high[None])[0], 1.0, atol=1e-6)
    obs = env.reset()
    assert obs.shape == (2, 22) and np.all(np.abs(obs) <= 1.0)
    env.close()


@pytest.mark.slow
def test_train_command_writes_model_curve_table_and_plots(tmp_path):
    import subprocess
    import sys

    out = tmp_path / "train"
    # One rollout: PPO collects 16384 samples per update whatever the number of envs.
    cmd = [
        sys.executable,
        "-m",
        "osteodrill",
        "train",
        "--backend",
        "sb3",
        "--timesteps",
        "16384",
        "--num-envs",
        "16",
        "--seed",
        "1",
        "--eval-episodes",
        "4",
        "--out",
        str(out),
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "trained 16384 steps" in done.stdout
    for name in ("model.zip", "learning_curve.csv", "learning_curve.png", "evaluation.json", "episode.png", "curve.csv", "run.json"):
        assert (out / name).stat().st_size > 0, name
    assert any((out / "tensorboard").iterdir())
    result = json.loads((out / "evaluation.json").read_text())
    assert result["timesteps"] == 16384
    assert set(result["table"]) == set(training.SITES) | {"all"}
    for site, rows in result["table"].items():
        assert set(rows) == {"ppo", "constant_feed", "force_limited"}, site
        assert 0.0 <= rows["ppo"]["success_rate"] <= 1.0
    # The saved model, through `evaluate`, on the same held-out bones: the table's numbers.
    cmd = [
        sys.executable,
        "-m",
        "osteodrill",
        "evaluate",
        str(out / "model.zip"),
        "constant_feed",
        "--episodes",
        "4",
        "--site",
        "femur",
        "--json",
        str(tmp_path / "eval.json"),
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    evaluated = json.loads((tmp_path / "eval.json").read_text())
    for name, row in (("ppo", evaluated[str(out / "model.zip")]), ("constant_feed", evaluated["constant_feed"])):
        assert {k: row[k] for k in result["table"]["femur"][name]} == result["table"]["femur"][name], name
