"""``python -m osteodrill train --backend rllib``: a real (tiny) RLlib PPO run through the CLI,
and the observation scaling applied exactly once, in training and in evaluation.

One local Ray instance for the module (2 CPUs, on 127.0.0.1, no dashboard), shut down at its
end. Skipped when RLlib is not installed."""

import json
import math
import os
import pickle
import sys

import gymnasium
import numpy as np
import osteodrill  # noqa: F401  (registers the ids)
import pytest
from osteodrill.__main__ import main
from osteodrill.train import sb3 as training

for _k, _v in (("RAY_AUTH_MODE", "disabled"), ("RAY_USAGE_STATS_ENABLED", "0"), ("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")):
    os.environ.setdefault(_k, _v)
pytest.importorskip("ray.rllib", reason="RLlib is not installed (pip install 'ray[rllib]')")
rllib = pytest.importorskip("osteodrill.train.rllib")

# 5 decisions of 10 ms per training episode; 2 updates of 256 samples.
OVERRIDES = {
    "env_config": {"feed_control": {"time_limit_s": 0.05}},
    "training": {"train_batch_size_per_learner": 256, "minibatch_size": 128},
    "throughput_duration_s": 1.0,
}
TIMESTEPS = 400


@pytest.fixture(scope="module")
def local_ray():
    import ray

    assert not ray.is_initialized()
    ray.init(address="local", num_cpus=2, _node_ip_address="127.0.0.1", include_dashboard=False)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def run(local_ray, tmp_path_factory):
    """The CLI's run: 2 env runners × 4 envs, 2 evaluation episodes per site preset."""
    out = tmp_path_factory.mktemp("train-rllib")
    mp = pytest.MonkeyPatch()
    mp.setenv(rllib.OVERRIDES_ENV, json.dumps(OVERRIDES))
    try:
        rc = main(
            [
                "train",
                "--backend",
                "rllib",
                "--task",
                "FeedControl",
                "--num-env-runners",
                "2",
                "--num-envs-per-runner",
                "4",
                "--timesteps",
                str(TIMESTEPS),
                "--seed",
                "0",
                "--eval-episodes",
                "2",
                "--out",
                str(out),
            ]
        )
    finally:
        mp.undo()
    assert rc == 0
    return out


@pytest.mark.ray
@pytest.mark.slow
def test_cli_trains_saves_and_evaluates(run, capsys):
    out = run
    assert (out / "checkpoint" / "rllib_checkpoint.json").is_file()
    report = json.loads((out / "evaluation.json").read_text())
    assert report["backend"] == "rllib" and report["timesteps"] >= TIMESTEPS
    assert report["num_env_runners"] == 2 and report["num_envs_per_runner"] == 4
    for key in ("rllib_sample_env_steps_per_s", "bare_vector_env_steps_per_s"):
        assert math.isfinite(report[key]) and report[key] > 0, key
    # The SB3 path's table: every site preset and "all", both baselines beside "ppo", its columns.
    table = report["table"]
    assert list(table) == [*training.SITES, "all"]
    for site, rows in table.items():
        assert list(rows) == ["ppo", "constant_feed", "force_limited"], site
        for name, metrics in rows.items():
            assert list(metrics) == [k for k, _ in training.COLUMNS], (site, name)
    assert table["all"]["constant_feed"]["success_rate"] > 0.5  # the baselines ran on real bones
    lines = (out / "learning_curve.csv").read_text().splitlines()
    assert lines[0] == "timesteps,mean_return,success_rate,episodes" and len(lines) >= 2
    assert int(lines[-1].split(",")[0]) >= TIMESTEPS


@pytest.mark.ray
@pytest.mark.slow
def test_saved_policy_is_deterministic_and_in_bounds(run):
    policy = rllib.load_policy(run / "checkpoint")  # a ScaledPolicy over raw observations
    space = training.observation_space("FeedControl")
    rng = np.random.default_rng(0)
    obs = rng.uniform(space.low, space.high, size=(16, *space.shape)).astype(np.float32)
    a, b = policy(obs), policy(obs.copy())
    assert a.shape == (16, 2) and a.dtype == np.float32
    np.testing.assert_array_equal(a, b)
    assert np.all(a >= -1.0) and np.all(a <= 1.0)
    # Far outside the bounds the mean saturates: clipped, still inside the action space.
    c = policy(np.concatenate([obs * 100, -obs * 100]))
    assert np.all(np.abs(c) <= 1.0)
    # Picklable (a Ray task can carry it): the same actions after a round trip.
    again = pickle.loads(pickle.dumps(policy))
    np.testing.assert_array_equal(again(obs), a)


