from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Tensor(_message.Message):
    __slots__ = ("shape", "data")
    SHAPE_FIELD_NUMBER: _ClassVar[int]
    DATA_FIELD_NUMBER: _ClassVar[int]
    shape: _containers.RepeatedScalarFieldContainer[int]
    data: bytes
    def __init__(self, shape: _Optional[_Iterable[int]] = ..., data: _Optional[bytes] = ...) -> None: ...

class BoxSpace(_message.Message):
    __slots__ = ("shape", "low", "high")
    SHAPE_FIELD_NUMBER: _ClassVar[int]
    LOW_FIELD_NUMBER: _ClassVar[int]
    HIGH_FIELD_NUMBER: _ClassVar[int]
    shape: _containers.RepeatedScalarFieldContainer[int]
    low: _containers.RepeatedScalarFieldContainer[float]
    high: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, shape: _Optional[_Iterable[int]] = ..., low: _Optional[_Iterable[float]] = ..., high: _Optional[_Iterable[float]] = ...) -> None: ...

class NamedBox(_message.Message):
    __slots__ = ("name", "space")
    NAME_FIELD_NUMBER: _ClassVar[int]
    SPACE_FIELD_NUMBER: _ClassVar[int]
    name: str
    space: BoxSpace
    def __init__(self, name: _Optional[str] = ..., space: _Optional[_Union[BoxSpace, _Mapping]] = ...) -> None: ...

class DictSpace(_message.Message):
    __slots__ = ("parts",)
    PARTS_FIELD_NUMBER: _ClassVar[int]
    parts: _containers.RepeatedCompositeFieldContainer[NamedBox]
    def __init__(self, parts: _Optional[_Iterable[_Union[NamedBox, _Mapping]]] = ...) -> None: ...

class Space(_message.Message):
    __slots__ = ("box", "discrete", "dict")
    BOX_FIELD_NUMBER: _ClassVar[int]
    DISCRETE_FIELD_NUMBER: _ClassVar[int]
    DICT_FIELD_NUMBER: _ClassVar[int]
    box: BoxSpace
    discrete: int
    dict: DictSpace
    def __init__(self, box: _Optional[_Union[BoxSpace, _Mapping]] = ..., discrete: _Optional[int] = ..., dict: _Optional[_Union[DictSpace, _Mapping]] = ...) -> None: ...

class EnvSpec(_message.Message):
    __slots__ = ("env_id", "observation_space", "action_space", "cost_channels", "info_keys", "reward_min", "reward_max", "max_episode_steps", "obs_dim", "action_dim", "backup_policies", "task_metrics")
    ENV_ID_FIELD_NUMBER: _ClassVar[int]
    OBSERVATION_SPACE_FIELD_NUMBER: _ClassVar[int]
    ACTION_SPACE_FIELD_NUMBER: _ClassVar[int]
    COST_CHANNELS_FIELD_NUMBER: _ClassVar[int]
    INFO_KEYS_FIELD_NUMBER: _ClassVar[int]
    REWARD_MIN_FIELD_NUMBER: _ClassVar[int]
    REWARD_MAX_FIELD_NUMBER: _ClassVar[int]
    MAX_EPISODE_STEPS_FIELD_NUMBER: _ClassVar[int]
    OBS_DIM_FIELD_NUMBER: _ClassVar[int]
    ACTION_DIM_FIELD_NUMBER: _ClassVar[int]
    BACKUP_POLICIES_FIELD_NUMBER: _ClassVar[int]
    TASK_METRICS_FIELD_NUMBER: _ClassVar[int]
    env_id: str
    observation_space: Space
    action_space: Space
    cost_channels: _containers.RepeatedScalarFieldContainer[str]
    info_keys: _containers.RepeatedScalarFieldContainer[str]
    reward_min: float
    reward_max: float
    max_episode_steps: int
    obs_dim: int
    action_dim: int
    backup_policies: _containers.RepeatedScalarFieldContainer[str]
    task_metrics: _containers.RepeatedCompositeFieldContainer[TaskMetric]
    def __init__(self, env_id: _Optional[str] = ..., observation_space: _Optional[_Union[Space, _Mapping]] = ..., action_space: _Optional[_Union[Space, _Mapping]] = ..., cost_channels: _Optional[_Iterable[str]] = ..., info_keys: _Optional[_Iterable[str]] = ..., reward_min: _Optional[float] = ..., reward_max: _Optional[float] = ..., max_episode_steps: _Optional[int] = ..., obs_dim: _Optional[int] = ..., action_dim: _Optional[int] = ..., backup_policies: _Optional[_Iterable[str]] = ..., task_metrics: _Optional[_Iterable[_Union[TaskMetric, _Mapping]]] = ...) -> None: ...

