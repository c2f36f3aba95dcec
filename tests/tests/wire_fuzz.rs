//! A seeded, structure-aware fuzz of the wire decoding of every request (issue #14), against
//! the real env-server on loopback: every unary gRPC call and the Session stream through a raw
//! bytes codec (so bytes that do not decode reach the server), and every HTTP JSON route.
//!
//! Payloads are (a) random bytes, (b) valid encodings of the request with hostile field values
//! (huge, negative, NaN and infinite numbers, empty and huge tensors and repeated fields within
//! the message limit, unknown, closed and malformed handles, random strings and configs) and
//! (c) byte-level mutations of valid encodings (bit flips, truncation, splices, varint
//! overflows, wrong wire types, undecodable tails). Every request must be answered within
//! [`PATIENCE`] with a code the .proto documents (a message that does not decode: exactly
//! INVALID_ARGUMENT; over the message limit: RESOURCE_EXHAUSTED), HTTP never 5xx (save a
//! DEADLINE_EXCEEDED 504), and an OK reply must decode as its response type. After the run the
//! server still serves `/healthz`, a fresh client gets the in-process trajectory for a fixed
//! seed, a "victim" handle the fuzzer aimed only requests at that must be refused (or that
//! change nothing: Cost, Rollout, ComputeReward, Snapshot, Render) has the same snapshots as
//! before, the live handles and instances are back to where they were once the fuzzer's own
//! handles are closed, and the server's resident set stayed bounded.
//!
//! Seeded: the requests follow from the seed and the server's answers (the handles its Makes
//! create, the odd call past its deadline, so timing can vary a run slightly).
//! `HARDLINE_FUZZ_SEED` (default [`SEED`]) picks the run,
//! `HARDLINE_FUZZ_ITERS` the rounds (default [`ROUNDS`]; each round is one request of every
//! unary call, three HTTP requests, and a Session every fourth round). The longer run of
//! RELIABILITY.md: `HARDLINE_FUZZ_ITERS=2560 cargo test -p hardline-tests --test wire_fuzz`.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::{Duration, Instant};

use bytes::{Buf, BufMut, Bytes};
use hardline_client::RemoteVecEnv;
use hardline_envs::{Batch, Registry, VecEnv};
use hardline_proto::v1 as pb;
use hardline_tests::Server;
use pb::session_request::Call;
use prost::Message;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Value};
use tonic::{Code, Status};

/// The default seed of a run (`HARDLINE_FUZZ_SEED` overrides it).
const SEED: u64 = 14;
/// Rounds of the default run, sized to take well under 30 s in a debug build on 2 CPUs.
const ROUNDS: usize = 256;
/// Longest wait for any one answer: past it the server is called hung.
const PATIENCE: Duration = Duration::from_secs(5);
/// The server's message limit in this test (small, so requests over it are cheap to build).
const LIMIT: usize = 1 << 20;
/// The longest refusal message a client should get (the server cuts them at 2 KiB).
const MAX_MESSAGE: usize = 4096;
/// The resident set the server may grow by over the run.
const RSS_GROWTH: u64 = 512 << 20;

const ACT: &str = "act-v0";
/// Envs the fuzzer makes handles of: quick to step in a debug build.
const FAST: &[&str] = &[
    "act-v0",
    "cartpole-v1",
    "bandit-v0",
    "pendulum-v1",
    "hazard-point-v0",
];

