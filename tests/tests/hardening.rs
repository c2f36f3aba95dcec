//! env-server under attack (issue 14): slow calls, deadlines, connection floods, shutdown with
//! work in flight, and hostile requests. The real binary on loopback sockets; every assertion
//! is an outcome (an answer arrived, its status, state unchanged), with patience bounds only
//! where the failure would be a hang.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use hardline_client::BlockingClient;
use hardline_proto::v1 as pb;
use hardline_tests::Server;
use serde_json::json;
use tonic::Code;

fn start(args: &[&str]) -> Server {
    Server::start_binary(
        std::path::Path::new(env!("CARGO_BIN_EXE_hardline-test-server")),
        args,
    )
}

/// How long a test waits for an answer that must come before it calls the server hung.
const PATIENCE: Duration = Duration::from_secs(30);

const ACT: &str = "act-v0";
/// An env whose `cost` is slow enough in a debug build that many candidates take minutes.
const SLOW: &str = "highway-v0";

/// One HTTP/1.1 request on a fresh connection, with `PATIENCE` for the answer: `None` if none
/// came (the server hung), else (status, body).
fn http_once(addr: SocketAddr, method: &str, path: &str, body: &[u8]) -> Option<(u16, String)> {
    let mut s = TcpStream::connect(addr).ok()?;
    s.set_read_timeout(Some(PATIENCE)).unwrap();
    let head = format!(
        "{method} {path} HTTP/1.1\r\nhost: x\r\ncontent-length: {}\r\nconnection: close\r\n\r\n",
        body.len()
    );
    s.write_all(head.as_bytes()).ok()?;
    s.write_all(body).ok()?;
    let mut out = Vec::new();
    match s.read_to_end(&mut out) {
        Ok(_) => {}
        Err(e)
            if e.kind() == std::io::ErrorKind::WouldBlock
                || e.kind() == std::io::ErrorKind::TimedOut =>
        {
            return None
        }
        Err(_) if !out.is_empty() => {}
        Err(_) => return None,
    }
    let text = String::from_utf8_lossy(&out).to_string();
    let status = text.split_whitespace().nth(1)?.parse().ok()?;
    let body = text.split_once("\r\n\r\n").map(|(_, b)| b.to_string())?;
    Some((status, body))
}

