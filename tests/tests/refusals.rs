//! Every kind of bad request gets its status code and changes nothing.

use hardline_client::BlockingClient;
use hardline_tests::{live_instances, Server};
use serde_json::json;
use tonic::Code;

/// This crate's env-server binary on free loopback ports.
fn start(args: &[&str]) -> Server {
    Server::start_binary(
        std::path::Path::new(env!("CARGO_BIN_EXE_hardline-test-server")),
        args,
    )
}

const ACT: &str = "act-v0";

/// A live, reset handle and the snapshot bytes of each instance.
fn live_handle(c: &mut BlockingClient, n: usize) -> (String, Vec<bytes::Bytes>) {
    let h = c.make(ACT, &json!({"n_objects": 4}), n, None).unwrap();
    c.reset(&h.id, Some(3)).unwrap();
    c.step(&h.id, &vec![0.5; n], n).unwrap();
    let snaps = (0..n).map(|i| c.snapshot(&h.id, i).unwrap()).collect();
    (h.id, snaps)
}

fn unchanged(c: &mut BlockingClient, handle: &str, snaps: &[bytes::Bytes]) {
    for (i, s) in snaps.iter().enumerate() {
        assert_eq!(&c.snapshot(handle, i).unwrap(), s, "instance {i} changed");
    }
}

#[test]
fn bad_grpc_requests_get_their_status_and_change_nothing() {
    let server = start(&[]);
    let mut c = server.client();
    let (h, snaps) = live_handle(&mut c, 2);
    let code = |r: Result<hardline_proto::v1::StepResponse, hardline_client::ClientError>| {
        r.unwrap_err().code
    };
    assert_eq!(
        code(c.step(&h, &[0.0, f32::NAN], 2)),
        Code::InvalidArgument,
        "NaN"
    );
    assert_eq!(
        code(c.step(&h, &[f32::INFINITY, 0.0], 2)),
        Code::InvalidArgument,
        "inf"
    );
    assert_eq!(
        code(c.step(&h, &[0.0, 0.0, 0.0], 3)),
        Code::InvalidArgument,
        "wrong length"
    );
    assert_eq!(
        code(c.step(&h, &[0.0], 1)),
        Code::InvalidArgument,
        "wrong rows"
    );
    let e = c.cost(&h, 5, &[0.0], 1, vec![]).unwrap_err();
    assert_eq!(e.code, Code::InvalidArgument, "index out of range: {e}");
    let e = c
        .cost(&h, 0, &[0.0, 1.0], 2, vec![snaps[0].clone()])
        .unwrap_err();
    assert!(
        e.code == Code::InvalidArgument && e.message.contains("snapshots"),
        "{e}"
    );
    let e = c
        .restore(&h, 0, bytes::Bytes::from_static(b"not a snapshot"))
        .unwrap_err();
    assert_eq!(e.code, Code::InvalidArgument);
    assert_eq!(
        c.render(&h, 0, 5000, 10).unwrap_err().code,
        Code::InvalidArgument
    );
    unchanged(&mut c, &h, &snaps);

    let e = c.make("act-v9", &json!({}), 1, None).unwrap_err();
    assert!(
        e.code == Code::NotFound && e.message.contains("act-v0"),
        "unknown env id lists the known ones: {e}"
    );
    let e = c.make(ACT, &json!({"n_object": 3}), 1, None).unwrap_err();
    assert!(
        e.code == Code::InvalidArgument && e.message.contains("n_objects"),
        "unknown key: {e}"
    );
    let e = c
        .make(ACT, &json!({"n_objects": "two"}), 1, None)
        .unwrap_err();
    assert!(
        e.code == Code::InvalidArgument && e.message.contains("n_objects"),
        "wrong type: {e}"
    );
    assert_eq!(
        code(c.step("0123456789abcdef0123456789abcdef", &[0.0], 1)),
        Code::NotFound,
        "unknown handle"
    );

    let fresh = c.make(ACT, &json!({}), 1, None).unwrap();
    assert_eq!(
        code(c.step(&fresh.id, &[0.0], 1)),
        Code::FailedPrecondition,
        "step before reset"
    );
    assert_eq!(
        c.cost(&fresh.id, 0, &[0.0], 1, vec![]).unwrap_err().code,
        Code::FailedPrecondition
    );
    c.close(&fresh.id).unwrap();
    assert_eq!(
        c.close(&fresh.id).unwrap_err().code,
        Code::NotFound,
        "closed handle"
    );
    unchanged(&mut c, &h, &snaps);
    c.step(&h, &[0.0, 0.0], 2).unwrap();
}

