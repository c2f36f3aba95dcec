"""Gymnasium-style hardline environments, in this process or on an env-server.

``make`` gives a ``gymnasium.Env``, ``make_vec`` a ``gymnasium.vector.VectorEnv`` with
Gymnasium's same-step autoreset, ``SafeEnv`` the Safety-Gymnasium six-tuple ``step``. Without
``server=`` the envs run in process (the native module); with ``server="host:port"`` on that
env-server; a seed gives the same trajectory either way. Costs are in ``info``:
``info["cost"]`` is the sum over the env's cost channels and ``info["cost_<name>"]`` each
channel.
"""

from __future__ import annotations

from typing import Any, Optional

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from hardline.backend import LocalBackend, RemoteBackend, backend
from hardline.client import Client, Handle, Space


def to_gym_space(s: Space) -> gymnasium.Space:
    if s.kind == "box":
        return spaces.Box(low=s.low, high=s.high, shape=s.shape, dtype=np.float32)
    if s.kind == "discrete":
        return spaces.Discrete(s.n)
    return spaces.Dict({name: to_gym_space(part) for name, part in s.parts})


def _unflatten(space: Space, row: np.ndarray) -> Any:
    """A flat observation row as the space's element (a dict of arrays for Dict spaces)."""
    if space.kind != "dict":
        return row.reshape(space.shape)
    out, start = {}, 0
    for name, part in space.parts:
        size = int(np.prod(part.shape))
        out[name] = row[start : start + size].reshape(part.shape)
        start += size
    return out


def _remote(b: LocalBackend | RemoteBackend) -> RemoteBackend:
    if not isinstance(b, RemoteBackend):
        raise AttributeError("this env runs in process: it has no server handle or client (make it with server=)")
    return b


def _flat_actions(space: Space, actions: Any, rows: int) -> np.ndarray:
    a = np.asarray(actions, dtype=np.float32)
    return a.reshape(rows, -1) if space.kind != "discrete" else a.reshape(rows, 1)


class HardlineEnv(gymnasium.Env):
    """One instance, in this process or (``server=`` / ``client=``) on an env-server. Closing
    the env frees its server handle."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 5}

    def __init__(self, env_id: str, server: Optional[str] = None, config: Optional[dict] = None,
                 seed: Optional[int] = None, render_mode: Optional[str] = None, token: Optional[str] = None,
                 client: Optional[Client] = None):
        self.backend = backend(env_id, 1, server, config, seed, token, client)
        spec = self.backend.spec
        self.spec_ = spec
        self.observation_space = to_gym_space(spec.observation_space)
        self.action_space = to_gym_space(spec.action_space)
        self.render_mode = render_mode
        # The next episode's first (obs, info), already reset by the server.
        self._pending: Optional[tuple[Any, dict]] = None
        self._closed = False
        self._cost_keys = [f"cost_{name}" for name in spec.cost_channels]

    @property
    def handle(self) -> Handle:
        """The server handle (an env on a server only)."""
        return _remote(self.backend).handle

    @property
    def client(self) -> Client:
        """The server's client (an env on a server only)."""
        return _remote(self.backend).client

    # -- Gymnasium API -------------------------------------------------------------------------

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        if seed is None and self._pending is not None:
            # The server reset this instance in the step that ended the episode (same-step
            # autoreset); that episode is the next one, exactly as in a vector env.
            obs, info = self._pending
            self._pending = None
            return obs, info
        obs, infos = self.backend.reset(seed)
        self._pending = None
        return self._obs(obs[0]), self._info(infos[0], None)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        r = self.backend.step(_flat_actions(self.spec_.action_space, action, 1))
        costs = r.costs[0]
        terminated, truncated = bool(r.terminated[0]), bool(r.truncated[0])
        if terminated or truncated:
            obs = self._obs(r.final_obs[0])
            info = self._info(r.final_infos[0], costs)
            self._pending = (self._obs(r.obs[0]), self._info(r.infos[0], None))
        else:
            obs, info = self._obs(r.obs[0]), self._info(r.infos[0], costs)
        return obs, float(r.rewards[0]), terminated, truncated, info

    def render(self) -> Optional[np.ndarray]:  # type: ignore[override]
        if self.render_mode != "rgb_array":
            return None
        return self.backend.render(0)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self.backend.close()

    # -- for safety layers --------------------------------------------------------------------

    def cost(self, actions: Any) -> tuple:
        """``(costs, infos)`` that each candidate action would incur now; nothing changes."""
        a = np.asarray(actions, dtype=np.float32).reshape(-1, self.spec_.action_dim)
        costs, infos = self.backend.cost(a)
        return costs, [self._info(row, None) for row in infos]

    def compute_reward(self, achieved_goal: Any, desired_goal: Any, info: Any = None) -> np.ndarray:
        """Gymnasium-Robotics' ``GoalEnv.compute_reward``, which HER (SB3's
        ``HerReplayBuffer``) relabels with: the reward of each achieved goal against its desired
        goal, ``[..., goal_dim]`` arrays in, ``[...]`` rewards out; ``info`` is unused (the
        reward depends on the goals and the config only)."""
        a = np.asarray(achieved_goal, dtype=np.float32)
        d = np.asarray(desired_goal, dtype=np.float32)
        dim = a.shape[-1] if a.ndim else 1
        r = self.backend.compute_reward(a.reshape(-1, dim), d.reshape(-1, dim))
        return r.reshape(a.shape[:-1])

    def snapshot(self) -> bytes:
        return self.backend.snapshot(0)

    def restore(self, snapshot: bytes) -> None:
        self._pending = None
        self.backend.restore(snapshot, 0)

    # -- helpers ------------------------------------------------------------------------------

    def _obs(self, row: np.ndarray) -> Any:
        return _unflatten(self.spec_.observation_space, row)

    def _info(self, row: np.ndarray, costs: Optional[np.ndarray]) -> dict:
        info = dict(zip(self.spec_.info_keys, row.tolist()))
        if costs is not None:
            values = costs.tolist()
            info["cost"] = float(sum(values))
            info.update(zip(self._cost_keys, values))
        return info