class TaskMetric(_message.Message):
    __slots__ = ("info_key", "rate")
    INFO_KEY_FIELD_NUMBER: _ClassVar[int]
    RATE_FIELD_NUMBER: _ClassVar[int]
    info_key: str
    rate: bool
    def __init__(self, info_key: _Optional[str] = ..., rate: bool = ...) -> None: ...

class ServerInfoRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class Limits(_message.Message):
    __slots__ = ("max_instances", "max_instances_per_handle", "max_message_bytes", "idle_timeout_ms", "call_timeout_ms", "max_instance_bytes")
    MAX_INSTANCES_FIELD_NUMBER: _ClassVar[int]
    MAX_INSTANCES_PER_HANDLE_FIELD_NUMBER: _ClassVar[int]
    MAX_MESSAGE_BYTES_FIELD_NUMBER: _ClassVar[int]
    IDLE_TIMEOUT_MS_FIELD_NUMBER: _ClassVar[int]
    CALL_TIMEOUT_MS_FIELD_NUMBER: _ClassVar[int]
    MAX_INSTANCE_BYTES_FIELD_NUMBER: _ClassVar[int]
    max_instances: int
    max_instances_per_handle: int
    max_message_bytes: int
    idle_timeout_ms: int
    call_timeout_ms: int
    max_instance_bytes: int
    def __init__(self, max_instances: _Optional[int] = ..., max_instances_per_handle: _Optional[int] = ..., max_message_bytes: _Optional[int] = ..., idle_timeout_ms: _Optional[int] = ..., call_timeout_ms: _Optional[int] = ..., max_instance_bytes: _Optional[int] = ...) -> None: ...

class ServerInfoResponse(_message.Message):
    __slots__ = ("protocol_version", "server_version", "capabilities", "limits")
    PROTOCOL_VERSION_FIELD_NUMBER: _ClassVar[int]
    SERVER_VERSION_FIELD_NUMBER: _ClassVar[int]
    CAPABILITIES_FIELD_NUMBER: _ClassVar[int]
    LIMITS_FIELD_NUMBER: _ClassVar[int]
    protocol_version: str
    server_version: str
    capabilities: _containers.RepeatedScalarFieldContainer[str]
    limits: Limits
    def __init__(self, protocol_version: _Optional[str] = ..., server_version: _Optional[str] = ..., capabilities: _Optional[_Iterable[str]] = ..., limits: _Optional[_Union[Limits, _Mapping]] = ...) -> None: ...

class ListEnvsRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class EnvInfo(_message.Message):
    __slots__ = ("env_id", "description", "default_config_json", "spec")
    ENV_ID_FIELD_NUMBER: _ClassVar[int]
    DESCRIPTION_FIELD_NUMBER: _ClassVar[int]
    DEFAULT_CONFIG_JSON_FIELD_NUMBER: _ClassVar[int]
    SPEC_FIELD_NUMBER: _ClassVar[int]
    env_id: str
    description: str
    default_config_json: str
    spec: EnvSpec
    def __init__(self, env_id: _Optional[str] = ..., description: _Optional[str] = ..., default_config_json: _Optional[str] = ..., spec: _Optional[_Union[EnvSpec, _Mapping]] = ...) -> None: ...

class ListEnvsResponse(_message.Message):
    __slots__ = ("envs",)
    ENVS_FIELD_NUMBER: _ClassVar[int]
    envs: _containers.RepeatedCompositeFieldContainer[EnvInfo]
    def __init__(self, envs: _Optional[_Iterable[_Union[EnvInfo, _Mapping]]] = ...) -> None: ...

