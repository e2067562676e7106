"""Same seed, same bits: twice on one server, and across servers with different thread counts."""

import gymnasium
import numpy as np
import osteodrill


def trajectory(server, seed=17, n=16, steps=120):
    envs = gymnasium.make_vec(
        "osteodrill/FeedControl-v3", num_envs=n, server=server, autoreset_mode=gymnasium.vector.AutoresetMode.SAME_STEP
    )
    envs.reset(seed=seed)
    rng = np.random.default_rng(0)
    out = []
    for _ in range(steps):
        a = rng.uniform(-0.5, 0.2, size=(n, 2)).astype(np.float32)
        obs, reward, term, trunc, info = envs.step(a)
        out.append(np.concatenate([obs.ravel(), reward, info["depth_m"].astype(np.float32)]))
    envs.close()
    return np.stack(out)


def test_same_seed_twice(server):
    np.testing.assert_array_equal(trajectory(server), trajectory(server))


def test_different_seeds_differ(server):
    assert not np.array_equal(trajectory(server, seed=1), trajectory(server, seed=2))


def test_one_and_two_threads_agree():
    with osteodrill.Server(threads=1) as one, osteodrill.Server(threads=2) as two:
        np.testing.assert_array_equal(trajectory(one), trajectory(two))
