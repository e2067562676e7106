"""Bad input raises the right exception, and the server goes on serving everyone else."""

import os
import signal
import time

import gymnasium
import numpy as np
import osteodrill
import pytest
from osteodrill.v1 import osteodrill_pb2 as pb


@pytest.fixture
def healthy(server):
    """A session that must keep stepping after every bad request."""
    envs = gymnasium.make_vec("osteodrill/FeedControl-v3", num_envs=2, server=server)
    envs.reset(seed=0)

    def check():
        obs, *_ = envs.step(np.zeros((2, 2), dtype=np.float32))
        assert obs.shape == (2, 22)

    yield check
    envs.close()


def test_bad_actions(server, healthy):
    envs = gymnasium.make_vec("osteodrill/FeedControl-v3", num_envs=3, server=server)
    envs.reset(seed=0)
    with pytest.raises(osteodrill.InvalidArgumentError, match="shape") as e:
        envs.unwrapped.session.step(np.zeros((2, 2), dtype=np.float32))
    assert e.value.field == "actions"
    healthy()
    with pytest.raises(osteodrill.InvalidArgumentError, match="not finite"):
        envs.step(np.array([[0, 0], [np.nan, 0], [0, 0]], dtype=np.float32))
    with pytest.raises(osteodrill.InvalidArgumentError, match="not finite"):
        envs.step(np.array([[0, 0], [0, np.inf], [0, 0]], dtype=np.float32))
    healthy()
    # After the refusals the session steps as if they never happened.
    envs.step(np.zeros((3, 2), dtype=np.float32))
    envs.close()


def test_a_wrong_action_shape_or_dtype_names_the_action_space(server, healthy):
    from osteodrill.envs.sb3 import OsteodrillVecEnv

    feed = gymnasium.make("osteodrill/FeedControl-v3", server=server)
    brk = gymnasium.make("osteodrill/Breakthrough-v5", server=server)
    feeds = gymnasium.make_vec("osteodrill/FeedControl-v3", num_envs=3, server=server)
    brks = gymnasium.make_vec("osteodrill/Breakthrough-v5", num_envs=3, server=server)
    sb3 = OsteodrillVecEnv("FeedControl", num_envs=3, server=server)
    for env in (feed, brk, feeds, brks):
        env.reset(seed=0)
    sb3.reset()
    box, discrete = feed.action_space, brk.action_space
    assert isinstance(box, gymnasium.spaces.Box) and isinstance(discrete, gymnasium.spaces.Discrete)
    cases = [
        (feed.step, np.zeros(3), f"action: an action of shape (3,) does not fit the action space {box}: expected shape (2,)"),
        (feed.step, "fast", f"action: 'fast' is not an array of numbers for the action space {box}: expected shape (2,)"),
        (
            feeds.step,
            np.zeros((3, 3)),
            f"actions: actions of shape (3, 3) do not fit the action space {feeds.action_space}: expected shape (3, 2)",
        ),
        (
            brks.step,
            np.zeros((3, 2)),
            f"actions: actions of shape (3, 2) do not fit the action space {brks.action_space}: expected shape (3,)",
        ),
        (
            sb3.step_async,
            np.zeros((3, 3)),
            f"actions: actions of shape (3, 3) do not fit the action space {box} of each of 3 envs: expected shape (3, 2)",
        ),
    ]
    for wrong in (2.5, "1", None, 2, -1, np.zeros(2)):
        cases.append(
            (brk.step, wrong, f"action: {wrong!r} does not fit the action space {discrete}: expected an integer in 0..1, shape () or (1,)")
        )
    for step, action, message in cases:
        with pytest.raises(osteodrill.InvalidArgumentError) as e:
            step(action)
        assert isinstance(e.value, ValueError) and str(e.value) == message
        assert e.value.field in ("action", "actions")
    # The right shapes (and an array of as many values, as before) still step.
    feed.step(np.zeros(2, np.float32))
    feed.step(np.zeros((1, 2)))
    for ok in (1, np.int64(0), 1.0, np.array([1])):
        brk.step(ok)
    feeds.step(np.zeros((3, 2), np.float32))
    brks.step(np.ones(3, np.int64))
    sb3.step(np.zeros((3, 2), np.float32))
    for env in (feed, brk, feeds, brks, sb3):
        env.close()
    healthy()