fn env_u64(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

// ---- a codec that passes bytes through, both ways ----

#[derive(Clone, Copy, Default)]
struct Raw;

impl tonic::codec::Codec for Raw {
    type Encode = Bytes;
    type Decode = Bytes;
    type Encoder = Raw;
    type Decoder = Raw;
    fn encoder(&mut self) -> Raw {
        Raw
    }
    fn decoder(&mut self) -> Raw {
        Raw
    }
}

impl tonic::codec::Encoder for Raw {
    type Item = Bytes;
    type Error = Status;
    fn encode(&mut self, item: Bytes, dst: &mut tonic::codec::EncodeBuf<'_>) -> Result<(), Status> {
        dst.put(item);
        Ok(())
    }
}

impl tonic::codec::Decoder for Raw {
    type Item = Bytes;
    type Error = Status;
    fn decode(&mut self, src: &mut tonic::codec::DecodeBuf<'_>) -> Result<Option<Bytes>, Status> {
        let n = src.remaining();
        Ok(Some(src.copy_to_bytes(n)))
    }
}

type Grpc = tonic::client::Grpc<tonic::transport::Channel>;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Rpc {
    ServerInfo,
    ListEnvs,
    Make,
    Reset,
    Step,
    Cost,
    Rollout,
    ComputeReward,
    Snapshot,
    Restore,
    Render,
    Close,
}

const RPCS: [Rpc; 12] = [
    Rpc::ServerInfo,
    Rpc::ListEnvs,
    Rpc::Make,
    Rpc::Reset,
    Rpc::Step,
    Rpc::Cost,
    Rpc::Rollout,
    Rpc::ComputeReward,
    Rpc::Snapshot,
    Rpc::Restore,
    Rpc::Render,
    Rpc::Close,
];

impl Rpc {
    fn path(self) -> String {
        format!("/hardline.v1.EnvService/{self:?}")
    }
    /// Calls that change a handle's state when they succeed: aimed at the victim only in forms
    /// that must be refused.
    fn mutates(self) -> bool {
        matches!(self, Rpc::Reset | Rpc::Step | Rpc::Restore | Rpc::Close)
    }
    fn has_handle(self) -> bool {
        !matches!(self, Rpc::ServerInfo | Rpc::ListEnvs | Rpc::Make)
    }
}

/// The request inside a `Call`, encoded.
fn encode_call(call: &Call) -> Vec<u8> {
    match call {
        Call::ServerInfo(m) => m.encode_to_vec(),
        Call::ListEnvs(m) => m.encode_to_vec(),
        Call::Make(m) => m.encode_to_vec(),
        Call::Reset(m) => m.encode_to_vec(),
        Call::Step(m) => m.encode_to_vec(),
        Call::Cost(m) => m.encode_to_vec(),
        Call::Rollout(m) => m.encode_to_vec(),
        Call::ComputeReward(m) => m.encode_to_vec(),
        Call::Snapshot(m) => m.encode_to_vec(),
        Call::Restore(m) => m.encode_to_vec(),
        Call::Render(m) => m.encode_to_vec(),
        Call::Close(m) => m.encode_to_vec(),
    }
}

/// Whether `bytes` decode as the request of `rpc` (prost's decoder, which the server uses).
fn decodes(rpc: Rpc, bytes: &[u8]) -> bool {
    match rpc {
        Rpc::ServerInfo => pb::ServerInfoRequest::decode(bytes).is_ok(),
        Rpc::ListEnvs => pb::ListEnvsRequest::decode(bytes).is_ok(),
        Rpc::Make => pb::MakeRequest::decode(bytes).is_ok(),
        Rpc::Reset => pb::ResetRequest::decode(bytes).is_ok(),
        Rpc::Step => pb::StepRequest::decode(bytes).is_ok(),
        Rpc::Cost => pb::CostRequest::decode(bytes).is_ok(),
        Rpc::Rollout => pb::RolloutRequest::decode(bytes).is_ok(),
        Rpc::ComputeReward => pb::ComputeRewardRequest::decode(bytes).is_ok(),
        Rpc::Snapshot => pb::SnapshotRequest::decode(bytes).is_ok(),
        Rpc::Restore => pb::RestoreRequest::decode(bytes).is_ok(),
        Rpc::Render => pb::RenderRequest::decode(bytes).is_ok(),
        Rpc::Close => pb::CloseRequest::decode(bytes).is_ok(),
    }
}

/// Whether an OK reply decodes as the response of `rpc`.
fn reply_decodes(rpc: Rpc, bytes: &[u8]) -> bool {
    match rpc {
        Rpc::ServerInfo => pb::ServerInfoResponse::decode(bytes).is_ok(),
        Rpc::ListEnvs => pb::ListEnvsResponse::decode(bytes).is_ok(),
        Rpc::Make => pb::MakeResponse::decode(bytes).is_ok(),
        Rpc::Reset => pb::ResetResponse::decode(bytes).is_ok(),
        Rpc::Step => pb::StepResponse::decode(bytes).is_ok(),
        Rpc::Cost => pb::CostResponse::decode(bytes).is_ok(),
        Rpc::Rollout => pb::RolloutResponse::decode(bytes).is_ok(),
        Rpc::ComputeReward => pb::ComputeRewardResponse::decode(bytes).is_ok(),
        Rpc::Snapshot => pb::SnapshotResponse::decode(bytes).is_ok(),
        Rpc::Restore => pb::RestoreResponse::decode(bytes).is_ok(),
        Rpc::Render => pb::RenderResponse::decode(bytes).is_ok(),
        Rpc::Close => pb::CloseResponse::decode(bytes).is_ok(),
    }
}

/// The codes env.proto documents for a server without authentication.
fn documented(code: Code) -> bool {
    matches!(
        code,
        Code::Ok
            | Code::InvalidArgument
            | Code::NotFound
            | Code::FailedPrecondition
            | Code::ResourceExhausted
            | Code::DeadlineExceeded
    )
}

/// Bytes appended to a valid encoding of a message whose field 1 is a string (every request
/// with a handle) that make it fail to decode, whatever came before.
const UNDECODABLE_TAILS: &[&[u8]] = &[
    &[0x80],             // a varint tag cut short
    &[0x0f],             // field 1, wire type 7 (none such)
    &[0x00, 0x01],       // field number 0
    &[0x7a, 0x7f, 0x01], // field 15, length 127 with one byte left
    &[
        0x10, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x01,
    ], // a varint over 64 bits
    &[0x08, 0x01],       // field 1 (a string) as a varint
    &[0x0a, 0x02, 0xff, 0xfe], // field 1 not UTF-8
    &[0x0b],             // field 1 as a group start
];

/// A handle the fuzzer knows: its id and shape.
#[derive(Clone, Debug)]
struct Known {
    id: String,
    n: usize,
    action_dim: usize,
}

#[derive(Clone, Debug)]
enum Target {
    Victim,
    Pool(usize),
    Other(String),
}

#[derive(Default, Debug)]
struct Stats {
    unary: usize,
    session_streams: usize,
    session_messages: usize,
    http: usize,
    by_code: std::collections::BTreeMap<String, usize>,
}

impl Stats {
    fn count(&mut self, what: String) {
        *self.by_code.entry(what).or_default() += 1;
    }
}

struct Fuzz {
    rng: ChaCha8Rng,
    victim: Known,
    pool: Vec<Known>,
    /// Handles the fuzz made: closed at the end.
    made: Vec<String>,
    closed: Vec<String>,
    /// Valid snapshots taken from handles (victim's included), as mutation material.
    snaps: Vec<Bytes>,
    env_ids: Vec<String>,
    defaults: Vec<(String, Value)>,
    /// Valid encodings seen, as splice material.
    corpus: Vec<Vec<u8>>,
    stats: Stats,
    failures: Vec<String>,
    /// The request before the current one, for failures that an earlier request caused.
    last: String,
}

impl Fuzz {
    fn p(&mut self, p: f64) -> bool {
        self.rng.random_bool(p)
    }
    fn pick<'a, T>(&mut self, v: &'a [T]) -> &'a T {
        &v[self.rng.random_range(0..v.len())]
    }
    fn fail(&mut self, what: String) {
        let what = format!("{what} (after {})", self.last);
        eprintln!("FUZZ FAILURE: {what}");
        self.failures.push(what);
    }

    fn u32v(&mut self, typical: u32) -> u32 {
        match self.rng.random_range(0..10) {
            0 => 0,
            1 => u32::MAX,
            2 => 1 << 31,
            3 => self.rng.random(),
            4 => typical.wrapping_add(1),
            5 => self.rng.random_range(0..100_000),
            _ => self.rng.random_range(0..=typical.max(1)),
        }
    }
    fn u64v(&mut self) -> u64 {
        match self.rng.random_range(0..6) {
            0 => 0,
            1 => u64::MAX,
            2 => 1 << 63,
            3 => self.rng.random(),
            _ => self.rng.random_range(0..1000),
        }
    }
    fn f32v(&mut self) -> f32 {
        if self.p(0.8) {
            return self.rng.random_range(-2.0..2.0);
        }
        *self.pick(&[
            f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            0.0,
            -0.0,
            f32::MAX,
            f32::MIN,
            f32::MIN_POSITIVE,
            f32::from_bits(1),
            f32::from_bits(0x7fc0_0001),
            1e30,
            -1e30,
        ])
    }
    fn string(&mut self) -> String {
        match self.rng.random_range(0..6) {
            0 => String::new(),
            1 => (0..self.rng.random_range(1..40))
                .map(|_| self.rng.random_range(0x20u8..0x7f) as char)
                .collect(),
            2 => (0..self.rng.random_range(1..40))
                .map(|_| self.rng.random::<char>())
                .collect(),
            3 => "f".repeat(self.rng.random_range(31..34)),
            4 => "x".repeat(self.rng.random_range(1_000..200_000)),
            _ => format!("{:032x}", self.rng.random::<u128>()),
        }
    }
    fn bytes(&mut self, max: usize) -> Vec<u8> {
        let n = if self.p(0.1) {
            self.rng.random_range(0..=max)
        } else {
            self.rng.random_range(0..=max.min(256))
        };
        (0..n).map(|_| self.rng.random()).collect()
    }

    fn target(&mut self) -> Target {
        match self.rng.random_range(0..10) {
            0..=2 => Target::Victim,
            3..=6 if !self.pool.is_empty() => {
                Target::Pool(self.rng.random_range(0..self.pool.len()))
            }
            7 if !self.closed.is_empty() => Target::Other(self.pick(&self.closed.clone()).clone()),
            _ => Target::Other(self.string()),
        }
    }
    fn known(&self, t: &Target) -> Option<Known> {
        match t {
            Target::Victim => Some(self.victim.clone()),
            Target::Pool(i) => Some(self.pool[*i].clone()),
            Target::Other(_) => None,
        }
    }
    fn handle_of(&self, t: &Target) -> String {
        match t {
            Target::Other(s) => s.clone(),
            _ => self.known(t).unwrap().id,
        }
    }

    /// A tensor meant as `rows × dim`: often right, often not.
    fn tensor(&mut self, rows: usize, dim: usize) -> pb::Tensor {
        let values = |f: &mut Self, n: usize| -> Vec<f32> { (0..n).map(|_| f.f32v()).collect() };
        let encode = |v: &[f32]| -> Vec<u8> { v.iter().flat_map(|x| x.to_le_bytes()).collect() };
        match self.rng.random_range(0..10) {
            0..=4 => {
                let v = values(self, rows * dim);
                pb::Tensor {
                    shape: vec![rows as u32, dim as u32],
                    data: encode(&v).into(),
                }
            }
            5 => {
                let dims = self.rng.random_range(0..5);
                pb::Tensor {
                    shape: (0..dims).map(|_| self.u32v(4)).collect(),
                    data: self.bytes(4096).into(),
                }
            }
            6 => {
                let v = values(self, rows * dim);
                pb::Tensor {
                    shape: vec![(rows * dim) as u32],
                    data: encode(&v).into(),
                }
            }
            7 => pb::Tensor::default(),
            8 => {
                let mut data = encode(&values(self, rows * dim));
                let cut = self.rng.random_range(1..4usize);
                if self.p(0.5) && data.len() >= cut {
                    data.truncate(data.len() - cut);
                } else {
                    data.extend(std::iter::repeat_n(0, cut));
                }
                pb::Tensor {
                    shape: vec![rows as u32, dim as u32],
                    data: data.into(),
                }
            }
            _ => {
                // Large, within the message limit.
                let big = (LIMIT / 5 / 4 / dim.max(1)).max(1);
                let r = self.rng.random_range(1..=big);
                pb::Tensor {
                    shape: vec![r as u32, dim as u32],
                    data: vec![0u8; r * dim * 4].into(),
                }
            }
        }
    }

    fn snapshot_bytes(&mut self) -> Bytes {
        match self.rng.random_range(0..5) {
            0 | 1 if !self.snaps.is_empty() => self.pick(&self.snaps.clone()).clone(),
            2 if !self.snaps.is_empty() => {
                let mut s = self.pick(&self.snaps.clone()).to_vec();
                mutate(&mut self.rng, &mut s, &[]);
                s.into()
            }
            3 => Bytes::new(),
            _ => self.bytes(2048).into(),
        }
    }
    fn snapshots(&mut self, m: usize) -> Vec<Bytes> {
        let n = match self.rng.random_range(0..4) {
            0 | 1 => 0,
            2 => m,
            _ => self.rng.random_range(0..6),
        };
        (0..n).map(|_| self.snapshot_bytes()).collect()
    }

    fn config(&mut self) -> String {
        match self.rng.random_range(0..8) {
            0 => String::new(),
            1 => "{}".into(),
            2 => self.string(),
            3 => self
                .pick(&[
                    "[]",
                    "null",
                    "1e999",
                    "{\"a\":",
                    "\"x\"",
                    "{\"n_objects\": -1}",
                ])
                .to_string(),
            _ => {
                let (_, mut cfg) = self.pick(&self.defaults.clone()).clone();
                if let Value::Object(m) = &mut cfg {
                    let keys: Vec<String> = m.keys().cloned().collect();
                    if !keys.is_empty() && self.p(0.7) {
                        let k = self.pick(&keys).clone();
                        let v = self
                            .pick(&[
                                json!(0),
                                json!(-1),
                                json!(1e300),
                                json!(u64::MAX),
                                json!("NaN"),
                                json!([]),
                                json!({}),
                                Value::Null,
                                json!(true),
                                json!(3),
                            ])
                            .clone();
                        m.insert(k, v);
                    }
                }
                cfg.to_string()
            }
        }
    }

    /// A structured request of `rpc` at `t` with hostile field values. For the victim, a call
    /// that would change its state comes in a form that must be refused; `None` when there is
    /// no such form as a valid encoding (Reset, Close: the caller makes the bytes undecodable).
    fn call(&mut self, rpc: Rpc, t: &Target) -> Call {
        let handle = self.handle_of(t);
        let k = self.known(t);
        let (n, a) = k.as_ref().map_or((1, 1), |k| (k.n, k.action_dim));
        let victim = matches!(t, Target::Victim);
        match rpc {
            Rpc::ServerInfo => Call::ServerInfo(pb::ServerInfoRequest {}),
            Rpc::ListEnvs => Call::ListEnvs(pb::ListEnvsRequest {}),
            Rpc::Make => {
                let env_id = if self.p(0.8) {
                    self.pick(FAST).to_string()
                } else if self.p(0.5) {
                    self.pick(&self.env_ids.clone()).clone()
                } else {
                    self.string()
                };
                let num_envs = match self.rng.random_range(0..8) {
                    0 => 0,
                    1 => 4096,
                    2 => 4097,
                    3 => u32::MAX,
                    4 => self.rng.random_range(100..600),
                    _ => self.rng.random_range(1..4),
                };
                let seed = self.p(0.7).then(|| self.u64v());
                Call::Make(pb::MakeRequest {
                    env_id,
                    config_json: self.config(),
                    num_envs,
                    seed,
                })
            }
            Rpc::Reset => Call::Reset(pb::ResetRequest {
                handle,
                seed: self.p(0.7).then(|| self.u64v()),
            }),
            Rpc::Step => {
                let mut actions = self.tensor(n, a);
                if victim {
                    // NaN in a well-shaped batch, or one row too many.
                    let mut v: Vec<f32> = (0..n * a).map(|_| self.f32v()).collect();
                    let rows = if self.p(0.5) {
                        let i = self.rng.random_range(0..v.len());
                        v[i] = f32::NAN;
                        n
                    } else {
                        v.extend(std::iter::repeat_n(0.0, a));
                        n + 1
                    };
                    actions = hardline_client::rows_tensor(&v, rows);
                }
                Call::Step(pb::StepRequest {
                    handle,
                    actions: (!self.p(0.05) || victim).then_some(actions),
                })
            }
            Rpc::Cost => {
                let m = if self.p(0.9) {
                    self.rng.random_range(1..6)
                } else {
                    self.rng.random_range(0..2000)
                };
                Call::Cost(pb::CostRequest {
                    handle,
                    index: self.u32v(n as u32),
                    candidate_actions: self.p(0.95).then(|| self.tensor(m, a)),
                    snapshots: self.snapshots(m),
                })
            }
            Rpc::Rollout => {
                let candidates = if self.p(0.8) {
                    self.rng.random_range(1..4)
                } else {
                    self.u32v(3)
                };
                let horizon = if self.p(0.8) {
                    self.rng.random_range(1..6)
                } else {
                    self.u32v(5)
                };
                let indices: Vec<u32> = match self.rng.random_range(0..6) {
                    0 => (0..self.rng.random_range(1..50_000))
                        .map(|_| self.rng.random_range(0..3))
                        .collect(),
                    1 | 2 => vec![],
                    _ => (0..self.rng.random_range(1..4))
                        .map(|_| self.u32v(n as u32))
                        .collect(),
                };
                let backup = self.p(0.4).then(|| self.u32v(2));
                let plans = indices.len().max(1);
                let rows =
                    plans
                        .saturating_mul(candidates as usize)
                        .saturating_mul(if backup.is_some() {
                            1
                        } else {
                            horizon as usize
                        });
                let actions = if rows <= 4096 {
                    self.tensor(rows, a)
                } else {
                    self.tensor(1, a)
                };
                Call::Rollout(pb::RolloutRequest {
                    handle,
                    indices,
                    snapshots: self.snapshots(plans),
                    candidates,
                    horizon,
                    backup,
                    actions: self.p(0.95).then_some(actions),
                    include_backup: self.p(0.4),
                })
            }
            Rpc::ComputeReward => {
                let rows = self.rng.random_range(0..8);
                let d = self.rng.random_range(0..4);
                Call::ComputeReward(pb::ComputeRewardRequest {
                    handle,
                    achieved: self.p(0.9).then(|| self.tensor(rows, d)),
                    desired: self.p(0.9).then(|| self.tensor(rows, d)),
                })
            }
            Rpc::Snapshot => Call::Snapshot(pb::SnapshotRequest {
                handle,
                index: self.u32v(n as u32),
            }),
            Rpc::Restore => {
                let (index, snapshot) = if victim {
                    if self.p(0.5) && !self.snaps.is_empty() {
                        // A good snapshot at an index past the handle's instances.
                        let s = self.snaps[0].clone();
                        (self.rng.random_range(n as u32..=u32::MAX), s)
                    } else {
                        let mut junk = b"\0not a snapshot".to_vec();
                        junk.extend(self.bytes(512));
                        (self.rng.random_range(0..n as u32), junk.into())
                    }
                } else {
                    (self.u32v(n as u32), self.snapshot_bytes())
                };
                Call::Restore(pb::RestoreRequest {
                    handle,
                    index,
                    snapshot,
                })
            }
            Rpc::Render => {
                let side = |f: &mut Self| -> u32 {
                    match f.rng.random_range(0..20) {
                        0 => 4096,
                        1 => 4097,
                        2 => u32::MAX,
                        3 => 0,
                        _ => f.rng.random_range(1..48),
                    }
                };
                Call::Render(pb::RenderRequest {
                    handle,
                    index: self.u32v(n as u32),
                    width: side(self),
                    height: side(self),
                })
            }
            Rpc::Close => Call::Close(pb::CloseRequest { handle }),
        }
    }

    /// Records what an OK reply tells: new handles and snapshots.
    fn learn(&mut self, rpc: Rpc, reply: &[u8]) {
        match rpc {
            Rpc::Make => {
                if let Ok(r) = pb::MakeResponse::decode(reply) {
                    self.adopt(&r);
                }
            }
            Rpc::Snapshot => {
                if let Ok(r) = pb::SnapshotResponse::decode(reply) {
                    if self.snaps.len() < 64 {
                        self.snaps.push(r.snapshot);
                    }
                }
            }
            _ => {}
        }
    }
    fn adopt(&mut self, r: &pb::MakeResponse) {
        let spec = r.spec.clone().unwrap_or_default();
        self.made.push(r.handle.clone());
        self.pool.push(Known {
            id: r.handle.clone(),
            n: r.num_envs as usize,
            action_dim: spec.action_dim as usize,
        });
    }
}

