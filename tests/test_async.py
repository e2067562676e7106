"""Pipelined stepping (``batch_size``, EnvPool's send/recv): per-env trajectories equal the
synchronous env's bit for bit whatever order the groups go and come in; env_id checks."""

import gymnasium
import numpy as np
import osteodrill
import pytest
from gymnasium.vector import AutoresetMode

N, K = 8, 2  # four groups of two
STEPS = 40  # per env; the 25-step time limit makes every env autoreset at least once


def make(server, batch_size=None, mode=AutoresetMode.SAME_STEP, **kw):
    return gymnasium.make_vec(
        "osteodrill/FeedControl-v3",
        num_envs=N,
        batch_size=batch_size,
        server=server,
        autoreset_mode=mode,
        max_episode_steps=25,
        seed=11,
        **kw,
    )


def action(env_ids, t):
    """Each env's action at its step t: differs per env and step, the same in any batching."""
    env_ids = np.asarray(env_ids)
    return np.stack([-0.6 + 0.1 * np.sin(env_ids + 0.3 * t), 0.05 * np.cos(2.0 * env_ids + t)], axis=1).astype(np.float32)


def rows(out, i, keep_final=True):
    """Env row i of a step tuple, as comparable bytes (the final_obs/final_info of a SAME_STEP step too)."""
    obs, reward, term, trunc, info = out
    row = {"obs": obs[i].tobytes(), "reward": reward[i].tobytes(), "terminated": bool(term[i]), "truncated": bool(trunc[i])}
    row |= {k: np.asarray(v[i]).tobytes() for k, v in info.items() if not k.startswith(("_", "final", "env_id"))}
    if keep_final and info.get("_final_obs") is not None and info["_final_obs"][i]:
        row["final_obs"] = info["final_obs"][i].tobytes()
    return row


def synchronous(server, mode, seed=None):
    envs = make(server, mode=mode)
    first = envs.reset(seed=seed)
    trace = {i: [] for i in range(N)}
    for t in range(STEPS):
        out = envs.step(action(np.arange(N), t))
        for i in range(N):
            trace[i].append(rows(out, i))
    envs.close()
    return first, trace


