"""Client-side pieces that need no server: configuration, spaces, tensors, error mapping."""

import grpc
import numpy as np
import pytest
import tomllib
from gymnasium import spaces
from osteodrill.core import errors
from osteodrill.core.codecs import config_toml, decode, encode_f32
from osteodrill.envs import merge_config, space_from_spec
from osteodrill.v1 import osteodrill_pb2 as pb


def test_tables_become_toml():
    doc = config_toml({"bone": {"site": "pedicle", "osteoporosis": (0.6, 0.9)}, "sensors": {"noise_scale": np.float64(2.0)}})
    assert tomllib.loads(doc) == {"bone": {"site": "pedicle", "osteoporosis": [0.6, 0.9]}, "sensors": {"noise_scale": 2.0}}
    assert config_toml(None) == ""
    assert config_toml("[slave]\ncurrent_limit_a = 8.0\n") == "[slave]\ncurrent_limit_a = 8.0\n"


def test_merge_config_keywords_and_time_limit():
    merged = merge_config("FeedControl", {"bone": {"site": "femur"}}, {"bone": {"randomize": False}, "sensors": {"noise_scale": 0.0}}, 500)
    assert merged["bone"] == {"site": "femur", "randomize": False}
    # 500 steps of the default 10 ms decision period.
    assert merged["feed_control"]["time_limit_s"] == pytest.approx(5.0)
    merged = merge_config("Breakthrough", None, {"timing": {"decision_period_s": 0.02}}, 100)
    assert merged["breakthrough"]["time_limit_s"] == pytest.approx(2.0)
    # An explicit time limit wins over the registration's max_episode_steps.
    merged = merge_config("FeedControl", None, {"feed_control": {"time_limit_s": 7.0}}, 3000)
    assert merged["feed_control"]["time_limit_s"] == 7.0
    with pytest.raises(TypeError, match="slav"):
        merge_config("FeedControl", None, {"slav": {}}, None)


def test_spaces_from_spec():
    box = pb.Space(box=pb.BoxSpace(shape=[2, 3], low=[-1.0] * 6, high=list(range(6)), dtype=pb.DATA_TYPE_FLOAT32))
    s = space_from_spec(box)
    assert isinstance(s, spaces.Box) and s.shape == (2, 3) and s.dtype == np.float32
    assert s.high[1, 2] == 5.0
    d = space_from_spec(pb.Space(discrete=pb.DiscreteSpace(n=2, names=["continue", "stop"])))
    assert isinstance(d, spaces.Discrete) and d.n == 2


def test_tensor_round_trip():
    a = np.arange(6, dtype=np.float32).reshape(2, 3)
    t = encode_f32(a)
    assert t.dtype == pb.DATA_TYPE_FLOAT32 and list(t.shape) == [2, 3]
    b = decode(t)
    np.testing.assert_array_equal(a, b)
    assert not b.flags.writeable  # a view of the message's bytes
    c = decode(t, writable=True)
    c[0, 0] = 7.0  # observations are decoded as writable copies
    assert b[0, 0] == 0.0
    flags = decode(pb.Tensor(dtype=pb.DATA_TYPE_BOOL, shape=[3], data=bytes([1, 0, 1])))
    assert flags.dtype == bool and flags.tolist() == [True, False, True]


class FakeRpcError(grpc.RpcError):
    def __init__(self, code, details):
        self._code, self._details = code, details

    def code(self):
        return self._code

    def details(self):
        return self._details


