//! Issue 17's discovery: a `dns:///name:port` target is every env-server behind the name.
//! Servers are real `env-server` processes on one port of different loopback addresses
//! (127.0.0.1, 127.0.0.2, `::1`), standing for the pods behind a headless Service; names
//! resolve through an injected resolver (a test cannot write `/etc/hosts`) and, for
//! `localhost`, through the system's. Also `env-health`, the containers' health probe.

use std::net::IpAddr;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

use hardline_client::discovery::{resolve_servers, SystemResolver};
use hardline_client::{BlockingClient, ConnectOptions, RemoteVecEnv};
use hardline_envs::{Batch, ConcatVecEnv, QueryVecEnv, Registry, VecEnv};
use hardline_server::ServerProcess;
use hardline_tests::live_instances;
use serde_json::json;

const SERVER: &str = env!("CARGO_BIN_EXE_hardline-test-server");
const HEALTH: &str = env!("CARGO_BIN_EXE_hardline-test-health");

fn start_on(ip: IpAddr, port: u16) -> ServerProcess {
    ServerProcess::start_on(Path::new(SERVER), ip, port, &[]).expect("start env-server")
}

/// `steps` steps of a deterministic action sequence from a reset seeded 7; every observation
/// and reward, by their bits.
fn trajectory(env: &mut dyn VecEnv, steps: usize) -> Vec<u32> {
    let n = env.num_envs();
    let mut batch = Batch::new(env.spec(), n);
    env.reset(Some(7), &mut batch).unwrap();
    let mut bits: Vec<u32> = batch.obs.iter().map(|v| v.to_bits()).collect();
    for t in 0..steps {
        let actions: Vec<f32> = (0..n).map(|i| ((t + i) % 2) as f32).collect();
        env.step(&actions, &mut batch).unwrap();
        bits.extend(batch.obs.iter().chain(&batch.rewards).map(|v| v.to_bits()));
    }
    bits
}

#[test]
fn one_name_spreads_instances_over_every_server_behind_it() {
    let a = start_on([127, 0, 0, 1].into(), 0);
    let port = a.grpc.port();
    let b = start_on([127, 0, 0, 2].into(), port);
    // The answer out of order, as DNS gives it; the spread follows address order.
    let pods = |host: &str, _port: u16| match host {
        "env-server.hardline.svc" => Ok(vec![
            IpAddr::from([127, 0, 0, 2]),
            IpAddr::from([127, 0, 0, 1]),
        ]),
        _ => Err(std::io::Error::other("no such name")),
    };
    let target = format!("dns:///env-server.hardline.svc:{port}");
    let parts = RemoteVecEnv::make_spread(
        std::slice::from_ref(&target),
        &ConnectOptions::default(),
        &pods,
        "cartpole-v1",
        &json!({}),
        5,
    )
    .unwrap();
    assert_eq!(parts.len(), 2);
    assert_eq!(parts[0].handle().num_envs, 3);
    assert_eq!(parts[1].handle().num_envs, 2);
    assert_eq!((live_instances(a.http), live_instances(b.http)), (3, 2));

    // The five instances across both servers are the five of one in-process VecEnv.
    let mut remote = ConcatVecEnv::new(
        parts
            .into_iter()
            .map(|p| Box::new(p) as Box<dyn QueryVecEnv>)
            .collect(),
    )
    .unwrap();
    let mut local = Registry::builtin()
        .make_vec("cartpole-v1", &json!({}), 5)
        .unwrap();
    assert_eq!(trajectory(&mut remote, 60), trajectory(&mut local, 60));
    drop(remote);
    assert_eq!((live_instances(a.http), live_instances(b.http)), (0, 0));

    // A name with an address where nothing serves fails, naming the address and the name.
    let with_dead_pod = |_: &str, _: u16| {
        Ok(vec![
            IpAddr::from([127, 0, 0, 1]),
            IpAddr::from([127, 0, 0, 3]),
        ])
    };
    let e = RemoteVecEnv::make_spread(
        std::slice::from_ref(&target),
        &ConnectOptions::default(),
        &with_dead_pod,
        "cartpole-v1",
        &json!({}),
        2,
    )
    .err()
    .expect("a pod that does not answer fails the spread");
    assert_eq!(e.code, tonic::Code::Unavailable, "{e}");
    assert!(
        e.message.contains(&format!("127.0.0.3:{port}")) && e.message.contains(&target),
        "{e}"
    );
}

#[test]
fn localhost_resolves_through_the_system_resolver_to_every_server() {
    // Whatever this machine's resolver says `localhost` is (127.0.0.1, and ::1 where
    // /etc/hosts lists it), a server listens on each of those addresses on one port.
    let probe = start_on([127, 0, 0, 1].into(), 0);
    let port = probe.grpc.port();
    drop(probe);
    let target = format!("dns:///localhost:{port}");
    let servers = resolve_servers(std::slice::from_ref(&target), &SystemResolver).unwrap();
    assert!(
        servers
            .iter()
            .any(|s| s.endpoint == format!("127.0.0.1:{port}")),
        "{servers:?}"
    );
    let running: Vec<ServerProcess> = servers
        .iter()
        .map(|s| {
            let addr: std::net::SocketAddr = s.endpoint.parse().unwrap();
            start_on(addr.ip(), port)
        })
        .collect();
    let parts = RemoteVecEnv::make_spread(
        std::slice::from_ref(&target),
        &ConnectOptions::default(),
        &SystemResolver,
        "bandit-v0",
        &json!({}),
        2 * running.len(),
    )
    .unwrap();
    assert_eq!(parts.len(), running.len());
    for server in &running {
        assert_eq!(live_instances(server.http), 2, "{}", server.grpc);
    }
    // One client given the name connects to the first address that answers.
    let mut client = BlockingClient::connect(&target).unwrap();
    assert!(!client.server_info().unwrap().protocol_version.is_empty());
    drop(parts);

    let e = BlockingClient::connect(&format!("dns:///localhost:{}", 0))
        .err()
        .expect("port 0 is refused");
    assert_eq!(e.code, tonic::Code::InvalidArgument, "{e}");
}

fn health(args: &[&str]) -> (i32, String) {
    let out = Command::new(HEALTH)
        .args(args)
        .output()
        .expect("run env-health");
    (
        out.status.code().expect("an exit code"),
        String::from_utf8_lossy(&out.stdout).into_owned(),
    )
}

#[test]
fn env_health_exits_zero_only_while_the_server_serves() {
    let mut server = start_on([127, 0, 0, 1].into(), 0);
    let url = server.grpc_url();
    let (code, out) = health(&[&url]);
    assert_eq!(code, 0, "{out}");
    assert!(out.contains("SERVING"), "{out}");
    let (code, out) = health(&[&url, "--service", "hardline.v1.EnvService"]);
    assert_eq!(code, 0, "{out}");
    // A service the server does not have: NOT_FOUND, exit 1.
    let (code, out) = health(&[&url, "--service", "no.such.Service"]);
    assert_eq!(code, 1, "{out}");
    assert!(out.contains("NotFound"), "{out}");
    let (code, out) = health(&[&format!("dns:///localhost:{}", server.grpc.port())]);
    assert_eq!(code, 0, "{out}");
    // Bad arguments: exit 2.
    assert_eq!(health(&["--timeout-ms", "x"]).0, 2);
    // Stopped: exit 1 within the timeout.
    server
        .terminate(Duration::from_secs(10))
        .unwrap()
        .expect("exits on SIGTERM");
    let (code, out) = health(&[&url, "--timeout-ms", "1000"]);
    assert_eq!(code, 1, "{out}");
}
