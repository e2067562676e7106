"""Gymnasium environments over an osteodrill session.

``gymnasium.make("osteodrill/FeedControl-v1")`` gives :class:`OsteodrillEnv` (one env);
``gymnasium.make_vec("osteodrill/FeedControl-v1", num_envs=N)`` gives
:class:`OsteodrillVectorEnv`: one session of N envs, one RPC per batch step. Spaces come from
the server's spec; the simulation, seeding and autoreset live in the server.

Model configuration is given as keyword arguments named by its tables (see
``osteodrill_sim::config``), e.g. ``bone={"site": "pedicle"}, sensors={"noise_scale": 2.0}``,
or as ``config=`` (a TOML string or a mapping of tables).
"""

from __future__ import annotations

import contextlib
import os
import weakref
from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from . import render as _render
from .client import Client, LazyInfo, Session
from .errors import VersionMismatchError
from .server import Server, server_or_shared
from .v1 import osteodrill_pb2 as pb

#: The configuration tables a keyword argument may name.
CONFIG_TABLES = ("timing", "slave", "master", "haptic", "bit", "feed", "hand", "sensors", "thermal", "bone", "feed_control", "breakthrough", "detector")

_RENDER_MODES = ["rgb_array"]

_TIME_LIMIT_TABLE = {"FeedControl": "feed_control", "Breakthrough": "breakthrough"}

_MODES = {AutoresetMode.NEXT_STEP: "next_step", AutoresetMode.SAME_STEP: "same_step", AutoresetMode.DISABLED: "disabled"}

#: Task versions this client registers (``osteodrill/FeedControl-v1``); the server's spec
#: must carry the same, or the session is refused with :class:`VersionMismatchError`.
TASK_VERSIONS = {"FeedControl": 1, "Breakthrough": 1}


#: Autoreset modes by Gymnasium's value (``"SameStep"``) and by the server's name (``"same_step"``).
_MODES_BY_NAME = {v: k for k, v in _MODES.items()} | {m.value: m for m in AutoresetMode}


def _autoreset_mode(mode: AutoresetMode | str) -> AutoresetMode:
    """A Gymnasium ``AutoresetMode`` from itself or one of its names."""
    if isinstance(mode, AutoresetMode):
        return mode
    if mode not in _MODES_BY_NAME:
        raise ValueError(f"autoreset_mode = {mode!r} is not one of {sorted(_MODES_BY_NAME)}")
    return _MODES_BY_NAME[mode]


def space_from_spec(s: pb.Space) -> gymnasium.Space:
    """The Gymnasium space of one env, from the server's spec."""
    if s.WhichOneof("kind") == "box":
        shape = tuple(s.box.shape)
        low = np.asarray(s.box.low, dtype=np.float32).reshape(shape)
        high = np.asarray(s.box.high, dtype=np.float32).reshape(shape)
        return gymnasium.spaces.Box(low=low, high=high, shape=shape, dtype=np.float32)
    return gymnasium.spaces.Discrete(s.discrete.n)


def unexpected_keywords(owner: str, names) -> TypeError:
    """The ``TypeError`` Python raises for an unknown keyword argument, in Python's own wording
    (libraries such as TorchRL match it to drop ``frameskip``), then the valid tables."""
    names = sorted(names)
    more = f" (and {names[1:]})" if len(names) > 1 else ""
    return TypeError(f"{owner}.__init__() got an unexpected keyword argument {names[0]!r}{more}; "
                     f"the configuration tables it takes as keywords are {list(CONFIG_TABLES)}")


def merge_config(task: str, config: str | Mapping | None, tables: Mapping[str, Any], max_episode_steps: int | None,
                 owner: str = "OsteodrillEnv"):
    """One configuration from ``config=``, table keyword arguments and ``max_episode_steps``;
    ``owner`` names the class in the ``TypeError`` for an unknown keyword."""
    unknown = set(tables) - set(CONFIG_TABLES)
    if unknown:
        raise unexpected_keywords(owner, unknown)
    if isinstance(config, str):
        if tables or max_episode_steps is not None:
            raise TypeError("give the configuration either as a TOML string (config=) or as tables, not both")
        return config
    merged: dict[str, dict] = {k: dict(v) for k, v in (config or {}).items()}
    for k, v in tables.items():
        merged.setdefault(k, {}).update(v)
    table = merged.setdefault(_TIME_LIMIT_TABLE[task], {})
    # An explicit time limit in the task's table wins over max_episode_steps (which
    # gymnasium.make_vec passes from the registration).
    if max_episode_steps is not None and "time_limit_s" not in table:
        period = merged.get("timing", {}).get("decision_period_s", 0.01)
        table["time_limit_s"] = int(max_episode_steps) * period
    return merged