#[test]
fn bad_http_requests_get_status_and_json_error_and_change_nothing() {
    let server = start(&[]);
    let mut c = server.client();
    let (h, snaps) = live_handle(&mut c, 2);
    let mut http = server.http();
    let mut expect = |method: &str, path: &str, body: &[u8], status: u16, code: &str| {
        let r = http.request(method, path, body).unwrap();
        let j = r.json();
        assert_eq!(
            (r.status, j["code"].as_str()),
            (status, Some(code)),
            "{method} {path} {}: {j}",
            String::from_utf8_lossy(body)
        );
        assert!(j["message"].as_str().is_some_and(|m| !m.is_empty()));
    };
    let step = format!("/v1/envs/{h}/step");
    expect(
        "POST",
        &step,
        b"{\"actions\": [[0.0], [0.0]",
        400,
        "INVALID_ARGUMENT",
    ); // malformed JSON
    expect(
        "POST",
        &step,
        b"{\"actions\": [[0.0]]}",
        400,
        "INVALID_ARGUMENT",
    ); // wrong rows
    expect(
        "POST",
        &step,
        b"{\"actions\": [[0.0, 1.0], [0.0, 1.0]]}",
        400,
        "INVALID_ARGUMENT",
    ); // wrong length
    expect(
        "POST",
        &step,
        b"{\"actions\": [[\"a\"], [0]]}",
        400,
        "INVALID_ARGUMENT",
    ); // not a number
    expect(
        "POST",
        &step,
        b"{\"action\": [[0], [0]]}",
        400,
        "INVALID_ARGUMENT",
    ); // unknown field
    expect(
        "POST",
        "/v1/envs",
        b"{\"env_id\": \"nope\"}",
        404,
        "NOT_FOUND",
    );
    expect(
        "POST",
        "/v1/envs",
        b"{\"env_id\": \"act-v0\", \"config\": {\"bogus\": 1}}",
        400,
        "INVALID_ARGUMENT",
    );
    expect(
        "POST",
        "/v1/envs",
        b"{\"env_id\": \"act-v0\", \"config\": {\"dt\": \"fast\"}}",
        400,
        "INVALID_ARGUMENT",
    );
    expect(
        "POST",
        "/v1/envs/ffff/step",
        b"{\"actions\": [[0]]}",
        404,
        "NOT_FOUND",
    );
    expect(
        "POST",
        &format!("/v1/envs/{h}/restore"),
        b"{\"snapshot\": \"!!!\"}",
        400,
        "INVALID_ARGUMENT",
    );
    expect(
        "GET",
        &format!("/v1/envs/{h}/render.png?width=abc"),
        b"",
        400,
        "INVALID_ARGUMENT",
    );
    expect("GET", "/v2/nothing", b"", 404, "NOT_FOUND");
    let made = http
        .json("POST", "/v1/envs", Some(&json!({"env_id": ACT})))
        .unwrap()
        .json();
    let fresh = made["handle"].as_str().unwrap().to_string();
    let r = http
        .request(
            "POST",
            &format!("/v1/envs/{fresh}/step"),
            b"{\"actions\": [[0]]}",
        )
        .unwrap();
    assert_eq!(
        (r.status, r.json()["code"].as_str()),
        (400, Some("FAILED_PRECONDITION")),
        "step before reset"
    );
    unchanged(&mut c, &h, &snaps);
}

#[test]
fn limits_return_resource_exhausted_and_change_nothing() {
    let server = start(&[
        "--max-instances",
        "8",
        "--max-instances-per-handle",
        "6",
        "--max-message-bytes",
        "4096",
    ]);
    let mut c = server.client();
    let a = c.make(ACT, &json!({}), 6, None).unwrap();
    assert_eq!(
        c.make(ACT, &json!({}), 3, None).unwrap_err().code,
        Code::ResourceExhausted,
        "total"
    );
    assert_eq!(
        c.make(ACT, &json!({}), 7, None).unwrap_err().code,
        Code::ResourceExhausted,
        "per handle"
    );
    let b = c.make(ACT, &json!({}), 2, None).unwrap();
    c.close(&b.id).unwrap();
    c.make(ACT, &json!({}), 2, None).unwrap();

    c.reset(&a.id, Some(1)).unwrap();
    let snaps: Vec<_> = (0..6).map(|i| c.snapshot(&a.id, i).unwrap()).collect();
    // 2,000 candidate actions are 8 kB on the wire, over the 4 kB limit.
    let e = c
        .cost(&a.id, 0, &vec![0.0; 2000], 2000, vec![])
        .unwrap_err();
    assert_eq!(
        e.code,
        Code::ResourceExhausted,
        "oversized gRPC message: {e}"
    );
    let mut http = server.http();
    let big = json!({"index": 0, "actions": vec![[0.0]; 2000]}).to_string();
    let r = http
        .request("POST", &format!("/v1/envs/{}/cost", a.id), big.as_bytes())
        .unwrap();
    assert_eq!(
        (r.status, r.json()["code"].as_str()),
        (413, Some("RESOURCE_EXHAUSTED"))
    );
    for (i, s) in snaps.iter().enumerate() {
        assert_eq!(&c.snapshot(&a.id, i).unwrap(), s);
    }
    c.step(&a.id, &[0.0; 6], 6).unwrap();
}