/// A byte-level mutation of a valid encoding.
fn mutate(rng: &mut ChaCha8Rng, b: &mut Vec<u8>, corpus: &[Vec<u8>]) {
    let rounds = rng.random_range(1..4);
    for _ in 0..rounds {
        let len = b.len();
        match rng.random_range(0..8) {
            0 if len > 0 => {
                let bit = rng.random_range(0..8 * len);
                b[bit / 8] ^= 1 << (bit % 8);
            }
            1 if len > 0 => b.truncate(rng.random_range(0..len)),
            2 => {
                let at = rng.random_range(0..=len);
                let n = rng.random_range(1..16);
                let junk: Vec<u8> = (0..n).map(|_| rng.random()).collect();
                b.splice(at..at, junk);
            }
            3 if !corpus.is_empty() => {
                // Splice a piece of another valid encoding.
                let other = &corpus[rng.random_range(0..corpus.len())];
                if !other.is_empty() {
                    let from = rng.random_range(0..other.len());
                    let to = rng.random_range(from..=other.len());
                    let at = rng.random_range(0..=len);
                    b.splice(at..at, other[from..to].iter().copied());
                }
            }
            4 => {
                // A varint that runs past 64 bits (or past the end).
                let at = rng.random_range(0..=len);
                let n = rng.random_range(1..14);
                b.splice(at..at, std::iter::repeat_n(0xff, n));
            }
            5 if len > 0 => {
                // Another wire type on the first tag.
                b[0] = (b[0] & !7) | rng.random_range(0..8u8);
            }
            6 if len > 0 => {
                let i = rng.random_range(0..len);
                b[i] = rng.random();
            }
            _ => {
                let tail = UNDECODABLE_TAILS[rng.random_range(0..UNDECODABLE_TAILS.len())];
                b.extend_from_slice(tail);
            }
        }
    }
}

