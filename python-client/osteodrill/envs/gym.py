"""Gymnasium environments over an osteodrill session.

``gymnasium.make("osteodrill/FeedControl-v3")`` gives :class:`OsteodrillEnv` (one env);
``gymnasium.make_vec("osteodrill/FeedControl-v3", num_envs=N)`` gives
:class:`OsteodrillVectorEnv`: one session of N envs, one RPC per batch step. Spaces come from
the server's spec; the simulation, seeding and autoreset live in the server.

Model configuration is given as keyword arguments named by its top-level tables (the ones
the server lists in ``GetServerInfoResponse.config_tables``: :func:`config_tables`), e.g.
``bone={"site": "pedicle"}, sensors={"noise_scale": 2.0}``, or as ``config=`` (a TOML string
or a mapping of tables). Where the server is and how to reach it is one
:class:`~osteodrill.Connection` (``connection=``, or its fields as keywords).
"""

from __future__ import annotations

import contextlib
import os
import re
import weakref
from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from ..core.client import Client
from ..core.connection import Connection, take_connection
from ..core.errors import InvalidArgumentError, VersionMismatchError
from ..core.results import LazyInfo
from ..core.server import server_or_shared
from ..core.session import Session
from ..core.snapshots import restore_envs, snapshot_envs
from ..v1 import osteodrill_pb2 as pb
from . import render as _render
from .pipeline import Groups
from .resilient import ResilientSession

#: The fallback only: the top-level configuration tables of this release, for
#: :func:`merge_config` called without the server's list and for a server that does not list
#: its tables. An env checks its keywords against the tables its server lists
#: (:func:`config_tables`); a test keeps this equal to them.
CONFIG_TABLES = (
    "timing",
    "slave",
    "master",
    "haptic",
    "bit",
    "cutting",
    "feed",
    "hand",
    "finger",
    "sensors",
    "thermal",
    "bone",
    "feed_control",
    "breakthrough",
    "detector",
)

_RENDER_MODES = ["rgb_array"]

_TIME_LIMIT_TABLE = {"FeedControl": "feed_control", "Breakthrough": "breakthrough"}

_MODES = {AutoresetMode.NEXT_STEP: "next_step", AutoresetMode.SAME_STEP: "same_step", AutoresetMode.DISABLED: "disabled"}

#: Every version this client registers, oldest first: each stays runnable with its own
#: behaviour (docs/reference/versions.md); an older one is made with ``task="FeedControl-v2"``
#: or ``gymnasium.make("osteodrill/FeedControl-v2")``. A test keeps it equal to the server's
#: ``GetServerInfoResponse.task_versions``.
RUNNABLE_VERSIONS = {"FeedControl": (2, 3), "Breakthrough": (3, 4, 5)}

#: The newest version of each task (``osteodrill/FeedControl-v3``): what ``task="FeedControl"``
#: makes. The server's spec must carry the version asked for, or the session is refused with
#: :class:`VersionMismatchError`.
TASK_VERSIONS = {task: versions[-1] for task, versions in RUNNABLE_VERSIONS.items()}


def env_id(task: str, version: int | None = None) -> str:
    """The Gymnasium id of ``task`` at ``version`` (default: the newest): ``"osteodrill/FeedControl-v3"``."""
    return f"osteodrill/{task}-v{TASK_VERSIONS[task] if version is None else version}"


def split_task(task: str) -> tuple[str, int]:
    """``"FeedControl"`` → ``("FeedControl", 3)`` (the newest), ``"FeedControl-v2"`` →
    ``("FeedControl", 2)``; an unknown name or version is the server's to refuse, so it passes
    through with the newest version of nothing (0)."""
    name, _, version = task.partition("-v")
    if version.isdigit():
        return name, int(version)
    return task, TASK_VERSIONS.get(task, 0)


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


