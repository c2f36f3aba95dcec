use hardline_envs::EnvError;

/// The status of a failed call, shared by both transports: gRPC sends it as a `tonic::Status`,
/// HTTP as the matching status with a `{"code", "message"}` body.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Code {
    InvalidArgument,
    NotFound,
    FailedPrecondition,
    /// The server's shared capacity is used up (live instances): retry once others free some.
    ResourceExhausted,
    /// The request exceeds a fixed limit (instances per handle, message size, the size of the
    /// reply it would need) and can never succeed as sent: gRPC RESOURCE_EXHAUSTED too, but HTTP
    /// 400, not 429 ("retry later").
    OverLimit,
    /// The call did not finish within its deadline (`--call-timeout-ms` or the client's).
    DeadlineExceeded,
    Unauthenticated,
    PermissionDenied,
    /// The server is draining (SIGTERM): it takes no new handle; make it on another server.
    Unavailable,
    Internal,
}

impl Code {
    /// The google.rpc.Code name, as the HTTP body and logs spell it.
    pub fn name(self) -> &'static str {
        match self {
            Code::InvalidArgument => "INVALID_ARGUMENT",
            Code::NotFound => "NOT_FOUND",
            Code::FailedPrecondition => "FAILED_PRECONDITION",
            Code::ResourceExhausted | Code::OverLimit => "RESOURCE_EXHAUSTED",
            Code::DeadlineExceeded => "DEADLINE_EXCEEDED",
            Code::Unauthenticated => "UNAUTHENTICATED",
            Code::PermissionDenied => "PERMISSION_DENIED",
            Code::Unavailable => "UNAVAILABLE",
            Code::Internal => "INTERNAL",
        }
    }

    pub fn grpc(self) -> tonic::Code {
        match self {
            Code::InvalidArgument => tonic::Code::InvalidArgument,
            Code::NotFound => tonic::Code::NotFound,
            Code::FailedPrecondition => tonic::Code::FailedPrecondition,
            Code::ResourceExhausted | Code::OverLimit => tonic::Code::ResourceExhausted,
            Code::DeadlineExceeded => tonic::Code::DeadlineExceeded,
            Code::Unauthenticated => tonic::Code::Unauthenticated,
            Code::PermissionDenied => tonic::Code::PermissionDenied,
            Code::Unavailable => tonic::Code::Unavailable,
            Code::Internal => tonic::Code::Internal,
        }
    }

    /// HTTP status per Google's API mapping of the gRPC codes, except that a fixed limit no
    /// retry can meet (`OverLimit`) is 400 rather than 429.
    pub fn http(self) -> u16 {
        match self {
            Code::InvalidArgument | Code::FailedPrecondition | Code::OverLimit => 400,
            Code::Unauthenticated => 401,
            Code::PermissionDenied => 403,
            Code::NotFound => 404,
            Code::ResourceExhausted => 429,
            Code::Internal => 500,
            Code::Unavailable => 503,
            Code::DeadlineExceeded => 504,
        }
    }
}

/// A refused call: what went wrong, in words a person can act on.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ApiError {
    pub code: Code,
    pub message: String,
}

/// The most bytes a refusal's message holds. Messages quote what the client sent (an env id, a
/// config key, a value), and gRPC sends the message in a header (`grpc-message`, percent-encoded,
/// so up to three times longer): unbounded, a 150 KB env id made a header over the client's
/// header-list limit and broke the HTTP/2 connection, with every other call on it.
pub const MAX_MESSAGE_BYTES: usize = 2048;

/// `message` cut to at most [`MAX_MESSAGE_BYTES`] at a character boundary, saying how long it
/// was.
fn bounded(mut message: String) -> String {
    if message.len() <= MAX_MESSAGE_BYTES {
        return message;
    }
    let total = message.len();
    let mut cut = MAX_MESSAGE_BYTES - 32;
    while !message.is_char_boundary(cut) {
        cut -= 1;
    }
    message.truncate(cut);
    message.push_str(&format!("… ({total} bytes)"));
    message
}

impl ApiError {
    /// A refusal; its message is cut to [`MAX_MESSAGE_BYTES`].
    pub fn new(code: Code, message: impl Into<String>) -> Self {
        Self {
            code,
            message: bounded(message.into()),
        }
    }
    pub fn invalid(message: impl Into<String>) -> Self {
        Self::new(Code::InvalidArgument, message)
    }
    pub fn over_limit(message: impl Into<String>) -> Self {
        Self::new(Code::OverLimit, message)
    }
}

/// At most `max` characters of a client-supplied string, for messages and logs: a 1 MiB handle
/// string is not echoed back 1 MiB long.
pub fn clip(s: &str, max: usize) -> String {
    match s.char_indices().nth(max) {
        None => s.to_string(),
        Some((cut, _)) => format!("{}… ({} bytes)", &s[..cut], s.len()),
    }
}

impl std::fmt::Display for ApiError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.code.name(), self.message)
    }
}

impl From<EnvError> for ApiError {
    fn from(e: EnvError) -> Self {
        let code = match &e {
            EnvError::InvalidConfig { .. }
            | EnvError::InvalidAction(_)
            | EnvError::InvalidArgument(_)
            | EnvError::InvalidSnapshot(_) => Code::InvalidArgument,
            EnvError::NeedsReset => Code::FailedPrecondition,
            EnvError::UnknownEnv { .. } => Code::NotFound,
            EnvError::Remote { .. } => Code::Internal,
        };
        Self::new(code, e.to_string())
    }
}

impl From<ApiError> for tonic::Status {
    fn from(e: ApiError) -> Self {
        tonic::Status::new(e.code.grpc(), e.message)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Found by tests/wire_fuzz.rs (seed 4): a Make naming a 31 KB env id answered a status
    /// whose message quoted it whole.
    #[test]
    fn messages_are_bounded_at_a_character_boundary() {
        let e = ApiError::invalid(format!("unknown env id `{}`", "é".repeat(100_000)));
        assert!(e.message.len() <= MAX_MESSAGE_BYTES, "{}", e.message.len());
        assert!(e.message.ends_with("(200017 bytes)"), "{}", e.message);
        let short = ApiError::invalid("short");
        assert_eq!(short.message, "short");
    }
}