/// Whether the server closes `s` (EOF or reset) within `PATIENCE` without being sent anything
/// more.
/// Polls `/metrics` until the server reports one call in flight (within `PATIENCE`).
fn wait_for_call_in_flight(server: &Server) {
    let mut http = server.http();
    let deadline = Instant::now() + PATIENCE;
    loop {
        let text = String::from_utf8(http.request("GET", "/metrics", b"").unwrap().body).unwrap();
        if text.contains("hardline_calls_in_flight 1") {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "the slow call never started:\n{text}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn closed_by_server(s: &mut TcpStream) -> bool {
    s.set_read_timeout(Some(PATIENCE)).unwrap();
    let mut buf = [0u8; 256];
    loop {
        match s.read(&mut buf) {
            Ok(0) => return true,
            Ok(_) => continue, // e.g. an HTTP/2 server's SETTINGS and GOAWAY
            Err(e)
                if e.kind() == std::io::ErrorKind::WouldBlock
                    || e.kind() == std::io::ErrorKind::TimedOut =>
            {
                return false
            }
            Err(_) => return true,
        }
    }
}

/// A raw async gRPC client (for deadlines and metadata the `hardline-client` API does not take).
fn raw_client(
    rt: &tokio::runtime::Runtime,
    url: &str,
) -> pb::env_service_client::EnvServiceClient<tonic::transport::Channel> {
    rt.block_on(async {
        let channel = tonic::transport::Channel::from_shared(url.to_string())
            .unwrap()
            .connect()
            .await
            .unwrap();
        pb::env_service_client::EnvServiceClient::new(channel)
            .max_decoding_message_size(64 << 20)
            .max_encoding_message_size(64 << 20)
    })
}

/// A Cost request over `m` copies of action 0 at the live state: minutes of env work for
/// `SLOW` in a debug build.
fn slow_cost(handle: &str, m: usize) -> pb::CostRequest {
    pb::CostRequest {
        handle: handle.into(),
        index: 0,
        candidate_actions: Some(hardline_client::rows_tensor(&vec![1.0; m], m)),
        snapshots: vec![],
    }
}

const MANY: usize = 65_536;

/// A slow call holds only its own handle: with a single I/O thread, `/healthz`, another
/// handle's calls over gRPC and HTTP, and new connections are all answered while it runs.
#[test]
fn a_slow_call_stalls_neither_the_io_threads_nor_other_handles() {
    let server = start(&["--io-threads", "1", "--call-timeout-ms", "600000"]);
    let mut c = server.client();
    let slow = c.make(SLOW, &json!({}), 1, Some(1)).unwrap();
    c.reset(&slow.id, None).unwrap();
    let other = c.make(ACT, &json!({}), 2, Some(2)).unwrap();
    c.reset(&other.id, None).unwrap();

    let done = Arc::new(AtomicBool::new(false));
    let url = server.grpc_url();
    let (id, flag) = (slow.id.clone(), done.clone());
    std::thread::spawn(move || {
        let rt = tokio::runtime::Runtime::new().unwrap();
        let mut raw = raw_client(&rt, &url);
        let _ = rt.block_on(raw.cost(slow_cost(&id, MANY)));
        flag.store(true, Ordering::SeqCst);
    });
    wait_for_call_in_flight(&server);

    assert_eq!(
        http_once(server.http, "GET", "/healthz", b"").map(|r| r.0),
        Some(200),
        "/healthz answers while the slow call runs"
    );
    for t in 0..20 {
        c.step(&other.id, &[0.5, -0.5], 2)
            .unwrap_or_else(|e| panic!("step {t} of the other handle: {e}"));
    }
    let r = http_once(
        server.http,
        "POST",
        &format!("/v1/envs/{}/step", other.id),
        b"{\"actions\": [[0.0], [0.0]]}",
    );
    assert_eq!(r.map(|r| r.0), Some(200), "the other handle over HTTP");
    let mut fresh = server.client();
    fresh.server_info().unwrap();
    assert!(
        !done.load(Ordering::SeqCst),
        "the slow call was still running (it takes minutes), so the answers above overtook it"
    );
}

/// `--call-timeout-ms` answers DEADLINE_EXCEEDED. A Cost (which changes nothing) leaves the
/// handle usable and unchanged; a Step (state changed, outcome unknown) closes it.
#[test]
fn calls_past_their_deadline_answer_deadline_exceeded_and_leave_a_usable_or_closed_handle() {
    let server = start(&["--call-timeout-ms", "1500"]);
    let rt = tokio::runtime::Runtime::new().unwrap();
    let mut raw = raw_client(&rt, &server.grpc_url());
    let mut c = server.client();
    let h = c.make(SLOW, &json!({}), 1, Some(3)).unwrap();
    c.reset(&h.id, None).unwrap();
    let before = c.snapshot(&h.id, 0).unwrap();
    let e = rt.block_on(raw.cost(slow_cost(&h.id, MANY))).unwrap_err();
    assert_eq!(e.code(), Code::DeadlineExceeded, "{e:?}");
    // Usable at once: the Cost worker stopped at its next candidate.
    assert_eq!(
        c.snapshot(&h.id, 0).unwrap(),
        before,
        "Cost changed nothing"
    );
    c.step(&h.id, &[1.0], 1).unwrap();

    // A Step of many slow instances overruns: its outcome is unknown, so the handle closes.
    // 1,000 frames per step (highway-v0 runs 15) make one step of 512 instances take seconds
    // even in release (~4 s) and minutes in debug, so the first step overruns on any build and
    // machine; the work left running is the server's, killed with it.
    let heavy = json!({"simulation_frequency": 1000, "policy_frequency": 1});
    let big = c.make(SLOW, &heavy, 512, Some(4)).unwrap();
    let e = c.reset(&big.id, None).and_then(|_| {
        for _ in 0..3 {
            c.step(&big.id, &vec![1.0; 512], 512)?;
        }
        Ok(())
    });
    let e = e.expect_err("a step of 512 instances × 1,000 frames overruns 1.5 s");
    assert_eq!(e.code, Code::DeadlineExceeded, "{e}");
    assert!(e.message.contains("closed"), "{e}");
    let after = c.step(&big.id, &vec![1.0; 512], 512).unwrap_err();
    assert_eq!(after.code, Code::NotFound, "{after}");
    // The other handle never noticed.
    c.step(&h.id, &[1.0], 1).unwrap();
}

/// A client's own gRPC deadline (`grpc-timeout`) bounds the server's work too: the slow Cost
/// stops when the client's deadline passes, not after the server's 10-minute one.
#[test]
fn the_clients_grpc_deadline_bounds_the_servers_work() {
    let server = start(&["--call-timeout-ms", "600000"]);
    let rt = tokio::runtime::Runtime::new().unwrap();
    let mut raw = raw_client(&rt, &server.grpc_url());
    let mut c = server.client();
    let h = c.make(SLOW, &json!({}), 1, Some(3)).unwrap();
    c.reset(&h.id, None).unwrap();
    let mut request = tonic::Request::new(slow_cost(&h.id, MANY));
    request.set_timeout(Duration::from_millis(500));
    let e = rt.block_on(raw.cost(request)).unwrap_err();
    // tonic's client enforces the same deadline and may report it first, as CANCELLED.
    assert!(
        matches!(e.code(), Code::DeadlineExceeded | Code::Cancelled),
        "{e:?}"
    );
    // The handle's next call runs within patience: the server stopped the abandoned work
    // (without the client's deadline it would take minutes).
    let mut step = tonic::Request::new(pb::StepRequest {
        handle: h.id.clone(),
        actions: Some(hardline_client::rows_tensor(&[1.0], 1)),
    });
    step.set_timeout(PATIENCE);
    rt.block_on(raw.step(step))
        .expect("the handle answers once the client's deadline stopped its work");
}

/// Connections: the cap refuses the excess at once (HTTP 503, gRPC UNAVAILABLE), idle and
/// half-open connections are closed by the server, and then new clients are served.
#[test]
fn idle_and_half_open_connections_time_out_and_the_excess_is_refused_cleanly() {
    // Long timeouts: the refusal must come from the cap, not from an idle connection closing.
    let server = start(&[
        "--max-connections",
        "3",
        "--header-timeout-ms",
        "120000",
        "--conn-idle-timeout-ms",
        "120000",
    ]);
    // Hogs that were answered once and stay open: accepted and counted, for certain.
    let http_hogs: Vec<_> = (0..3)
        .map(|_| {
            let mut h = server.http();
            assert_eq!(h.request("GET", "/healthz", b"").unwrap().status, 200);
            h
        })
        .collect();
    let grpc_hogs: Vec<_> = (0..3)
        .map(|_| {
            let mut c = server.client();
            c.server_info().unwrap();
            c
        })
        .collect();
    let (status, body) = http_once(server.http, "GET", "/healthz", b"")
        .expect("the excess connection is answered, not left hanging");
    assert_eq!(status, 503, "{body}");
    assert!(body.contains("too many connections"), "{body}");
    let e = BlockingClient::connect(&server.grpc_url())
        .and_then(|mut c| c.server_info().map(|_| ()))
        .expect_err("a gRPC connection over the cap is refused");
    // The server's GOAWAY reaches the client as UNAVAILABLE, or as CANCELLED when it lands
    // while the request is being sent; either way the call is refused at once, not left hanging.
    assert!(matches!(e.code, Code::Unavailable | Code::Cancelled), "{e}");
    drop((http_hogs, grpc_hogs));
    drop(server);

    // Short timeouts: half-open (nothing sent), idle after a request, and a half-sent request
    // head are all closed by the server, and the freed slots serve new clients.
    let server = start(&[
        "--max-connections",
        "3",
        "--header-timeout-ms",
        "500",
        "--conn-idle-timeout-ms",
        "1000",
    ]);
    let mut silent = TcpStream::connect(server.http).unwrap();
    let mut half = TcpStream::connect(server.http).unwrap();
    half.write_all(b"GET /healthz HTTP/1.1\r\nhost: x\r\n")
        .unwrap();
    let mut idle = TcpStream::connect(server.http).unwrap();
    idle.write_all(b"GET /healthz HTTP/1.1\r\nhost: x\r\n\r\n")
        .unwrap();
    let mut grpc_silent = TcpStream::connect(server.grpc).unwrap();
    assert!(closed_by_server(&mut silent), "silent HTTP connection");
    assert!(closed_by_server(&mut half), "half-sent request head");
    assert!(closed_by_server(&mut idle), "idle keep-alive connection");
    assert!(closed_by_server(&mut grpc_silent), "silent gRPC connection");
    assert_eq!(
        http_once(server.http, "GET", "/healthz", b"").map(|r| r.0),
        Some(200)
    );
    server.client().server_info().unwrap();
}

/// SIGTERM with a call still running: the process exits 0 once the grace period is over.
#[test]
fn sigterm_exits_zero_within_the_grace_period_with_a_call_in_flight() {
    let server = start(&[
        "--shutdown-grace-ms",
        "1000",
        "--call-timeout-ms",
        "600000",
        "--io-threads",
        "1",
    ]);
    let mut c = server.client();
    let h = c.make(SLOW, &json!({}), 1, Some(1)).unwrap();
    c.reset(&h.id, None).unwrap();
    let url = server.grpc_url();
    let id = h.id.clone();
    std::thread::spawn(move || {
        let rt = tokio::runtime::Runtime::new().unwrap();
        let mut raw = raw_client(&rt, &url);
        let _ = rt.block_on(raw.cost(slow_cost(&id, MANY)));
    });
    wait_for_call_in_flight(&server);
    // The patience (10 s) is the grace (1 s) plus a margin for a loaded machine.
    let status = server.terminate();
    assert!(status.success(), "exit status {status:?}");
}

/// A Session keeps no client string: 300 one-MiB handle strings are each answered NOT_FOUND
/// with a short message, and the session goes on.
#[test]
fn a_session_neither_keeps_nor_echoes_huge_handle_strings() {
    use pb::session_request::Call;
    let server = start(&[]);
    let mut c = server.client();
    let (client, rt) = c.parts();
    rt.block_on(async {
        let mut session = client.session().await.unwrap();
        let huge = "x".repeat(1 << 20);
        for k in 0..300 {
            let id = session
                .send(Call::Snapshot(pb::SnapshotRequest {
                    handle: format!("{k}{huge}"),
                    index: 0,
                }))
                .await
                .unwrap();
            let (got, reply) = session.recv().await.unwrap();
            assert_eq!(got, id);
            let e = reply.unwrap_err();
            assert_eq!(e.code, Code::NotFound);
            assert!(
                e.message.len() < 200,
                "message of {} bytes",
                e.message.len()
            );
        }
        let ok = session
            .send(Call::ServerInfo(pb::ServerInfoRequest {}))
            .await
            .unwrap();
        assert_eq!(session.recv().await.unwrap().0, ok);
    });
}

/// Bytes that are not a protobuf message answer INVALID_ARGUMENT (the client's fault), not
/// INTERNAL; an oversized message inside a Session RESOURCE_EXHAUSTED, not OUT_OF_RANGE.
#[test]
fn undecodable_and_oversized_messages_get_the_protocols_codes() {
    #[derive(Clone, PartialEq, prost::Message)]
    struct NotUtf8 {
        #[prost(bytes = "vec", tag = "1")]
        handle: Vec<u8>,
    }
    let server = start(&["--max-message-bytes", "4096"]);
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let channel = tonic::transport::Channel::from_shared(server.grpc_url())
            .unwrap()
            .connect()
            .await
            .unwrap();
        let mut grpc = tonic::client::Grpc::new(channel.clone());
        grpc.ready().await.unwrap();
        // Field 1 of StepRequest is a string; invalid UTF-8 there does not decode.
        let r: Result<tonic::Response<pb::StepResponse>, _> = grpc
            .unary(
                tonic::Request::new(NotUtf8 {
                    handle: vec![0xff, 0xfe, 0xfd],
                }),
                "/hardline.v1.EnvService/Step".parse().unwrap(),
                tonic_prost::ProstCodec::default(),
            )
            .await;
        let e = r.unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument, "{e:?}");

        let mut client = hardline_client::Client::connect(&server.grpc_url())
            .await
            .unwrap();
        let mut session = client.session().await.unwrap();
        session
            .send(pb::session_request::Call::Step(pb::StepRequest {
                handle: "0".repeat(32),
                actions: Some(hardline_client::rows_tensor(&vec![0.0; 4000], 4000)),
            }))
            .await
            .unwrap();
        let e = session.recv().await.unwrap_err();
        assert_eq!(e.code, Code::ResourceExhausted, "{e}");
    });
}