async fn unary(grpc: &mut Grpc, rpc: Rpc, body: Bytes) -> Option<Result<Bytes, Status>> {
    let path = rpc.path().parse().unwrap();
    tokio::time::timeout(PATIENCE, async {
        grpc.ready()
            .await
            .map_err(|e| Status::unavailable(format!("not ready: {e}")))?;
        grpc.unary(tonic::Request::new(body), path, Raw)
            .await
            .map(|r| r.into_inner())
    })
    .await
    .ok()
}

impl Fuzz {
    /// One unary request of `rpc`: kind `kind` (0 random bytes, 1 structured, 2 mutated).
    async fn one_unary(&mut self, grpc: &mut Grpc, rpc: Rpc, kind: usize) {
        let t = if rpc.has_handle() {
            self.target()
        } else {
            Target::Other(String::new())
        };
        let victim = matches!(t, Target::Victim);
        let mut must_refuse = victim && rpc.mutates();
        let (body, what) = match kind {
            0 => {
                let mut b = self.bytes(8192);
                if self.p(0.01) {
                    b = vec![0x0a; LIMIT + 1 + self.rng.random_range(0..1000)];
                }
                // Random bytes never name the victim: nothing to guard.
                must_refuse = false;
                (b, "random bytes")
            }
            1 => {
                let call = self.call(rpc, &t);
                let mut b = encode_call(&call);
                if self.corpus.len() < 256 && b.len() < 4096 {
                    self.corpus.push(b.clone());
                }
                if must_refuse && matches!(rpc, Rpc::Reset | Rpc::Close) {
                    let tail: &[u8] = self.pick::<&[u8]>(UNDECODABLE_TAILS);
                    b.extend_from_slice(tail);
                }
                (b, "structured")
            }
            _ => {
                let call = self.call(rpc, &t);
                let mut b = encode_call(&call);
                let corpus = std::mem::take(&mut self.corpus);
                mutate(&mut self.rng, &mut b, &corpus);
                self.corpus = corpus;
                // A tail need not break the message (a truncated field can swallow it), so the
                // victim gets mutations only once they are checked not to decode.
                let mut tries = 0;
                while must_refuse && decodes(rpc, &b) {
                    let tail: &[u8] = self.pick::<&[u8]>(UNDECODABLE_TAILS);
                    b.extend_from_slice(tail);
                    tries += 1;
                    if tries > 8 {
                        b = vec![0x80];
                    }
                }
                (b, "mutated")
            }
        };
        let len = body.len();
        let decodable = decodes(rpc, &body);
        self.stats.unary += 1;
        let started = Instant::now();
        let Some(r) = unary(grpc, rpc, body.clone().into()).await else {
            self.fail(format!(
                "{rpc:?} ({what}, {len} bytes) got no answer within {PATIENCE:?}: {:?}",
                &body[..len.min(64)]
            ));
            return;
        };
        let code = r.as_ref().map_or_else(|s| s.code(), |_| Code::Ok);
        self.stats.count(format!("grpc {code:?}"));
        let ctx = || {
            format!(
                "{rpc:?} ({what}, {len} bytes, {:?}, decodable {decodable}, victim {victim}): {:?}",
                started.elapsed(),
                &body[..len.min(64)]
            )
        };
        let described = ctx();
        let last = std::mem::replace(&mut self.last, described);
        if !documented(code) {
            self.last = last;
            let m = r.as_ref().err().map(|s| s.message().to_string());
            self.fail(format!("{} answered {code:?} {m:?}", ctx()));
            return;
        }
        if let Err(s) = &r {
            if s.message().len() > MAX_MESSAGE {
                self.fail(format!("{} message of {} bytes", ctx(), s.message().len()));
            }
        }
        if len > LIMIT {
            if code != Code::ResourceExhausted {
                self.fail(format!("{} over the limit answered {code:?}", ctx()));
            }
            return;
        }
        if !decodable && code != Code::InvalidArgument {
            self.fail(format!("{} undecodable answered {code:?}", ctx()));
        }
        if must_refuse && code == Code::Ok {
            self.fail(format!("{} must be refused (it aims at the victim)", ctx()));
        }
        if let Ok(reply) = r {
            if !reply_decodes(rpc, &reply) {
                self.fail(format!("{} OK reply does not decode", ctx()));
            }
            self.learn(rpc, &reply);
        }
    }