@pytest.mark.parametrize("mode", [AutoresetMode.SAME_STEP, AutoresetMode.NEXT_STEP])
def test_per_env_trajectories_equal_synchronous_in_any_order(server, mode):
    (obs0, info0), expected = synchronous(server, mode)
    assert sum(r["truncated"] for r in expected[0]) >= 1  # the comparison crosses an autoreset
    envs = make(server, K, mode)
    obs, info = envs.reset()
    assert obs.tobytes() == obs0.tobytes() and info["depth_m"].tobytes() == info0["depth_m"].tobytes()
    rng = np.random.default_rng(0)
    t = np.zeros(N, dtype=int)
    got = {i: [] for i in range(N)}
    # Groups are sent in a shuffled order, some held back for a while, several at once or alone.
    held = list(rng.permutation(N // K))
    seen_orders = set()
    while held or envs.unwrapped._groups.in_flight():
        while held and (not envs.unwrapped._groups.in_flight() or rng.random() < 0.5):
            take = held[: rng.integers(1, len(held) + 1)]
            held = held[len(take) :]
            ids = np.concatenate([np.arange(g * K, g * K + K) for g in take])
            ids = ids[::-1] if rng.random() < 0.5 else ids  # rows in any order
            envs.send(action(ids, t[ids]), ids)
        out = envs.recv()
        ids = out[4]["env_id"]
        g = int(ids[0]) // K
        seen_orders.add(g)
        np.testing.assert_array_equal(ids, np.arange(g * K, g * K + K))
        assert out[0].shape == (K, 22) and out[4]["_env_id"].all()
        for j, i in enumerate(ids):
            got[i].append(rows(out, j))
        t[ids] += 1
        if t[ids[0]] < STEPS:
            held.insert(int(rng.integers(0, len(held) + 1)), g)
    assert got == expected
    envs.close()


def test_per_env_seeds_and_async_reset_equal_synchronous(server):
    seeds = [100 + 7 * i for i in range(N)]
    (obs0, _), expected = synchronous(server, AutoresetMode.SAME_STEP, seed=seeds)
    envs = make(server, K)
    envs.async_reset(seed=seeds)
    first = [envs.recv() for _ in range(N // K)]
    for obs, reward, term, trunc, info in first:
        ids = info["env_id"]
        assert obs.tobytes() == obs0[ids].tobytes() and not reward.any() and not term.any() and not trunc.any()
    # The synchronous step of a pipelined env is the synchronous env's step.
    for t in range(STEPS):
        out = envs.step(action(np.arange(N), t))
        assert [rows(out, i) for i in range(N)] == [expected[i][t] for i in range(N)]
    envs.close()


def test_disabled_autoreset_and_masked_reset_equal_synchronous(server):
    sync, pipe = make(server, mode=AutoresetMode.DISABLED), make(server, K, AutoresetMode.DISABLED)
    still = np.zeros((N, 2), np.float32)  # no episode ends (stepping an ended one is refused)
    mask = np.array([True, False, False, False, True, True, False, True])
    outs = []
    for envs in (sync, pipe):
        envs.reset(seed=3)
        for _ in range(5):
            envs.step(still)
        obs, _ = envs.reset(seed=list(range(50, 50 + N)), options={"reset_mask": mask})
        steps = [envs.step(still) for _ in range(5)]
        outs.append([obs.tobytes()] + [rows(out, i) for out in steps for i in range(N)])
        envs.close()
    assert outs[0] == outs[1]


@pytest.mark.parametrize(
    "env_id, why",
    [
        ([0, 1, 8, 9], "are not envs"),
        ([-1, 0], "are not envs"),
        ([0, 0], "more than once"),
        ([0], "partly given"),
        ([0, 1, 2], "partly given"),
        (np.array([0.0, 1.0]), "1-D array of env indices"),
        ([[0, 1]], "1-D array of env indices"),
        ([2, 3], "already in flight"),
    ],
)
def test_bad_env_id_is_refused_and_loses_nothing(server, env_id, why):
    envs = make(server, K)
    envs.reset()
    envs.send(action([2, 3], 0), [2, 3])
    with pytest.raises(osteodrill.InvalidArgumentError, match=why) as e:
        envs.send(action(np.zeros(len(np.ravel(env_id)), int), 0), env_id)
    assert e.value.field == "env_id"
    with pytest.raises(osteodrill.InvalidArgumentError) as e:
        envs.send(np.zeros((3, 2), np.float32), [0, 1])
    assert e.value.field == "actions"
    # The group in flight is still there and stepped as it would have been; nothing else was sent.
    out = envs.recv()
    assert out[4]["env_id"].tolist() == [2, 3]
    with pytest.raises(gymnasium.error.NoAsyncCallError):
        envs.recv()
    envs.close()
    sync = make(server)
    sync.reset()
    expected = sync.step(action(np.arange(N), 0))
    assert [rows(out, j) for j in range(2)] == [rows(expected, i) for i in (2, 3)]
    sync.close()


def test_reset_and_step_wait_for_the_groups_in_flight(server):
    envs = make(server, K)
    envs.reset()
    envs.send(action(np.arange(N), 0))
    for call in (lambda: envs.reset(), lambda: envs.step(action(np.arange(N), 0)), lambda: envs.async_reset()):
        with pytest.raises(gymnasium.error.AlreadyPendingCallError, match="in flight"):
            call()
    assert sorted(int(envs.recv()[4]["env_id"][0]) for _ in range(N // K)) == [0, 2, 4, 6]
    envs.step(action(np.arange(N), 1))
    envs.close()


@pytest.mark.parametrize("batch_size", [3, 16, 0, -2])
def test_batch_size_must_divide_num_envs(server, batch_size):
    with pytest.raises(ValueError, match=f"batch_size = {batch_size} must divide num_envs = {N}"):
        make(server, batch_size)


def test_batch_size_refuses_streaming_and_rendering(server):
    for kw in ({"streaming": True}, {"render_mode": "rgb_array"}):
        with pytest.raises(ValueError, match="batch_size"):
            osteodrill.OsteodrillVectorEnv("FeedControl", num_envs=N, batch_size=K, server=server, **kw)


def test_groups_are_sessions_seeded_by_their_first_env(server):
    envs = make(server, K)
    assert envs.unwrapped.batch_size == K and len(envs.unwrapped.sessions) == N // K
    assert len({s.id for s in envs.unwrapped.sessions}) == N // K
    assert envs.unwrapped.session is envs.unwrapped.sessions[0]
    envs.close()
    # batch_size = num_envs is the synchronous env: one session, send/recv over it.
    one = make(server, N)
    one.reset()
    one.send(action(np.arange(N), 0))
    assert one.recv()[4]["env_id"].tolist() == list(range(N)) and len(one.unwrapped.sessions) == 1
    one.close()


def test_close_with_requests_in_flight(server):
    envs = make(server, K)
    envs.reset()
    envs.send(action(np.arange(N), 0))
    sessions = envs.unwrapped.sessions
    envs.close()
    # Every group's session is gone from the server, and the env stays closed.
    client = osteodrill.Client(server.address, server=server)
    for s in sessions:
        with pytest.raises(osteodrill.SessionNotFoundError):
            client.call("Step", s._request(action(np.arange(K), 0)))
    client.close()
    with pytest.raises(osteodrill.SessionClosedError):
        envs.unwrapped.send(action(np.arange(N), 0))
    # The server serves on.
    again = make(server, K)
    again.reset()
    again.step(action(np.arange(N), 0))
    again.close()