def fit_actions(actions, shape: tuple[int, ...], space: gymnasium.Space, what: str = "actions", of: str = "") -> np.ndarray:
    """``actions`` as the float32 array of ``shape`` a session steps, or an
    :class:`~osteodrill.InvalidArgumentError` (a ``ValueError``) naming the action ``space``
    (``of`` says how many envs it is the space of, for a space of one env) and the shape
    expected. Any array of as many values is reshaped, as before. Only the shape is checked
    here, per step: the values (bounds, a discrete action's integer) are the server's to check."""
    try:
        a = np.asarray(actions, dtype=np.float32)
    except (TypeError, ValueError):
        raise InvalidArgumentError(
            f"{what}: {actions!r:.80} is not an array of numbers for the action space {space}{of}: expected shape {shape}"
        ) from None
    if a.shape != shape:
        if a.size != int(np.prod(shape)):
            given = f"an action of shape {a.shape} does" if what == "action" else f"actions of shape {a.shape} do"
            raise InvalidArgumentError(f"{what}: {given} not fit the action space {space}{of}: expected shape {shape}")
        a = a.reshape(shape)
    return a


def discrete_action(action, space: gymnasium.spaces.Discrete) -> np.ndarray:
    """One env's discrete ``action`` (an integer, or a whole number of another type) as the
    session's float32 row, or an :class:`~osteodrill.InvalidArgumentError` naming ``space``."""
    n = int(space.n)
    v: Any
    if isinstance(action, (int, np.integer)):  # the usual case, first
        v = action
    else:
        a = np.asarray(action) if not isinstance(action, str) else None
        v = a.reshape(-1)[0] if a is not None and a.size == 1 and a.dtype.kind in "biuf" else None
        if v is not None and not float(v).is_integer():
            v = None
    if v is None or not 0 <= v < n:
        raise InvalidArgumentError(
            f"action: {action!r:.80} does not fit the action space {space}: expected an integer in 0..{n - 1}, shape () or (1,)"
        )
    return np.array([int(v)], dtype=np.float32)


def config_tables(client: Client) -> tuple[str, ...]:
    """The top-level configuration tables the server of ``client`` takes, in its order
    (``GetServerInfoResponse.config_tables`` without the sub-tables such as
    ``"sensors.thrust_n"``): the keywords an env takes as tables. From a server that does not
    list them, the fallback :data:`CONFIG_TABLES`."""
    listed = tuple(t.name for t in client.server_info().config_tables if "." not in t.name)
    return listed or CONFIG_TABLES


def unexpected_keywords(owner: str, names, valid: Sequence[str] = CONFIG_TABLES) -> TypeError:
    """The ``TypeError`` Python raises for an unknown keyword argument, in Python's own wording
    (libraries such as TorchRL match it to drop ``frameskip``), then the ``valid`` tables."""
    names = sorted(names)
    more = f" (and {names[1:]})" if len(names) > 1 else ""
    return TypeError(
        f"{owner}.__init__() got an unexpected keyword argument {names[0]!r}{more}; "
        f"the configuration tables it takes as keywords are {list(valid)}"
    )


def merge_config(
    task: str,
    config: str | Mapping | None,
    tables: Mapping[str, Any],
    max_episode_steps: int | None,
    owner: str = "OsteodrillEnv",
    valid: Sequence[str] | None = None,
):
    """One configuration from ``config=``, table keyword arguments and ``max_episode_steps``.
    A keyword that is not one of the ``valid`` tables (the server's: :func:`config_tables`;
    default the fallback :data:`CONFIG_TABLES`) is a ``TypeError`` naming the class ``owner``."""
    valid = CONFIG_TABLES if valid is None else tuple(valid)
    unknown = set(tables) - set(valid)
    if unknown:
        raise unexpected_keywords(owner, unknown, valid)
    if isinstance(config, str):
        if tables or max_episode_steps is not None:
            raise TypeError("give the configuration either as a TOML string (config=) or as tables, not both")
        return config
    merged: dict[str, dict] = {k: dict(v) for k, v in (config or {}).items()}
    for k, v in tables.items():
        merged.setdefault(k, {}).update(v)
    # An unknown task is the server's to refuse (naming the tasks and versions it runs).
    limit_table = _TIME_LIMIT_TABLE.get(split_task(task)[0])
    table = merged.setdefault(limit_table, {}) if limit_table else {}
    # An explicit time limit in the task's table wins over max_episode_steps (which
    # gymnasium.make_vec passes from the registration).
    if limit_table and max_episode_steps is not None and "time_limit_s" not in table:
        period = merged.get("timing", {}).get("decision_period_s", 0.01)
        table["time_limit_s"] = int(max_episode_steps) * period
    return merged