    /// One Session stream of up to 24 requests of every kind, then its end.
    async fn one_session(&mut self, grpc: &mut Grpc) {
        let n = self.rng.random_range(1..24);
        let mut msgs: Vec<Bytes> = Vec::new();
        let mut ids = Vec::new();
        // Index of the first message the server cannot decode (the stream ends there).
        let mut broken = None;
        for i in 0..n {
            let rpc = *self.pick(&RPCS);
            let mut t = if rpc.has_handle() {
                self.target()
            } else {
                Target::Other(String::new())
            };
            // In a Session a byte mutation could turn a read of the victim into a Reset of it,
            // so the victim gets structured requests only, and none that would change it
            // unless they must be refused.
            if matches!(t, Target::Victim) && matches!(rpc, Rpc::Reset | Rpc::Close) {
                t = Target::Other(format!("{:032x}", self.rng.random::<u128>()));
            }
            let victim = matches!(t, Target::Victim);
            let request_id = self.rng.random();
            let r = pb::SessionRequest {
                request_id,
                call: (!self.p(0.03)).then(|| self.call(rpc, &t)),
            };
            let mut b = r.encode_to_vec();
            if !victim {
                match self.rng.random_range(0..12) {
                    0 => b = self.bytes(512),
                    1 => {
                        let corpus = std::mem::take(&mut self.corpus);
                        mutate(&mut self.rng, &mut b, &corpus);
                        self.corpus = corpus;
                    }
                    _ => {}
                }
            }
            match pb::SessionRequest::decode(&b[..]) {
                Ok(d) if b.len() <= LIMIT => ids.push(d.request_id),
                _ => {
                    broken.get_or_insert((i, b.len() > LIMIT));
                }
            }
            msgs.push(b.into());
        }
        self.stats.session_streams += 1;
        self.stats.session_messages += msgs.len();
        let sent = msgs.len();
        let path = "/hardline.v1.EnvService/Session".parse().unwrap();
        let patience = PATIENCE * (sent as u32 + 1);
        let got = tokio::time::timeout(patience, async {
            grpc.ready()
                .await
                .map_err(|e| Status::unavailable(format!("not ready: {e}")))?;
            let mut stream = grpc
                .streaming(tonic::Request::new(tokio_stream::iter(msgs)), path, Raw)
                .await?
                .into_inner();
            let mut replies = Vec::new();
            loop {
                match stream.message().await {
                    Ok(Some(m)) => replies.push(m),
                    Ok(None) => return Ok::<_, Status>((replies, None)),
                    Err(s) => return Ok((replies, Some(s))),
                }
            }
        })
        .await;
        let ctx = format!("Session of {sent} messages (first undecodable: {broken:?})");
        let (replies, end) = match got {
            Err(_) => return self.fail(format!("{ctx} got no end within {patience:?}")),
            Ok(Err(s)) => return self.fail(format!("{ctx} refused: {s:?}")),
            Ok(Ok(x)) => x,
        };
        let mut answered = Vec::new();
        for m in &replies {
            match pb::SessionResponse::decode(&m[..]) {
                Err(e) => self.fail(format!("{ctx}: a response does not decode: {e}")),
                Ok(r) => {
                    answered.push(r.request_id);
                    match r.result {
                        Some(pb::session_response::Result::Error(e)) => {
                            let code = Code::from_i32(e.code);
                            self.stats.count(format!("session {code:?}"));
                            if e.message.len() > MAX_MESSAGE {
                                self.fail(format!("{ctx}: message of {} bytes", e.message.len()));
                            }
                            if !documented(code) || code == Code::Ok {
                                self.fail(format!("{ctx}: error {code:?} {}", e.message));
                            }
                        }
                        Some(pb::session_response::Result::Make(m)) => self.adopt(&m),
                        Some(pb::session_response::Result::Snapshot(s)) => {
                            if self.snaps.len() < 64 {
                                self.snaps.push(s.snapshot);
                            }
                            self.stats.count("session Ok".into());
                        }
                        Some(_) => self.stats.count("session Ok".into()),
                        None => self.fail(format!("{ctx}: a response without a result")),
                    }
                }
            }
        }
        match (broken, end) {
            (None, None) => {
                let (mut a, mut b) = (answered.clone(), ids.clone());
                a.sort_unstable();
                b.sort_unstable();
                if a != b {
                    self.fail(format!(
                        "{ctx}: answered ids {a:?}, sent {b:?} (every request once)"
                    ));
                }
            }
            (None, Some(s)) => self.fail(format!("{ctx}: ended with {s:?}")),
            (Some(_), None) => self.fail(format!("{ctx}: an undecodable message ended it cleanly")),
            (Some((_, over)), Some(s)) => {
                self.stats.count(format!("session end {:?}", s.code()));
                let want = if over {
                    Code::ResourceExhausted
                } else {
                    Code::InvalidArgument
                };
                if s.code() != want {
                    self.fail(format!("{ctx}: ended with {:?} {}", s.code(), s.message()));
                }
                if answered.len() > ids.len() {
                    self.fail(format!("{ctx}: more answers than decodable requests"));
                }
            }
        }
    }
}

// ---- HTTP ----

/// One HTTP/1.1 request on a fresh connection: `None` if no answer came within `PATIENCE`.
fn http_once(addr: SocketAddr, method: &str, path: &str, body: &[u8]) -> Option<(u16, Vec<u8>)> {
    let mut s = TcpStream::connect(addr).ok()?;
    s.set_read_timeout(Some(PATIENCE)).unwrap();
    let head = format!(
        "{method} {path} HTTP/1.1\r\nhost: x\r\ncontent-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n\r\n",
        body.len()
    );
    s.write_all(head.as_bytes()).ok()?;
    // The server may answer (413) and close before reading a large body.
    let _ = s.write_all(body);
    let mut out = Vec::new();
    match s.read_to_end(&mut out) {
        Ok(_) => {}
        Err(_) if !out.is_empty() => {}
        Err(_) => return None,
    }
    let end = out.windows(4).position(|w| w == b"\r\n\r\n")?;
    let head = String::from_utf8_lossy(&out[..end]).to_string();
    let status = head.split_whitespace().nth(1)?.parse().ok()?;
    Some((status, out[end + 4..].to_vec()))
}