class _Backend:
    """The client, the session, and this env's use of the process's shared server (if it
    gave neither ``address`` nor ``server``; in a Ray worker, its node's server instead:
    :mod:`osteodrill.cluster`)."""

    def __init__(self, task, num_envs, autoreset_mode, config, address=None, server=None, threads=None, timeout_s=30.0, seed=0,
                 token=None, tls=None, step_timeout_s=None):
        self.pid = os.getpid()
        # Holds the use of the shared server (if any) until close().
        self._server_use = contextlib.ExitStack()
        if address is not None:
            self.client = Client(address, timeout_s=timeout_s, token=token, tls=tls, step_timeout_s=step_timeout_s)
        else:
            server = self._server_use.enter_context(server_or_shared(server, threads))
            self.client = Client(server.address, timeout_s=timeout_s, server=server, step_timeout_s=step_timeout_s)
        try:
            self.session: Session = self.client.create_session(task, num_envs, seed=seed, autoreset_mode=autoreset_mode, config=config)
            served, ours = self.session.spec.version, TASK_VERSIONS.get(task)
            if ours is not None and served != ours:
                raise VersionMismatchError(f"the server runs {task}-v{served} but this client registers {task}-v{ours}: "
                                           f"install the osteodrill server and client of one release", None)
        except BaseException:
            self.close()
            raise

    def close(self):
        if os.getpid() != self.pid:
            return  # a forked child's copy: the session and the server are the parent's
        if getattr(self, "session", None) is not None:
            self.session.close()
        self.client.close()
        self._server_use.close()


def _check_render_mode(render_mode: str | None) -> None:
    if render_mode is not None and render_mode not in _RENDER_MODES:
        raise ValueError(f"render_mode must be None or one of {_RENDER_MODES}, got {render_mode!r} "
                         "(gymnasium.make turns 'human' and 'rgb_array_list' into wrappers over 'rgb_array')")


def _with_masks(info: Mapping[str, np.ndarray], mask: np.ndarray) -> dict[str, np.ndarray]:
    """A Gymnasium vector info dict: every field beside its ``_field`` mask. A plain ``dict``
    (every field decoded): TorchRL maps over vector infos with torch's pytree, which takes a
    ``dict`` subclass for a leaf. (A batch step's infos cost little beside the step; a
    one-env ``Env.step``'s stay lazy.)"""
    return dict(info) | {"_" + k: mask for k in info}


def _info_dict(info: Mapping[str, np.ndarray], i: int) -> LazyInfo:
    """The infos of env ``i`` as Python scalars, each taken from ``info`` when first read."""
    return LazyInfo(info.keys(), lambda k: info[k][i].item())


