"""Infos are decoded when read: what a step hands out equals eager decoding, field for field,
and a step whose infos are never read decodes none of them."""

from __future__ import annotations

import copy
import pickle

import gymnasium
import numpy as np
import osteodrill.core.results
import osteodrill.core.session
import pytest
from osteodrill.core.codecs import decode
from osteodrill.core.results import LazyInfo
from osteodrill.envs.gym import _info_dict, _with_masks


@pytest.fixture
def counted(monkeypatch):
    """Counts calls of the info decoder (``decode`` as the session module looks it up)."""
    calls = []

    def counting(t, writable=False):
        calls.append(t)
        return decode(t, writable)

    monkeypatch.setattr(osteodrill.core.session, "decode", counting)
    return calls


def step_message(client, task="Breakthrough", n=3):
    s = client.create_session(task, n, autoreset_mode="same_step")
    s.reset(seed=2)
    a = np.zeros(s.action_shape, dtype=np.float32)
    for _ in range(5):
        s.step(a)
    return s, client.call("Step", s._request(a))


@pytest.mark.parametrize("task", ["FeedControl", "Breakthrough"])
def test_lazy_infos_equal_eager_decoding_for_every_field(client, task, counted):
    s, r = step_message(client, task)
    eager = {k: decode(r.info[k]) for k in s.info_names}
    counted.clear()
    info = s._result(r).info
    assert isinstance(info, dict) and counted == []
    assert list(info) == s.info_names and len(info) == len(eager) and "depth_m" in info and "nope" not in info
    for k, v in eager.items():
        assert info[k].dtype == v.dtype and info[k].shape == v.shape and info[k].tobytes() == v.tobytes(), k
    assert len(counted) == len(eager)
    # Per env, as Python scalars of the eager types.
    one = _info_dict(info, 1)
    assert one == {k: v[1].item() for k, v in eager.items()}
    assert all(type(one[k]) is type(v[1].item()) for k, v in eager.items())
    # A vector env's, with Gymnasium's masks: the fields, then a mask per field, in a plain
    # dict (TorchRL's pytree takes a dict subclass for a leaf).
    mask = np.array([True, False, True])
    masked = _with_masks(info, mask)
    assert type(masked) is dict and list(masked) == s.info_names + ["_" + k for k in s.info_names]
    assert all(masked["_" + k] is mask and masked[k] is info[k] for k in s.info_names)


def test_a_field_is_decoded_once_and_only_when_read(client, counted):
    s, r = step_message(client)
    counted.clear()
    info = s._result(r).info
    assert info.pending() == s.info_names
    one = _info_dict(info, 0)
    "depth_m" in one, len(one), list(one.keys())
    assert counted == []
    depth = one["depth_m"]
    assert depth == info["depth_m"][0]
    assert len(counted) == 1 and info.pending() == [k for k in s.info_names if k != "depth_m"]
    info.get("layer"), info.get("absent")
    assert len(counted) == 2
    # Whatever hands out every value decodes the rest, once.
    assert set(dict(info)) == set(s.info_names)
    assert len(counted) == len(s.info_names) and info.pending() == []


def test_copies_merges_and_pickles_see_decoded_values(client):
    s, r = step_message(client)
    for hand_out in (
        dict,
        lambda i: {**i},
        copy.copy,
        copy.deepcopy,
        lambda i: pickle.loads(pickle.dumps(i)),
        lambda i: i.copy(),
        lambda i: i | {},
        lambda i: {} | i,
        lambda i: dict(i.items()),
    ):
        got = hand_out(s._result(r).info)
        assert not any(isinstance(v, osteodrill.core.results._Pending) for v in got.values())
        assert got["depth_m"].tobytes() == decode(r.info["depth_m"]).tobytes()
    info = s._result(r).info
    assert "not decoded" not in repr(info)
    # Written to like a dict (wrappers add their keys).
    info["episode"] = {"r": 1.0}
    assert list(info)[-1] == "episode" and info.pop("episode") == {"r": 1.0}
    assert info.setdefault("layer", None) is info["layer"]
    assert isinstance(LazyInfo(), dict) and LazyInfo() == {}


def test_gymnasium_envs_hand_out_lazy_infos_that_check_env_accepts(server):
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make("osteodrill/Breakthrough-v5", server=server)
    check_env(env.unwrapped)
    obs, info = env.reset(seed=0)
    _, _, _, _, info = env.step(0)
    assert isinstance(info, LazyInfo) and isinstance(info["injury"], bool)
    env.close()


@pytest.mark.parametrize("task", ["FeedControl", "Breakthrough"])
def test_step_one_is_env_0_of_step(client, task, counted):
    # Two one-env sessions of one seed, one stepped by step(), one by step_one() (what
    # Env.step uses), through episode ends (same-step autoreset, short episodes).
    config = {"feed_control": {"time_limit_s": 0.2}, "breakthrough": {"time_limit_s": 0.2}}
    a, b = (client.create_session(task, 1, seed=3, autoreset_mode="same_step", config=config) for _ in range(2))
    a.reset(seed=3), b.reset(seed=3)
    ended = 0
    for t in range(60):
        action = np.full(a.action_shape, (t % 2) if task == "Breakthrough" else -0.25, dtype=np.float32)
        r = a.step(action)
        counted.clear()
        obs, reward, term, trunc, info = b.step_one(action)
        assert counted == []  # nothing decoded yet
        assert obs.tobytes() == r.obs[0].tobytes() and obs.flags.writeable
        assert (type(reward), type(term), type(trunc)) == (float, bool, bool)
        assert (reward, term, trunc) == (float(r.reward[0]), bool(r.terminated[0]), bool(r.truncated[0]))
        assert info == _info_dict(r.info, 0) and list(info) == a.info_names
        ended += term or trunc
    assert ended >= 2
    with pytest.raises(ValueError, match="one env"):
        client.create_session(task, 2).step_one(np.zeros(2))
