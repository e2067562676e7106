"""The baselines table's machinery (issue 48): the runner trains every algorithm at a tiny
budget and appends a row each, skipping rows already in the file; the report's interquartile
mean and bootstrap interval on numbers worked out by hand; the shipped rl-zoo3 files; the
Minari writer's datasets load, recover their env and replay bit for bit."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("stable_baselines3", reason="the baselines need the sb3 extra")
pytest.importorskip("sb3_contrib", reason="the baselines need the baselines extra (pip install 'osteodrill[baselines]')")
pytest.importorskip("yaml", reason="the baselines need the baselines extra (pip install 'osteodrill[baselines]')")

from osteodrill.envs.gym import env_id  # noqa: E402
from osteodrill.train.baselines import hyperparams as hps  # noqa: E402
from osteodrill.train.baselines import report, runner  # noqa: E402

#: Budgets small enough for a test: a few envs, a rollout or a few gradient steps.
TINY = {
    "ppo": {"n_envs": 4, "n_steps": 32, "batch_size": 64, "n_epochs": 1},
    "a2c": {"n_envs": 4},
    "recurrentppo": {"n_envs": 4, "n_steps": 32, "batch_size": 64, "n_epochs": 1},
    **{a: {"n_envs": 4, "learning_starts": 128, "batch_size": 32} for a in ("sac", "td3", "tqc", "dqn", "qrdqn")},
    "torchppo": {"num_envs": 8, "rollout_steps": 16, "minibatch": 64, "epochs": 1},
}
STEPS = 512
#: Held-out bones per row: FeedControl's per site (five sites), Breakthrough's in all (ten variants).
EPISODES = {"FeedControl": 1, "Breakthrough": 10}


def _run(task, algos, seeds, results, server, **kw):
    return runner.run(
        task,
        algos,
        seeds,
        results=results,
        timesteps=STEPS,
        eval_episodes=EPISODES[task],
        overrides={a: TINY[a] for a in algos if a in TINY},
        server=server,
        say=lambda _: None,
        **kw,
    )


# ---------------------------------------------------------------- statistics by hand


def test_iqm_is_the_mean_of_the_middle_half():
    # 8 seeds 0..7: two cut from each end, the mean of 2, 3, 4, 5.
    assert report.iqm(range(8)) == 3.5
    # 5 seeds: int(5/4) = 1 cut from each end, so the outlier goes: the mean of 2, 3, 4.
    assert report.iqm([100.0, 2.0, 4.0, 1.0, 3.0]) == 3.0
    # 4 seeds: the mean of the middle two.
    assert report.iqm([0, 0, 0, 1]) == 0.0


@pytest.mark.parametrize("use_rliable", [True, False], ids=["rliable", "numpy"])
def test_the_interval_on_numbers_worked_out_by_hand(use_rliable):
    if use_rliable and report._rliable() is None:
        pytest.skip("rliable does not import here")
    point, lo, hi, by = report.interval(range(8), use_rliable=use_rliable)
    assert by == ("rliable" if use_rliable else "numpy")
    assert point == 3.5 and 0 <= lo < 3.5 < hi <= 7
    # Seven seeds score 0 and one 1: IQM 0. A bootstrap sample of 8 holds j ones, j ~ Bin(8, 1/8);
    # its IQM (positions 2..5 of 8 sorted) is 0 for j <= 2, 1/4 for j = 3 and more above.
    # P(j >= 3) = 6.7 % and P(j >= 4) = 1.1 %: the 97.5th percentile is 1/4, the 2.5th 0.
    assert report.interval([0, 0, 0, 0, 0, 0, 0, 1], use_rliable=use_rliable)[:3] == (0.0, 0.0, 0.25)
    # Two seeds 0 and 1 (nothing cut): bootstrap means 0, ½, 1 with probabilities ¼, ½, ¼.
    assert report.interval([1, 0], use_rliable=use_rliable)[:3] == (0.5, 0.0, 1.0)
    # One seed, or all alike: no spread.
    assert report.interval([0.7], use_rliable=use_rliable)[:3] == (0.7, 0.7, 0.7)


def _row(task, algo, seed, metrics, kind="learned", hyperparams="zoo-untuned"):
    return {
        "task": task,
        "env_id": env_id(task),
        "algo": algo,
        "kind": kind,
        "library": "stable-baselines3",
        "library_version": "2.9.2",
        "hyperparams": hyperparams,
        "seed": seed,
        "timesteps": 1000,
        "env_steps": 1024,
        "finished": seed != 7,
        "wall_s": 10.0 + seed,
        "metrics": metrics,
        "curve": [{"steps": 512.0, "wall_s": 1.0, "success_rate": seed / 10}, {"steps": 1024.0, "wall_s": 2.0, "success_rate": seed / 8}],
    }


def test_the_report_is_the_iqm_over_seeds_the_same_for_the_same_file(tmp_path):
    sites = ("generic", "femur")
    results = tmp_path / "results.jsonl"
    for seed in range(8):
        m = {"success_rate": seed / 10, "injury_rate": 0.0, "necrosis_rate": 0.0, "overshoot_mean_mm": float(seed)}
        m["per_site"] = {s: {"success_rate": seed / 10} for s in sites}
        runner.append(results, _row("FeedControl", "sac", seed, m))
    runner.append(
        results,
        _row(
            "FeedControl",
            "force_limited",
            0,
            {
                "success_rate": 0.9,
                "injury_rate": 0.0,
                "necrosis_rate": 0.1,
                "overshoot_mean_mm": 0.3,
                "per_site": {s: {"success_rate": 0.9} for s in sites},
            },
            kind="reference",
            hyperparams="-",
        ),
    )
    out = tmp_path / "page" / "baselines.md"
    first = report.report(results, out)
    text = out.read_text()
    sac = next(line for line in text.splitlines() if line.startswith("| sac (zoo-untuned)"))
    # 8 seeds 0..7 mm: IQM 3.5, its interval inside the seeds' range; success 0..0.7: IQM 0.35.
    assert "| 8 |" in sac and "3.50 [" in sac and "0.350 [" in sac
    assert "1 stopped by the wall-time limit" in sac
    ref = next(line for line in text.splitlines() if line.startswith("| force_limited |"))
    assert "1 (deterministic)" in ref and "| 0.900 |" in ref
    assert {p.name for p in first["written"]} >= {"baselines.md", "baselines-FeedControl-curves.png"}
    report.report(results, out)
    assert out.read_text() == text


# ---------------------------------------------------------------- the shipped hyperparameters


@pytest.mark.parametrize("task", ["FeedControl", "Breakthrough"])
def test_every_algorithm_has_an_entry_for_the_newest_task(task):
    eid = env_id(task)
    for algo in hps.TASK_ALGORITHMS[task]:
        hp = hps.load(algo, eid)
        assert {"n_envs", "n_timesteps", "policy"} <= set(hp), (algo, hp)
        kwargs = hps.model_kwargs(hp, num_actions=2)
        assert not set(kwargs) & set(hps.ENV_KEYS)
        if "policy_kwargs" in kwargs:
            assert isinstance(kwargs["policy_kwargs"], dict)
        # SB3's defaults: the same environment and budget, no algorithm argument.
        assert hps.load(algo, eid, "sb3-defaults") == {k: v for k, v in hp.items() if k in hps.ENV_KEYS}
        assert hps.name_of(algo, eid, "zoo") in ("zoo-tuned", "zoo-untuned")
        hps.algorithm_class(algo)


def test_the_ppo_entry_is_the_train_commands_ppo(monkeypatch):
    # One source of truth for the numbers: the YAML's FeedControl PPO is what `train --backend sb3` builds.
    import stable_baselines3
    from osteodrill.train import sb3

    captured = {}

    class Env:
        num_envs = 64

    monkeypatch.setattr(stable_baselines3, "PPO", lambda policy, env, **kwargs: captured.update(kwargs))
    sb3.ppo(Env(), seed=0, log_dir=None)
    for k, v in hps.model_kwargs(hps.load("ppo", env_id("FeedControl"))).items():
        assert captured[k] == v, k


# ---------------------------------------------------------------- the runner


@pytest.mark.slow
def test_a_row_is_trained_once_and_skipped_when_it_is_in_the_file(tmp_path, server):
    results = tmp_path / "results.jsonl"
    (row,) = _run("FeedControl", ["ppo"], [0], results, server, curve_points=1, curve_episodes=2)
    assert row["env_id"] == env_id("FeedControl") and row["algo"] == "ppo" and row["seed"] == 0
    assert row["library"] == "stable-baselines3" and row["library_version"] == __import__("stable_baselines3").__version__
    assert row["hyperparams"].startswith("zoo-untuned+") and row["timesteps"] == STEPS and row["env_steps"] >= STEPS
    assert row["finished"] and row["wall_s"] > 0 and row["machine"]["cpu_count"] >= 1 and row["machine"]["torch_threads"] == 1
    assert set(row["metrics"]["per_site"]) == set(runner.SITES)
    assert row["metrics"]["success_rate"] == pytest.approx(np.mean([s["success_rate"] for s in row["metrics"]["per_site"].values()]))
    assert len(row["curve"]) == 1 and row["curve"][0]["steps"] >= STEPS
    before = results.read_text()
    assert _run("FeedControl", ["ppo"], [0], results, server) == []
    assert results.read_text() == before
    # Another seed is another row; the file keeps both, one line each.
    _run("FeedControl", ["ppo"], [0, 1], results, server)
    assert [r["seed"] for r in runner.read(results)] == [0, 1]
    # The same seed on the same machine trains the same policy: the same held-out numbers.
    (again,) = _run("FeedControl", ["ppo"], [0], tmp_path / "again.jsonl", server, curve_points=1, curve_episodes=2)
    assert again["metrics"] == row["metrics"] and again["env_steps"] == row["env_steps"]
    assert [{k: v for k, v in p.items() if k != "wall_s"} for p in again["curve"]] == [
        {k: v for k, v in p.items() if k != "wall_s"} for p in row["curve"]
    ]


def test_a_torn_last_line_is_left_out_and_the_next_row_starts_a_new_line(tmp_path):
    results = tmp_path / "results.jsonl"
    runner.append(results, {"a": 1})
    with open(results, "a") as f:
        f.write('{"b": ')
    assert runner.read(results) == [{"a": 1}]
    runner.append(results, {"c": 3})
    assert runner.read(results) == [{"a": 1}, {"c": 3}]


def test_seeds_and_algorithm_names():
    assert runner.parse_seeds("0-4") == [0, 1, 2, 3, 4]
    assert runner.parse_seeds("0-2,9,2") == [0, 1, 2, 9]
    with pytest.raises(ValueError, match="backwards"):
        runner.parse_seeds("4-2")
    assert runner.expand_algos("Breakthrough", ["learned"]) == [*hps.TASK_ALGORITHMS["Breakthrough"], "torchppo"]
    assert "kalman" in runner.expand_algos("Breakthrough", ["references"])
    with pytest.raises(ValueError, match="FeedControl runs"):
        runner.expand_algos("FeedControl", ["dqn"])


@pytest.mark.slow
@pytest.mark.parametrize("task", ["FeedControl", "Breakthrough"])
def test_every_algorithm_runs_and_appends_a_row(tmp_path, server, task):
    results = tmp_path / "results.jsonl"
    algos = list(runner.learned(task))
    rows = _run(task, algos, [0], results, server)
    assert [r["algo"] for r in rows] == algos
    assert [r["algo"] for r in runner.read(results)] == algos
    for r in rows:
        assert r["env_steps"] >= STEPS
        if r["algo"] in runner.OWN:
            assert r["library"] == "osteodrill" and r["hyperparams"].startswith("osteodrill-defaults+")
        else:
            assert r["library_version"] == hps.library_version(r["algo"])[1]
        if task == "Breakthrough":
            for latency in ("0.01", "0.2"):
                m = r["metrics"][latency]
                assert 0 <= m["detection_rate"] <= 1 and 0 <= m["false_alarm_rate"] <= 1 and m["score"] <= 0
    assert _run(task, algos, [0], results, server) == []


def test_the_references_are_evaluated_once_unless_random(tmp_path, server):
    results = tmp_path / "results.jsonl"
    rows = _run("Breakthrough", ["random", "kalman"], [0, 1], results, server)
    assert [(r["algo"], r["seed"]) for r in rows] == [("random", 0), ("random", 1), ("kalman", 0)]
    assert all(r["kind"] == "reference" and r["timesteps"] == 0 and r["library"] == "osteodrill" for r in rows)
    # A random policy that stops at every other step alarms before any breakthrough.
    assert rows[0]["metrics"]["0.01"]["false_alarm_rate"] == 1.0
    # The classic detector's numbers are the benchmark's on the tables' held-out bones.
    from osteodrill.eval.detectors import benchmark
    from osteodrill.eval.tables import HELD_OUT_SEED

    b = benchmark(["kalman"], episodes=EPISODES["Breakthrough"], seed=HELD_OUT_SEED, stop_latency_s=0.01, server=server)
    assert rows[2]["metrics"]["0.01"]["detection_rate"] == b.summary["kalman"]["detection_rate"]
    # Other held-out bones (the benchmark(seed=0)) are another row, beside the first.
    (other,) = _run("Breakthrough", ["kalman"], [0], results, server, eval_seed=0)
    b0 = benchmark(["kalman"], episodes=EPISODES["Breakthrough"], seed=0, stop_latency_s=0.01, server=server)
    assert other["eval"]["held_out_seed"] == 0
    assert other["metrics"]["0.01"]["overshoot_mean_mm"] == b0.summary["kalman"]["overshoot_mean_mm"]
    assert other["metrics"]["0.01"]["overshoot_mean_mm"] != rows[2]["metrics"]["0.01"]["overshoot_mean_mm"]
    assert _run("Breakthrough", ["kalman"], [0], results, server, eval_seed=0) == []


def test_keep_best_evaluates_the_best_validation_points_weights(tmp_path, server):
    from osteodrill.train.curves import score

    results = tmp_path / "r.jsonl"
    (last,) = _run("Breakthrough", ["ppo"], [0], results, server, curve_points=4, curve_episodes=5)
    (best,) = _run("Breakthrough", ["ppo"], [0], results, server, curve_points=4, curve_episodes=5, keep="best")
    assert last["kept"] == {"weights": "last", "at_steps": last["env_steps"]}
    assert best["hyperparams"] == last["hyperparams"] + "+keep=best"

    # The curve is the same run's (same seed); the kept point is its first with the highest score.
    def points(row):
        # As text: an overshoot no episode had is NaN, and NaN != NaN.
        return json.dumps([{k: v for k, v in p.items() if k != "wall_s"} for p in row["curve"]], sort_keys=True)

    assert points(best) == points(last)
    scores = [score("Breakthrough", p) for p in best["curve"]]
    assert best["kept"] == {"weights": "best", "at_steps": int(best["curve"][scores.index(max(scores))]["steps"])}
    with pytest.raises(ValueError, match="--curve-points"):
        _run("Breakthrough", ["ppo"], [1], results, server, keep="best")
    # The project's own torch PPO keeps its best point too.
    (torch_last,) = _run("Breakthrough", ["torchppo"], [0], results, server, curve_points=4, curve_episodes=5)
    (torch_best,) = _run("Breakthrough", ["torchppo"], [0], results, server, curve_points=4, curve_episodes=5, keep="best")
    assert torch_best["hyperparams"] == torch_last["hyperparams"] + "+keep=best"
    scores = [score("Breakthrough", p) for p in torch_best["curve"]]
    assert torch_best["kept"] == {"weights": "best", "at_steps": int(torch_best["curve"][scores.index(max(scores))]["steps"])}
    assert torch_last["kept"] == {"weights": "last", "at_steps": torch_last["env_steps"]}


def test_a_runs_own_server_keeps_idle_sessions_for_a_day():
    # The default lease (600 s) reaped a training session while a curve point evaluated on a
    # loaded machine, and the run was lost.
    from osteodrill import Client

    with runner.own_server(threads=1) as srv:
        lease = Client(srv.address, server=srv).server_info().limits.session_lease_s
    assert lease == 86_400.0 == runner.RUN_LEASE_S


def test_the_command_line_runs_a_reference_and_reports(tmp_path):
    results, page = tmp_path / "r.jsonl", tmp_path / "b.md"
    cmd = [sys.executable, "-m", "osteodrill", "baselines"]
    r = subprocess.run(
        [*cmd, "run", "--task", "Breakthrough", "--algo", "kalman", "--eval-episodes", "10", "--results", str(results), "--quiet"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    assert [json.loads(line)["algo"] for line in results.read_text().splitlines()] == ["kalman"]
    r = subprocess.run(
        [*cmd, "report", "--results", str(results), "--out", str(page), "--no-figures"], capture_output=True, text=True, timeout=600
    )
    assert r.returncode == 0, r.stderr
    assert "| kalman |" in page.read_text()
    r = subprocess.run(
        [*cmd, "run", "--task", "FeedControl", "--algo", "dqn", "--results", str(results)], capture_output=True, text=True, timeout=600
    )
    assert r.returncode == 2 and "FeedControl runs ppo, a2c, sac, td3, tqc" in r.stderr


# ---------------------------------------------------------------- Minari datasets


@pytest.mark.parametrize(("task", "policy", "episodes"), [("FeedControl", "random", 2), ("Breakthrough", "kalman", 1)])
def test_a_dataset_round_trips_through_minari_and_replays_bit_for_bit(tmp_path, monkeypatch, task, policy, episodes):
    minari = pytest.importorskip("minari", reason="the datasets need the baselines extra")
    pytest.importorskip("jax", reason="Minari's writer needs jax (minari[create])")
    # A relative root, as the commands' default out/datasets is: Minari's recorder needs it made absolute.
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MINARI_DATASETS_PATH", "elsewhere")  # restored after the test; out wins over it
    seed = 7
    _, summary = runner.write_dataset(task, policy, episodes, seed=seed, out="datasets")
    assert os.environ["MINARI_DATASETS_PATH"] == str(tmp_path / "datasets")
    ds = minari.load_dataset(summary["dataset_id"])
    assert summary["dataset_id"] == f"{env_id(task)}/{policy}-v0"
    assert ds.total_episodes == episodes == summary["episodes"]
    env = ds.recover_environment()
    assert env.spec.id == env_id(task)
    if policy == "kalman":
        # The server's detector is part of the recorded env: the recovered env has it too.
        assert env.spec.kwargs["detector"] == {"kind": "kalman"}
    lengths = []
    for k, ep in enumerate(ds.iterate_episodes()):
        obs, _ = env.reset(seed=seed + k)
        seen = [obs]
        for a in ep.actions:
            obs, _, terminated, truncated, _ = env.step(a)
            seen.append(obs)
        assert terminated or truncated
        np.testing.assert_array_equal(np.array(seen), ep.observations)
        assert ep.observations.dtype == np.float32 and len(ep.infos["depth_m"]) == len(ep.actions) + 1
        lengths.append(len(ep.actions))
    assert ds.total_steps == sum(lengths) == summary["steps"]
    env.close()
    # The same id again is refused before anything is recorded, and the dataset is left as it was.
    with pytest.raises(FileExistsError, match="already"):
        runner.write_dataset(task, policy, episodes, seed=seed, out="datasets")
    assert minari.load_dataset(summary["dataset_id"]).total_steps == summary["steps"]


@pytest.mark.slow
def test_a_study_scores_on_validation_bones_and_resumes(tmp_path, server):
    pytest.importorskip("optuna", reason="tuning needs the baselines extra")
    from osteodrill.train.baselines import tune

    storage = tmp_path / "study.log"
    kw = dict(seed=0, episodes=2, server=server, overrides=TINY["a2c"], say=lambda _: None)
    best = tune.tune("FeedControl", "a2c", 2, 256, storage, **kw)
    assert best["trials"] == 2 and set(best["params"]) == {name for name, _ in tune.SPACES["a2c"]}
    assert 0.0 <= best["value"] <= 1.0
    # The entry is the shipped one with the best draws: what the shipped file would get.
    assert best["entry"]["n_envs"] == TINY["a2c"]["n_envs"] and best["entry"]["n_steps"] == best["params"]["n_steps"]
    assert yaml_load(tune.as_yaml(env_id("FeedControl"), best["entry"]))[env_id("FeedControl")] == best["entry"]
    # The journal keeps the trials: asking for two again runs none.
    assert tune.tune("FeedControl", "a2c", 2, 256, storage, **kw)["trials"] == 2


def yaml_load(text):
    import yaml

    return yaml.safe_load(text)


#: rl-zoo3's own overrides (``--hyperparams``) that make each file's run a few seconds.
ZOO_TINY = {
    "ppo": "n_envs:2 n_steps:64 batch_size:64",
    "ppo_lstm": "n_envs:2 n_steps:64 batch_size:64",
    "a2c": "n_envs:2",
    **{a: "n_envs:2 learning_starts:64 batch_size:32" for a in ("sac", "td3", "tqc", "dqn", "qrdqn")},
}


@pytest.mark.slow
@pytest.mark.parametrize(
    ("algo", "task"),
    [(a, t) for t in ("FeedControl", "Breakthrough") for a in hps.TASK_ALGORITHMS[t] if t == "FeedControl" or a in ("dqn", "recurrentppo")],
)
def test_rl_zoo3_trains_from_the_shipped_file(tmp_path, algo, task):
    pytest.importorskip("rl_zoo3", reason="the zoo is in the baselines extra")
    zoo = hps.ALGORITHMS[algo][3]
    r = subprocess.run(
        [sys.executable, "-m", "rl_zoo3.train", "--algo", zoo, "--env", env_id(task), "--gym-packages", "osteodrill"]
        + ["--conf-file", str(hps.path(algo)), "-n", "128", "--eval-freq", "-1", "-f", str(tmp_path), "--seed", "0"]
        + ["--hyperparams", *ZOO_TINY[zoo].split()],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    # The zoo read the shipped entry (its wrapper and site preset too), not its defaults.
    assert "Using 'default' hyperparameters" not in r.stdout
    if task == "FeedControl":
        assert "osteodrill.train.sb3.ScaleObservation" in r.stdout and "'site': 'mixed'" in r.stdout
    assert list(tmp_path.glob(f"{zoo}/*/{env_id(task).replace('/', '-')}.zip"))