class MakeRequest(_message.Message):
    __slots__ = ("env_id", "config_json", "num_envs", "seed")
    ENV_ID_FIELD_NUMBER: _ClassVar[int]
    CONFIG_JSON_FIELD_NUMBER: _ClassVar[int]
    NUM_ENVS_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    env_id: str
    config_json: str
    num_envs: int
    seed: int
    def __init__(self, env_id: _Optional[str] = ..., config_json: _Optional[str] = ..., num_envs: _Optional[int] = ..., seed: _Optional[int] = ...) -> None: ...

class MakeResponse(_message.Message):
    __slots__ = ("handle", "spec", "num_envs")
    HANDLE_FIELD_NUMBER: _ClassVar[int]
    SPEC_FIELD_NUMBER: _ClassVar[int]
    NUM_ENVS_FIELD_NUMBER: _ClassVar[int]
    handle: str
    spec: EnvSpec
    num_envs: int
    def __init__(self, handle: _Optional[str] = ..., spec: _Optional[_Union[EnvSpec, _Mapping]] = ..., num_envs: _Optional[int] = ...) -> None: ...

class ResetRequest(_message.Message):
    __slots__ = ("handle", "seed")
    HANDLE_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    handle: str
    seed: int
    def __init__(self, handle: _Optional[str] = ..., seed: _Optional[int] = ...) -> None: ...

class ResetResponse(_message.Message):
    __slots__ = ("observations", "infos")
    OBSERVATIONS_FIELD_NUMBER: _ClassVar[int]
    INFOS_FIELD_NUMBER: _ClassVar[int]
    observations: Tensor
    infos: Tensor
    def __init__(self, observations: _Optional[_Union[Tensor, _Mapping]] = ..., infos: _Optional[_Union[Tensor, _Mapping]] = ...) -> None: ...

class StepRequest(_message.Message):
    __slots__ = ("handle", "actions")
    HANDLE_FIELD_NUMBER: _ClassVar[int]
    ACTIONS_FIELD_NUMBER: _ClassVar[int]
    handle: str
    actions: Tensor
    def __init__(self, handle: _Optional[str] = ..., actions: _Optional[_Union[Tensor, _Mapping]] = ...) -> None: ...

class StepResponse(_message.Message):
    __slots__ = ("observations", "rewards", "costs", "terminated", "truncated", "infos", "final_indices", "final_observations", "final_infos")
    OBSERVATIONS_FIELD_NUMBER: _ClassVar[int]
    REWARDS_FIELD_NUMBER: _ClassVar[int]
    COSTS_FIELD_NUMBER: _ClassVar[int]
    TERMINATED_FIELD_NUMBER: _ClassVar[int]
    TRUNCATED_FIELD_NUMBER: _ClassVar[int]
    INFOS_FIELD_NUMBER: _ClassVar[int]
    FINAL_INDICES_FIELD_NUMBER: _ClassVar[int]
    FINAL_OBSERVATIONS_FIELD_NUMBER: _ClassVar[int]
    FINAL_INFOS_FIELD_NUMBER: _ClassVar[int]
    observations: Tensor
    rewards: Tensor
    costs: Tensor
    terminated: _containers.RepeatedScalarFieldContainer[bool]
    truncated: _containers.RepeatedScalarFieldContainer[bool]
    infos: Tensor
    final_indices: _containers.RepeatedScalarFieldContainer[int]
    final_observations: Tensor
    final_infos: Tensor
    def __init__(self, observations: _Optional[_Union[Tensor, _Mapping]] = ..., rewards: _Optional[_Union[Tensor, _Mapping]] = ..., costs: _Optional[_Union[Tensor, _Mapping]] = ..., terminated: _Optional[_Iterable[bool]] = ..., truncated: _Optional[_Iterable[bool]] = ..., infos: _Optional[_Union[Tensor, _Mapping]] = ..., final_indices: _Optional[_Iterable[int]] = ..., final_observations: _Optional[_Union[Tensor, _Mapping]] = ..., final_infos: _Optional[_Union[Tensor, _Mapping]] = ...) -> None: ...