def _expected(low, high):
    """Raw rows at the bounds and a quarter of the way up, and what [-1, 1] scaling makes of them."""
    low, high = low.astype(np.float64), high.astype(np.float64)
    raw = np.stack([low, high, low + 0.25 * (high - low)]).astype(np.float32)
    return raw, np.stack([-np.ones_like(low), np.ones_like(low), np.full_like(low, -0.5)])


@pytest.mark.ray
def test_observations_are_scaled_exactly_once(local_ray, one_shared_server):
    """Training: the module acts on, and the episodes (what the learner trains on) hold,
    scale(raw observation), and the module was built for [-1, 1]. Evaluation: through
    ScaledPolicy (which scales), the module sees the raw bounds as -1 and +1."""
    from ray.rllib.core.columns import Columns
    from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner

    config = rllib.ppo_config(num_env_runners=0, num_envs_per_runner=2, seed=0, env_config=OVERRIDES["env_config"])
    runner = SingleAgentEnvRunner(config=config)
    try:
        module = runner.module
        assert module.observation_space == gymnasium.spaces.Box(-1.0, 1.0, (22,), np.float32)
        venv = runner.env.unwrapped
        low, high = venv.single_observation_space.low, venv.single_observation_space.high
        scale = lambda x: (x - (high.astype(np.float64) + low) / 2) / ((high.astype(np.float64) - low) / 2)  # noqa: E731

        raw_seen, module_seen = [], []
        step = venv.step

        def recording_step(actions):
            result = step(actions)
            raw_seen.append(result[0].copy())
            return result

        venv.step = recording_step
        explore = module.forward_exploration

        def recording_explore(batch, **kwargs):
            module_seen.append(batch[Columns.OBS].numpy().copy())
            return explore(batch, **kwargs)

        module.forward_exploration = recording_explore
        episodes = runner.sample(num_timesteps=12, random_actions=False)

        # The module's input at step t + 1 is the env's raw observation of step t, scaled once.
        assert len(module_seen) >= 3
        for raw, seen in zip(raw_seen, module_seen[1:]):
            np.testing.assert_allclose(seen, scale(raw), rtol=1e-5, atol=1e-5)
        assert np.abs(raw_seen[0]).max() > 1.5  # raw observations are not of order one: scaling shows
        for episode in episodes:
            assert np.abs(np.asarray(episode.get_observations())).max() <= 1.0 + 1e-6

        # Evaluation: ScaledPolicy scales, RLlibPolicy feeds the module as it is.
        fed = []
        inference = module.forward_inference
        module.forward_inference = lambda batch, **kw: (fed.append(batch[Columns.OBS].numpy().copy()), inference(batch, **kw))[1]
        policy = training.ScaledPolicy(rllib.RLlibPolicy(module, venv.single_action_space), venv.single_observation_space)
        raw, expected = _expected(low, high)
        policy(raw)
        np.testing.assert_allclose(fed[-1], expected, rtol=0, atol=1e-6)
        # ... as the training connector maps them.
        connector = rllib.ScaleObservations(
            input_observation_space=venv.single_observation_space, input_action_space=venv.single_action_space
        )
        np.testing.assert_allclose(np.stack([connector.preprocess(r, None) for r in raw]), expected, rtol=0, atol=1e-6)
    finally:
        runner.stop()


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--num-env-runners", "2"], "--num-env-runners: only with --backend rllib"),
        (["--ray", "auto", "--num-envs-per-runner", "8"], "--num-envs-per-runner, --ray: only with --backend rllib"),
        (["--backend", "rllib", "--num-envs", "8"], "--num-envs: the torch and sb3 backends'"),
        (["--backend", "rllib", "--task", "Breakthrough"], "--backend rllib trains FeedControl only"),
    ],
)
def test_backend_flags_are_refused_with_the_other_backend(argv, message, capsys):
    with pytest.raises(SystemExit) as e:
        main(["train", *argv])
    assert e.value.code == 2
    assert message in capsys.readouterr().err


def test_missing_ray_is_one_line(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` fails as if not installed
    monkeypatch.delitem(sys.modules, "osteodrill.train.rllib")
    monkeypatch.delattr(osteodrill.train, "rllib", raising=False)
    assert main(["train", "--backend", "rllib", "--timesteps", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pip install 'osteodrill[ray]'" in err[0]
