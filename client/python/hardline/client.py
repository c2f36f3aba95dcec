"""The hardline.v1 calls over gRPC, with tensors decoded by ``np.frombuffer`` (no copies)."""

from __future__ import annotations

import json
import os
import queue
import threading
from dataclasses import dataclass
from typing import Any, Optional, Sequence, Union

import grpc
import numpy as np

from hardline.v1 import env_pb2 as pb
from hardline.v1 import env_pb2_grpc as rpc

_F32: np.dtype = np.dtype("<f4")


class HardlineError(Exception):
    """A call the server refused (or could not be reached for).

    ``code`` is the ``grpc.StatusCode`` (``INVALID_ARGUMENT``, ``NOT_FOUND``,
    ``FAILED_PRECONDITION``, ``RESOURCE_EXHAUSTED``, ``UNAUTHENTICATED``, ``PERMISSION_DENIED``,
    ``UNAVAILABLE`` when the connection is lost); ``message`` is the server's explanation.
    """

    def __init__(self, code: grpc.StatusCode, message: str):
        super().__init__(f"{code.name}: {message}")
        self.code = code
        self.message = message


def tensor(t: pb.Tensor) -> np.ndarray:
    """A wire tensor as a read-only float32 array viewing the message's bytes."""
    return np.frombuffer(t.data, dtype=_F32).reshape(tuple(t.shape))


def to_tensor(values: Any, rows: int) -> pb.Tensor:
    a = np.ascontiguousarray(values, dtype=_F32).reshape(rows, -1)
    return pb.Tensor(shape=list(a.shape), data=a.tobytes())


@dataclass(frozen=True)
class Space:
    """A space as the server describes it: ``kind`` is "box", "discrete" or "dict"."""

    kind: str
    shape: tuple = ()
    low: Optional[np.ndarray] = None
    high: Optional[np.ndarray] = None
    n: int = 0
    parts: tuple = ()  # ((name, Space), ...) for "dict"

    @staticmethod
    def from_pb(s: pb.Space) -> Space:
        which = s.WhichOneof("kind")
        if which == "box":
            return Space._box(s.box)
        if which == "discrete":
            return Space("discrete", n=s.discrete)
        if which == "dict":
            return Space("dict", parts=tuple((p.name, Space._box(p.space)) for p in s.dict.parts))
        raise ValueError(f"unknown space kind {which!r}")

    @staticmethod
    def _box(b: pb.BoxSpace) -> Space:
        shape = tuple(b.shape)
        low = np.asarray(b.low, dtype=np.float32).reshape(shape)
        high = np.asarray(b.high, dtype=np.float32).reshape(shape)
        return Space("box", shape=shape, low=low, high=high)


@dataclass(frozen=True)
class Spec:
    env_id: str
    observation_space: Space
    action_space: Space
    cost_channels: tuple
    info_keys: tuple
    reward_range: tuple
    max_episode_steps: Optional[int]
    obs_dim: int
    action_dim: int
    backup_policies: tuple = ()
    # (info key, is a 0/1 rate) per task metric, read from an episode's final info.
    task_metrics: tuple = ()

    @staticmethod
    def from_pb(s: pb.EnvSpec) -> Spec:
        return Spec(
            env_id=s.env_id,
            observation_space=Space.from_pb(s.observation_space),
            action_space=Space.from_pb(s.action_space),
            cost_channels=tuple(s.cost_channels),
            info_keys=tuple(s.info_keys),
            reward_range=(s.reward_min, s.reward_max),
            max_episode_steps=s.max_episode_steps if s.HasField("max_episode_steps") else None,
            obs_dim=s.obs_dim,
            action_dim=s.action_dim,
            backup_policies=tuple(s.backup_policies),
            task_metrics=tuple((m.info_key, m.rate) for m in s.task_metrics),
        )


@dataclass(frozen=True)
class Rollout:
    """What a rollout gave: ``[plans, K, H, …]`` arrays; steps past ``lengths[p, k]`` are 0."""

    actions: np.ndarray
    rewards: np.ndarray
    costs: np.ndarray
    infos: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    lengths: np.ndarray


@dataclass(frozen=True)
class Handle:
    """A batch of ``num_envs`` instances on the server."""

    id: str
    spec: Spec
    num_envs: int