class CostRequest(_message.Message):
    __slots__ = ("handle", "index", "candidate_actions", "snapshots")
    HANDLE_FIELD_NUMBER: _ClassVar[int]
    INDEX_FIELD_NUMBER: _ClassVar[int]
    CANDIDATE_ACTIONS_FIELD_NUMBER: _ClassVar[int]
    SNAPSHOTS_FIELD_NUMBER: _ClassVar[int]
    handle: str
    index: int
    candidate_actions: Tensor
    snapshots: _containers.RepeatedScalarFieldContainer[bytes]
    def __init__(self, handle: _Optional[str] = ..., index: _Optional[int] = ..., candidate_actions: _Optional[_Union[Tensor, _Mapping]] = ..., snapshots: _Optional[_Iterable[bytes]] = ...) -> None: ...

class CostResponse(_message.Message):
    __slots__ = ("costs", "infos")
    COSTS_FIELD_NUMBER: _ClassVar[int]
    INFOS_FIELD_NUMBER: _ClassVar[int]
    costs: Tensor
    infos: Tensor
    def __init__(self, costs: _Optional[_Union[Tensor, _Mapping]] = ..., infos: _Optional[_Union[Tensor, _Mapping]] = ...) -> None: ...

class RolloutRequest(_message.Message):
    __slots__ = ("handle", "indices", "snapshots", "candidates", "horizon", "backup", "actions", "include_backup")
    HANDLE_FIELD_NUMBER: _ClassVar[int]
    INDICES_FIELD_NUMBER: _ClassVar[int]
    SNAPSHOTS_FIELD_NUMBER: _ClassVar[int]
    CANDIDATES_FIELD_NUMBER: _ClassVar[int]
    HORIZON_FIELD_NUMBER: _ClassVar[int]
    BACKUP_FIELD_NUMBER: _ClassVar[int]
    ACTIONS_FIELD_NUMBER: _ClassVar[int]
    INCLUDE_BACKUP_FIELD_NUMBER: _ClassVar[int]
    handle: str
    indices: _containers.RepeatedScalarFieldContainer[int]
    snapshots: _containers.RepeatedScalarFieldContainer[bytes]
    candidates: int
    horizon: int
    backup: int
    actions: Tensor
    include_backup: bool
    def __init__(self, handle: _Optional[str] = ..., indices: _Optional[_Iterable[int]] = ..., snapshots: _Optional[_Iterable[bytes]] = ..., candidates: _Optional[int] = ..., horizon: _Optional[int] = ..., backup: _Optional[int] = ..., actions: _Optional[_Union[Tensor, _Mapping]] = ..., include_backup: bool = ...) -> None: ...

class RolloutResponse(_message.Message):
    __slots__ = ("actions", "rewards", "costs", "infos", "terminated", "truncated", "lengths")
    ACTIONS_FIELD_NUMBER: _ClassVar[int]
    REWARDS_FIELD_NUMBER: _ClassVar[int]
    COSTS_FIELD_NUMBER: _ClassVar[int]
    INFOS_FIELD_NUMBER: _ClassVar[int]
    TERMINATED_FIELD_NUMBER: _ClassVar[int]
    TRUNCATED_FIELD_NUMBER: _ClassVar[int]
    LENGTHS_FIELD_NUMBER: _ClassVar[int]
    actions: Tensor
    rewards: Tensor
    costs: Tensor
    infos: Tensor
    terminated: _containers.RepeatedScalarFieldContainer[bool]
    truncated: _containers.RepeatedScalarFieldContainer[bool]
    lengths: _containers.RepeatedScalarFieldContainer[int]
    def __init__(self, actions: _Optional[_Union[Tensor, _Mapping]] = ..., rewards: _Optional[_Union[Tensor, _Mapping]] = ..., costs: _Optional[_Union[Tensor, _Mapping]] = ..., infos: _Optional[_Union[Tensor, _Mapping]] = ..., terminated: _Optional[_Iterable[bool]] = ..., truncated: _Optional[_Iterable[bool]] = ..., lengths: _Optional[_Iterable[int]] = ...) -> None: ...