/// A reply that would exceed the message limit is refused with RESOURCE_EXHAUSTED before any
/// state changes: at Make from the spec (highway's 1000×1000 grid would build a 512 MB Step
/// reply), and for replies of calls that change nothing, on gRPC and HTTP alike.
#[test]
fn replies_over_the_message_limit_are_refused_with_resource_exhausted() {
    let server = start(&[]);
    let mut c = server.client();
    let grid = json!({"observation": {"type": "OccupancyGrid", "features": ["presence", "on_road"],
        "grid_size": [[-500, 500], [-500, 500]], "grid_step": [1, 1]}});
    let e = c.make(SLOW, &grid, 64, None).unwrap_err();
    assert_eq!(e.code, Code::ResourceExhausted, "{e}");
    assert!(e.message.contains("message limit"), "{e}");
    let mut http = server.http();
    let r = http
        .json(
            "POST",
            "/v1/envs",
            Some(&json!({"env_id": SLOW, "config": grid, "num_envs": 64})),
        )
        .unwrap();
    assert_eq!(
        (r.status, r.json()["code"].as_str()),
        (400, Some("RESOURCE_EXHAUSTED")),
        "a limit no retry meets is a 400, not 429"
    );
    let m = c.server_info().unwrap();
    assert_eq!(m.limits.unwrap().max_instances_per_handle, 4096);
    // One instance of that grid fits gRPC (8 MB) but not HTTP's JSON: refused before it steps.
    let h = c.make(SLOW, &grid, 1, Some(0)).unwrap();
    c.reset(&h.id, None).unwrap();
    let before = c.snapshot(&h.id, 0).unwrap();
    let r = http
        .request(
            "POST",
            &format!("/v1/envs/{}/step", h.id),
            b"{\"actions\": [[1]]}",
        )
        .unwrap();
    assert_eq!(
        (r.status, r.json()["code"].as_str()),
        (400, Some("RESOURCE_EXHAUSTED")),
        "{:?}",
        r.json()
    );
    assert_eq!(c.snapshot(&h.id, 0).unwrap(), before, "nothing stepped");
    c.step(&h.id, &[1.0], 1).unwrap();

    // A render bigger than a small limit: refused as RESOURCE_EXHAUSTED, not OUT_OF_RANGE.
    let server = start(&["--max-message-bytes", "4096"]);
    let mut c = server.client();
    let h = c.make(ACT, &json!({}), 1, Some(0)).unwrap();
    c.reset(&h.id, None).unwrap();
    let e = c.render(&h.id, 0, 2000, 2000).unwrap_err();
    assert_eq!(e.code, Code::ResourceExhausted, "{e}");
    let r = server
        .http()
        .request(
            "GET",
            &format!("/v1/envs/{}/render.png?width=2000&height=2000", h.id),
            b"",
        )
        .unwrap();
    assert_eq!(r.status, 400, "{:?}", r.json());
    c.step(&h.id, &[0.0], 1).unwrap();
}