class OsteodrillEnv(gymnasium.Env):
    """One osteodrill environment. The task's own docs (observation and action tables,
    rewards, episode end) are in the spec (``env.unwrapped.spec_proto``) and the repository's
    ``env-server/sim/src/tasks/<task>.rs``.

    Args:
        task: ``"FeedControl"`` or ``"Breakthrough"``.
        render_mode: ``None`` or ``"rgb_array"`` (bone layers met so far, the drill, the thrust trace).
        address: ``host:port`` (or ``unix:PATH``) of a running server; default: the process's embedded server,
            started by the first env that needs it, shared by every env of the process that
            gives neither ``address`` nor ``server``, stopped when the last closes (a forked
            child starts its own); in a Ray worker, the server of its node
            (:mod:`osteodrill.cluster`).
        server: a :class:`~osteodrill.Server` to use instead.
        threads: simulation threads of the embedded server (envs asking for different
            counts get different servers).
        timeout_s: deadline of each call but a step, s.
        step_timeout_s: deadline of each step, s (default: 5 s plus 0.2 ms per env).
        token: bearer token of a shared server (default: ``$OSTEODRILL_TOKEN``), with ``address``.
        tls: ``True`` or the root certificate(s) (a PEM path or bytes) of a TLS server, with ``address``.
        max_episode_steps: sets the task's time limit on the server.
        config: TOML string or mapping of tables; ``**tables``: tables as keyword arguments.
    """

    metadata = {"render_modes": _RENDER_MODES, "render_fps": 100}

    def __init__(self, task: str = "FeedControl", render_mode: str | None = None, address: str | None = None,
                 server: Server | None = None, threads: int | None = None, timeout_s: float = 30.0,
                 max_episode_steps: int | None = None, config: str | Mapping | None = None, token: str | None = None,
                 tls: bool | str | bytes | None = None, step_timeout_s: float | None = None, **tables):
        _check_render_mode(render_mode)
        self.render_mode = render_mode
        self._backend = _Backend(task, 1, "disabled", merge_config(task, config, tables, max_episode_steps, type(self).__qualname__),
                                 address, server, threads, timeout_s, token=token, tls=tls, step_timeout_s=step_timeout_s)
        self._closer = weakref.finalize(self, self._backend.close)
        self.spec_proto = self._backend.session.spec
        self.observation_space = space_from_spec(self.spec_proto.observation)
        self.action_space = space_from_spec(self.spec_proto.action)
        self._discrete = isinstance(self.action_space, gymnasium.spaces.Discrete)
        # The history for frames costs Python work per step: keep it only when rendering.
        self._trace = _render.Trace(1) if render_mode == "rgb_array" else _render.NoTrace()

    @property
    def session(self) -> Session:
        return self._backend.session

    @property
    def server_address(self) -> str:
        """The address of the server this env's session lives on (``host:port`` or ``unix:PATH``)."""
        return self._backend.client.address

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, info, _ = self.session.reset(seed=None if seed is None else [seed])
        self._trace.clear()
        self._trace.add(info)
        return obs[0], _info_dict(info, 0)

    def step(self, action):
        if self._discrete:
            a = np.array([int(action)], dtype=np.float32)
        else:
            a = np.asarray(action, dtype=np.float32).reshape(self.session.action_shape)
        if isinstance(self._trace, _render.NoTrace):
            return self.session.step_one(a)
        r = self.session.step(a)
        self._trace.add(r.info)
        return r.obs[0], float(r.reward[0]), bool(r.terminated[0]), bool(r.truncated[0]), _info_dict(r.info, 0)

    def render(self):
        if self.render_mode == "rgb_array":
            return self._trace.frame(0)
        return None

    def close(self):
        # The session (and a use of the shared server) is also given back when an env is
        # garbage-collected unclosed, as libraries that build a throw-away env to read its
        # spaces leave it.
        if getattr(self, "_closer", None) is not None:
            self._closer()