class ComputeRewardRequest(_message.Message):
    __slots__ = ("handle", "achieved", "desired")
    HANDLE_FIELD_NUMBER: _ClassVar[int]
    ACHIEVED_FIELD_NUMBER: _ClassVar[int]
    DESIRED_FIELD_NUMBER: _ClassVar[int]
    handle: str
    achieved: Tensor
    desired: Tensor
    def __init__(self, handle: _Optional[str] = ..., achieved: _Optional[_Union[Tensor, _Mapping]] = ..., desired: _Optional[_Union[Tensor, _Mapping]] = ...) -> None: ...

class ComputeRewardResponse(_message.Message):
    __slots__ = ("rewards",)
    REWARDS_FIELD_NUMBER: _ClassVar[int]
    rewards: Tensor
    def __init__(self, rewards: _Optional[_Union[Tensor, _Mapping]] = ...) -> None: ...

class SnapshotRequest(_message.Message):
    __slots__ = ("handle", "index")
    HANDLE_FIELD_NUMBER: _ClassVar[int]
    INDEX_FIELD_NUMBER: _ClassVar[int]
    handle: str
    index: int
    def __init__(self, handle: _Optional[str] = ..., index: _Optional[int] = ...) -> None: ...

class SnapshotResponse(_message.Message):
    __slots__ = ("snapshot",)
    SNAPSHOT_FIELD_NUMBER: _ClassVar[int]
    snapshot: bytes
    def __init__(self, snapshot: _Optional[bytes] = ...) -> None: ...

class RestoreRequest(_message.Message):
    __slots__ = ("handle", "index", "snapshot")
    HANDLE_FIELD_NUMBER: _ClassVar[int]
    INDEX_FIELD_NUMBER: _ClassVar[int]
    SNAPSHOT_FIELD_NUMBER: _ClassVar[int]
    handle: str
    index: int
    snapshot: bytes
    def __init__(self, handle: _Optional[str] = ..., index: _Optional[int] = ..., snapshot: _Optional[bytes] = ...) -> None: ...

