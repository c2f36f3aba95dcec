//! env-server end to end: the real binary on loopback sockets, driven over gRPC and HTTP.

use std::time::{Duration, Instant};

use hardline_client::RemoteVecEnv;
use hardline_envs::{Batch, Registry, VecEnv};
use hardline_proto::tensor;
use hardline_tests::{action, Server};
use serde_json::{json, Value};
use tonic::Code;

/// This crate's env-server binary on free loopback ports.
fn start(args: &[&str]) -> Server {
    Server::start_binary(
        std::path::Path::new(env!("CARGO_BIN_EXE_hardline-test-server")),
        args,
    )
}

const ACT: &str = "act-v0";

#[test]
fn every_grpc_call_works() {
    let server = start(&[]);
    let mut c = server.client();
    let info = c.server_info().unwrap();
    assert_eq!(info.protocol_version, hardline_proto::PROTOCOL_VERSION);
    assert!(info.capabilities.iter().any(|c| c == "session"));
    let envs = c.list_envs().unwrap();
    let act = envs.iter().find(|e| e.env_id == ACT).expect("act listed");
    assert!(
        serde_json::from_str::<Value>(&act.default_config_json).unwrap()["n_objects"].is_number()
    );

    let h = c.make(ACT, &json!({"n_objects": 4}), 3, Some(5)).unwrap();
    assert_eq!((h.num_envs, h.spec.obs_dim()), (3, 4 * 4 + 2));
    let r = c.reset(&h.id, None).unwrap();
    assert_eq!(r.observations.as_ref().unwrap().shape, [3, 18]);
    let s = c.step(&h.id, &[0.5, -1.0, 2.0], 3).unwrap();
    assert_eq!(s.costs.as_ref().unwrap().shape, [3, 2]);
    assert_eq!((s.terminated.len(), s.truncated.len()), (3, 3));

    // Cost at the live state leaves the instance where it was.
    let before = c.snapshot(&h.id, 1).unwrap();
    let cost = c.cost(&h.id, 1, &[-2.0, 0.0, 2.0], 3, vec![]).unwrap();
    assert_eq!(cost.costs.as_ref().unwrap().shape, [3, 2]);
    assert_eq!(c.snapshot(&h.id, 1).unwrap(), before);
    // Cost at snapshots scores each candidate at its own state.
    let other = c.snapshot(&h.id, 2).unwrap();
    let at = c
        .cost(
            &h.id,
            0,
            &[-2.0, 2.0],
            2,
            vec![before.clone(), other.clone()],
        )
        .unwrap();
    let live1 = tensor::decode(cost.costs.as_ref().unwrap()).unwrap();
    let snap = tensor::decode(at.costs.as_ref().unwrap()).unwrap();
    assert_eq!(
        &snap[..2],
        &live1[..2],
        "candidate −2 at instance 1's snapshot equals the live query"
    );

    // Restore instance 0 to instance 1's state: both then step identically.
    c.restore(&h.id, 0, before).unwrap();
    assert_eq!(c.snapshot(&h.id, 0).unwrap(), c.snapshot(&h.id, 1).unwrap());
    let s = c.step(&h.id, &[1.0, 1.0, 0.0], 3).unwrap();
    let obs = tensor::decode(s.observations.as_ref().unwrap()).unwrap();
    assert_eq!(obs[..18], obs[18..36]);

    let png = c.render(&h.id, 2, 320, 200).unwrap();
    assert!(png.starts_with(b"\x89PNG"));
    c.close(&h.id).unwrap();
    assert_eq!(
        c.step(&h.id, &[0.0; 3], 3).unwrap_err().code,
        Code::NotFound
    );
}