#: A configuration error of the server that quotes a line of the TOML document it was sent.
_QUOTED_LINE = re.compile(r"(?s)(?P<field>[^:\s]+): (?P<reason>.*) \(at line \d+: `.*`\)")
#: Where an unknown field's error goes on to list the valid names.
_VALID_NAMES = re.compile(r"; the (fields of \[[^\]]*\]|tables) are: ")


def said_as_given(message: str, config: str | Mapping | None, tables: Mapping[str, Any]) -> str | None:
    """A configuration error of the server said as the user gave the configuration, or None
    to keep it as it is: for a table given as a keyword (``bone=``) or in a ``config=``
    mapping, the TOML line the server quotes is one the client wrote, not the user, so the
    error names the keyword instead (``bone.sitee: unknown field 'sitee' in the keyword
    bone=; the fields of [bone] are: site, ...``). A TOML string's errors keep their line."""
    m = _QUOTED_LINE.fullmatch(message)
    if m is None or isinstance(config, str):
        return None
    field, reason = m["field"], m["reason"]
    table = field.split(".", 1)[0]
    if table in tables:
        where = f"the keyword {table}="
    elif isinstance(config, Mapping) and (table in config or field == "config_toml"):
        where = f"config[{table!r}]" if table in config else "config="
    else:
        return None
    unknown = _VALID_NAMES.search(reason)
    if unknown is None:
        return f"{field}: {reason} (in {where})"
    return f"{field}: {reason[: unknown.start()]} in {where}{reason[unknown.start() :]}"


@contextlib.contextmanager
def _as_given(config: str | Mapping | None, tables: Mapping[str, Any]):
    """Raises the server's configuration errors in the user's terms (:func:`said_as_given`)."""
    try:
        yield
    except InvalidArgumentError as e:
        said = said_as_given(e.message, config, tables)
        if said is None:
            raise
        raise InvalidArgumentError(said, e.code) from None