/// Route templates: (method, path after `/v1/envs/{h}` or absolute, a body maker key).
const HANDLE_ROUTES: &[(&str, &str)] = &[
    ("POST", "/reset"),
    ("POST", "/step"),
    ("POST", "/cost"),
    ("POST", "/rollout"),
    ("POST", "/compute_reward"),
    ("POST", "/snapshot"),
    ("POST", "/restore"),
    ("GET", "/render.png"),
    ("DELETE", ""),
];

impl Fuzz {
    fn json_number(&mut self) -> Value {
        match self.rng.random_range(0..8) {
            0 => json!(1e300),
            1 => json!(-1),
            2 => json!(u64::MAX),
            3 => json!("NaN"),
            4 => Value::Null,
            5 => json!(i64::MIN),
            _ => json!(self.rng.random_range(-2.0..2.0f32)),
        }
    }
    fn json_rows(&mut self, rows: usize, dim: usize) -> Value {
        match self.rng.random_range(0..6) {
            0 => json!([]),
            1 => json!("actions"),
            2 => Value::Array((0..rows * dim).map(|_| self.json_number()).collect()),
            _ => Value::Array(
                (0..rows)
                    .map(|_| {
                        Value::Array(
                            (0..dim)
                                .map(|_| {
                                    if self.p(0.9) {
                                        json!(self.rng.random_range(-2.0..2.0f32))
                                    } else {
                                        self.json_number()
                                    }
                                })
                                .collect(),
                        )
                    })
                    .collect(),
            ),
        }
    }
    fn b64(&mut self) -> Value {
        use base64::Engine as _;
        let s = self.snapshot_bytes();
        match self.rng.random_range(0..4) {
            0 => json!("not base64!"),
            1 => json!(format!("{:02x?}", &s[..s.len().min(16)])),
            _ => json!(base64::engine::general_purpose::STANDARD.encode(&s)),
        }
    }
    fn http_body(&mut self, route: &str, k: &Option<Known>) -> Value {
        let (n, a) = k.as_ref().map_or((1, 1), |k| (k.n, k.action_dim));
        match route {
            "/reset" => json!({"seed": self.json_number()}),
            "/step" => json!({"actions": self.json_rows(n, a)}),
            "/cost" => json!({"index": self.json_number(), "actions": self.json_rows(2, a)}),
            "/rollout" => {
                let (k, h) = (self.rng.random_range(0..4), self.rng.random_range(0..5));
                let backup = self.p(0.3);
                let rows = if backup { k } else { k * h };
                json!({
                    "candidates": k, "horizon": h,
                    "indices": if self.p(0.8) { json!([0]) } else { json!([0, 1, 7, -1]) },
                    "actions": self.json_rows(rows, a),
                    "backup": if backup { json!(0) } else { Value::Null },
                    "include_backup": backup && self.p(0.5),
                })
            }
            "/compute_reward" => {
                json!({"achieved": self.json_rows(2, 2), "desired": self.json_rows(2, 2)})
            }
            "/snapshot" => json!({"index": self.json_number()}),
            "/restore" => json!({"index": self.json_number(), "snapshot": self.b64()}),
            "make" => {
                let env = self.pick(FAST).to_string();
                let cfg: Value = serde_json::from_str(&self.config()).unwrap_or(json!({}));
                json!({"env_id": env, "config": cfg, "num_envs": self.rng.random_range(0..4), "seed": self.json_number()})
            }
            _ => json!({}),
        }
    }

    fn one_http(&mut self, addr: SocketAddr) {
        // (method, path, body, whether it must be refused)
        let (method, path, body, must_refuse, victim): (String, String, Vec<u8>, bool, bool) =
            match self.rng.random_range(0..10) {
                0 => {
                    let (m, p) = *self.pick(&[
                        ("GET", "/healthz"),
                        ("GET", "/metrics"),
                        ("GET", "/v1/info"),
                        ("GET", "/v1/envs"),
                        ("POST", "/v1/envs"),
                        ("PUT", "/v1/envs"),
                        ("GET", "/nope"),
                        ("PATCH", "/v1/info"),
                    ]);
                    let body = if m == "POST" {
                        self.http_body("make", &None).to_string().into_bytes()
                    } else {
                        self.bytes(64)
                    };
                    (m.into(), p.into(), body, false, false)
                }
                1 => {
                    // A mutated path, never one of the victim's.
                    let (m, r) = *self.pick(HANDLE_ROUTES);
                    let mut p = format!("/v1/envs/{}{r}", self.string());
                    let mut bytes: Vec<u8> = p.into_bytes();
                    for _ in 0..self.rng.random_range(1..4) {
                        let at = self.rng.random_range(0..=bytes.len());
                        let ins = *self.pick(&[
                            &b"%ff"[..],
                            b"%00",
                            b"/..",
                            b"//",
                            b"?index=-1&width=99999",
                            b"?x",
                            b"%zz",
                            b"\xc3\xa9",
                        ]);
                        bytes.splice(at..at, ins.iter().copied());
                    }
                    // Request-line bytes only (no spaces or line ends).
                    p = bytes
                        .iter()
                        .map(|&b| {
                            if (0x21..0x7f).contains(&b) {
                                b as char
                            } else {
                                '_'
                            }
                        })
                        .collect();
                    (m.into(), p, self.bytes(128), false, false)
                }
                _ => {
                    let t = self.target();
                    let victim = matches!(t, Target::Victim);
                    let k = self.known(&t);
                    let h: String = self
                        .handle_of(&t)
                        .chars()
                        .map(|c| if c.is_ascii_alphanumeric() { c } else { 'z' })
                        .take(4000)
                        .collect();
                    let (mut m, r) = *self.pick(HANDLE_ROUTES);
                    if victim && m == "DELETE" {
                        m = "POST";
                    }
                    let writes = matches!(r, "/reset" | "/step" | "/restore" | "");
                    let mut path = format!("/v1/envs/{h}{r}");
                    if r == "/render.png" {
                        let q = *self.pick(&[
                            "?width=16&height=16",
                            "?index=1&width=8&height=8",
                            "?width=-1",
                            "?width=99999&height=1",
                            "?index=4294967296",
                            "?bogus=1",
                            "?width=4097&height=4097",
                        ]);
                        path.push_str(q);
                    }
                    let good = self.http_body(r, &k).to_string().into_bytes();
                    let body = match self.rng.random_range(0..6) {
                        0 if !(victim && writes) => self.bytes(256),
                        1 => {
                            // A prefix of a JSON object is never a JSON object.
                            let cut = self.rng.random_range(1..good.len().max(2));
                            good[..cut.min(good.len())].to_vec()
                        }
                        2 => {
                            let mut v: Value = serde_json::from_slice(&good).unwrap();
                            v["zz_unknown"] = json!(1);
                            v.to_string().into_bytes()
                        }
                        3 if !(victim && writes) => {
                            let mut b = good.clone();
                            let corpus: Vec<Vec<u8>> = vec![];
                            mutate(&mut self.rng, &mut b, &corpus);
                            b
                        }
                        4 => {
                            let depth = self.rng.random_range(130..5000);
                            let mut b = b"{\"actions\":".to_vec();
                            b.extend(std::iter::repeat_n(b'[', depth));
                            b.extend(std::iter::repeat_n(b']', depth));
                            b.push(b'}');
                            b
                        }
                        _ if !(victim && writes) => good,
                        _ => {
                            let mut b = good.clone();
                            b.pop();
                            b
                        }
                    };
                    let must = victim && writes && m != "GET";
                    (m.into(), path, body, must, victim)
                }
            };
        let body = if self.p(0.005) {
            vec![b' '; LIMIT + 1]
        } else {
            body
        };
        self.stats.http += 1;
        let ctx = format!(
            "HTTP {method} {} ({} bytes, victim {victim}): {:?}",
            &path[..path.len().min(120)],
            body.len(),
            String::from_utf8_lossy(&body[..body.len().min(80)])
        );
        let Some((status, reply)) = http_once(addr, &method, &path, &body) else {
            return self.fail(format!("{ctx} got no answer within {PATIENCE:?}"));
        };
        self.stats.count(format!("http {status}"));
        let code = serde_json::from_slice::<Value>(&reply)
            .ok()
            .and_then(|v| v["code"].as_str().map(str::to_string));
        if reply.len() > MAX_MESSAGE + 256 && !(200..300).contains(&status) {
            self.fail(format!(
                "{ctx} answered {status} with {} bytes",
                reply.len()
            ));
        }
        if status >= 500 && !(status == 504 && code.as_deref() == Some("DEADLINE_EXCEEDED")) {
            self.fail(format!("{ctx} answered {status} {code:?}"));
        }
        if must_refuse && (200..300).contains(&status) {
            self.fail(format!("{ctx} must be refused (it aims at the victim)"));
        }
        if (200..300).contains(&status) && method == "POST" && path == "/v1/envs" {
            if let Ok(v) = serde_json::from_slice::<Value>(&reply) {
                if let Some(h) = v["handle"].as_str() {
                    self.made.push(h.to_string());
                }
            }
        }
    }
}

