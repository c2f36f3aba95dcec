//! The async client for synchronous code.

use bytes::Bytes;
use hardline_proto::v1 as pb;
use serde_json::Value;

use crate::{Client, ClientError, ConnectOptions, RemoteHandle};

/// [`Client`] with blocking methods; owns a single-threaded tokio runtime.
pub struct BlockingClient {
    client: Client,
    runtime: tokio::runtime::Runtime,
}

impl BlockingClient {
    pub fn connect(endpoint: &str) -> Result<Self, ClientError> {
        Self::connect_with_token(endpoint, None)
    }

    pub fn connect_with_token(endpoint: &str, token: Option<&str>) -> Result<Self, ClientError> {
        let options = ConnectOptions {
            token: token.map(str::to_string),
            tls: None,
        };
        Self::connect_with(endpoint, &options)
    }

    /// [`Client::connect_with`]: a token and TLS settings.
    pub fn connect_with(endpoint: &str, options: &ConnectOptions) -> Result<Self, ClientError> {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| ClientError {
                code: tonic::Code::Internal,
                message: format!("cannot start a runtime: {e}"),
            })?;
        let client = runtime.block_on(Client::connect_with(endpoint, options))?;
        Ok(Self { client, runtime })
    }

    /// The async client and the runtime that drives it, for calls this wrapper lacks.
    pub fn parts(&mut self) -> (&mut Client, &tokio::runtime::Runtime) {
        (&mut self.client, &self.runtime)
    }

    pub fn server_info(&mut self) -> Result<pb::ServerInfoResponse, ClientError> {
        self.runtime.block_on(self.client.server_info())
    }
    pub fn list_envs(&mut self) -> Result<Vec<pb::EnvInfo>, ClientError> {
        self.runtime.block_on(self.client.list_envs())
    }
    pub fn make(
        &mut self,
        env_id: &str,
        config: &Value,
        num_envs: usize,
        seed: Option<u64>,
    ) -> Result<RemoteHandle, ClientError> {
        self.runtime
            .block_on(self.client.make(env_id, config, num_envs, seed))
    }
    pub fn reset(
        &mut self,
        handle: &str,
        seed: Option<u64>,
    ) -> Result<pb::ResetResponse, ClientError> {
        self.runtime.block_on(self.client.reset(handle, seed))
    }
    pub fn step(
        &mut self,
        handle: &str,
        actions: &[f32],
        rows: usize,
    ) -> Result<pb::StepResponse, ClientError> {
        self.runtime
            .block_on(self.client.step(handle, actions, rows))
    }
    pub fn cost(
        &mut self,
        handle: &str,
        index: usize,
        candidates: &[f32],
        rows: usize,
        snapshots: Vec<Bytes>,
    ) -> Result<pb::CostResponse, ClientError> {
        self.runtime
            .block_on(self.client.cost(handle, index, candidates, rows, snapshots))
    }
    pub fn rollout(
        &mut self,
        request: pb::RolloutRequest,
    ) -> Result<pb::RolloutResponse, ClientError> {
        self.runtime.block_on(self.client.rollout(request))
    }
    pub fn snapshot(&mut self, handle: &str, index: usize) -> Result<Bytes, ClientError> {
        self.runtime.block_on(self.client.snapshot(handle, index))
    }
    pub fn restore(
        &mut self,
        handle: &str,
        index: usize,
        snapshot: Bytes,
    ) -> Result<(), ClientError> {
        self.runtime
            .block_on(self.client.restore(handle, index, snapshot))
    }
    pub fn render(
        &mut self,
        handle: &str,
        index: usize,
        width: u32,
        height: u32,
    ) -> Result<Bytes, ClientError> {
        self.runtime
            .block_on(self.client.render(handle, index, width, height))
    }
    pub fn close(&mut self, handle: &str) -> Result<(), ClientError> {
        self.runtime.block_on(self.client.close(handle))
    }
}
