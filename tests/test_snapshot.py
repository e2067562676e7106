"""Snapshot and restore from Python: ``get_state``/``set_state`` on the env and the vector env,
a continuation bit for bit the uninterrupted trajectory (both tasks, every autoreset mode,
cut mid-episode, at an episode's last step and just after an autoreset; on another server
process with another thread count), pickled envs, and bad states refused with nothing loaded.
The server side (the envelope, every refusal) is in the compliance and hardening suites."""

from __future__ import annotations

import hashlib
import pickle
import subprocess
import sys
import textwrap

import gymnasium
import numpy as np
import osteodrill
import pytest
from gymnasium.vector import AutoresetMode

N = 6
# Episodes of at most 30 (FeedControl) and 40 (Breakthrough) steps: every mode ends and restarts them.
SHORT = {"FeedControl": {"feed_control": {"time_limit_s": 0.3}}, "Breakthrough": {"breakthrough": {"time_limit_s": 0.4}}}


def actions(task: str, t: int) -> np.ndarray:
    if task == "FeedControl":
        return np.stack([np.full(N, -0.2 + 0.3 * np.sin(0.13 * t)), np.linspace(0, 0.3, N)], axis=1).astype(np.float32)
    return ((t % 40) >= 15 + 3 * np.arange(N)).astype(np.float32)


def digest(out) -> bytes:
    obs, reward, term, trunc, info = out
    h = hashlib.sha256(obs.tobytes() + reward.tobytes() + term.tobytes() + trunc.tobytes())
    for k in sorted(info):
        v = info[k]
        if isinstance(v, np.ndarray) and v.dtype != object:
            h.update(k.encode() + v.tobytes())
    return h.digest()


def make(task, mode, **kw):
    return osteodrill.OsteodrillVectorEnv(task, num_envs=N, autoreset_mode=mode, seed=11, **SHORT[task], **kw)


def drive(envs, task, t):
    if envs.autoreset_mode == AutoresetMode.DISABLED and envs._ended.any():
        envs.reset(options={"reset_mask": envs._ended.copy()})
    out = envs.step(actions(task, t))
    envs._ended = out[2] | out[3]
    return out


@pytest.mark.parametrize("task", ["FeedControl", "Breakthrough"])
@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP, AutoresetMode.DISABLED])
def test_set_state_continues_bit_for_bit_on_another_server(task, mode, server):
    steps = 90
    ref = make(task, mode, server=server)
    ref.reset(seed=11)
    ref._ended = np.zeros(N, bool)
    want, ends = [], []
    for t in range(steps):
        out = drive(ref, task, t)
        want.append(digest(out))
        if (out[2] | out[3]).any():
            ends.append(t + 1)
    assert len(ends) >= 2, ends
    # Another server process (the same user's snapshot key), one simulation thread.
    with osteodrill.Server(threads=1) as other:
        for cut in sorted({5, ends[0], ends[0] + 1, ends[1], 47}):
            a = make(task, mode, server=server)
            a.reset(seed=11)
            a._ended = np.zeros(N, bool)
            for t in range(cut):
                drive(a, task, t)
            state = a.get_state()
            b = make(task, mode, server=other)
            b.reset(seed=99)
            b.set_state(state)
            b._ended = a._ended.copy()
            got = [digest(drive(b, task, t)) for t in range(cut, steps)]
            assert got == want[cut:], f"{task} {mode} cut {cut}"
            a.close()
            b.close()
    ref.close()


def test_an_env_through_gymnasium_make_restores_and_pickles():
    env = gymnasium.make("osteodrill/Breakthrough-v5")
    env.reset(seed=4)
    for _ in range(30):
        env.step(0)
    state = env.unwrapped.get_state()
    pickled = pickle.dumps(env)

    def rollout(e):
        out = []
        for t in range(40):
            obs, reward, term, trunc, _ = e.step(int(t >= 20))
            out.append((obs, reward))
            if term or trunc:
                break
        return out

    want = rollout(env)
    assert len(want) > 20
    # set_state into a fresh env; and the pickled env, made again with its state.
    other = gymnasium.make("osteodrill/Breakthrough-v5")
    other.reset(seed=123)
    obs, info = other.unwrapped.set_state(state)
    assert obs.shape == (71,) and "depth_m" in info
    back = pickle.loads(pickled)
    for e in (other, back):
        got = rollout(e)
        assert len(got) == len(want) and all((a[0] == b[0]).all() and a[1] == b[1] for a, b in zip(got, want))
        e.close()
    env.close()