def _error(e: grpc.RpcError, answered: bool = True) -> HardlineError:
    """The call's failure in words a person can act on; ``answered``: whether this client's
    server has answered a call before (else nothing may be listening there at all)."""
    code = e.code() if callable(getattr(e, "code", None)) else grpc.StatusCode.UNKNOWN
    details = e.details() if callable(getattr(e, "details", None)) else str(e)
    lowered = details.lower()
    if "http1" in lowered or "http2 header with status: 404" in lowered or "status: 404" in lowered:
        # A gRPC call to env-server's JSON port (or another HTTP server).
        details = (f"this address answers HTTP, not gRPC ({details}): it is probably env-server's "
                   "--http-addr; connect to its --grpc-addr port")
    elif code == grpc.StatusCode.UNAVAILABLE and "too many connections" in details:
        details = f"the server refused the connection, it is at its connection limit ({details}); retry later"
    elif code == grpc.StatusCode.UNAVAILABLE and not answered:
        details = (f"cannot reach an env-server there ({details}): is env-server running, and is this "
                   "its --grpc-addr port (host:port or http://host:port), not its --http-addr?")
    elif code == grpc.StatusCode.UNAVAILABLE:
        details = f"lost connection to the server ({details}); its handles are reclaimed after the idle timeout"
    return HardlineError(code, details)


_CODES = {code.value[0]: code for code in grpc.StatusCode}
_END = object()


class _Session:
    """One long-lived ``Session`` stream: a call is a request on it and the next response.

    grpcio answers a message on an open stream faster than it sets up a unary call, so the hot
    path (``step``) goes here. One call at a time (the lock), as the server answers in order.
    """

    def __init__(self, stub: rpc.EnvServiceStub) -> None:
        self._requests: queue.SimpleQueue = queue.SimpleQueue()
        self._responses = stub.Session(iter(self._requests.get, _END))
        self._next_id = 0
        self._lock = threading.Lock()

    def call(self, **call: Any) -> Any:
        with self._lock:
            request_id = self._next_id
            self._next_id += 1
            self._requests.put(pb.SessionRequest(request_id=request_id, **call))
            try:
                r = next(self._responses)
            except grpc.RpcError as e:
                raise _error(e) from None
            except StopIteration:
                raise HardlineError(grpc.StatusCode.UNAVAILABLE, "the server ended the session") from None
        which = r.WhichOneof("result")
        if r.request_id != request_id or which is None:
            raise HardlineError(grpc.StatusCode.INTERNAL, "session answered another request")
        if which == "error":
            raise HardlineError(_CODES.get(r.error.code, grpc.StatusCode.UNKNOWN), r.error.message)
        return getattr(r, which)

    def close(self) -> None:
        self._requests.put(_END)


Pem = Union[bytes, str, "os.PathLike[str]"]


def _pem(value: Optional[Pem]) -> Optional[bytes]:
    """PEM bytes as given, or read from a path."""
    if value is None or isinstance(value, bytes):
        return value
    with open(value, "rb") as f:
        return f.read()