/// The server's resident set, from /proc (0 where there is none).
fn rss_bytes(pid: u32) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<u64>().ok())
        })
        .map_or(0, |kb| kb * 1024)
}

fn gauge(server: &Server, name: &str) -> u64 {
    let text =
        String::from_utf8(server.http().request("GET", "/metrics", b"").unwrap().body).unwrap();
    text.lines()
        .find_map(|l| l.strip_prefix(&format!("{name} ")))
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or_else(|| panic!("{name} not in /metrics:\n{text}"))
}

/// The trajectory of 2 `act-v0` instances for seed 21 and the workspace's action sequence.
fn trajectory(env: &mut dyn VecEnv) -> Vec<u32> {
    let n = 2;
    let space = env.spec().action_space.clone();
    let mut b = Batch::new(env.spec(), n);
    env.reset(Some(21), &mut b).unwrap();
    let mut out: Vec<u32> = b.obs.iter().map(|v| v.to_bits()).collect();
    for t in 0..30 {
        env.step(&space.cycled_actions(t, n), &mut b).unwrap();
        for v in [&b.obs, &b.rewards, &b.costs, &b.info, &b.final_obs] {
            out.extend(v.iter().map(|x| x.to_bits()));
        }
    }
    out
}

#[test]
fn every_request_decoding_is_total_and_refusals_change_nothing() {
    let seed = env_u64("HARDLINE_FUZZ_SEED", SEED);
    let rounds = env_u64("HARDLINE_FUZZ_ITERS", ROUNDS as u64) as usize;
    let limit = LIMIT.to_string();
    let server = Server::start_binary(
        std::path::Path::new(env!("CARGO_BIN_EXE_hardline-test-server")),
        &[
            "--max-message-bytes",
            &limit,
            "--max-instances",
            "2048",
            "--call-timeout-ms",
            "1500",
        ],
    );
    let started = Instant::now();
    let mut c = server.client();
    let envs = c.list_envs().unwrap();
    let victim = c.make(ACT, &json!({"n_objects": 4}), 2, Some(3)).unwrap();
    c.reset(&victim.id, Some(3)).unwrap();
    c.step(&victim.id, &[0.5, -0.5], 2).unwrap();
    let victim_snaps: Vec<Bytes> = (0..2).map(|i| c.snapshot(&victim.id, i).unwrap()).collect();
    let base_handles = gauge(&server, "hardline_live_handles");
    let base_instances = gauge(&server, "hardline_live_instances");

    let mut f = Fuzz {
        rng: ChaCha8Rng::seed_from_u64(seed),
        victim: Known {
            id: victim.id.clone(),
            n: 2,
            action_dim: 1,
        },
        pool: vec![],
        made: vec![],
        closed: vec![],
        snaps: victim_snaps.clone(),
        env_ids: envs.iter().map(|e| e.env_id.clone()).collect(),
        defaults: envs
            .iter()
            .filter(|e| FAST.contains(&e.env_id.as_str()))
            .map(|e| {
                (
                    e.env_id.clone(),
                    serde_json::from_str(&e.default_config_json).unwrap(),
                )
            })
            .collect(),
        corpus: vec![],
        stats: Stats::default(),
        failures: vec![],
        last: String::new(),
    };
    // The pool the fuzzer works on: a live, reset handle of every registered env (the quick
    // ones with 1–3 instances), until the fuzz's own Makes push them out.
    let ids: Vec<String> = envs.iter().map(|e| e.env_id.clone()).collect();
    for (i, id) in ids.iter().enumerate() {
        let n = if FAST.contains(&id.as_str()) {
            1 + i % 3
        } else {
            1
        };
        let h = c.make(id, &json!({}), n, Some(i as u64)).unwrap();
        c.reset(&h.id, None).unwrap();
        f.snaps.push(c.snapshot(&h.id, 0).unwrap());
        f.made.push(h.id.clone());
        f.pool.push(Known {
            id: h.id.clone(),
            n: h.num_envs,
            action_dim: h.spec.action_dim(),
        });
    }
    let rss_before = rss_bytes(server.pid());

    let rt = tokio::runtime::Runtime::new().unwrap();
    let url = server.grpc_url();
    rt.block_on(async {
        let channel = tonic::transport::Channel::from_shared(url)
            .unwrap()
            .connect()
            .await
            .unwrap();
        let mut grpc = Grpc::new(channel)
            .max_decoding_message_size(64 << 20)
            .max_encoding_message_size(64 << 20);
        for round in 0..rounds {
            for (j, rpc) in RPCS.iter().enumerate() {
                f.one_unary(&mut grpc, *rpc, (round + j) % 3).await;
            }
            if round % 4 == 0 {
                f.one_session(&mut grpc).await;
            }
            for _ in 0..3 {
                f.one_http(server.http);
            }
            // Keep the pool small: close the oldest handles the fuzz made, properly.
            while f.pool.len() > 24 {
                let k = f.pool.remove(0);
                let _ = unary(
                    &mut grpc,
                    Rpc::Close,
                    pb::CloseRequest {
                        handle: k.id.clone(),
                    }
                    .encode_to_vec()
                    .into(),
                )
                .await;
                f.closed.push(k.id);
            }
            if f.failures.len() > 20 {
                break;
            }
        }
    });
    let fuzz_time = started.elapsed();
    let rss_after = rss_bytes(server.pid());

    // The server still serves, and exactly.
    assert_eq!(
        http_once(server.http, "GET", "/healthz", b"").map(|r| r.0),
        Some(200),
        "/healthz after the fuzz"
    );
    let mut remote = RemoteVecEnv::make(&server.grpc_url(), ACT, &json!({"n_objects": 4}), 2)
        .expect("a fresh client makes a handle after the fuzz");
    let mut local = Registry::builtin()
        .make_vec(ACT, &json!({"n_objects": 4}), 2)
        .unwrap();
    assert_eq!(
        trajectory(&mut remote),
        trajectory(&mut local),
        "a fresh handle's trajectory equals the in-process one"
    );
    drop(remote);
    let mut c = server.client();
    for (i, s) in victim_snaps.iter().enumerate() {
        assert_eq!(
            &c.snapshot(&victim.id, i).unwrap(),
            s,
            "victim instance {i} changed under refused requests"
        );
    }
    c.step(&victim.id, &[0.5, -0.5], 2).unwrap();

    // Everything the fuzz made, closed: the server holds what it held before.
    for h in f.made.iter().chain(&f.closed) {
        let _ = c.close(h);
    }
    let handles = gauge(&server, "hardline_live_handles");
    let instances = gauge(&server, "hardline_live_instances");
    eprintln!(
        "wire fuzz: seed {seed}, {rounds} rounds in {fuzz_time:?}: {} unary gRPC requests, {} Session streams ({} messages), {} HTTP requests; {} handles made; server RSS {} → {} MiB; outcomes {:?}",
        f.stats.unary,
        f.stats.session_streams,
        f.stats.session_messages,
        f.stats.http,
        f.made.len(),
        rss_before >> 20,
        rss_after >> 20,
        f.stats.by_code
    );
    assert!(
        f.failures.is_empty(),
        "{} failures (seed {seed}), the first: {:#?}",
        f.failures.len(),
        &f.failures[..f.failures.len().min(5)]
    );
    assert!(
        handles <= base_handles + 1 && instances <= base_instances + 2,
        "handles {base_handles} → {handles}, instances {base_instances} → {instances}: the fuzz's handles were not all freed"
    );
    assert!(
        rss_after <= rss_before + RSS_GROWTH,
        "server RSS grew from {rss_before} to {rss_after} bytes"
    );
}