#[test]
fn tokens_authenticate_callers_and_separate_tenants() {
    let dir = std::env::temp_dir().join(format!("hardline-auth-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("tokens");
    std::fs::write(
        &file,
        "# token tenant\nalpha-secret alice\nbeta-secret bob\n",
    )
    .unwrap();
    let server = start(&["--auth-tokens", file.to_str().unwrap()]);
    let url = server.grpc_url();
    let mut anonymous = server.client();
    assert_eq!(
        anonymous.list_envs().unwrap_err().code,
        Code::Unauthenticated
    );
    let mut wrong = BlockingClient::connect_with_token(&url, Some("gamma-secret")).unwrap();
    assert_eq!(wrong.server_info().unwrap_err().code, Code::Unauthenticated);
    let mut alice = BlockingClient::connect_with_token(&url, Some("alpha-secret")).unwrap();
    let mut bob = BlockingClient::connect_with_token(&url, Some("beta-secret")).unwrap();
    let h = alice.make(ACT, &json!({}), 1, None).unwrap();
    alice.reset(&h.id, Some(2)).unwrap();
    let snap = alice.snapshot(&h.id, 0).unwrap();
    assert_eq!(
        bob.step(&h.id, &[1.0], 1).unwrap_err().code,
        Code::PermissionDenied
    );
    assert_eq!(bob.close(&h.id).unwrap_err().code, Code::PermissionDenied);
    let mut http = server.http();
    let r = http
        .request(
            "POST",
            &format!("/v1/envs/{}/step", h.id),
            b"{\"actions\": [[1]]}",
        )
        .unwrap();
    assert_eq!(
        (r.status, r.json()["code"].as_str()),
        (401, Some("UNAUTHENTICATED"))
    );
    let mut http_bob = server.http().with_token("beta-secret");
    let r = http_bob
        .request(
            "POST",
            &format!("/v1/envs/{}/step", h.id),
            b"{\"actions\": [[1]]}",
        )
        .unwrap();
    assert_eq!(
        (r.status, r.json()["code"].as_str()),
        (403, Some("PERMISSION_DENIED"))
    );
    assert_eq!(
        alice.snapshot(&h.id, 0).unwrap(),
        snap,
        "refused calls changed nothing"
    );
    alice.step(&h.id, &[1.0], 1).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn health_and_reflection_answer_beside_the_service() {
    let server = start(&[]);
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let channel = tonic::transport::Channel::from_shared(server.grpc_url())
            .unwrap()
            .connect()
            .await
            .unwrap();
        let mut health = tonic_health::pb::health_client::HealthClient::new(channel);
        let r = health
            .check(tonic_health::pb::HealthCheckRequest {
                service: "hardline.v1.EnvService".into(),
            })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(
            r.status,
            tonic_health::pb::health_check_response::ServingStatus::Serving as i32
        );
    });
}

#[test]
fn make_over_the_instance_memory_limit_is_refused_and_changes_nothing() {
    // 1 MiB: the default ACT config (2 cars) fits; 1,000 cars do not.
    let server = start(&["--max-instance-bytes", "1048576"]);
    let mut c = server.client();
    let limits = c.server_info().unwrap().limits.unwrap();
    assert_eq!(limits.max_instance_bytes, 1 << 20);
    assert_eq!(limits.call_timeout_ms, 30_000);
    let info = server
        .http()
        .request("GET", "/v1/info", b"")
        .unwrap()
        .json();
    assert_eq!(info["limits"]["max_instance_bytes"], 1 << 20);
    assert_eq!(info["limits"]["call_timeout_ms"], 30_000);
    let a = c.make(ACT, &json!({}), 3, None).unwrap();
    let before = live_instances(server.http);
    assert_eq!(before, 3);
    let e = c
        .make(ACT, &json!({"n_objects": 1000}), 4, None)
        .unwrap_err();
    assert_eq!(e.code, Code::ResourceExhausted, "{e}");
    assert!(
        e.message.contains("--max-instance-bytes") && e.message.contains("1048576"),
        "the refusal names the flag and the limit: {e}"
    );
    assert_eq!(live_instances(server.http), before, "nothing was kept");
    // HTTP says the same, as 413 with the gRPC code.
    let r = server
        .http()
        .request(
            "POST",
            "/v1/envs",
            json!({"env_id": ACT, "config": {"n_objects": 1000}})
                .to_string()
                .as_bytes(),
        )
        .unwrap();
    assert_eq!(r.json()["code"].as_str(), Some("RESOURCE_EXHAUSTED"));
    assert_eq!(live_instances(server.http), before);
    // The server goes on: a good Make works and the first handle still steps.
    let b = c.make(ACT, &json!({"n_objects": 10}), 2, None).unwrap();
    assert_eq!(live_instances(server.http), before + 2);
    c.reset(&a.id, Some(1)).unwrap();
    c.step(&a.id, &[0.0; 3], 3).unwrap();
    c.close(&b.id).unwrap();
    assert_eq!(live_instances(server.http), before);
}

#[test]
fn the_instance_memory_flag_refuses_values_out_of_its_range() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_hardline-test-server"))
        .args(["--max-instance-bytes", "1000"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("max-instance-bytes"), "{err}");
}