class RestoreResponse(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class RenderRequest(_message.Message):
    __slots__ = ("handle", "index", "width", "height")
    HANDLE_FIELD_NUMBER: _ClassVar[int]
    INDEX_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    handle: str
    index: int
    width: int
    height: int
    def __init__(self, handle: _Optional[str] = ..., index: _Optional[int] = ..., width: _Optional[int] = ..., height: _Optional[int] = ...) -> None: ...

class RenderResponse(_message.Message):
    __slots__ = ("png", "width", "height")
    PNG_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    png: bytes
    width: int
    height: int
    def __init__(self, png: _Optional[bytes] = ..., width: _Optional[int] = ..., height: _Optional[int] = ...) -> None: ...

class CloseRequest(_message.Message):
    __slots__ = ("handle",)
    HANDLE_FIELD_NUMBER: _ClassVar[int]
    handle: str
    def __init__(self, handle: _Optional[str] = ...) -> None: ...

class CloseResponse(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class Error(_message.Message):
    __slots__ = ("code", "message")
    CODE_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    code: int
    message: str
    def __init__(self, code: _Optional[int] = ..., message: _Optional[str] = ...) -> None: ...

class SessionRequest(_message.Message):
    __slots__ = ("request_id", "server_info", "list_envs", "make", "reset", "step", "cost", "snapshot", "restore", "render", "close", "rollout", "compute_reward")
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    SERVER_INFO_FIELD_NUMBER: _ClassVar[int]
    LIST_ENVS_FIELD_NUMBER: _ClassVar[int]
    MAKE_FIELD_NUMBER: _ClassVar[int]
    RESET_FIELD_NUMBER: _ClassVar[int]
    STEP_FIELD_NUMBER: _ClassVar[int]
    COST_FIELD_NUMBER: _ClassVar[int]
    SNAPSHOT_FIELD_NUMBER: _ClassVar[int]
    RESTORE_FIELD_NUMBER: _ClassVar[int]
    RENDER_FIELD_NUMBER: _ClassVar[int]
    CLOSE_FIELD_NUMBER: _ClassVar[int]
    ROLLOUT_FIELD_NUMBER: _ClassVar[int]
    COMPUTE_REWARD_FIELD_NUMBER: _ClassVar[int]
    request_id: int
    server_info: ServerInfoRequest
    list_envs: ListEnvsRequest
    make: MakeRequest
    reset: ResetRequest
    step: StepRequest
    cost: CostRequest
    snapshot: SnapshotRequest
    restore: RestoreRequest
    render: RenderRequest
    close: CloseRequest
    rollout: RolloutRequest
    compute_reward: ComputeRewardRequest
    def __init__(self, request_id: _Optional[int] = ..., server_info: _Optional[_Union[ServerInfoRequest, _Mapping]] = ..., list_envs: _Optional[_Union[ListEnvsRequest, _Mapping]] = ..., make: _Optional[_Union[MakeRequest, _Mapping]] = ..., reset: _Optional[_Union[ResetRequest, _Mapping]] = ..., step: _Optional[_Union[StepRequest, _Mapping]] = ..., cost: _Optional[_Union[CostRequest, _Mapping]] = ..., snapshot: _Optional[_Union[SnapshotRequest, _Mapping]] = ..., restore: _Optional[_Union[RestoreRequest, _Mapping]] = ..., render: _Optional[_Union[RenderRequest, _Mapping]] = ..., close: _Optional[_Union[CloseRequest, _Mapping]] = ..., rollout: _Optional[_Union[RolloutRequest, _Mapping]] = ..., compute_reward: _Optional[_Union[ComputeRewardRequest, _Mapping]] = ...) -> None: ...

class SessionResponse(_message.Message):
    __slots__ = ("request_id", "error", "server_info", "list_envs", "make", "reset", "step", "cost", "snapshot", "restore", "render", "close", "rollout", "compute_reward")
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    SERVER_INFO_FIELD_NUMBER: _ClassVar[int]
    LIST_ENVS_FIELD_NUMBER: _ClassVar[int]
    MAKE_FIELD_NUMBER: _ClassVar[int]
    RESET_FIELD_NUMBER: _ClassVar[int]
    STEP_FIELD_NUMBER: _ClassVar[int]
    COST_FIELD_NUMBER: _ClassVar[int]
    SNAPSHOT_FIELD_NUMBER: _ClassVar[int]
    RESTORE_FIELD_NUMBER: _ClassVar[int]
    RENDER_FIELD_NUMBER: _ClassVar[int]
    CLOSE_FIELD_NUMBER: _ClassVar[int]
    ROLLOUT_FIELD_NUMBER: _ClassVar[int]
    COMPUTE_REWARD_FIELD_NUMBER: _ClassVar[int]
    request_id: int
    error: Error
    server_info: ServerInfoResponse
    list_envs: ListEnvsResponse
    make: MakeResponse
    reset: ResetResponse
    step: StepResponse
    cost: CostResponse
    snapshot: SnapshotResponse
    restore: RestoreResponse
    render: RenderResponse
    close: CloseResponse
    rollout: RolloutResponse
    compute_reward: ComputeRewardResponse
    def __init__(self, request_id: _Optional[int] = ..., error: _Optional[_Union[Error, _Mapping]] = ..., server_info: _Optional[_Union[ServerInfoResponse, _Mapping]] = ..., list_envs: _Optional[_Union[ListEnvsResponse, _Mapping]] = ..., make: _Optional[_Union[MakeResponse, _Mapping]] = ..., reset: _Optional[_Union[ResetResponse, _Mapping]] = ..., step: _Optional[_Union[StepResponse, _Mapping]] = ..., cost: _Optional[_Union[CostResponse, _Mapping]] = ..., snapshot: _Optional[_Union[SnapshotResponse, _Mapping]] = ..., restore: _Optional[_Union[RestoreResponse, _Mapping]] = ..., render: _Optional[_Union[RenderResponse, _Mapping]] = ..., close: _Optional[_Union[CloseResponse, _Mapping]] = ..., rollout: _Optional[_Union[RolloutResponse, _Mapping]] = ..., compute_reward: _Optional[_Union[ComputeRewardResponse, _Mapping]] = ...) -> None: ...