def test_a_pickled_vector_env_continues_in_another_process(tmp_path):
    task = "FeedControl"
    envs = make(task, AutoresetMode.SAME_STEP)
    envs.reset(seed=11)
    envs._ended = np.zeros(N, bool)
    for t in range(17):
        drive(envs, task, t)
    (tmp_path / "envs.pkl").write_bytes(pickle.dumps(envs))
    want = [digest(drive(envs, task, t)).hex() for t in range(17, 60)]
    envs.close()
    code = textwrap.dedent(f"""
        import pickle, sys
        sys.path.insert(0, {str(tmp_path.parent.parent)!r})
        from tests.test_snapshot import digest, drive
        envs = pickle.loads(open({str(tmp_path / "envs.pkl")!r}, "rb").read())
        import numpy as np
        envs._ended = np.zeros(envs.num_envs, bool)
        print(" ".join(digest(drive(envs, "FeedControl", t)).hex() for t in range(17, 60)))
    """)
    import pathlib

    root = pathlib.Path(__file__).resolve().parent.parent
    code = code.replace(repr(str(tmp_path.parent.parent)), repr(str(root)))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=root)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.split() == want


def test_states_of_more_envs_than_one_call_takes_are_chunked(server):
    # 300 Breakthrough envs: two Snapshot and two Restore calls (256 envs each at most).
    n = 300
    a = osteodrill.OsteodrillVectorEnv("Breakthrough", num_envs=n, server=server, seed=2)
    a.reset(seed=2)
    for _ in range(12):
        a.step(np.zeros(n))
    state = a.get_state()
    b = osteodrill.OsteodrillVectorEnv("Breakthrough", num_envs=n, server=server, seed=5)
    b.reset(seed=5)
    obs, _ = b.set_state(state)
    assert obs.shape == (n, 71)
    assert b.get_state() == state
    assert (a.step(np.ones(n))[0] == b.step(np.ones(n))[0]).all()
    # Some envs into others: envs 299 and 3 of a into 0 and 1 of b.
    part = a.get_state([299, 3])
    b.set_state(part, [0, 1])
    assert b.get_state([0, 1]) == part
    a.close()
    b.close()


def test_bad_states_are_refused_and_nothing_is_loaded(server):
    env = osteodrill.OsteodrillVectorEnv("FeedControl", num_envs=3, server=server)
    env.reset(seed=1)
    before = env.get_state()
    feed_of_other_size = osteodrill.OsteodrillVectorEnv("FeedControl", num_envs=2, server=server)
    feed_of_other_size.reset(seed=1)
    other_cfg = osteodrill.OsteodrillVectorEnv("FeedControl", num_envs=3, server=server, sensors={"noise_scale": 2.0})
    other_cfg.reset(seed=1)
    cases = {
        b"not a state": "state: not an osteodrill env state",
        before[:-10]: "state: cut short",
        before + b"x": "state: 1 bytes after its end",
        other_cfg.get_state(): "another configuration",
        before[:40] + bytes([before[40] ^ 1]) + before[41:]: "its header is not readable",
        before[:-100] + bytes([before[-100] ^ 1]) + before[-99:]: "checksum does not match",
    }
    for state, says in cases.items():
        with pytest.raises(osteodrill.InvalidArgumentError, match=says):
            env.set_state(state)
    assert env.get_state() == before
    with pytest.raises(osteodrill.InvalidArgumentError, match="env_ids: 3 envs named, the state holds 2"):
        env.set_state(feed_of_other_size.get_state(), [0, 1, 2])
    with pytest.raises(ValueError, match="needs one session"):
        osteodrill.OsteodrillVectorEnv("FeedControl", num_envs=4, batch_size=2, server=server).get_state()
    for e in (env, feed_of_other_size, other_cfg):
        e.close()


@pytest.mark.slow
def test_a_training_survives_its_server_being_killed_with_the_same_weights():
    """SB3 PPO over a resilient VecEnv: SIGKILL the embedded server in the middle of the run;
    the training completes, and its weights equal those of an uninterrupted run."""
    sb3 = pytest.importorskip("stable_baselines3")
    import os
    import signal

    import torch
    from osteodrill.envs.sb3 import OsteodrillVecEnv
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(1)

    class Kill(BaseCallback):
        def __init__(self, at):
            super().__init__()
            self.at, self.killed = at, None

        def _on_step(self):
            if self.at is not None and self.killed is None and self.num_timesteps >= self.at:
                server = self.training_env._backend.client.server
                os.kill(server.pid, signal.SIGKILL)
                server._proc.wait()
                self.killed = server.pid
            return True

    def train(kill_at):
        env = OsteodrillVecEnv("FeedControl", num_envs=8, seed=0, resilient=True, snapshot_every=20, feed_control={"time_limit_s": 0.5})
        model = sb3.PPO("MlpPolicy", env, n_steps=32, batch_size=64, n_epochs=2, seed=0, device="cpu")
        kill = Kill(kill_at)
        model.learn(32 * 8 * 4, callback=kill)
        recoveries = env.session.recoveries
        weights = {k: v.clone() for k, v in model.policy.state_dict().items()}
        env.close()
        return weights, kill.killed, recoveries

    plain, _, none = train(None)
    survived, killed, recoveries = train(32 * 8 * 2 + 40)
    assert killed is not None and recoveries == 1 and none == 0
    assert plain.keys() == survived.keys()
    assert all(torch.equal(plain[k], survived[k]) for k in plain)