class _Backend:
    """The client, the session, and this env's use of the process's shared server (if its
    :class:`~osteodrill.Connection` gives neither ``address`` nor ``server``; in a Ray worker,
    its node's server instead: :mod:`osteodrill.cluster`).

    ``config`` is the env's ``config=``, ``tables`` its table keywords, checked against the
    tables the server lists (a ``TypeError`` naming ``owner`` for an unknown one) and merged
    with ``max_episode_steps`` into :attr:`config`, the configuration the sessions run."""

    def __init__(
        self,
        task: str,
        num_envs: int,
        autoreset_mode: str,
        config: str | Mapping | None,
        connection: Connection,
        seed: int = 0,
        batch_size: int | None = None,
        tables: Mapping[str, Any] | None = None,
        max_episode_steps: int | None = None,
        owner: str = "OsteodrillEnv",
    ):
        self.pid = os.getpid()
        self.connection = c = connection
        if c.resilient and (batch_size or num_envs) != num_envs:
            raise ValueError("resilient=True steps one session, call by call: give resilient=True or batch_size, not both")
        # Holds the use of the shared server (if any) until close().
        self._server_use = contextlib.ExitStack()
        self.client = self._open_client()
        self.sessions: list[Session] = []
        try:
            tables = tables or {}
            # (The server is asked for its tables only when there are keywords to check.)
            valid = config_tables(self.client) if tables else None
            self.config = merge_config(task, config, tables, max_episode_steps, owner, valid)
            self._new = dict(
                task=task, num_envs=num_envs, seed=int(seed), autoreset_mode=autoreset_mode, config=self.config, data_plane=c.data_plane
            )
            # Pipelined (batch_size K < num_envs): a session per group of K envs, group g seeded
            # s + g·K so that env i keeps the seed s + i it has in one session (osteodrill.envs.pipeline).
            k = batch_size or num_envs
            for g in range(num_envs // k):
                self.sessions.append(
                    self.client.create_session(
                        task, k, seed=int(seed) + g * k, autoreset_mode=autoreset_mode, config=self.config, data_plane=c.data_plane
                    )
                )
            self.session: Session = self.sessions[0]
            self.groups = Groups(self.sessions, k)
            if c.resilient:
                self.session = ResilientSession(self.session, self._reconnect, c.snapshot_every)  # type: ignore[assignment]
            name, ours = split_task(task)
            served = self.session.spec.version
            if name in TASK_VERSIONS and served != ours:
                raise VersionMismatchError(
                    f"the server runs {name}-v{served} where this client asked for {name}-v{ours}: "
                    f"install the osteodrill server and client of one release",
                    None,
                )
        except BaseException:
            self.close()
            raise

    def _open_client(self) -> Client:
        """A client of the connection's server: ``address``, ``server``, or a use of the
        process's shared one (held in ``_server_use``). ``token`` and ``tls`` go with the
        first two; the embedded server has neither."""
        c = self.connection
        if c.address is not None:
            return Client(c.address, timeout_s=c.timeout_s, token=c.token, tls=c.tls, step_timeout_s=c.step_timeout_s)
        server = self._server_use.enter_context(server_or_shared(c.server, c.threads))
        if c.server is not None:
            return Client(server.address, timeout_s=c.timeout_s, server=server, token=c.token, tls=c.tls, step_timeout_s=c.step_timeout_s)
        return Client(server.address, timeout_s=c.timeout_s, server=server, step_timeout_s=c.step_timeout_s)

    def _reconnect(self) -> Session:
        """A new session like the first on a live server: the process's embedded server
        (started again if it died), or ``address`` again (for a resilient session)."""
        for session in self.sessions:
            session.close()  # a dead server's errors are ignored
        self.client.close()
        self._server_use.close()
        self._server_use = contextlib.ExitStack()
        self.client = self._open_client()
        self.sessions = [self.client.create_session(**self._new)]
        return self.sessions[0]

    def close(self):
        if os.getpid() != self.pid:
            return  # a forked child's copy: the session and the server are the parent's
        if getattr(self, "groups", None) is not None:
            self.groups.cancel()
        for session in getattr(self, "sessions", ()):
            session.close()
        self.client.close()
        self._server_use.close()


def _check_render_mode(render_mode: str | None) -> None:
    if render_mode is not None and render_mode not in _RENDER_MODES:
        raise ValueError(
            f"render_mode must be None or one of {_RENDER_MODES}, got {render_mode!r} "
            "(gymnasium.make turns 'human' and 'rgb_array_list' into wrappers over 'rgb_array')"
        )


def _with_masks(info: Mapping[str, np.ndarray], mask: np.ndarray) -> dict[str, np.ndarray]:
    """A Gymnasium vector info dict: every field beside its ``_field`` mask. A plain ``dict``
    (every field decoded): TorchRL maps over vector infos with torch's pytree, which takes a
    ``dict`` subclass for a leaf. (A batch step's infos cost little beside the step; a
    one-env ``Env.step``'s stay lazy.)"""
    plain = _plain(info)
    return plain | dict.fromkeys(["_" + k for k in plain], mask)


def _plain(info: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``info`` as a plain dict, every value decoded (a :class:`LazyInfo` all at once)."""
    return info.as_dict() if isinstance(info, LazyInfo) else dict(info)


def _info_dict(info: Mapping[str, np.ndarray], i: int) -> LazyInfo:
    """The infos of env ``i`` as Python scalars, each taken from ``info`` when first read."""
    return LazyInfo(info.keys(), lambda k: info[k][i].item())


class OsteodrillEnv(gymnasium.Env):
    """One osteodrill environment. The task's own docs (observation and action tables,
    rewards, episode end) are in the spec (``env.unwrapped.spec_proto``) and the repository's
    ``env-server/sim/src/tasks/<task>.rs``.

    Args:
        task: ``"FeedControl"`` or ``"Breakthrough"`` (the newest version), or one version
            (``"FeedControl-v2"``).
        render_mode: ``None`` or ``"rgb_array"`` (bone layers met so far, the drill, the thrust trace).
        max_episode_steps: sets the task's time limit on the server.
        config: TOML string or mapping of tables.
        connection: where the server is and how to reach it, a :class:`~osteodrill.Connection`
            (its fields documented there: ``address``, ``server``, ``threads``, ``timeout_s``,
            ``step_timeout_s``, ``token``, ``tls``, ``data_plane``, ``resilient``,
            ``snapshot_every``). Default: ``Connection()``, the process's embedded server.
            Each field may be given as a keyword of its own instead (``address="host:port"``),
            which builds the Connection; ``connection=`` and a field keyword together are a
            ``TypeError``.
        **tables: configuration tables as keyword arguments (``bone={"site": "pedicle"}``):
            the top-level tables the server lists (:func:`config_tables`); another keyword
            is a ``TypeError`` naming it and listing them.

    ``connection`` is the env's Connection as an attribute. A pickled env carries its
    Connection without ``server`` or ``token``: unpickled, it uses the process's embedded
    server, or connects to ``address`` with ``$OSTEODRILL_TOKEN``.
    """

    metadata = {"render_modes": _RENDER_MODES, "render_fps": 100}

    def __init__(
        self,
        task: str = "FeedControl",
        render_mode: str | None = None,
        *,
        max_episode_steps: int | None = None,
        config: str | Mapping | None = None,
        connection: Connection | None = None,
        **tables: Any,
    ):
        _check_render_mode(render_mode)
        self.render_mode = render_mode
        self.connection = take_connection(connection, tables, type(self).__qualname__)
        with _as_given(config, tables):
            self._backend = _Backend(
                task,
                1,
                "disabled",
                config,
                self.connection,
                tables=tables,
                max_episode_steps=max_episode_steps,
                owner=type(self).__qualname__,
            )
        # What a pickled env is made again from (no server object, no token: an unpickled env
        # uses the process's embedded server, or connects to `address` with $OSTEODRILL_TOKEN).
        self._init = dict(task=task, render_mode=render_mode, config=self._backend.config, connection=self.connection.replace(token=None))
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
            a = discrete_action(action, self.action_space)
        else:
            a = fit_actions(action, self.action_space.shape, self.action_space, "action").reshape(self.session.action_shape)
        if isinstance(self._trace, _render.NoTrace):
            return self.session.step_one(a)
        r = self.session.step(a)
        self._trace.add(r.info)
        return r.obs[0], float(r.reward[0]), bool(r.terminated[0]), bool(r.truncated[0]), _info_dict(r.info, 0)

    def render(self):
        if self.render_mode == "rgb_array":
            return self._trace.frame(0)
        return None

    def get_state(self) -> bytes:
        """This env's complete state as bytes: physics, bone, generators, the task's memory,
        seed, episode counter and last outputs (:func:`~osteodrill.core.client.snapshot_envs`;
        about 7 KB). :meth:`set_state` loads it into an env of the same task and configuration,
        which then continues bit for bit. Through Gymnasium's wrappers:
        ``env.unwrapped.get_state()``."""
        return snapshot_envs(self.session)

    def set_state(self, state: bytes):
        """Loads :meth:`get_state`'s bytes (from this env or another of the same task and
        configuration, on this server or one with the same snapshot key) and returns the
        loaded env's (obs, info)."""
        obs, info, _ = restore_envs(self.session, state)
        self._trace.clear()
        self._trace.add(info)
        return obs[0], _info_dict(info, 0)

    def __getstate__(self):
        # A pickled env carries its state; unpickled, it is made again and the state loaded.
        return {"init": self._init, "state": self.get_state()}

    def __setstate__(self, d):
        self.__init__(**d["init"])
        self.set_state(d["state"])

    def close(self):
        # The session (and a use of the shared server) is also given back when an env is
        # garbage-collected unclosed, as libraries that build a throw-away env to read its
        # spaces leave it.
        if getattr(self, "_closer", None) is not None:
            self._closer()