#[test]
fn every_http_route_works() {
    let server = start(&[]);
    let mut http = server.http();
    assert_eq!(http.request("GET", "/healthz", b"").unwrap().status, 200);
    let info = http.json("GET", "/v1/info", None).unwrap().json();
    assert_eq!(info["protocol_version"], hardline_proto::PROTOCOL_VERSION);
    let envs = http.json("GET", "/v1/envs", None).unwrap().json();
    assert!(envs["envs"]
        .as_array()
        .unwrap()
        .iter()
        .any(|e| e["env_id"] == ACT));

    let made = http
        .json(
            "POST",
            "/v1/envs",
            Some(&json!({"env_id": ACT, "num_envs": 2, "seed": 3})),
        )
        .unwrap();
    assert_eq!(made.status, 200, "{:?}", made.json());
    let made = made.json();
    let h = made["handle"].as_str().unwrap().to_string();
    assert_eq!(
        made["spec"]["cost_channels"],
        json!(["ttc_10s", "collision"])
    );
    let reset = http
        .json("POST", &format!("/v1/envs/{h}/reset"), None)
        .unwrap()
        .json();
    assert_eq!(reset["observations"].as_array().unwrap().len(), 2);
    assert!(reset["infos"][0]["min_distance"].is_number());
    let step = http
        .json(
            "POST",
            &format!("/v1/envs/{h}/step"),
            Some(&json!({"actions": [[1.0], [-0.5]]})),
        )
        .unwrap()
        .json();
    for key in [
        "observations",
        "rewards",
        "costs",
        "terminated",
        "truncated",
        "infos",
        "final_indices",
    ] {
        assert_eq!(
            step[key].as_array().map(|a| a.len()),
            Some(if key == "final_indices" { 0 } else { 2 }),
            "{key}: {step}"
        );
    }
    let cost = http
        .json(
            "POST",
            &format!("/v1/envs/{h}/cost"),
            Some(&json!({"index": 1, "actions": [[-2], [2]]})),
        )
        .unwrap()
        .json();
    assert_eq!(cost["costs"].as_array().unwrap().len(), 2);
    let snap = http
        .json(
            "POST",
            &format!("/v1/envs/{h}/snapshot"),
            Some(&json!({"index": 1})),
        )
        .unwrap()
        .json();
    let snapshot = snap["snapshot"].as_str().unwrap().to_string();
    let restored = http
        .json(
            "POST",
            &format!("/v1/envs/{h}/restore"),
            Some(&json!({"index": 0, "snapshot": snapshot})),
        )
        .unwrap();
    assert_eq!(restored.status, 200);
    let again = http
        .json(
            "POST",
            &format!("/v1/envs/{h}/snapshot"),
            Some(&json!({"index": 0})),
        )
        .unwrap()
        .json();
    assert_eq!(again["snapshot"], snapshot);
    let png = http
        .request(
            "GET",
            &format!("/v1/envs/{h}/render.png?index=1&width=64&height=48"),
            b"",
        )
        .unwrap();
    assert_eq!((png.status, png.content_type.as_str()), (200, "image/png"));
    assert!(png.body.starts_with(b"\x89PNG"));
    let metrics = String::from_utf8(http.request("GET", "/metrics", b"").unwrap().body).unwrap();
    assert!(
        metrics.contains("hardline_env_steps_total{env_id=\"act-v0\"} 2"),
        "{metrics}"
    );
    assert!(metrics.contains("hardline_live_instances 2"));
    assert_eq!(
        http.request("DELETE", &format!("/v1/envs/{h}"), b"")
            .unwrap()
            .status,
        200
    );
    let gone = http
        .json(
            "POST",
            &format!("/v1/envs/{h}/step"),
            Some(&json!({"actions": [[0], [0]]})),
        )
        .unwrap();
    assert_eq!(
        (gone.status, gone.json()["code"].as_str()),
        (404, Some("NOT_FOUND"))
    );
}

/// (obs, rewards, costs, terminated, truncated) of `steps` batched steps.
type Trace = Vec<(Vec<f32>, Vec<f32>, Vec<f32>, Vec<bool>, Vec<bool>)>;

fn trace(env: &mut dyn VecEnv, seed: u64, steps: usize) -> Trace {
    let n = env.num_envs();
    let mut b = Batch::new(env.spec(), n);
    env.reset(Some(seed), &mut b).unwrap();
    let mut out = vec![(b.obs.clone(), vec![], vec![], vec![], vec![])];
    for t in 0..steps {
        let actions: Vec<f32> = (0..n).map(|i| action(t, i)).collect();
        env.step(&actions, &mut b).unwrap();
        out.push((
            b.obs.clone(),
            b.rewards.clone(),
            b.costs.clone(),
            b.terminated.clone(),
            b.truncated.clone(),
        ));
    }
    out
}

fn floats(v: &Value) -> Vec<f32> {
    match v {
        Value::Array(a) => a.iter().flat_map(floats).collect(),
        Value::Number(n) => vec![n.as_f64().unwrap() as f32],
        Value::Null => vec![f32::INFINITY],
        other => panic!("not a number: {other}"),
    }
}

fn bools(v: &Value) -> Vec<bool> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|b| b.as_bool().unwrap())
        .collect()
}

