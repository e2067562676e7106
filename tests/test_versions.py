"""Task versions stay runnable side by side (docs/reference/versions.md): every version the
client registers is one the server runs, with its own behaviour; a retired one is refused
with its reason."""

import gymnasium
import numpy as np
import osteodrill
import pytest
from osteodrill.envs.gym import RUNNABLE_VERSIONS, TASK_VERSIONS

IDS = [f"osteodrill/{task}-v{v}" for task, versions in RUNNABLE_VERSIONS.items() for v in versions]


def test_the_client_registers_what_the_server_runs(client):
    served = list(client.server_info().task_versions)
    assert served == [f"{task}-v{v}" for task, versions in RUNNABLE_VERSIONS.items() for v in versions]
    # The newest of each is the one a bare task name makes.
    assert {task: versions[-1] for task, versions in RUNNABLE_VERSIONS.items()} == TASK_VERSIONS
    for id_ in IDS:
        assert id_ in gymnasium.registry


@pytest.mark.parametrize("env_id", IDS)
def test_each_registered_version_makes_its_own_version(server, env_id):
    version = int(env_id.rsplit("-v", 1)[1])
    env = gymnasium.make(env_id, server=server)
    try:
        assert env.unwrapped.spec_proto.version == version
        obs, _ = env.reset(seed=3)
        assert env.observation_space.contains(obs)
    finally:
        env.close()
    envs = gymnasium.make_vec(env_id, num_envs=2, server=server)
    try:
        assert envs.spec_proto.version == version
    finally:
        envs.close()


def test_a_retired_version_is_refused_with_its_reason(server):
    with pytest.raises(
        osteodrill.InvalidArgumentError,
        match=r"task: FeedControl-v1 is retired: .*release 0\.1\.0.*runnable: FeedControl-v2, FeedControl-v3",
    ):
        osteodrill.OsteodrillEnv("FeedControl-v1", server=server)
    with pytest.raises(osteodrill.InvalidArgumentError, match=r"Breakthrough-v9 does not exist"):
        osteodrill.OsteodrillVectorEnv("Breakthrough-v9", num_envs=1, server=server)
    for bad in ("FeedControl-vX", "Drill"):
        with pytest.raises(osteodrill.InvalidArgumentError, match=r"task: unknown task"):
            osteodrill.OsteodrillEnv(bad, server=server, max_episode_steps=10)


def _hand_alone(env_id: str, server, steps: int = 500):
    """Observations of 16 pedicles drilled by the hand alone (the agent never stops), seed 11."""
    envs = gymnasium.make_vec(env_id, num_envs=16, server=server, bone={"site": "pedicle"}, breakthrough={"time_limit_s": 10.0})
    try:
        obs, _ = envs.reset(seed=11)
        out = [obs]
        for _ in range(steps):
            obs, *_ = envs.step(np.zeros(16, dtype=np.int64))
            out.append(obs)
        return np.stack(out), envs.unwrapped.spec_proto
    finally:
        envs.close()


def test_breakthrough_v4_and_v5_drill_the_same_bones_and_count_their_far_walls_differently(server):
    # v5 changed only the hard-layer count (a layer standing out from what it follows counts):
    # the physics, hands and bones are v4's, so the sensor window is the same to the bit, and
    # the count differs on some pedicle (v4 missed the far wall on about a fifth of them).
    v4, spec = _hand_alone("osteodrill/Breakthrough-v4", server)
    v5, _ = _hand_alone("osteodrill/Breakthrough-v5", server)
    names = [f.name for f in spec.observation.box.fields]
    window, layers = len(names) - 21, names.index("hard_layers")
    np.testing.assert_array_equal(v4[..., :window], v5[..., :window])
    assert (v4[..., layers] != v5[..., layers]).any()
    assert v5[-1, :, layers].sum() >= v4[-1, :, layers].sum()


def test_an_older_versions_snapshot_restores_as_itself_and_not_into_another(server):
    envs = gymnasium.make_vec("osteodrill/Breakthrough-v4", num_envs=2, server=server)
    newest = gymnasium.make_vec("osteodrill/Breakthrough-v5", num_envs=2, server=server)
    try:
        envs.reset(seed=5)
        newest.reset(seed=5)
        act = np.zeros(2, dtype=np.int64)
        for _ in range(200):
            envs.step(act)
        state = envs.get_state()
        after = [envs.step(act)[0] for _ in range(100)]
        envs.set_state(state)
        again = [envs.step(act)[0] for _ in range(100)]
        np.testing.assert_array_equal(np.stack(after), np.stack(again))
        with pytest.raises(osteodrill.InvalidArgumentError, match="state"):
            newest.set_state(state)
    finally:
        envs.close()
        newest.close()