class OsteodrillVectorEnv(gymnasium.vector.VectorEnv):
    """``num_envs`` osteodrill environments in one server session: one RPC per batch step.

    The other arguments (``task``, ``render_mode``, ``max_episode_steps``, ``config``,
    ``connection`` or its fields as keywords, ``**tables``) are those of :class:`OsteodrillEnv`.

    Args:
        num_envs: batch size.
        autoreset_mode: a ``gymnasium.vector.AutoresetMode`` (default NEXT_STEP). In SAME_STEP
            mode the infos of a step where an episode ended carry ``final_obs`` (an object
            array, None where no episode ended) and ``final_info`` (a dict of arrays), each
            with its ``_`` mask, as Gymnasium's own vector envs; the top-level infos of an env
            reset in that step are those of its last step too (the server sends one set).
        seed: the session's base seed (used until ``reset(seed=...)``).
        streaming: step over a bidirectional stream instead of unary calls.
        batch_size: envs per answer in asynchronous mode (below); default ``num_envs``. It
            must divide ``num_envs`` (``1 ≤ batch_size ≤ num_envs``).
        disable_env_checker: accepted and ignored (there is no passive checker on a vector env).

    With the shared-memory data plane (``Connection.data_plane``) each group of
    ``batch_size`` envs has its own region.

    Gymnasium's vector attributes are all here (``autoreset_mode``, ``num_envs``,
    ``single_*_space``, ``metadata``, ``spec``, ``render_mode``, ``np_random``) and its
    attribute protocol: the N envs are one session, so ``get_attr`` gives N equal values,
    ``call`` calls once, ``set_attr`` takes one value.

    **Asynchronous (pipelined) mode**, EnvPool's ``send``/``recv``. With ``batch_size = K``
    the N envs are N/K *groups* of K: group g is envs ``g·K … g·K + K − 1``, a server session
    of its own (``sessions[g]``). The server steps the groups in flight side by side while the
    caller works on the group it received last::

        envs = gymnasium.make_vec("osteodrill/FeedControl-v3", num_envs=1024, batch_size=256)
        envs.async_reset(seed=0)                     # or: obs, _ = envs.reset(seed=0); envs.send(policy(obs))
        while training:
            obs, reward, terminated, truncated, info = envs.recv()   # K envs: info["env_id"]
            envs.send(policy(obs), info["env_id"])

    - ``send(actions, env_id=None)`` steps the envs ``env_id`` names (row j of ``actions`` is
      env ``env_id[j]``'s action) and returns at once. ``env_id`` is a 1-D integer array
      naming one or more *whole* groups, each exactly once, in any order (as ``recv`` gave
      them, or ``np.arange(num_envs)``; ``None``: all envs), none of them in flight (sent or
      reset and not yet received). Anything else is an :class:`~osteodrill.InvalidArgumentError`
      (a ``ValueError``) naming ``env_id`` (or ``actions`` for a shape that does not fit), raised
      before anything is sent: the calls already in flight go on as before.
    - ``recv()`` waits for the first group to be answered and returns its K envs:
      ``(obs, reward, terminated, truncated, info)`` with ``info["env_id"]`` the group's env
      indices (ascending) beside the usual infos and ``_`` masks. Groups arrive in the order
      the server finishes them, not the order they were sent. A server error for a group is
      raised by the ``recv`` that takes it (the group is then no longer in flight).
      ``recv()`` with nothing in flight raises ``gymnasium.error.NoAsyncCallError``.
    - ``async_reset(seed=None)`` resets every env without waiting; ``recv()`` then returns
      each group's first observations (reward 0, not terminated or truncated, the reset
      infos). ``seed`` as in ``reset``.
    - ``reset(seed=..., options=...)`` and ``step(actions)`` stay synchronous: all N envs,
      every group at once, results in env order (no ``env_id`` info), exactly what this class
      with ``batch_size = num_envs`` returns. After ``reset`` every group is idle, ready for
      ``send``. They, ``async_reset`` and ``close`` do not mix with calls in flight:
      ``reset``/``step``/``async_reset`` raise ``gymnasium.error.AlreadyPendingCallError``
      until those are received; ``close`` gives them up.
    - Autoreset works per env as in synchronous mode (the server does it), in all three
      modes; in SAME_STEP mode ``recv``'s infos carry ``final_obs``/``final_info`` for its K
      envs.
    - Determinism: group g is created with base seed ``s + g·K`` (and ``reset(seed=...)``
      seeds it the same way, a per-env seed list sliced), so env i has the seed ``s + i``
      and the episode sequence it has in synchronous mode: its observations, rewards, flags
      and infos are bit-identical to the synchronous env's for the same actions, whatever
      order the groups arrive in and however the sends are interleaved. Only the order in
      which ``recv`` hands out the groups varies.
    - ``send``/``recv`` also work with ``batch_size = num_envs`` (one group). With
      ``batch_size < num_envs``, ``streaming`` and ``render_mode`` are refused (every
      group's calls are unary futures; frames need the whole batch), and ``session`` is
      group 0's session (``sessions`` has them all).
    """

    def __init__(
        self,
        task: str = "FeedControl",
        num_envs: int = 1,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        render_mode: str | None = None,
        *,
        max_episode_steps: int | None = None,
        seed: int = 0,
        streaming: bool = False,
        disable_env_checker: bool | None = None,
        config: str | Mapping | None = None,
        batch_size: int | None = None,
        connection: Connection | None = None,
        **tables: Any,
    ):
        # disable_env_checker: accepted because gymnasium.make takes it and users pass the same
        # keywords to make_vec; a vector entry point has no passive checker to disable.
        _check_render_mode(render_mode)
        self.autoreset_mode = _autoreset_mode(autoreset_mode)
        self.metadata = {"autoreset_mode": self.autoreset_mode, "render_modes": _RENDER_MODES, "render_fps": 100}
        self.render_mode = render_mode
        self.num_envs = int(num_envs)
        self.batch_size = self.num_envs if batch_size is None else int(batch_size)
        if not 1 <= self.batch_size <= self.num_envs or self.num_envs % self.batch_size:
            raise ValueError(f"batch_size = {batch_size!r} must divide num_envs = {self.num_envs} (1 ≤ batch_size ≤ num_envs)")
        self._pipelined = self.batch_size < self.num_envs
        if self._pipelined and (streaming or render_mode is not None):
            raise ValueError(
                f"batch_size < num_envs steps every group over unary calls in flight and renders no frames: "
                f"give streaming={streaming!r} or render_mode={render_mode!r}, or batch_size, not both"
            )
        self.connection = take_connection(connection, tables, type(self).__qualname__)
        if self.connection.resilient and streaming:
            raise ValueError("resilient=True steps call by call: give streaming=True or resilient=True, not both")
        with _as_given(config, tables):
            self._backend = _Backend(
                task,
                self.num_envs,
                _MODES[self.autoreset_mode],
                config,
                self.connection,
                seed,
                batch_size=self.batch_size,
                tables=tables,
                max_episode_steps=max_episode_steps,
                owner=type(self).__qualname__,
            )
        # What a pickled env is made again from (as OsteodrillEnv's: no server, no token).
        self._init = dict(
            task=task,
            num_envs=self.num_envs,
            autoreset_mode=_MODES[self.autoreset_mode],
            render_mode=render_mode,
            seed=seed,
            streaming=streaming,
            config=self._backend.config,
            batch_size=batch_size,
            connection=self.connection.replace(token=None),
        )
        self._closer = weakref.finalize(self, self._backend.close)
        self.spec_proto = self._backend.session.spec
        self.single_observation_space = space_from_spec(self.spec_proto.observation)
        self.single_action_space = space_from_spec(self.spec_proto.action)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._action_shape = (self.num_envs, *(self.single_action_space.shape or ()))
        self._groups = self._backend.groups
        if self._pipelined:
            self._step = self._groups.step_all
        else:
            self._step = self.session.step_streamed if streaming else self.session.step
        self._trace = _render.Trace(self.num_envs) if render_mode == "rgb_array" else _render.NoTrace()

    @property
    def session(self) -> Session:
        return self._backend.session

    @property
    def sessions(self) -> tuple[Session, ...]:
        """The groups' sessions, group g holding envs ``g·batch_size …`` (one without ``batch_size``)."""
        return tuple(self._groups.sessions)

    server_address = OsteodrillEnv.server_address

    def _one_session(self, what: str) -> Session:
        if self._pipelined:
            raise ValueError(f"{what} needs one session: this vector env steps {len(self._groups.sessions)} groups (batch_size)")
        return self.session

    def get_state(self, indices: Sequence[int] | None = None) -> bytes:
        """The complete state of the envs ``indices`` (default all) as bytes, as
        :meth:`OsteodrillEnv.get_state`'s (about 4-6 KB per env)."""
        return snapshot_envs(self._one_session("get_state"), indices)

    def set_state(self, state: bytes, indices: Sequence[int] | None = None):
        """Loads :meth:`get_state`'s bytes of n envs into the envs ``indices`` (default
        0 … n − 1) of this vector env (same task, configuration and autoreset mode); returns
        every env's (obs, infos) after the load."""
        obs, info, _ = restore_envs(self._one_session("set_state"), state, indices)
        self._trace.clear()
        self._trace.add(info)
        return obs, self._infos(info)

    def __getstate__(self):
        return {"init": self._init, "state": self.get_state()}

    def __setstate__(self, d):
        self.__init__(**d["init"])
        self.set_state(d["state"])

    @staticmethod
    def _infos(info: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        # Every env reports every field, so one all-true mask serves all "_name" keys.
        plain = _plain(info)
        return _with_masks(plain, np.ones(next(iter(plain.values())).shape[0], dtype=bool))

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None):
        if isinstance(seed, (list, tuple, np.ndarray)):
            if all(s is None for s in seed):
                seed = None
            elif any(s is None for s in seed):
                raise ValueError("reset(seed=[...]) needs a seed for every env, or None for all")
        mask = None if options is None else options.get("reset_mask")
        if self._pipelined:
            obs, info = self._groups.reset_all(seed, mask)
        else:
            obs, info, _ = self.session.reset(seed=seed, mask=mask)  # type: ignore[arg-type]  # Nones resolved above
        self._trace.clear(mask)
        self._trace.add(info)
        return obs, self._infos(info)

    def step(self, actions):
        r = self._step(fit_actions(actions, self._action_shape, self.action_space))
        self._trace.add(r.info)
        return self._step_tuple(r)

    def _step_tuple(self, r):
        infos = self._infos(r.info)
        if r.final_mask is not None and r.final_mask.any():
            # As Gymnasium's SyncVectorEnv: only on a step where an episode ended; final_obs
            # an object array (None where no episode ended), final_info a dict of arrays with
            # its own "_" masks (the step's ground truth, valid where the mask is set).
            mask = r.final_mask
            final_obs = np.full(mask.shape[0], None, dtype=object)
            for i in np.flatnonzero(mask):
                final_obs[i] = r.final_obs[i]
            final_info = _with_masks(r.info, mask)
            infos.update(final_obs=final_obs, _final_obs=mask, final_info=final_info, _final_info=mask)
        return r.obs, r.reward, r.terminated, r.truncated, infos

    def send(self, actions, env_id=None) -> None:
        """Steps the whole groups ``env_id`` names (default: all envs) with ``actions``, row j
        for env ``env_id[j]``, without waiting: ``recv`` gives the results (class docstring)."""
        self._groups.send(actions, env_id)

    def async_reset(self, seed: int | list[int] | None = None) -> None:
        """Resets every env without waiting (``seed`` as in :meth:`reset`); ``recv`` gives each
        group's first observations."""
        if isinstance(seed, (list, tuple, np.ndarray)) and any(s is None for s in seed):
            raise ValueError("async_reset(seed=[...]) needs a seed for every env")
        self._groups.async_reset(seed)

    def recv(self):
        """The first group answered: ``(obs, reward, terminated, truncated, info)`` of its
        ``batch_size`` envs, ``info["env_id"]`` their indices (class docstring)."""
        kind, g, result = self._groups.recv()
        k = self.batch_size
        if kind == "step":
            out = self._step_tuple(result)
        else:
            obs, info, _ = result
            out = (obs, np.zeros(k, dtype=np.float32), np.zeros(k, dtype=bool), np.zeros(k, dtype=bool), self._infos(info))
        out[4].update(env_id=np.arange(g * k, (g + 1) * k), _env_id=np.ones(k, dtype=bool))
        return out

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
                raise ValueError(f"set_attr({name!r}, values): the envs of one session share their attributes, so the values must be equal")
            values = values[0]
        setattr(self, name, values)

    def close_extras(self, **kwargs):
        if getattr(self, "_closer", None) is not None:
            self._closer()


# gymnasium.make reads the entry point's metadata to turn render_mode="human" or
# "rgb_array_list" into its wrappers over "rgb_array".
def _versioned(task: str, version: int | None) -> str:
    return task if version is None else f"{task}-v{version}"


def make_feed_control(version: int | None = None, **kwargs) -> OsteodrillEnv:
    return OsteodrillEnv(_versioned("FeedControl", version), **kwargs)


def make_breakthrough(version: int | None = None, **kwargs) -> OsteodrillEnv:
    return OsteodrillEnv(_versioned("Breakthrough", version), **kwargs)


def make_feed_control_vec(num_envs: int = 1, version: int | None = None, **kwargs) -> OsteodrillVectorEnv:
    return OsteodrillVectorEnv(_versioned("FeedControl", version), num_envs=num_envs, **kwargs)


def make_breakthrough_vec(num_envs: int = 1, version: int | None = None, **kwargs) -> OsteodrillVectorEnv:
    return OsteodrillVectorEnv(_versioned("Breakthrough", version), num_envs=num_envs, **kwargs)


for _make in (make_feed_control, make_breakthrough):
    _make.metadata = OsteodrillEnv.metadata  # type: ignore[attr-defined]