#[test]
fn same_seed_gives_bit_identical_trajectories_in_process_over_grpc_and_over_http() {
    let server = start(&[]);
    let cfg = json!({"n_objects": 6, "max_steps": 40, "ttc_mode": "model_rollout"});
    let (n, seed, steps) = (3, 17, 150);
    let mut local = Registry::builtin().make_vec(ACT, &cfg, n).unwrap();
    let expected = trace(&mut local, seed, steps);
    assert!(
        expected.iter().any(|s| s.3.iter().chain(&s.4).any(|&d| d)),
        "episodes end and autoreset"
    );

    let mut remote = RemoteVecEnv::make(&server.grpc_url(), ACT, &cfg, n).unwrap();
    assert_eq!(trace(&mut remote, seed, steps), expected, "gRPC");

    let mut http = server.http();
    let made = http
        .json(
            "POST",
            "/v1/envs",
            Some(&json!({"env_id": ACT, "config": cfg, "num_envs": n})),
        )
        .unwrap()
        .json();
    let h = made["handle"].as_str().unwrap();
    let reset = http
        .json(
            "POST",
            &format!("/v1/envs/{h}/reset"),
            Some(&json!({"seed": seed})),
        )
        .unwrap()
        .json();
    assert_eq!(floats(&reset["observations"]), expected[0].0, "HTTP reset");
    for t in 0..steps {
        let actions: Vec<Vec<f32>> = (0..n).map(|i| vec![action(t, i)]).collect();
        let s = http
            .json(
                "POST",
                &format!("/v1/envs/{h}/step"),
                Some(&json!({"actions": actions})),
            )
            .unwrap()
            .json();
        let e = &expected[t + 1];
        assert_eq!(
            (
                floats(&s["observations"]),
                floats(&s["rewards"]),
                floats(&s["costs"])
            ),
            (e.0.clone(), e.1.clone(), e.2.clone()),
            "HTTP step {t}"
        );
        assert_eq!(
            (bools(&s["terminated"]), bools(&s["truncated"])),
            (e.3.clone(), e.4.clone())
        );
    }
}

#[test]
fn session_stream_pipelines_requests_and_matches_unary_results() {
    use hardline_proto::v1 as pb;
    use pb::session_request::Call;
    use pb::session_response::Result as Reply;
    let server = start(&[]);
    let mut unary = server.client();
    let n = 4;
    let a = unary.make(ACT, &json!({}), n, None).unwrap();
    unary.reset(&a.id, Some(9)).unwrap();
    let mut expected = vec![];
    for t in 0..64 {
        let actions: Vec<f32> = (0..n).map(|i| action(t, i)).collect();
        expected.push(unary.step(&a.id, &actions, n).unwrap());
    }
    let mut c = server.client();
    let (client, runtime) = c.parts();
    runtime.block_on(async {
        // Two handles interleaved on one stream: each handle's answers keep their order, and
        // every answer names its request.
        let handles = [
            client.make(ACT, &json!({}), n, None).await.unwrap(),
            client.make(ACT, &json!({}), n, None).await.unwrap(),
        ];
        let mut session = client.session().await.unwrap();
        let mut owner = std::collections::HashMap::new();
        for (k, h) in handles.iter().enumerate() {
            let id = session
                .send(Call::Reset(pb::ResetRequest {
                    handle: h.id.clone(),
                    seed: Some(9),
                }))
                .await
                .unwrap();
            owner.insert(id, (k, None));
        }
        let (window, total) = (16, 64);
        let (mut sent, mut received) = ([0usize; 2], 0);
        let mut next_expected = [0usize; 2];
        let mut resets = 0;
        while received < 2 * total {
            while sent.iter().sum::<usize>() < 2 * total
                && sent.iter().sum::<usize>() - received < window
            {
                let k = if sent[0] <= sent[1] { 0 } else { 1 };
                let actions: Vec<f32> = (0..n).map(|i| action(sent[k], i)).collect();
                let id = session
                    .send(Call::Step(hardline_client_step(
                        &handles[k].id,
                        &actions,
                        n,
                    )))
                    .await
                    .unwrap();
                owner.insert(id, (k, Some(sent[k])));
                sent[k] += 1;
            }
            let (id, reply) = session.recv().await.unwrap();
            let (k, t) = owner
                .remove(&id)
                .expect("responses name a request that was sent");
            match (t, reply) {
                (None, Ok(Reply::Reset(_))) => resets += 1,
                (Some(t), Ok(Reply::Step(s))) => {
                    assert_eq!(t, next_expected[k], "handle {k} answered out of order");
                    next_expected[k] += 1;
                    assert_eq!(s, expected[t], "handle {k} step {t}");
                    received += 1;
                }
                (t, other) => panic!("request {t:?} on handle {k}: unexpected {other:?}"),
            }
        }
        assert_eq!(resets, 2);
        // An error inside the session answers that request and keeps the stream open.
        let bad = session
            .send(Call::Step(hardline_client_step(
                "no-such-handle",
                &[0.0],
                1,
            )))
            .await
            .unwrap();
        let (id, reply) = session.recv().await.unwrap();
        assert_eq!(id, bad);
        assert_eq!(reply.unwrap_err().code, Code::NotFound);
        let ok = session
            .send(Call::ServerInfo(pb::ServerInfoRequest {}))
            .await
            .unwrap();
        assert_eq!(session.recv().await.unwrap().0, ok);
    });
}

