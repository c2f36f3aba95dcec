//! The async client for synchronous code.
//!
//! A [`BlockingClient`] owns a current-thread tokio runtime, so a call runs on the caller's own
//! thread with no hand-off to another (the cheapest round trip). Such a runtime only does work
//! inside `block_on`, though, and a connection needs answering between calls too: env-server
//! pings an idle HTTP/2 connection (every 30 s by default) and drops it when the PING goes
//! unanswered (10 s), which a learner update longer than that would otherwise cause. So each
//! client also has a *keeper* thread: once no call has run for [`KEEPER_IDLE`] it takes the
//! runtime and drives the connection (PINGs, GOAWAY, window updates) until the next call asks
//! for it back. In a stepping loop the keeper never wakes; the first call after a silence pays
//! one hand-off between the two threads.

use std::future::Future;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use bytes::Bytes;
use hardline_proto::v1 as pb;
use serde_json::Value;

use crate::{Client, ClientError, ConnectOptions, RemoteHandle};

/// How long the runtime goes without a call before the keeper drives it: well under any
/// keepalive timeout a server would set, and long against the gaps of a stepping loop.
pub const KEEPER_IDLE: Duration = Duration::from_millis(50);

/// The runtime of a [`BlockingClient`]: run async code on it with [`BlockingRuntime::block_on`]
/// (which takes the runtime back from the keeper thread for as long as the future runs).
pub struct BlockingRuntime {
    runtime: Arc<tokio::runtime::Runtime>,
    shared: Arc<Shared>,
    keeper: Option<JoinHandle<()>>,
}

struct Shared {
    state: Mutex<State>,
    /// Wakes the keeper to look at `state` again (a call ended, or the client is dropped).
    changed: Condvar,
    /// Tells a driving keeper to give the runtime back.
    release: tokio::sync::Notify,
}

struct State {
    /// `block_on` calls running now.
    calls: usize,
    /// When the last one ended.
    last: Instant,
    /// The keeper is inside its own `block_on`.
    driving: bool,
    /// `release` has been notified for this drive.
    asked: bool,
    stop: bool,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, State> {
        // A panic inside a call poisons nothing this state cares about.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Asks a driving keeper to give the runtime back (once per drive).
    fn recall(&self, state: &mut State) {
        if state.driving && !state.asked {
            state.asked = true;
            self.release.notify_one();
        }
    }
}

/// One call in progress; ending it (even by a panic) lets the keeper count idle time again.
struct InCall<'a>(&'a Shared);

impl Drop for InCall<'_> {
    fn drop(&mut self) {
        let mut state = self.0.lock();
        state.calls -= 1;
        state.last = Instant::now();
    }
}

impl BlockingRuntime {
    fn new() -> Result<Self, ClientError> {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| ClientError {
                code: tonic::Code::Internal,
                message: format!("cannot start a runtime: {e}"),
            })?;
        let runtime = Arc::new(runtime);
        let shared = Arc::new(Shared {
            state: Mutex::new(State {
                calls: 0,
                last: Instant::now(),
                driving: false,
                asked: false,
                stop: false,
            }),
            changed: Condvar::new(),
            release: tokio::sync::Notify::new(),
        });
        let keeper = std::thread::Builder::new()
            .name("hardline-keeper".into())
            .spawn({
                let (runtime, shared) = (runtime.clone(), shared.clone());
                move || keep(&runtime, &shared)
            })
            .map_err(|e| ClientError {
                code: tonic::Code::Internal,
                message: format!("cannot start the connection keeper thread: {e}"),
            })?;
        Ok(Self {
            runtime,
            shared,
            keeper: Some(keeper),
        })
    }

    /// Runs `future` to completion on this thread, with the runtime's I/O and tasks driven here
    /// meanwhile.
    pub fn block_on<F: Future>(&self, future: F) -> F::Output {
        {
            let mut state = self.shared.lock();
            state.calls += 1;
            self.shared.recall(&mut state);
        }
        let _call = InCall(&self.shared);
        // While a keeper still holds the runtime, tokio polls `future` here and hands the
        // runtime over as soon as the keeper lets go.
        self.runtime.block_on(future)
    }

    /// The runtime itself, e.g. for `spawn` (its tasks run inside `block_on` calls and, between
    /// them, on the keeper thread).
    pub fn handle(&self) -> &tokio::runtime::Handle {
        self.runtime.handle()
    }
}

/// The keeper thread: drives the runtime whenever no call has run for [`KEEPER_IDLE`].
fn keep(runtime: &tokio::runtime::Runtime, shared: &Shared) {
    loop {
        let mut state = shared.lock();
        loop {
            if state.stop {
                return;
            }
            let idle = state.last.elapsed();
            if state.calls == 0 && idle >= KEEPER_IDLE {
                break;
            }
            // A call in progress drives the runtime itself; look again after it could end.
            let wait = if state.calls > 0 {
                KEEPER_IDLE
            } else {
                KEEPER_IDLE
                    .saturating_sub(idle)
                    .max(Duration::from_millis(1))
            };
            state = shared
                .changed
                .wait_timeout(state, wait)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
        state.driving = true;
        state.asked = false;
        drop(state);
        runtime.block_on(shared.release.notified());
        let mut state = shared.lock();
        state.driving = false;
        // A call that started meanwhile still runs: idle time counts from its end.
        state.last = Instant::now();
    }
}

impl Drop for BlockingRuntime {
    fn drop(&mut self) {
        {
            let mut state = self.shared.lock();
            state.stop = true;
            self.shared.recall(&mut state);
        }
        self.shared.changed.notify_all();
        if let Some(keeper) = self.keeper.take() {
            let _ = keeper.join();
        }
    }
}

/// [`Client`] with blocking methods; owns a single-threaded tokio runtime (see the module docs).
pub struct BlockingClient {
    // Before the runtime: the channel's tasks are dropped while the runtime still exists.
    client: Client,
    runtime: BlockingRuntime,
}

impl BlockingClient {
    pub fn connect(endpoint: &str) -> Result<Self, ClientError> {
        Self::connect_with_token(endpoint, None)
    }

    pub fn connect_with_token(endpoint: &str, token: Option<&str>) -> Result<Self, ClientError> {
        let options = ConnectOptions {
            token: token.map(str::to_string),
            tls: None,
            timeout: None,
        };
        Self::connect_with(endpoint, &options)
    }

    /// [`Client::connect_with`]: a token and TLS settings.
    pub fn connect_with(endpoint: &str, options: &ConnectOptions) -> Result<Self, ClientError> {
        let runtime = BlockingRuntime::new()?;
        let client = runtime.block_on(Client::connect_with(endpoint, options))?;
        Ok(Self { client, runtime })
    }

    /// The async client and the runtime that drives it, for calls this wrapper lacks.
    pub fn parts(&mut self) -> (&mut Client, &BlockingRuntime) {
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
    pub fn compute_reward(
        &mut self,
        handle: &str,
        achieved: &[f32],
        desired: &[f32],
    ) -> Result<Vec<f32>, ClientError> {
        self.runtime
            .block_on(self.client.compute_reward(handle, achieved, desired))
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