class Client:
    """A connection to one env-server, e.g. ``Client("127.0.0.1:50051")``.

    A server started with ``--tls-cert`` is reached with ``Client("https://host:port")``
    (``grpc.ssl_channel_credentials``): ``ca_cert`` is the CA its certificate must chain to
    (default: gRPC's trusted roots), ``client_cert`` and ``client_key`` the certificate to show
    a server with ``--tls-client-ca`` (mutual TLS), ``server_name`` the name to check the
    certificate against when it is not the target's host. Each PEM argument is bytes or a path.
    With any of them a bare ``host:port`` is reached over TLS; an ``http://`` target with them
    is refused.
    """

    def __init__(self, target: str = "127.0.0.1:50051", token: Optional[str] = None, *,
                 ca_cert: Optional[Pem] = None, client_cert: Optional[Pem] = None,
                 client_key: Optional[Pem] = None, server_name: Optional[str] = None):
        self.target = target
        options: list[tuple[str, Any]] = [
                   ("grpc.max_receive_message_length", 256 << 20), ("grpc.max_send_message_length", 256 << 20),
                   # No transparent retries: a server at its --max-connections answers a new
                   # connection with GOAWAY (REFUSED_STREAM), which gRPC would otherwise retry
                   # in a tight reconnect loop until the call's deadline (forever without one).
                   # The call fails at once with UNAVAILABLE instead; the next call reconnects.
                   ("grpc.enable_retries", 0)]
        tls_settings = any(v is not None for v in (ca_cert, client_cert, client_key, server_name))
        if (client_cert is None) != (client_key is None):
            raise ValueError("client_cert and client_key come together: give both or neither")
        if target.startswith("http://"):
            if tls_settings:
                raise ValueError(f"{target!r} is plaintext but TLS settings were given: use https://")
            address, secure = target[len("http://"):], False
        elif target.startswith("https://"):
            address, secure = target[len("https://"):], True
        else:
            address, secure = target, tls_settings
        if secure:
            credentials = grpc.ssl_channel_credentials(
                root_certificates=_pem(ca_cert), private_key=_pem(client_key), certificate_chain=_pem(client_cert))
            if server_name is not None:
                options.append(("grpc.ssl_target_name_override", server_name))
            self._channel = grpc.secure_channel(address, credentials, options=options)
        else:
            self._channel = grpc.insecure_channel(address, options=options)
        if token is not None:
            self._channel = grpc.intercept_channel(self._channel, _BearerToken(token))
        self._stub = rpc.EnvServiceStub(self._channel)
        self._session: Optional[_Session] = None
        self._answered = False  # whether the server has answered a call yet

    def close(self) -> None:
        if self._session is not None:
            self._session.close()
        self._channel.close()

    def _call(self, method: Any, request: Any) -> Any:
        try:
            reply = method(request)
        except grpc.RpcError as e:  # grpc.Call carries code() and details()
            raise _error(e, self._answered) from None
        self._answered = True
        return reply

    def _stream(self) -> _Session:
        if self._session is None:
            self._session = _Session(self._stub)
        return self._session

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def server_info(self) -> pb.ServerInfoResponse:
        return self._call(self._stub.ServerInfo, pb.ServerInfoRequest())

    def list_envs(self) -> list:
        """Every registered env as ``(env_id, description, default_config, Spec)``."""
        r = self._call(self._stub.ListEnvs, pb.ListEnvsRequest())
        return [(e.env_id, e.description, json.loads(e.default_config_json), Spec.from_pb(e.spec)) for e in r.envs]

    def make(self, env_id: str, config: Optional[dict] = None, num_envs: int = 1, seed: Optional[int] = None) -> Handle:
        request = pb.MakeRequest(env_id=env_id, config_json=json.dumps(config or {}), num_envs=num_envs)
        if seed is not None:
            request.seed = seed
        r = self._call(self._stub.Make, request)
        return Handle(r.handle, Spec.from_pb(r.spec), r.num_envs)

    def reset(self, handle: Handle, seed: Optional[int] = None) -> pb.ResetResponse:
        request = pb.ResetRequest(handle=handle.id)
        if seed is not None:
            request.seed = seed
        return self._call(self._stub.Reset, request)

    def step(self, handle: Handle, actions: Any) -> pb.StepResponse:
        """Steps every instance; ``actions`` has one row per instance. Travels on the Session stream."""
        request = pb.StepRequest(handle=handle.id, actions=to_tensor(actions, handle.num_envs))
        try:
            return self._stream().call(step=request)
        except HardlineError as e:
            if e.code == grpc.StatusCode.UNAVAILABLE:
                self._session = None  # a broken stream is reopened by the next call
            raise

    def cost(self, handle: Handle, actions: Any, index: int = 0, snapshots: Sequence[bytes] = ()) -> tuple:
        """``(costs [m, channels], infos [m, keys])`` of m candidate actions, state untouched:
        at instance ``index``'s live state, or each at its own snapshot."""
        a = np.ascontiguousarray(actions, dtype=_F32)
        rows = a.shape[0] if a.ndim > 0 else 1
        request = pb.CostRequest(handle=handle.id, index=index, candidate_actions=to_tensor(a, rows), snapshots=list(snapshots))
        r = self._call(self._stub.Cost, request)
        return tensor(r.costs), tensor(r.infos)

    def rollout(self, handle: Handle, actions: Any, horizon: int, backup: Optional[str] = None,
                indices: Sequence[int] = (), snapshots: Sequence[bytes] = (),
                include_backup: bool = False) -> Rollout:
        """Multi-step what-if, state untouched. ``actions`` is ``[plans, K, H, action_dim]`` (every
        step given) or, with ``backup`` (a name in ``spec.backup_policies``), ``[plans, K,
        action_dim]``: each candidate's first action, then the backup for ``H - 1`` steps. Plans
        start at the live states of ``indices`` (default: instance 0) or at ``snapshots``. With
        ``include_backup`` each plan also holds the backup's own rollout as candidate ``K``."""
        a = np.ascontiguousarray(actions, dtype=_F32)
        want = 3 if backup is not None else 4
        if a.ndim != want or a.shape[-1] != handle.spec.action_dim:
            raise ValueError(f"actions must be [plans, K{'' if backup is not None else ', H'}, action_dim], got shape {a.shape}")
        plans, candidates = a.shape[0], a.shape[1]
        request = pb.RolloutRequest(
            handle=handle.id, indices=list(indices), snapshots=list(snapshots), candidates=candidates,
            horizon=horizon, actions=pb.Tensor(shape=[a.size], data=a.tobytes()), include_backup=include_backup)
        if backup is not None:
            request.backup = handle.spec.backup_policies.index(backup)
        r = self._call(self._stub.Rollout, request)
        candidates += int(include_backup)
        return Rollout(actions=tensor(r.actions), rewards=tensor(r.rewards), costs=tensor(r.costs),
                       infos=tensor(r.infos),
                       terminated=np.array(r.terminated, dtype=bool).reshape(plans, candidates, horizon),
                       truncated=np.array(r.truncated, dtype=bool).reshape(plans, candidates, horizon),
                       lengths=np.array(r.lengths, dtype=np.uint32).reshape(plans, candidates))

    def compute_reward(self, handle: Handle, achieved: Any, desired: Any) -> np.ndarray:
        """The rewards ``[N]`` of N goal pairs of a goal env (HER's relabelling), state untouched:
        ``achieved`` and ``desired`` are ``[N, goal_dim]`` (or flat ``[N * goal_dim]``) arrays,
        reward ``i`` that of reaching ``achieved[i]`` when ``desired[i]`` was the goal — the
        float32 the env computes in process. A non-goal env, goals of other sizes or non-finite
        goals raise ``INVALID_ARGUMENT``."""
        def goals(values: Any) -> pb.Tensor:
            a = np.ascontiguousarray(values, dtype=_F32)
            a = a.reshape(-1, a.shape[-1]) if a.ndim >= 2 else a.reshape(-1)
            return pb.Tensor(shape=list(a.shape), data=a.tobytes())
        request = pb.ComputeRewardRequest(handle=handle.id, achieved=goals(achieved), desired=goals(desired))
        return tensor(self._call(self._stub.ComputeReward, request).rewards)

    def snapshot(self, handle: Handle, index: int = 0) -> bytes:
        return self._call(self._stub.Snapshot, pb.SnapshotRequest(handle=handle.id, index=index)).snapshot

    def restore(self, handle: Handle, snapshot: bytes, index: int = 0) -> None:
        self._call(self._stub.Restore, pb.RestoreRequest(handle=handle.id, index=index, snapshot=snapshot))

    def render(self, handle: Handle, index: int = 0, width: int = 600, height: int = 600) -> bytes:
        """A PNG picture of instance ``index``."""
        return self._call(self._stub.Render, pb.RenderRequest(handle=handle.id, index=index, width=width, height=height)).png

    def close_handle(self, handle: Handle) -> None:
        self._call(self._stub.Close, pb.CloseRequest(handle=handle.id))


class _BearerToken(grpc.UnaryUnaryClientInterceptor, grpc.StreamStreamClientInterceptor):
    def __init__(self, token: str):
        self._metadata = (("authorization", f"Bearer {token}"),)

    def _with_token(self, details: Any) -> Any:
        metadata = tuple(details.metadata or ()) + self._metadata
        return _Details(details.method, details.timeout, metadata, details.credentials, details.wait_for_ready, details.compression)

    def intercept_unary_unary(self, continuation: Any, client_call_details: Any, request: Any) -> Any:
        return continuation(self._with_token(client_call_details), request)

    def intercept_stream_stream(self, continuation: Any, client_call_details: Any, request_iterator: Any) -> Any:
        return continuation(self._with_token(client_call_details), request_iterator)


@dataclass
class _Details(grpc.ClientCallDetails):
    method: str
    timeout: Optional[float]
    metadata: Any
    credentials: Any
    wait_for_ready: Any
    compression: Any
