use thiserror::Error;

/// Every way a caller's request to an environment can be refused.
///
/// A method that returns an error has changed no state. Each variant maps onto one status of the
/// wire protocol (see `proto/hardline/v1/env.proto`), so the server never has to parse messages.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum EnvError {
    /// The config names an unknown key or gives a bad value. `key` is the path of the offending
    /// entry (`"idm.v0"`, `"scenario.cars[1].x"`); the message lists what is valid.
    #[error("invalid config at `{key}`: {message}")]
    InvalidConfig { key: String, message: String },

    /// The action has the wrong length, is not finite, or is not a valid discrete index.
    #[error("invalid action: {0}")]
    InvalidAction(String),

    /// Any other argument a caller controls (render size, instance index, …) is out of range.
    #[error("invalid argument: {0}")]
    InvalidArgument(String),

    /// `step` or `cost` before the first `reset`, or after the episode ended.
    #[error("the episode has ended or was never started: call reset first")]
    NeedsReset,

    /// The bytes given to `restore` are not a snapshot of this env with this config.
    #[error("invalid snapshot: {0}")]
    InvalidSnapshot(String),

    /// A remote instance (behind env-server) refused the call or could not be reached; `code`
    /// is the gRPC status name.
    #[error("{code}: {message}")]
    Remote { code: String, message: String },

    /// No env is registered under this id.
    #[error("unknown env id `{id}`; registered ids: {known}")]
    UnknownEnv { id: String, known: String },
}