fn hardline_client_step(
    handle: &str,
    actions: &[f32],
    rows: usize,
) -> hardline_proto::v1::StepRequest {
    hardline_proto::v1::StepRequest {
        handle: handle.into(),
        actions: Some(hardline_client::rows_tensor(actions, rows)),
    }
}

#[test]
fn thirty_two_concurrent_clients_lose_nothing_and_mix_nothing_up() {
    let server = start(&[]);
    let url = server.grpc_url();
    let steps = 1000;
    let threads: Vec<_> = (0..32u64)
        .map(|k| {
            let url = url.clone();
            std::thread::spawn(move || {
                let cfg = json!({"n_objects": 2 + (k % 3) as usize * 2});
                let mut remote = RemoteVecEnv::make(&url, ACT, &cfg, 1).unwrap();
                let got = trace(&mut remote, 1000 + k, steps);
                let mut local = Registry::builtin().make_vec(ACT, &cfg, 1).unwrap();
                (k, got == trace(&mut local, 1000 + k, steps))
            })
        })
        .collect();
    for t in threads {
        let (k, same) = t.join().unwrap();
        assert!(same, "client {k} saw another trajectory than in process");
    }
    let metrics =
        String::from_utf8(server.http().request("GET", "/metrics", b"").unwrap().body).unwrap();
    assert!(
        metrics.contains(&format!(
            "hardline_env_steps_total{{env_id=\"act-v0\"}} {}",
            32 * steps
        )),
        "{metrics}"
    );
}

#[test]
fn idle_handles_are_reclaimed() {
    let server = start(&["--idle-timeout-ms", "300"]);
    let mut c = server.client();
    let mut http = server.http();
    let kept = c.make(ACT, &json!({}), 2, None).unwrap();
    let idle = c.make(ACT, &json!({}), 3, None).unwrap();
    c.reset(&kept.id, Some(0)).unwrap();
    let live = |http: &mut hardline_client::http::HttpClient| {
        let text = String::from_utf8(http.request("GET", "/metrics", b"").unwrap().body).unwrap();
        text.lines()
            .find_map(|l| l.strip_prefix("hardline_live_instances "))
            .unwrap()
            .parse::<usize>()
            .unwrap()
    };
    assert_eq!(live(&mut http), 5);
    let deadline = Instant::now() + Duration::from_secs(10);
    // Using a handle keeps it alive; watch the other one go without touching it.
    while live(&mut http) != 2 {
        assert!(Instant::now() < deadline, "idle handle never reclaimed");
        c.step(&kept.id, &[0.0, 0.0], 2).unwrap();
        std::thread::sleep(Duration::from_millis(50));
    }
    assert_eq!(c.reset(&idle.id, None).unwrap_err().code, Code::NotFound);
    c.step(&kept.id, &[0.0, 0.0], 2).unwrap();
}

#[test]
fn sigterm_shuts_the_server_down_cleanly() {
    let server = start(&[]);
    let mut c = server.client();
    let h = c.make(ACT, &json!({}), 1, Some(0)).unwrap();
    c.reset(&h.id, None).unwrap();
    drop(c);
    let status = server.terminate();
    assert!(status.success(), "exit status {status:?}");
}