/// One request body sent as is on a gRPC path (the 5-byte frame header included or not): the
/// `grpc-status` of the answer (headers or trailers), or `None` for no answer within `PATIENCE`.
async fn raw_frame(
    channel: &tonic::transport::Channel,
    path: &str,
    body: Vec<u8>,
) -> Option<Result<(Code, String), String>> {
    use http_body_util::BodyExt as _;
    use tonic::codegen::Service as _;
    let request = tonic::codegen::http::Request::builder()
        .method("POST")
        .uri(format!("http://x{path}"))
        .header("content-type", "application/grpc")
        .header("te", "trailers")
        .body(tonic::body::Body::new(http_body_util::Full::new(
            Bytes::from(body),
        )))
        .unwrap();
    let mut svc = channel.clone();
    tokio::time::timeout(PATIENCE, async move {
        std::future::poll_fn(|cx| svc.poll_ready(cx))
            .await
            .map_err(|e| format!("not ready: {e}"))?;
        let response = svc.call(request).await.map_err(|e| format!("{e}"))?;
        let (parts, body) = response.into_parts();
        let status = |h: &tonic::codegen::http::HeaderMap| {
            let code = h.get("grpc-status")?.to_str().ok()?.parse::<i32>().ok()?;
            let message = h
                .get("grpc-message")
                .and_then(|m| m.to_str().ok())
                .unwrap_or("")
                .to_string();
            Some((Code::from_i32(code), message))
        };
        if let Some(s) = status(&parts.headers) {
            return Ok(s);
        }
        let collected = body.collect().await.map_err(|e| format!("{e}"))?;
        collected
            .trailers()
            .and_then(status)
            .ok_or_else(|| format!("no grpc-status ({:?})", parts.status))
    })
    .await
    .ok()
}

/// Frames a gRPC client must not send: the server answers each with a documented code
/// (INVALID_ARGUMENT: the fault is the client's bytes), never INTERNAL or UNKNOWN, and keeps
/// serving.
#[test]
fn malformed_grpc_frames_get_documented_codes() {
    let server = Server::start_binary(
        std::path::Path::new(env!("CARGO_BIN_EXE_hardline-test-server")),
        &["--max-message-bytes", &LIMIT.to_string()],
    );
    let mut c = server.client();
    let h = c.make(ACT, &json!({}), 1, Some(1)).unwrap();
    c.reset(&h.id, None).unwrap();
    let before = c.snapshot(&h.id, 0).unwrap();
    // A handle never made: the valid frame of every call is refused NOT_FOUND.
    let good = pb::SnapshotRequest {
        handle: "0".repeat(32),
        index: 0,
    }
    .encode_to_vec();
    let frame = |flag: u8, declared: u32, payload: &[u8]| -> Vec<u8> {
        let mut f = vec![flag];
        f.extend(declared.to_be_bytes());
        f.extend_from_slice(payload);
        f
    };
    let n = good.len() as u32;
    let cases: Vec<(&str, Vec<u8>)> = vec![
        ("no frame", vec![]),
        ("a header cut short", vec![0, 0, 0]),
        ("compressed without grpc-encoding", frame(1, n, &good)),
        ("a flag that is neither 0 nor 1", frame(7, n, &good)),
        ("declared longer than sent", frame(0, n + 10, &good)),
        ("declared over the limit", frame(0, u32::MAX, &good)),
        (
            "two messages",
            [frame(0, n, &good), frame(0, n, &good)].concat(),
        ),
        (
            "trailing bytes after the frame",
            [frame(0, n, &good), vec![1, 2]].concat(),
        ),
    ];
    let rt = tokio::runtime::Runtime::new().unwrap();
    let mut failures = vec![];
    rt.block_on(async {
        let channel = tonic::transport::Channel::from_shared(server.grpc_url())
            .unwrap()
            .connect()
            .await
            .unwrap();
        let paths = RPCS
            .iter()
            .map(|r| r.path())
            .chain(["/hardline.v1.EnvService/Session".to_string()]);
        for path in paths {
            let session = path.ends_with("Session");
            for (what, body) in &cases {
                // A unary call reads one message; a Session with none just ends.
                let ok_allowed = *what == "two messages" || (session && *what == "no frame");
                match raw_frame(&channel, &path, body.clone()).await {
                    None => failures.push(format!("{path} {what}: no answer")),
                    Some(Err(e)) => failures.push(format!("{path} {what}: {e}")),
                    Some(Ok((code, m))) => {
                        if !documented(code) || (code == Code::Ok && !ok_allowed) {
                            failures.push(format!("{path} {what}: {code:?} {m}"));
                        }
                    }
                }
            }
        }
    });
    assert_eq!(c.snapshot(&h.id, 0).unwrap(), before, "nothing changed");
    c.step(&h.id, &[0.5], 1).unwrap();
    assert!(failures.is_empty(), "{failures:#?}");
}
