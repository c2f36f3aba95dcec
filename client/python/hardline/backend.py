"""Where a Gymnasium env's instances live: in this process (:class:`LocalBackend`, the native
module ``hardline._native``) or on an env-server (:class:`RemoteBackend`). Both run the same
Rust envs, so a seed gives the same trajectory either way; :mod:`hardline.gym` builds its
classes on whichever it is given.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from types import ModuleType
from typing import Any, Optional, Sequence, Union

import grpc
import numpy as np

from hardline.client import Client, Handle, HardlineError, Spec, tensor
from hardline.png import decode_rgba
from hardline.v1 import env_pb2 as pb

_native: Optional[ModuleType]
try:
    from hardline import _native
except ImportError:  # built without the native module (no Rust toolchain): remote only
    _native = None

_F32 = np.float32


def native_available() -> bool:
    """Whether the in-process envs were built into this installation."""
    return _native is not None


@dataclass
class StepResult:
    """One batched step: ``[n, …]`` arrays, and for the ``m`` instances whose episode ended
    their indices and final observations / infos (``[m, …]``)."""

    obs: np.ndarray
    rewards: np.ndarray
    costs: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    infos: np.ndarray
    final_indices: np.ndarray
    final_obs: np.ndarray
    final_infos: np.ndarray


class RemoteBackend:
    """A handle of ``num_envs`` instances on an env-server."""

    def __init__(self, env_id: str, num_envs: int, server: str, config: Optional[dict] = None,
                 seed: Optional[int] = None, token: Optional[str] = None, client: Optional[Client] = None):
        self._own_client = client is None
        self.client = client or Client(server, token=token)
        try:
            self.handle: Handle = self.client.make(env_id, config, num_envs=num_envs, seed=seed)
        except BaseException:
            if self._own_client:
                self.client.close()
            raise
        self.spec: Spec = self.handle.spec
        self.num_envs = self.handle.num_envs

    def reset(self, seed: Optional[int]) -> tuple:
        r = self.client.reset(self.handle, seed)
        return tensor(r.observations), tensor(r.infos)

    def step(self, actions: np.ndarray) -> StepResult:
        r = self.client.step(self.handle, actions)
        return StepResult(
            obs=tensor(r.observations), rewards=tensor(r.rewards), costs=tensor(r.costs),
            terminated=np.array(r.terminated, dtype=bool), truncated=np.array(r.truncated, dtype=bool),
            infos=tensor(r.infos), final_indices=np.array(r.final_indices, dtype=np.intp),
            final_obs=tensor(r.final_observations), final_infos=tensor(r.final_infos),
        )

    def cost(self, actions: np.ndarray, index: int = 0) -> tuple:
        return self.client.cost(self.handle, actions, index=index)

    def compute_reward(self, achieved: np.ndarray, desired: np.ndarray) -> np.ndarray:
        return self.client.compute_reward(self.handle, achieved, desired)

    def snapshot(self, index: int = 0) -> bytes:
        return self.client.snapshot(self.handle, index)

    def restore(self, snapshot: bytes, index: int = 0) -> None:
        self.client.restore(self.handle, snapshot, index)

    def render(self, index: int = 0) -> np.ndarray:
        return decode_rgba(self.client.render(self.handle, index))[:, :, :3]

    def close(self) -> None:
        try:
            self.client.close_handle(self.handle)
        finally:
            if self._own_client:
                self.client.close()


def _raise_native(e: Exception) -> HardlineError:
    code, message = e.args
    return HardlineError(grpc.StatusCode[code], message)


class LocalBackend:
    """``num_envs`` instances in this process (``hardline._native.VecEnv``): each step writes
    into fresh NumPy arrays, with the GIL released while the envs step.

    Make's ``seed`` is kept, as the server keeps it, for the first reset that gives none.
    """

    def __init__(self, env_id: str, num_envs: int, config: Optional[dict] = None, seed: Optional[int] = None):
        if _native is None:
            raise HardlineError(
                grpc.StatusCode.FAILED_PRECONDITION,
                "this hardline has no native module (it was installed without a Rust toolchain, or "
                "it is imported from the source tree client/python instead of the installed package), "
                "so envs cannot run in process: pass server='host:port' of an env-server, or install "
                "with cargo available (pip install ./client/python)",
            )
        self._native: Any = _native
        self._closed = False
        self._env: Any = self._call(_native.VecEnv, env_id, json.dumps(config or {}), num_envs)
        self.spec: Spec = Spec.from_pb(pb.EnvSpec.FromString(self._env.spec()))
        self.num_envs = num_envs
        self._pending_seed = seed
        s = self.spec
        self._shapes = (s.obs_dim, len(s.cost_channels), len(s.info_keys))

    def reset(self, seed: Optional[int]) -> tuple:
        if seed is None:
            seed, self._pending_seed = self._pending_seed, None
        else:
            self._pending_seed = None
        n, (o, _, k) = self.num_envs, self._shapes
        obs, info = np.empty((n, o), _F32), np.empty((n, k), _F32)
        self._call(self._env.reset, seed, obs, info)
        return obs, info

    def step(self, actions: np.ndarray) -> StepResult:
        n, (o, c, k) = self.num_envs, self._shapes
        a = np.ascontiguousarray(actions, dtype=_F32).reshape(n, -1)
        obs, rewards, costs = np.empty((n, o), _F32), np.empty(n, _F32), np.empty((n, c), _F32)
        terminated: np.ndarray = np.empty(n, bool)
        truncated: np.ndarray = np.empty(n, bool)
        has_final: np.ndarray = np.empty(n, bool)
        infos, final_obs, final_infos = np.empty((n, k), _F32), np.empty((n, o), _F32), np.empty((n, k), _F32)
        ended = self._call(self._env.step, a, obs, rewards, costs, terminated, truncated, infos, has_final,
                           final_obs, final_infos)
        if ended:
            final = np.flatnonzero(has_final)
            final_obs, final_infos = final_obs[final], final_infos[final]
        else:
            final, final_obs, final_infos = _NO_INDICES, final_obs[:0], final_infos[:0]
        return StepResult(obs, rewards, costs, terminated, truncated, infos, final, final_obs, final_infos)

    def cost(self, actions: np.ndarray, index: int = 0) -> tuple:
        a = np.ascontiguousarray(actions, dtype=_F32).reshape(-1, max(self.spec.action_dim, 1))
        return self._call(self._env.cost, index, a)

    def compute_reward(self, achieved: np.ndarray, desired: np.ndarray) -> np.ndarray:
        return self._call(self._env.compute_reward, np.ascontiguousarray(achieved, dtype=_F32),
                          np.ascontiguousarray(desired, dtype=_F32))

    def snapshot(self, index: int = 0) -> bytes:
        return self._call(self._env.snapshot, index)

    def restore(self, snapshot: bytes, index: int = 0) -> None:
        self._call(self._env.restore, index, snapshot)

    def render(self, index: int = 0, width: int = 600, height: int = 600) -> np.ndarray:
        return self._call(self._env.render, index, width, height)[:, :, :3]

    def close(self) -> None:
        self._closed = True

    def _call(self, method: Any, *args: Any) -> Any:
        if self._closed:
            raise HardlineError(grpc.StatusCode.FAILED_PRECONDITION, "the env is closed")
        try:
            return method(*args)
        except self._native.NativeError as e:
            raise _raise_native(e) from None


_NO_INDICES: np.ndarray = np.zeros(0, dtype=np.intp)


def backend(env_id: str, num_envs: int, server: Optional[str], config: Optional[dict], seed: Optional[int],
            token: Optional[str] = None,
            client: Optional[Client] = None) -> Union[LocalBackend, RemoteBackend]:
    """In process when neither ``server`` nor ``client`` is given, else on that server."""
    if server is None and client is None:
        if token is not None:
            raise ValueError("token= is for an env-server: pass server= too")
        return LocalBackend(env_id, num_envs, config, seed)
    return RemoteBackend(env_id, num_envs, server or "", config, seed, token, client)


__all__: Sequence[str] = ("LocalBackend", "RemoteBackend", "StepResult", "backend", "native_available")