class OsteodrillVectorEnv(gymnasium.vector.VectorEnv):
    """``num_envs`` osteodrill environments in one server session: one RPC per batch step.

    Args are those of :class:`OsteodrillEnv` plus:
        num_envs: batch size.
        autoreset_mode: a ``gymnasium.vector.AutoresetMode`` (default NEXT_STEP). In SAME_STEP
            mode the infos of a step where an episode ended carry ``final_obs`` (an object
            array, None where no episode ended) and ``final_info`` (a dict of arrays), each
            with its ``_`` mask, as Gymnasium's own vector envs; the top-level infos of an env
            reset in that step are those of its last step too (the server sends one set).
        seed: the session's base seed (used until ``reset(seed=...)``).
        streaming: step over a bidirectional stream instead of unary calls.
        disable_env_checker: accepted and ignored (there is no passive checker on a vector env).

    Gymnasium's vector attributes are all here (``autoreset_mode``, ``num_envs``,
    ``single_*_space``, ``metadata``, ``spec``, ``render_mode``, ``np_random``) and its
    attribute protocol: the N envs are one session, so ``get_attr`` gives N equal values,
    ``call`` calls once, ``set_attr`` takes one value.
    """

    def __init__(self, task: str = "FeedControl", num_envs: int = 1, autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
                 render_mode: str | None = None, address: str | None = None, server: Server | None = None,
                 threads: int | None = None, timeout_s: float = 30.0, max_episode_steps: int | None = None, seed: int = 0,
                 streaming: bool = False, disable_env_checker: bool | None = None, config: str | Mapping | None = None,
                 token: str | None = None, tls: bool | str | bytes | None = None, step_timeout_s: float | None = None, **tables):
        # disable_env_checker: accepted because gymnasium.make takes it and users pass the same
        # keywords to make_vec; a vector entry point has no passive checker to disable.
        _check_render_mode(render_mode)
        self.autoreset_mode = _autoreset_mode(autoreset_mode)
        self.metadata = {"autoreset_mode": self.autoreset_mode, "render_modes": _RENDER_MODES, "render_fps": 100}
        self.render_mode = render_mode
        self.num_envs = int(num_envs)
        config = merge_config(task, config, tables, max_episode_steps, type(self).__qualname__)
        self._backend = _Backend(task, self.num_envs, _MODES[self.autoreset_mode], config, address, server, threads, timeout_s, seed,
                                 token=token, tls=tls, step_timeout_s=step_timeout_s)
        self._closer = weakref.finalize(self, self._backend.close)
        self.spec_proto = self._backend.session.spec
        self.single_observation_space = space_from_spec(self.spec_proto.observation)
        self.single_action_space = space_from_spec(self.spec_proto.action)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._step = self.session.step_streamed if streaming else self.session.step
        self._trace = _render.Trace(self.num_envs) if render_mode == "rgb_array" else _render.NoTrace()

    @property
    def session(self) -> Session:
        return self._backend.session

    server_address = OsteodrillEnv.server_address

    def _infos(self, info: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        # Every env reports every field, so one all-true mask serves all "_name" keys.
        return _with_masks(info, np.ones(self.num_envs, dtype=bool))

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None):
        if isinstance(seed, (list, tuple, np.ndarray)):
            if all(s is None for s in seed):
                seed = None
            elif any(s is None for s in seed):
                raise ValueError("reset(seed=[...]) needs a seed for every env, or None for all")
        mask = None if options is None else options.get("reset_mask")
        obs, info, _ = self.session.reset(seed=seed, mask=mask)
        self._trace.clear(mask)
        self._trace.add(info)
        return obs, self._infos(info)

    def step(self, actions):
        r = self._step(actions)
        self._trace.add(r.info)
        infos = self._infos(r.info)
        if r.final_mask is not None and r.final_mask.any():
            # As Gymnasium's SyncVectorEnv: only on a step where an episode ended; final_obs
            # an object array (None where no episode ended), final_info a dict of arrays with
            # its own "_" masks (the step's ground truth, valid where the mask is set).
            mask = r.final_mask
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(mask):
                final_obs[i] = r.final_obs[i]
            final_info = _with_masks(r.info, mask)
            infos.update(final_obs=final_obs, _final_obs=mask, final_info=final_info, _final_info=mask)
        return r.obs, r.reward, r.terminated, r.truncated, infos

    def render(self):
        if self.render_mode == "rgb_array":
            return tuple(self._trace.frame(i) for i in range(self.num_envs))
        return None

    # The attribute protocol of Gymnasium's SyncVectorEnv/AsyncVectorEnv. The N envs of a
    # session are one Python object, so every env has the same attributes: get_attr gives
    # N copies, call calls once and gives N copies of the result, set_attr takes one value.
    def get_attr(self, name: str) -> tuple[Any, ...]:
        """``getattr(self, name)`` for each env: a tuple of ``num_envs`` equal values."""
        return (getattr(self, name),) * self.num_envs

    def call(self, name: str, *args, **kwargs) -> tuple[Any, ...]:
        """Calls ``self.name(*args, **kwargs)`` once (or reads it, if not callable); the result for each env."""
        attr = getattr(self, name)
        return (attr(*args, **kwargs) if callable(attr) else attr,) * self.num_envs

    def set_attr(self, name: str, values: Any | list[Any] | tuple[Any, ...]) -> None:
        """Sets ``name`` to one value for all envs (a value, or a list of ``num_envs`` equal values)."""
        if isinstance(values, (list, tuple)):
            if len(values) != self.num_envs:
                raise ValueError(f"set_attr({name!r}, values): {len(values)} values for {self.num_envs} envs")
            if any(v is not values[0] and v != values[0] for v in values):
                raise ValueError(f"set_attr({name!r}, values): the envs of one session share their attributes, "
                                 "so the values must be equal")
            values = values[0]
        setattr(self, name, values)

    def close_extras(self, **kwargs):
        if getattr(self, "_closer", None) is not None:
            self._closer()


# gymnasium.make reads the entry point's metadata to turn render_mode="human" or
# "rgb_array_list" into its wrappers over "rgb_array".
def make_feed_control(**kwargs) -> OsteodrillEnv:
    return OsteodrillEnv("FeedControl", **kwargs)


def make_breakthrough(**kwargs) -> OsteodrillEnv:
    return OsteodrillEnv("Breakthrough", **kwargs)


def make_feed_control_vec(num_envs: int = 1, **kwargs) -> OsteodrillVectorEnv:
    return OsteodrillVectorEnv("FeedControl", num_envs=num_envs, **kwargs)


def make_breakthrough_vec(num_envs: int = 1, **kwargs) -> OsteodrillVectorEnv:
    return OsteodrillVectorEnv("Breakthrough", num_envs=num_envs, **kwargs)


for _make in (make_feed_control, make_breakthrough):
    _make.metadata = OsteodrillEnv.metadata
