"""The configuration tables an env takes as keywords are the server's
(``GetServerInfoResponse.config_tables``), not a copy: every top-level table it lists works
as a keyword of every task, and an unknown keyword is a ``TypeError`` naming it and listing
the server's tables."""

from __future__ import annotations

import re

import gymnasium
import numpy as np
import osteodrill
import pytest
from osteodrill.envs import gym as envs_gym
from osteodrill.envs.gym import CONFIG_TABLES, TASK_VERSIONS, config_tables, env_id
from osteodrill.v1 import osteodrill_pb2 as pb

tomllib = pytest.importorskip("tomllib")


def test_the_server_lists_its_top_level_tables(client):
    listed = [t.name for t in client.server_info().config_tables]
    tables = config_tables(client)
    assert list(tables) == [name for name in listed if "." not in name]
    for known in ("timing", "finger", "sensors", "bone", "detector", "feed_control", "breakthrough"):
        assert known in tables, known
    assert "sensors.thrust_n" in listed and "sensors.thrust_n" not in tables  # a sub-table: a field of its table
    # The fallback (merge_config without a server's list, a server that lists none) is this release's list.
    assert tables == CONFIG_TABLES


def test_a_server_that_lists_no_tables_gets_the_fallback():
    class Quiet:
        def server_info(self):
            return pb.GetServerInfoResponse()

    assert config_tables(Quiet()) == CONFIG_TABLES  # type: ignore[arg-type]


def _defaults(server, id_: str) -> dict:
    env = gymnasium.make(id_, server=server)
    try:
        return tomllib.loads(env.unwrapped.session.config_toml)
    finally:
        env.close()


@pytest.mark.parametrize("task", sorted(TASK_VERSIONS))
def test_every_table_the_server_lists_is_a_keyword(server, client, task):
    id_ = env_id(task)
    defaults = _defaults(server, id_)
    for table in config_tables(client):
        assert table in defaults, f"[{table}] is listed but the session's configuration has no such table"
        # Its first field with a value of its own (not a sub-table), at its default.
        field, value = next((k, v) for k, v in defaults[table].items() if not isinstance(v, dict))
        env = gymnasium.make(id_, server=server, **{table: {field: value}})
        try:
            env.reset(seed=0)
            env.step(env.action_space.sample())
            assert tomllib.loads(env.unwrapped.session.config_toml)[table][field] == value, (table, field)
        finally:
            env.close()


def test_finger_is_a_keyword_of_every_env_class(server):
    pytest.importorskip("stable_baselines3")
    from osteodrill.envs.sb3 import OsteodrillVecEnv

    finger = {"torque_jnd": 0.2}
    for env in (
        gymnasium.make("osteodrill/FeedControl-v3", server=server, finger=finger),
        gymnasium.make_vec("osteodrill/FeedControl-v3", num_envs=2, server=server, finger=finger),
        OsteodrillVecEnv("FeedControl", num_envs=2, server=server, finger=finger),
    ):
        try:
            assert tomllib.loads(env.unwrapped.session.config_toml)["finger"]["torque_jnd"] == 0.2
        finally:
            env.close()


def test_an_unknown_keyword_names_itself_and_lists_the_servers_tables(server, client):
    pytest.importorskip("stable_baselines3")
    from osteodrill.envs.sb3 import OsteodrillVecEnv

    listed = re.escape(str(list(config_tables(client))))
    makers = {
        "OsteodrillEnv": lambda **kw: gymnasium.make("osteodrill/FeedControl-v3", server=server, **kw),
        "OsteodrillVectorEnv": lambda **kw: gymnasium.make_vec("osteodrill/FeedControl-v3", num_envs=2, server=server, **kw),
        "OsteodrillVecEnv": lambda **kw: OsteodrillVecEnv("FeedControl", num_envs=2, server=server, **kw),
    }
    for owner, make in makers.items():
        with pytest.raises(
            TypeError,
            match=rf"{owner}\.__init__\(\) got an unexpected keyword argument 'fingr'; the configuration tables it takes as keywords are {listed}",
        ):
            make(fingr={"torque_jnd": 0.2})


def test_the_keywords_are_checked_against_what_the_server_says(server, monkeypatch):
    # Were the server to list only [bone], finger= would be refused: the list is its answer.
    asked = []

    def only_bone(client):
        asked.append(client.address)
        return ("bone",)

    monkeypatch.setattr(envs_gym, "config_tables", only_bone)
    with pytest.raises(
        TypeError, match=r"unexpected keyword argument 'finger'; the configuration tables it takes as keywords are \['bone'\]"
    ):
        osteodrill.OsteodrillEnv(server=server, finger={"torque_jnd": 0.2})
    assert asked == [server.address]
    env = osteodrill.OsteodrillVectorEnv(num_envs=1, server=server, bone={"randomize": False})
    try:
        env.reset(seed=0)
        env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    finally:
        env.close()
    # No keywords to check: the server is not asked.
    asked.clear()
    osteodrill.OsteodrillEnv(server=server).close()
    assert asked == []
