//! The routes behind the web viewer (issue 18): the pages themselves, `GET /v1/handles` (a
//! tenant sees its own handles only) and the training runs of `--runs-dir` (only the
//! metrics.jsonl of its immediate subfolders; every other path refused). The pages in a real
//! browser are `scripts/ui-test`.

use std::path::{Path, PathBuf};

use hardline_client::http::HttpClient;
use hardline_tests::Server;
use serde_json::{json, Value};

fn start(args: &[&str]) -> Server {
    Server::start_binary(
        std::path::Path::new(env!("CARGO_BIN_EXE_hardline-test-server")),
        args,
    )
}

/// A fresh scratch folder for one test, removed when dropped.
struct Scratch(PathBuf);

impl Scratch {
    fn new(name: &str) -> Self {
        let dir =
            std::env::temp_dir().join(format!("hardline-viewer-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn get(http: &mut HttpClient, path: &str) -> (u16, Value) {
    let r = http.request("GET", path, b"").unwrap();
    (r.status, r.json())
}

fn handle_ids(http: &mut HttpClient) -> Vec<String> {
    let (status, body) = get(http, "/v1/handles");
    assert_eq!(status, 200, "{body}");
    body["handles"]
        .as_array()
        .unwrap()
        .iter()
        .map(|h| h["handle"].as_str().unwrap().to_string())
        .collect()
}

#[test]
fn the_pages_are_served_without_a_token_and_load_only_this_servers_files() {
    let dir = Scratch::new("pages");
    let tokens = dir.0.join("tokens");
    std::fs::write(&tokens, "alpha-secret alice\n").unwrap();
    let server = start(&["--auth-tokens", tokens.to_str().unwrap()]);
    let mut http = server.http();
    for (page, script) in [("/ui", "/ui/viewer.js"), ("/ui/runs", "/ui/runs.js")] {
        let r = http.request("GET", page, b"").unwrap();
        assert_eq!(r.status, 200, "{page}");
        assert!(
            r.content_type.starts_with("text/html"),
            "{page}: {}",
            r.content_type
        );
        let html = String::from_utf8(r.body).unwrap();
        assert!(
            !html.contains("http://") && !html.contains("https://"),
            "{page} loads nothing from elsewhere"
        );
        for asset in [script, "/ui/chart.js", "/ui/style.css", "/ui/icon.svg"] {
            assert!(html.contains(asset), "{page} names {asset}");
            let a = http.request("GET", asset, b"").unwrap();
            assert_eq!(a.status, 200, "{asset}");
            assert!(!a.body.is_empty(), "{asset}");
        }
    }
    // The data behind them still needs the token.
    assert_eq!(get(&mut http, "/v1/handles").0, 401);
    assert_eq!(get(&mut http, "/v1/envs").0, 401);
}

#[test]
fn a_tenant_lists_only_its_own_handles_and_refusals_change_nothing() {
    let dir = Scratch::new("handles");
    let tokens = dir.0.join("tokens");
    std::fs::write(&tokens, "alpha-secret alice\nbeta-secret bob\n").unwrap();
    let server = start(&["--auth-tokens", tokens.to_str().unwrap()]);
    let mut alice = server.http().with_token("alpha-secret");
    let mut bob = server.http().with_token("beta-secret");
    let mut anonymous = server.http();
    let mut wrong = server.http().with_token("gamma-secret");

    let make = |c: &mut HttpClient, env: &str, n: u32| {
        let r = c
            .json(
                "POST",
                "/v1/envs",
                Some(&json!({"env_id": env, "num_envs": n})),
            )
            .unwrap();
        assert_eq!(r.status, 200, "{}", r.json());
        r.json()["handle"].as_str().unwrap().to_string()
    };
    let a1 = make(&mut alice, "act-v0", 2);
    let a2 = make(&mut alice, "hazard-point-v0", 1);
    let b1 = make(&mut bob, "act-v0", 1);

    let (_, listed) = get(&mut alice, "/v1/handles");
    let mut expected = vec![a1.clone(), a2.clone()];
    expected.sort();
    assert_eq!(handle_ids(&mut alice), expected, "{listed}");
    let first = &listed["handles"][0];
    let (env, n) = if first["handle"] == a1.as_str() {
        ("act-v0", 2)
    } else {
        ("hazard-point-v0", 1)
    };
    assert_eq!(first["env_id"], env);
    assert_eq!(first["num_envs"], n);
    assert!(first["idle_ms"].as_u64().is_some(), "{first}");
    assert_eq!(handle_ids(&mut bob), vec![b1.clone()]);

    // Refused callers see nothing and change nothing.
    for (who, c) in [("no token", &mut anonymous), ("unknown token", &mut wrong)] {
        let (status, body) = get(c, "/v1/handles");
        assert_eq!(
            (status, body["code"].as_str()),
            (401, Some("UNAUTHENTICATED")),
            "{who}"
        );
        assert!(body.get("handles").is_none(), "{who}: {body}");
    }
    let r = bob
        .request("DELETE", &format!("/v1/envs/{a1}"), b"")
        .unwrap();
    assert_eq!(r.status, 403, "bob closing alice's handle");
    assert_eq!(
        handle_ids(&mut alice),
        expected,
        "alice's handles are untouched"
    );
    assert_eq!(handle_ids(&mut bob), vec![b1.clone()]);

    // Closing one's own handle takes it off one's own list only.
    assert_eq!(
        alice
            .request("DELETE", &format!("/v1/envs/{a2}"), b"")
            .unwrap()
            .status,
        200
    );
    assert_eq!(handle_ids(&mut alice), vec![a1]);
    assert_eq!(handle_ids(&mut bob), vec![b1]);
}

#[test]
fn listing_handles_is_not_use_and_keeps_no_handle_alive() {
    let server = start(&["--idle-timeout-ms", "400"]);
    let mut http = server.http();
    let r = http
        .json("POST", "/v1/envs", Some(&json!({"env_id": "act-v0"})))
        .unwrap();
    let handle = r.json()["handle"].as_str().unwrap().to_string();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    // Polling the list, as the viewer does, while the idle clock runs out.
    while handle_ids(&mut http).contains(&handle) {
        assert!(
            std::time::Instant::now() < deadline,
            "the listed handle was never reclaimed"
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let r = http
        .json("POST", &format!("/v1/envs/{handle}/reset"), None)
        .unwrap();
    assert_eq!(r.status, 404, "reclaimed");
}

fn line(epoch: u32) -> String {
    format!(
        "{}\n",
        json!({"epoch": epoch, "env_steps": 512 * (epoch + 1), "ep_return": epoch})
    )
}

/// A runs folder: run `good` (3 lines and a half-written fourth), a hidden folder, a folder
/// with no metrics, a symlink to a run outside, and a file beside the folder.
fn runs_fixture(dir: &Path) -> PathBuf {
    let runs = dir.join("runs");
    let good = runs.join("good");
    std::fs::create_dir_all(&good).unwrap();
    std::fs::write(
        good.join("metrics.jsonl"),
        format!("{}{}{}{{\"epoch\": 3", line(0), line(1), line(2)),
    )
    .unwrap();
    std::fs::write(good.join("config.json"), "{\"secret\": 1}\n").unwrap();
    std::fs::create_dir_all(runs.join(".hidden")).unwrap();
    std::fs::write(runs.join(".hidden/metrics.jsonl"), line(0)).unwrap();
    std::fs::create_dir_all(runs.join("empty")).unwrap();
    let outside = dir.join("outside");
    std::fs::create_dir_all(&outside).unwrap();
    std::fs::write(outside.join("metrics.jsonl"), line(0)).unwrap();
    #[cfg(unix)]
    std::os::unix::fs::symlink(&outside, runs.join("escape")).unwrap();
    std::fs::write(dir.join("metrics.jsonl"), line(0)).unwrap();
    runs
}

#[test]
fn runs_serve_metrics_lines_from_an_offset_and_nothing_else() {
    let dir = Scratch::new("runs");
    let runs = runs_fixture(&dir.0);
    let server = start(&["--runs-dir", runs.to_str().unwrap()]);
    let mut http = server.http();

    let (status, listing) = get(&mut http, "/v1/runs");
    assert_eq!(status, 200, "{listing}");
    assert_eq!(
        listing["runs"].as_array().unwrap().len(),
        1,
        "only `good`: {listing}"
    );
    assert_eq!(listing["runs"][0]["name"], "good");
    assert_eq!(listing["truncated"], false);

    let (status, page) = get(&mut http, "/v1/runs/good/metrics");
    assert_eq!(status, 200, "{page}");
    assert_eq!(
        page["lines"].as_array().unwrap().len(),
        3,
        "the half-written line waits: {page}"
    );
    assert_eq!(page["lines"][2]["epoch"], 2);
    assert_eq!(
        (
            page["from"].as_u64(),
            page["next"].as_u64(),
            page["more"].as_bool()
        ),
        (Some(0), Some(3), Some(false))
    );

    let (_, page) = get(&mut http, "/v1/runs/good/metrics?from=1&max_lines=1");
    assert_eq!(
        page["lines"],
        json!([{"epoch": 1, "env_steps": 1024, "ep_return": 1}])
    );
    assert_eq!(
        (page["next"].as_u64(), page["more"].as_bool()),
        (Some(2), Some(true))
    );

    let (_, page) = get(&mut http, "/v1/runs/good/metrics?from=3");
    assert_eq!(
        (
            page["lines"].as_array().unwrap().len(),
            page["next"].as_u64()
        ),
        (0, Some(3))
    );
    // The writer finishes its line and adds one.
    let metrics = runs.join("good/metrics.jsonl");
    let mut text = std::fs::read_to_string(&metrics).unwrap();
    text.push_str(", \"env_steps\": 2048}\nnot json\n");
    std::fs::write(&metrics, text).unwrap();
    let (_, page) = get(&mut http, "/v1/runs/good/metrics?from=3");
    assert_eq!(
        page["lines"],
        json!([{"epoch": 3, "env_steps": 2048}, null]),
        "a line that is not JSON is null"
    );
    assert_eq!(page["next"], 5);
    let (_, page) = get(&mut http, "/v1/runs/good/metrics?from=99");
    assert_eq!(
        (
            page["lines"].as_array().unwrap().len(),
            page["next"].as_u64()
        ),
        (0, Some(99))
    );

    // Every other path is refused, and the refusals name no file's contents.
    let (_, listing) = get(&mut http, "/v1/runs");
    for (path, status) in [
        ("/v1/runs/..%2F..%2Fmetrics.jsonl/metrics", 400),
        ("/v1/runs/..%2Foutside/metrics", 400),
        ("/v1/runs/%2E%2E/metrics", 400),
        ("/v1/runs/.hidden/metrics", 400),
        ("/v1/runs/good%2Fconfig.json/metrics", 400),
        ("/v1/runs/%2Fetc/metrics", 400),
        ("/v1/runs/escape/metrics", 404),
        ("/v1/runs/empty/metrics", 404),
        ("/v1/runs/missing/metrics", 404),
        ("/v1/runs/good/config.json", 404),
        ("/v1/runs/good/metrics?from=-1", 400),
        ("/v1/runs/good/metrics?from=0&extra=1", 400),
    ] {
        let (got, body) = get(&mut http, path);
        assert_eq!(got, status, "{path}: {body}");
        assert!(
            body["code"].is_string() && body.get("lines").is_none(),
            "{path}: {body}"
        );
    }
    assert_eq!(
        get(&mut http, "/v1/runs").1,
        listing,
        "refusals changed nothing"
    );
}

#[test]
fn runs_need_the_flag_and_with_auth_a_token() {
    let server = start(&[]);
    let (status, body) = get(&mut server.http(), "/v1/runs");
    assert_eq!(
        (status, body["code"].as_str()),
        (404, Some("NOT_FOUND")),
        "{body}"
    );
    assert!(
        body["message"].as_str().unwrap().contains("--runs-dir"),
        "{body}"
    );
    drop(server);

    let dir = Scratch::new("runs-auth");
    let runs = runs_fixture(&dir.0);
    let tokens = dir.0.join("tokens");
    std::fs::write(&tokens, "alpha-secret alice\n").unwrap();
    let server = start(&[
        "--runs-dir",
        runs.to_str().unwrap(),
        "--auth-tokens",
        tokens.to_str().unwrap(),
    ]);
    for path in ["/v1/runs", "/v1/runs/good/metrics"] {
        assert_eq!(get(&mut server.http(), path).0, 401, "{path}");
        assert_eq!(
            get(&mut server.http().with_token("alpha-secret"), path).0,
            200,
            "{path}"
        );
    }
}

#[test]
fn a_runs_dir_that_is_not_a_folder_stops_the_server_at_startup() {
    let dir = Scratch::new("runs-bad");
    let file = dir.0.join("a-file");
    std::fs::write(&file, "").unwrap();
    for bad in [file, dir.0.join("missing")] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_hardline-test-server"))
            .args([
                "--grpc-addr",
                "127.0.0.1:0",
                "--http-addr",
                "127.0.0.1:0",
                "--runs-dir",
            ])
            .arg(&bad)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{}", bad.display());
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains("--runs-dir"), "{stderr}");
    }
}
