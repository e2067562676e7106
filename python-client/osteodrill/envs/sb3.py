"""The environment adapter for Stable-Baselines3: :class:`OsteodrillVecEnv`, an SB3 ``VecEnv``
over one osteodrill session, so PPO trains at batch speed. It is an env, like the Gymnasium
envs of :mod:`osteodrill.envs.gym` beside it, and trains nothing itself. Not to be confused
with :mod:`osteodrill.train.sb3`, the training routes one floor up (``python -m osteodrill
train``: PPO/DQN runs, checkpoints, learning curves, held-out evaluation), which build their
envs with this class.

Same-step autoreset (SB3's convention): a done env's ``info`` carries
``terminal_observation`` and ``TimeLimit.truncated``, plus the ground truth of its last step
and ``episode`` (return ``r`` and length ``l``, as SB3's Monitor writes it).

    from osteodrill.envs.sb3 import OsteodrillVecEnv
    env = OsteodrillVecEnv("FeedControl", num_envs=64, seed=0)
    model = stable_baselines3.PPO("MlpPolicy", env).learn(100_000)

Requires the ``sb3`` extra (``pip install osteodrill[sb3]``).
"""

from __future__ import annotations

import weakref
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from ..core.connection import Connection, take_connection
from .gym import _as_given, _Backend, _info_dict, fit_actions, space_from_spec


class OsteodrillVecEnv(VecEnv):
    """``num_envs`` environments of ``task`` in one session, autoreset in the same step
    (SB3's convention; there is no ``autoreset_mode``).

    Args:
        task: as :class:`osteodrill.envs.OsteodrillEnv`'s.
        num_envs: batch size.
        seed: the session's base seed (env i gets ``seed + i``); ``seed()`` sets the next reset's.
        max_episode_steps: sets the task's time limit on the server.
        streaming: step over a bidirectional stream instead of unary calls.
        config: TOML string or mapping of tables.
        connection: a :class:`~osteodrill.Connection` (every field documented there), or its
            fields as keywords of their own (``address=``, ``token=``, ``tls=``,
            ``step_timeout_s=``, ``data_plane=``, ``resilient=``, …), as the Gymnasium envs
            take it; both together are a ``TypeError``. ``resilient=True`` lets a training run
            survive its server (:mod:`osteodrill.envs.resilient`).
        **tables: configuration tables as keyword arguments, the top-level tables the server
            lists; another keyword is a ``TypeError`` listing them.
    """

    def __init__(
        self,
        task: str = "FeedControl",
        num_envs: int = 1,
        seed: int = 0,
        *,
        max_episode_steps: int | None = None,
        streaming: bool = False,
        config: str | Mapping | None = None,
        connection: Connection | None = None,
        **tables: Any,
    ):
        self.connection = take_connection(connection, tables, type(self).__qualname__)
        if self.connection.resilient and streaming:
            raise ValueError("resilient=True steps call by call: give streaming=True or resilient=True, not both")
        with _as_given(config, tables):
            self._backend = _Backend(
                task,
                num_envs,
                "same_step",
                config,
                self.connection,
                seed,
                tables=tables,
                max_episode_steps=max_episode_steps,
                owner=type(self).__qualname__,
            )
        self._closer = weakref.finalize(self, self._backend.close)
        self.task = task
        self.render_mode = None
        self.spec_proto = self._backend.session.spec
        super().__init__(num_envs, space_from_spec(self.spec_proto.observation), space_from_spec(self.spec_proto.action))
        self._discrete = self.spec_proto.action.WhichOneof("kind") == "discrete"
        self._step = self._backend.session.step_streamed if streaming else self._backend.session.step
        self._seed: int | Sequence[int] | None = seed
        self._actions = None
        self._returns = np.zeros(num_envs)
        self._lengths = np.zeros(num_envs, dtype=np.int64)

    @property
    def session(self):
        return self._backend.session

    # SB3 calls seed() before reset(); the seeds apply at the next reset.
    def seed(self, seed: int | None = None) -> Sequence[None | int]:
        self._seed = seed
        return [None if seed is None else seed + i for i in range(self.num_envs)]

    def set_options(self, options: list[dict] | dict | None = None) -> None:
        # Only "reset_mask" is meaningful here; other options have no server counterpart.
        self._options = options

    def reset(self):
        obs, _, _ = self.session.reset(seed=self._seed)
        self._seed = None
        self._returns[:] = 0
        self._lengths[:] = 0
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        shape = (self.num_envs,) if self._discrete else self.session.action_shape
        self._actions = fit_actions(actions, shape, self.action_space, of=f" of each of {self.num_envs} envs")

    def step_wait(self):
        r = self._step(self._actions)
        dones = r.terminated | r.truncated
        self._returns += r.reward
        self._lengths += 1
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for i in np.flatnonzero(dones):
            info = _info_dict(r.info, i)
            info["terminal_observation"] = r.final_obs[i]
            info["TimeLimit.truncated"] = bool(r.truncated[i] and not r.terminated[i])
            info["episode"] = {"r": float(self._returns[i]), "l": int(self._lengths[i])}
            infos[i] = info
            self._returns[i] = 0
            self._lengths[i] = 0
        return r.obs, r.reward.astype(np.float32), dones, infos

    def close(self) -> None:
        if getattr(self, "_closer", None) is not None:
            self._closer()

    # There are no per-env Python objects: attributes and methods are the adapter's own.
    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        value = getattr(self, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        method = getattr(self, method_name)
        return [method(*method_args, **method_kwargs) for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._indices(indices)]