@pytest.mark.parametrize(
    "code,details,cls",
    [
        (grpc.StatusCode.INVALID_ARGUMENT, "actions: shape must be [4, 2], got [3, 2]", errors.InvalidArgumentError),
        (grpc.StatusCode.NOT_FOUND, 'session "ab" not found', errors.SessionNotFoundError),
        (grpc.StatusCode.RESOURCE_EXHAUSTED, "max_sessions: 64 sessions are open", errors.ResourceExhaustedError),
        (grpc.StatusCode.FAILED_PRECONDITION, "env 0 is stepped before its first reset", errors.FailedPreconditionError),
        (
            grpc.StatusCode.FAILED_PRECONDITION,
            "the client speaks protocol 2 and this server speaks 1: upgrade osteodrill-server",
            errors.VersionMismatchError,
        ),
        (grpc.StatusCode.UNAVAILABLE, "failed to connect", errors.ServerUnavailableError),
        (grpc.StatusCode.DEADLINE_EXCEEDED, "deadline", errors.ServerUnavailableError),
    ],
)
def test_statuses_map_to_typed_exceptions(code, details, cls):
    e = errors.from_rpc_error(FakeRpcError(code, details))
    assert type(e) is cls and e.message == details and e.code == code


def test_invalid_argument_names_the_field():
    e = errors.from_rpc_error(FakeRpcError(grpc.StatusCode.INVALID_ARGUMENT, "slave.current_limit_a: -1 is out of range [0.1, 100]"))
    assert e.field == "slave.current_limit_a"
    assert isinstance(e, ValueError)


def test_shared_memory_outputs_read_end_to_end_arrays_as_rows_of_one_view():
    from osteodrill.core.plane import Outputs, _groups, _info_runs

    # obs (2 envs × 3 f32), two bool columns end to end, a u8 column, three f64 columns end
    # to end, and a f64 column after a gap: 5 groups.
    layout = {
        "obs": (0, 24, np.dtype(np.float32), (2, 3)),
        "terminated": (24, 26, np.dtype(np.bool_), (2,)),
        "truncated": (26, 28, np.dtype(np.bool_), (2,)),
        "info/layer": (28, 30, np.dtype(np.uint8), (2,)),
        "info/a": (32, 48, np.dtype(np.float64), (2,)),
        "info/b": (48, 64, np.dtype(np.float64), (2,)),
        "info/c": (64, 80, np.dtype(np.float64), (2,)),
        "info/d": (88, 104, np.dtype(np.float64), (2,)),
    }
    groups = _groups(layout)
    assert len(set(groups.values())) == 5
    assert groups["info/a"] is groups["info/c"] and groups["info/c"] is not groups["info/d"]
    assert groups["terminated"].names == ("terminated", "truncated")
    block = np.random.default_rng(0).integers(0, 2, 104, dtype=np.uint8)
    out = Outputs(block, groups)
    for name, (start, stop, dtype, shape) in layout.items():
        want = block[start:stop].view(dtype).reshape(shape)
        got = out[name]
        assert got.dtype == dtype and got.shape == shape and np.array_equal(got, want, equal_nan=True), name
    assert out.get("final_obs") is None
    # All the infos at once: a view per group, the same arrays.
    infos = out.infos(_info_runs(groups, ["layer", "a", "b", "c", "d"]))
    assert list(sorted(infos)) == ["a", "b", "c", "d", "layer"]
    for name, got in infos.items():
        assert np.array_equal(got, out[f"info/{name}"], equal_nan=True), name
    # Writable views of the step's own copy.
    out["info/b"][0] = 7.0
    assert block[48:56].view(np.float64)[0] == 7.0


def test_lazy_info_decodes_everything_at_once_through_fetch_all():
    from osteodrill.core.results import LazyInfo

    calls = {"one": [], "all": 0}

    def one(k):
        calls["one"].append(k)
        return {"a": 1, "b": 2, "c": 3}[k]

    def every():
        calls["all"] += 1
        return {"a": 1, "b": 2, "c": 3}

    info = LazyInfo(["a", "b", "c"], one, eager={"d": 4}, fetch_all=every)
    assert info["b"] == 2 and calls == {"one": ["b"], "all": 0}
    plain = info.as_dict()
    assert type(plain) is dict and plain == {"a": 1, "b": 2, "c": 3, "d": 4} and list(plain) == ["a", "b", "c", "d"]
    # The two still pending were taken from one fetch_all; b kept its own value.
    assert calls == {"one": ["b"], "all": 1}
    assert info.copy() == plain and calls["all"] == 1