/// A config is a JSON object (or null): `[7]` would set cartpole's first field by position,
/// past the unknown-key check.
#[test]
fn configs_that_are_not_objects_are_refused() {
    let server = start(&[]);
    let mut c = server.client();
    for bad in [json!([7]), json!("max_steps"), json!(3)] {
        let e = c.make("cartpole-v1", &bad, 1, None).unwrap_err();
        assert_eq!(e.code, Code::InvalidArgument, "{bad}: {e}");
        assert!(e.message.contains("JSON object"), "{bad}: {e}");
    }
    c.make("cartpole-v1", &json!(null), 1, None).unwrap();
    let r = server
        .http()
        .json(
            "POST",
            "/v1/envs",
            Some(&json!({"env_id": "cartpole-v1", "config": [7]})),
        )
        .unwrap();
    assert_eq!(
        (r.status, r.json()["code"].as_str()),
        (400, Some("INVALID_ARGUMENT"))
    );
}

/// With auth on, `/metrics` and reflection need a token unless `--public-introspection`;
/// `/healthz` never does.
#[test]
fn metrics_and_reflection_follow_auth_unless_made_public() {
    let dir = std::env::temp_dir().join(format!("hardline-introspection-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("tokens");
    std::fs::write(&file, "alpha-secret alice\n").unwrap();
    let tokens = file.to_str().unwrap();
    let reflect = |server: &Server, token: Option<&str>| -> Result<(), tonic::Status> {
        use tonic_reflection::pb::v1 as r;
        let rt = tokio::runtime::Runtime::new().unwrap();
        rt.block_on(async {
            let channel = tonic::transport::Channel::from_shared(server.grpc_url())
                .unwrap()
                .connect()
                .await
                .unwrap();
            let mut client = r::server_reflection_client::ServerReflectionClient::new(channel);
            let mut request =
                tonic::Request::new(tokio_stream::iter([r::ServerReflectionRequest {
                    host: String::new(),
                    message_request: Some(
                        r::server_reflection_request::MessageRequest::ListServices(String::new()),
                    ),
                }]));
            if let Some(t) = token {
                request
                    .metadata_mut()
                    .insert("authorization", format!("Bearer {t}").parse().unwrap());
            }
            let mut stream = client.server_reflection_info(request).await?.into_inner();
            stream.message().await?;
            Ok(())
        })
    };

    let server = start(&["--auth-tokens", tokens]);
    let mut http = server.http();
    assert_eq!(http.request("GET", "/metrics", b"").unwrap().status, 401);
    assert_eq!(http.request("GET", "/healthz", b"").unwrap().status, 200);
    let mut alice = server.http().with_token("alpha-secret");
    assert_eq!(alice.request("GET", "/metrics", b"").unwrap().status, 200);
    assert_eq!(
        reflect(&server, None).unwrap_err().code(),
        Code::Unauthenticated
    );
    reflect(&server, Some("alpha-secret")).unwrap();
    drop(server);

    let server = start(&["--auth-tokens", tokens, "--public-introspection"]);
    assert_eq!(
        server
            .http()
            .request("GET", "/metrics", b"")
            .unwrap()
            .status,
        200
    );
    reflect(&server, None).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}