#[test]
fn every_registered_env_is_bit_identical_in_process_and_over_grpc() {
    let server = start(&[]);
    let registry = Registry::builtin();
    let (n, steps) = (2, 25);
    for entry in registry.entries() {
        let cfg = json!({});
        let mut local = registry.make_vec(entry.id, &cfg, n).unwrap();
        let mut remote = RemoteVecEnv::make(&server.grpc_url(), entry.id, &cfg, n).unwrap();
        assert_eq!(
            remote.spec(),
            local.spec(),
            "{}: spec survives the wire",
            entry.id
        );
        let space = local.spec().action_space.clone();
        let run = |env: &mut dyn VecEnv| {
            let mut b = Batch::new(env.spec(), n);
            env.reset(Some(21), &mut b).unwrap();
            let mut out = vec![(b.obs.clone(), b.info.clone())];
            for t in 0..steps {
                env.step(&space.cycled_actions(t, n), &mut b).unwrap();
                out.push((
                    b.obs.clone(),
                    [
                        b.rewards.clone(),
                        b.costs.clone(),
                        b.info.clone(),
                        b.final_obs.clone(),
                    ]
                    .concat(),
                ));
            }
            out
        };
        // NaN-free comparison of every float, bit for bit.
        let bits = |trace: Vec<(Vec<f32>, Vec<f32>)>| -> Vec<Vec<u32>> {
            trace
                .into_iter()
                .map(|(a, b)| a.iter().chain(&b).map(|v| v.to_bits()).collect())
                .collect()
        };
        assert_eq!(
            bits(run(&mut remote)),
            bits(run(&mut local)),
            "{}",
            entry.id
        );
    }
}

/// A learner update can keep a blocking client silent for a minute (DVML's take 40–80 s) while
/// the server pings the connection: the client must answer those PINGs between calls, or the
/// server drops the connection and the next step fails with a transport error. Here the server
/// pings every 100 ms and waits 100 ms for the answer, and the client sleeps 2 s between calls.
#[test]
fn a_blocking_client_silent_past_the_keepalive_keeps_its_connection() {
    let server = start(&[
        "--grpc-keepalive-ms",
        "100",
        "--grpc-keepalive-timeout-ms",
        "100",
    ]);
    let mut c = server.client();
    let h = c.make(ACT, &json!({}), 2, Some(0)).unwrap();
    c.reset(&h.id, None).unwrap();
    c.step(&h.id, &[0.0, 0.0], 2).unwrap();
    for round in 0..2 {
        // The "update": no call for 10× the keepalive's interval + timeout.
        std::thread::sleep(Duration::from_secs(2));
        let s = c.step(&h.id, &[0.5, -0.5], 2);
        assert!(
            s.is_ok(),
            "step after silence {round} failed: {}",
            s.unwrap_err()
        );
    }
    // The session stream too: opened, left silent, then used.
    let (client, runtime) = c.parts();
    let mut session = runtime.block_on(client.session()).unwrap();
    std::thread::sleep(Duration::from_secs(2));
    let reply = runtime.block_on(async {
        session
            .send(hardline_proto::v1::session_request::Call::Step(
                hardline_proto::v1::StepRequest {
                    handle: h.id.clone(),
                    actions: Some(hardline_client::rows_tensor(&[0.0, 0.0], 2)),
                },
            ))
            .await
            .unwrap();
        session.recv().await
    });
    let (_, reply) = reply.expect("the session survived its silence");
    reply.expect("a step on the session");
}

/// A port already taken is refused at start naming the address and the flag (it said only
/// "Address already in use"); `localhost:0` and `http://127.0.0.1:0` are listen addresses too.
#[test]
fn a_busy_port_names_its_address_and_flag_and_hostnames_are_accepted() {
    let binary = env!("CARGO_BIN_EXE_hardline-test-server");
    let first = Server::start_binary(std::path::Path::new(binary), &[]);
    let out = std::process::Command::new(binary)
        .args([
            "--grpc-addr",
            &first.grpc.to_string(),
            "--http-addr",
            "127.0.0.1:0",
        ])
        .output()
        .expect("run env-server");
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains(&first.grpc.to_string()) && stderr.contains("--grpc-addr"),
        "{stderr}"
    );
    let mut named = std::process::Command::new(binary)
        .args([
            "--grpc-addr",
            "localhost:0",
            "--http-addr",
            "http://127.0.0.1:0",
        ])
        .env("RUST_LOG", "warn")
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("run env-server");
    let mut line = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(named.stdout.take().unwrap()),
        &mut line,
    )
    .unwrap();
    let _ = named.kill();
    let _ = named.wait();
    assert!(line.starts_with("env-server listening grpc="), "{line:?}");
}