def test_bad_configuration_names_the_key(server, healthy):
    with pytest.raises(osteodrill.InvalidArgumentError, match="curent_limit_a"):
        gymnasium.make("osteodrill/FeedControl-v3", server=server, slave={"curent_limit_a": 3.0})
    with pytest.raises(osteodrill.InvalidArgumentError) as e:
        gymnasium.make("osteodrill/FeedControl-v3", server=server, slave={"current_limit_a": -3.0})
    assert e.value.field == "slave.current_limit_a"
    healthy()


def _defaults(server) -> dict:
    """The configuration in force at the defaults, every table and field, as the server echoes it."""
    tomllib = pytest.importorskip("tomllib")
    env = gymnasium.make("osteodrill/FeedControl-v3", server=server)
    try:
        return tomllib.loads(env.unwrapped.session.config_toml)
    finally:
        env.close()


def _listed(message: str, head: str) -> list[str]:
    """The names an unknown field's error lists after ``head``, checking that nothing was cut."""
    assert message.startswith(head + " are: ") and "…" not in message and "(at line" not in message, message
    return message.removeprefix(head + " are: ").split(", ")


def test_an_unknown_field_lists_every_valid_name_and_names_the_keyword_given(server, healthy):
    from osteodrill.envs.sb3 import OsteodrillVecEnv

    defaults = _defaults(server)
    makers = {
        "make": lambda **kw: gymnasium.make("osteodrill/FeedControl-v3", server=server, **kw),
        "make_vec": lambda **kw: gymnasium.make_vec("osteodrill/FeedControl-v3", num_envs=2, server=server, **kw),
        "sb3": lambda **kw: OsteodrillVecEnv("FeedControl", num_envs=2, server=server, **kw),
    }
    for name, make in makers.items():
        for table in ("bone", "slave", "feed_control"):  # the longest lists
            with pytest.raises(osteodrill.InvalidArgumentError) as e:
                make(**{table: {"sitee": "femur"}})
            listed = _listed(str(e.value), f"{table}.sitee: unknown field 'sitee' in the keyword {table}=; the fields of [{table}]")
            assert set(defaults[table]) <= set(listed), (name, table, str(e.value))
            assert e.value.field == f"{table}.sitee"
    # In a config= mapping: named as such, no TOML line either.
    with pytest.raises(osteodrill.InvalidArgumentError) as e:
        makers["make"](config={"bone": {"sitee": "femur"}})
    assert set(defaults["bone"]) <= set(_listed(str(e.value), "bone.sitee: unknown field 'sitee' in config['bone']; the fields of [bone]"))
    with pytest.raises(osteodrill.InvalidArgumentError) as e:
        makers["make"](config={"bonee": {"site": "femur"}})
    assert set(defaults) == set(_listed(str(e.value), "config_toml: unknown table 'bonee' in config=; the tables"))
    # Another error in a keyword's table names the keyword, not a line.
    with pytest.raises(osteodrill.InvalidArgumentError) as e:
        makers["make"](bone={"site": "femurr"})
    assert str(e.value).endswith("(in the keyword bone=)") and "(at line" not in str(e.value), str(e.value)
    # A TOML string is the user's own text: its line is quoted.
    with pytest.raises(osteodrill.InvalidArgumentError) as e:
        makers["make"](config='[bone]\nsitee = "femur"\n')
    message = str(e.value)
    assert message.startswith("bone.sitee: unknown field 'sitee'; the fields of [bone] are: ") and message.endswith(
        '(at line 2: `sitee = "femur"`)'
    ), message
    healthy()


def test_the_finger_table_is_a_keyword(server):
    tomllib = pytest.importorskip("tomllib")
    env = gymnasium.make("osteodrill/FeedControl-v3", server=server, finger={"feels_torque": True, "torque_jnd": 0.2})
    finger = tomllib.loads(env.unwrapped.session.config_toml)["finger"]
    env.close()
    assert finger["feels_torque"] is True and finger["torque_jnd"] == 0.2
    with pytest.raises(osteodrill.InvalidArgumentError) as e:
        gymnasium.make_vec("osteodrill/FeedControl-v3", num_envs=2, server=server, finger={"torque_jnd": 5.0})
    assert e.value.field == "finger.torque_jnd"


def test_unknown_task_and_num_envs(client, healthy):
    with pytest.raises(osteodrill.InvalidArgumentError, match="task"):
        client.create_session("Sawing", 1)
    with pytest.raises(osteodrill.InvalidArgumentError, match="num_envs"):
        client.create_session("FeedControl", 0)
    with pytest.raises(osteodrill.InvalidArgumentError, match="num_envs"):
        client.create_session("FeedControl", 10**6)
    healthy()