def make(env_id: str, server: Optional[str] = None, config: Optional[dict] = None, seed: Optional[int] = None,
         render_mode: Optional[str] = None, token: Optional[str] = None) -> HardlineEnv:
    """A ``gymnasium.Env``: in this process, or on the env-server at ``server``."""
    return HardlineEnv(env_id, server=server, config=config, seed=seed, render_mode=render_mode, token=token)


class SafeEnv(gymnasium.Wrapper):
    """Safety-Gymnasium's API: ``step`` returns ``(obs, reward, cost, terminated, truncated, info)``.

    ``cost`` is ``info["cost"]`` (the sum of the channels), or one channel if ``channel`` names it.
    """

    def __init__(self, env: HardlineEnv, channel: Optional[str] = None):
        super().__init__(env)
        self._key = "cost" if channel is None else f"cost_{channel}"

    def step(self, action: Any) -> tuple:  # type: ignore[override]
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, info[self._key], terminated, truncated, info


class HardlineVectorEnv(gymnasium.vector.VectorEnv):
    """``num_envs`` instances stepped together: in this process, or in one server handle
    stepped with one batched call (``server=``).

    Same-step autoreset, as Gymnasium documents it: when instance i ends, ``obs[i]`` is already
    the next episode's first observation and ``info["final_obs"][i]`` / ``info["final_info"]``
    hold the last one (masks ``info["_final_obs"]``, ``info["final_info"]["_<key>"]``).
    Observations are float32 arrays, new each step (remote: read-only views of the received
    message, no copy).
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": ["rgb_array"]}

    def __init__(self, env_id: str, num_envs: int, server: Optional[str] = None, config: Optional[dict] = None,
                 seed: Optional[int] = None, token: Optional[str] = None, render_mode: Optional[str] = None):
        self.backend = backend(env_id, num_envs, server, config, seed, token)
        spec = self.spec_ = self.backend.spec
        self.num_envs = num_envs
        self.single_observation_space = to_gym_space(spec.observation_space)
        self.single_action_space = to_gym_space(spec.action_space)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.render_mode = render_mode
        self._closed = False
        self._info_names = [(key, f"_{key}") for key in spec.info_keys]
        self._cost_names = [(f"cost_{name}", f"_cost_{name}") for name in spec.cost_channels]
        self._all: np.ndarray = np.ones(num_envs, dtype=bool)
        self._all.flags.writeable = False

    @property
    def handle(self) -> Handle:
        """The server handle (an env on a server only)."""
        return _remote(self.backend).handle

    @property
    def client(self) -> Client:
        """The server's client (an env on a server only)."""
        return _remote(self.backend).client

    def reset(self, *, seed: Any = None, options: Optional[dict] = None) -> tuple[Any, dict]:
        if isinstance(seed, (list, tuple)):
            if list(seed) != [seed[0] + i for i in range(self.num_envs)]:
                raise ValueError("hardline seeds instance i with seed + i: pass an int, or [s, s+1, ...]")
            seed = seed[0]
        if seed is not None:
            self._np_random, self._np_random_seed = gymnasium.utils.seeding.np_random(seed)
        obs, infos = self.backend.reset(seed)
        return self._obs(obs), self._infos(infos, None)

    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict]:
        r = self.backend.step(_flat_actions(self.spec_.action_space, actions, self.num_envs))
        infos = self._infos(r.infos, r.costs)
        final = r.final_indices
        if len(final):
            n = self.num_envs
            final_obs: np.ndarray = np.full(n, None, dtype=object)
            rows = r.final_obs
            for j, i in enumerate(final.tolist()):
                final_obs[i] = _unflatten(self.spec_.observation_space, rows[j])
            mask: np.ndarray = np.zeros(n, dtype=bool)
            mask[final] = True
            mask.flags.writeable = False  # shared by every "_key" entry below
            # One table of every key's final values; each key reads a column view of it.
            table = np.zeros((len(self._info_names), n), dtype=np.float32)
            table[:, final] = r.final_infos.T
            final_info = {}
            for k, (key, mask_key) in enumerate(self._info_names):
                final_info[key], final_info[mask_key] = table[k], mask
            infos.update({"final_obs": final_obs, "_final_obs": mask, "final_info": final_info, "_final_info": mask})
        rewards: np.ndarray = r.rewards.astype(np.float64)
        return self._obs(r.obs), rewards, r.terminated, r.truncated, infos

    def render(self) -> Optional[tuple]:  # type: ignore[override]
        if self.render_mode != "rgb_array":
            return None
        return tuple(self.backend.render(i) for i in range(self.num_envs))

    def close_extras(self, **kwargs: Any) -> None:
        if not self._closed:
            self._closed = True
            self.backend.close()

    def _obs(self, rows: np.ndarray) -> Any:
        space = self.spec_.observation_space
        if space.kind != "dict":
            return rows.reshape((self.num_envs, *space.shape))
        out, start = {}, 0
        for name, part in space.parts:
            size = int(np.prod(part.shape))
            out[name] = rows[:, start : start + size].reshape((self.num_envs, *part.shape))
            start += size
        return out

    def _infos(self, rows: np.ndarray, costs: Optional[np.ndarray]) -> dict:
        # Every entry is valid for every instance: one shared read-only all-true mask.
        mask = self._all
        infos = {}
        columns = rows.T
        for k, (key, mask_key) in enumerate(self._info_names):
            infos[key], infos[mask_key] = columns[k], mask
        if costs is not None:
            infos["cost"], infos["_cost"] = costs.sum(axis=1), mask
            columns = costs.T
            for c, (key, mask_key) in enumerate(self._cost_names):
                infos[key], infos[mask_key] = columns[c], mask
        return infos


def make_vec(env_id: str, num_envs: int, server: Optional[str] = None, config: Optional[dict] = None,
             seed: Optional[int] = None, token: Optional[str] = None) -> HardlineVectorEnv:
    """A ``gymnasium.vector.VectorEnv`` of ``num_envs`` instances: in this process, or in one
    handle on the env-server at ``server``."""
    return HardlineVectorEnv(env_id, num_envs, server=server, config=config, seed=seed, token=token)