def test_closed_unknown_and_unreset_sessions(client, healthy):
    s = client.create_session("FeedControl", 1)
    with pytest.raises(osteodrill.FailedPreconditionError, match="before its first reset"):
        s.step(np.zeros((1, 2)))
    # Closed here: the client knows, and says so without a call.
    s.close()
    with pytest.raises(osteodrill.SessionClosedError):
        s.step(np.zeros((1, 2)))
    # Closed on the server behind this handle's back (or reaped): NOT_FOUND from the server.
    t = client.create_session("FeedControl", 1)
    client.call("CloseSession", pb.CloseSessionRequest(session_id=t.id))
    with pytest.raises(osteodrill.SessionNotFoundError):
        t.step(np.zeros((1, 2)))
    with pytest.raises(osteodrill.SessionNotFoundError):
        client.call("Step", pb.StepRequest(session_id="nope"))
    healthy()


def test_version_mismatch_says_what_to_upgrade(client):
    req = pb.CreateSessionRequest(protocol_version=99, task="FeedControl", num_envs=1)
    with pytest.raises(osteodrill.VersionMismatchError, match="upgrade osteodrill-server"):
        client.call("CreateSession", req)


def test_resource_exhausted():
    with osteodrill.Server(extra_args=["--max-sessions", "1"]) as small:
        c = osteodrill.Client(small.address)
        c.create_session("FeedControl", 1)
        with pytest.raises(osteodrill.ResourceExhaustedError, match="max_sessions"):
            c.create_session("FeedControl", 1)


def test_killed_server_raises_within_a_second():
    server = osteodrill.Server()
    envs = gymnasium.make_vec("osteodrill/FeedControl-v3", num_envs=4, server=server)
    envs.reset(seed=0)
    envs.step(np.zeros((4, 2), dtype=np.float32))
    os.kill(server.pid, signal.SIGKILL)
    server._proc.wait()
    start = time.monotonic()
    with pytest.raises(osteodrill.ServerUnavailableError, match="died"):
        envs.step(np.zeros((4, 2), dtype=np.float32))
    assert time.monotonic() - start < 1.0
    envs.close()
    server.close()


def test_server_ends_with_a_killed_parent():
    # A process that started an embedded server dies by SIGKILL (no atexit, no finalizers:
    # how Ray ends its workers); the server must not outlive it.
    import subprocess
    import sys

    code = "import osteodrill, sys, time; s = osteodrill.Server(); print(s.pid, flush=True); time.sleep(600)"
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    pid = int(parent.stdout.readline())
    os.kill(pid, 0)  # running
    parent.kill()
    parent.wait()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        try:
            with open(f"/proc/{pid}/stat") as f:
                if f.read().rsplit(")", 1)[1].split()[0] == "Z":
                    break  # exited (a zombie until init reaps it)
        except FileNotFoundError:
            break
        time.sleep(0.05)
    else:
        os.kill(pid, signal.SIGKILL)
        pytest.fail("the server outlived its SIGKILLed parent by 10 s")


def test_unreachable_address_raises_unavailable():
    c = osteodrill.connect("127.0.0.1:1", timeout_s=2.0)
    start = time.monotonic()
    with pytest.raises(osteodrill.ServerUnavailableError):
        c.server_info()
    assert time.monotonic() - start < 2.5


def test_task_version_mismatch_is_refused_and_the_session_closed(monkeypatch):
    from osteodrill import envs as envs_module

    # A client that registers a version the server does not run. The server allows one
    # session: if the refused one were left open, the next could not be made.
    with osteodrill.Server(extra_args=["--max-sessions", "1"]) as one:
        monkeypatch.setitem(envs_module.TASK_VERSIONS, "FeedControl", 99)
        for _ in range(2):
            with pytest.raises(osteodrill.VersionMismatchError, match=r"FeedControl-v3 .* FeedControl-v99"):
                osteodrill.OsteodrillVectorEnv("FeedControl", num_envs=2, server=one)
        monkeypatch.undo()
        osteodrill.OsteodrillVectorEnv("FeedControl", num_envs=2, server=one).close()


def test_autoreset_mode_by_name(server):
    envs = osteodrill.OsteodrillVectorEnv("FeedControl", num_envs=2, server=server, autoreset_mode="same_step")
    assert envs.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.SAME_STEP
    envs.close()
    with pytest.raises(ValueError, match="autoreset_mode = 'sometimes'"):
        osteodrill.OsteodrillVectorEnv("FeedControl", num_envs=2, server=server, autoreset_mode="sometimes")
