//! TLS on both listeners (issue 14): `--tls-cert`/`--tls-key`, mutual TLS with
//! `--tls-client-ca`, and the handshake under the connection limits. Every certificate is made
//! here at test time (rcgen): a CA the clients trust, and a second CA nobody trusts. The real
//! binary on loopback sockets; patience bounds only where the failure would be a hang.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::time::Duration;

use hardline_client::http::HttpClient;
use hardline_client::{BlockingClient, ClientError, ClientTls, ConnectOptions};
use hardline_server::ServerProcess;
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};
use serde_json::{json, Value};
use tonic::Code;

/// How long a test waits for something that must happen before it calls the server hung.
const PATIENCE: Duration = Duration::from_secs(30);

const ACT: &str = "act-v0";

/// A certificate and its key, PEM.
struct Issued {
    cert_pem: String,
    key_pem: String,
}

/// A CA with the server and client certificates it issued.
struct Authority {
    ca_pem: String,
    server: Issued,
    client: Issued,
}

impl Authority {
    fn new(name: &str) -> Authority {
        let ca_key = KeyPair::generate().expect("CA key");
        let mut ca = CertificateParams::new(Vec::<String>::new()).expect("CA params");
        ca.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        ca.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
        ca.distinguished_name.push(DnType::CommonName, name);
        let ca_pem = ca.self_signed(&ca_key).expect("self-sign the CA").pem();
        let issuer = Issuer::new(ca, ca_key);
        let issue = |sans: Vec<String>, usage: ExtendedKeyUsagePurpose| {
            let key = KeyPair::generate().expect("key");
            let mut params = CertificateParams::new(sans).expect("params");
            params.distinguished_name.push(DnType::CommonName, name);
            params.extended_key_usages = vec![usage];
            let cert = params.signed_by(&key, &issuer).expect("sign");
            Issued {
                cert_pem: cert.pem(),
                key_pem: key.serialize_pem(),
            }
        };
        Authority {
            server: issue(
                vec!["localhost".into(), "127.0.0.1".into()],
                ExtendedKeyUsagePurpose::ServerAuth,
            ),
            client: issue(vec![], ExtendedKeyUsagePurpose::ClientAuth),
            ca_pem,
        }
    }

    /// Trusts this CA.
    fn trust(&self) -> ClientTls {
        ClientTls::with_ca(self.ca_pem.clone())
    }

    /// Trusts this CA and shows its client certificate.
    fn trust_and_show(&self) -> ClientTls {
        self.trust()
            .identity(self.client.cert_pem.clone(), self.client.key_pem.clone())
    }
}

/// A folder of its own for one test's PEM files.
fn folder(test: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("tls-{test}"));
    std::fs::create_dir_all(&dir).expect("create the test folder");
    dir
}

fn write(dir: &Path, name: &str, text: &str) -> String {
    let path = dir.join(name);
    std::fs::write(&path, text).expect("write a PEM file");
    path.to_str().expect("UTF-8 path").to_string()
}

/// The env-server binary serving TLS with `pki`'s server certificate, plus `extra` flags; with
/// `mutual`, clients must show a certificate from `pki`'s CA.
fn start_tls(test: &str, pki: &Authority, mutual: bool, extra: &[&str]) -> ServerProcess {
    let dir = folder(test);
    let cert = write(&dir, "server.pem", &pki.server.cert_pem);
    let key = write(&dir, "server.key", &pki.server.key_pem);
    let ca = write(&dir, "ca.pem", &pki.ca_pem);
    let mut args = vec!["--tls-cert", &cert, "--tls-key", &key];
    if mutual {
        args.extend(["--tls-client-ca", &ca]);
    }
    args.extend(extra);
    start(&args)
}

fn start(args: &[&str]) -> ServerProcess {
    ServerProcess::start(Path::new(env!("CARGO_BIN_EXE_hardline-test-server")), args)
        .expect("start env-server")
}

fn grpc(url: &str, tls: Option<ClientTls>) -> Result<BlockingClient, ClientError> {
    BlockingClient::connect_with(
        url,
        &ConnectOptions {
            token: None,
            tls,
            timeout: None,
        },
    )
}

/// Connects and makes one call: the handshake (and, with TLS 1.3, the server's verdict on a
/// client certificate, which follows it) is over once this answers.
fn grpc_call(url: &str, tls: Option<ClientTls>) -> Result<BlockingClient, ClientError> {
    let mut client = grpc(url, tls)?;
    client.server_info()?;
    Ok(client)
}

/// GET /healthz over TLS on a fresh connection: the status, or the I/O error.
fn https_healthz(addr: SocketAddr, tls: &ClientTls) -> std::io::Result<u16> {
    let mut http = HttpClient::connect_tls(addr, tls)?;
    Ok(http.request("GET", "/healthz", b"")?.status)
}

/// make → reset → 20 steps of a 2-instance act-v0 over gRPC: every reply in order.
fn grpc_trajectory(client: &mut BlockingClient) -> Vec<String> {
    let handle = client.make(ACT, &json!({}), 2, Some(7)).expect("make");
    let mut replies = vec![format!(
        "{:?}",
        client.reset(&handle.id, Some(7)).expect("reset")
    )];
    for t in 0..20 {
        let actions: Vec<f32> = (0..2).map(|i| hardline_tests::action(t, i)).collect();
        let step = client.step(&handle.id, &actions, 2).expect("step");
        replies.push(format!("{step:?}"));
    }
    client.close(&handle.id).expect("close");
    replies
}

/// The same over HTTP: every reply body, in order.
fn http_trajectory(http: &mut HttpClient) -> Vec<Value> {
    let made = http
        .json(
            "POST",
            "/v1/envs",
            Some(&json!({"env_id": ACT, "num_envs": 2, "seed": 7})),
        )
        .expect("make")
        .json();
    let h = made["handle"].as_str().expect("a handle").to_string();
    let mut replies = vec![http
        .json(
            "POST",
            &format!("/v1/envs/{h}/reset"),
            Some(&json!({"seed": 7})),
        )
        .expect("reset")
        .json()];
    for t in 0..20 {
        let actions: Vec<Vec<f32>> = (0..2).map(|i| vec![hardline_tests::action(t, i)]).collect();
        replies.push(
            http.json(
                "POST",
                &format!("/v1/envs/{h}/step"),
                Some(&json!({"actions": actions})),
            )
            .expect("step")
            .json(),
        );
    }
    replies
}

/// Whether the server closes `s` (EOF or reset) within `PATIENCE` without being sent anything
/// more.
fn closed_by_server(s: &mut TcpStream) -> bool {
    s.set_read_timeout(Some(PATIENCE)).unwrap();
    let mut buf = [0u8; 256];
    loop {
        match s.read(&mut buf) {
            Ok(0) => return true,
            Ok(_) => continue,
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

#[test]
fn grpc_and_http_over_tls_give_the_plaintext_trajectory() {
    let pki = Authority::new("hardline test CA");
    let tls = start_tls("trajectory", &pki, false, &[]);
    let plain = start(&[]);
    assert!(
        tls.tls && !plain.tls,
        "the printed line says which serves TLS"
    );
    assert!(tls.grpc_url().starts_with("https://"), "{}", tls.grpc_url());

    let expected = grpc_trajectory(&mut grpc(&plain.grpc_url(), None).unwrap());
    let over_tls = grpc_trajectory(&mut grpc(&tls.grpc_url(), Some(pki.trust())).unwrap());
    assert_eq!(over_tls, expected, "gRPC over TLS");
    // A bare host:port with TLS settings is reached over TLS.
    let bare = grpc_trajectory(&mut grpc(&tls.grpc.to_string(), Some(pki.trust())).unwrap());
    assert_eq!(bare, expected, "gRPC to host:port with TLS settings");

    let expected = http_trajectory(&mut HttpClient::connect(plain.http).unwrap());
    let over_tls = http_trajectory(&mut HttpClient::connect_tls(tls.http, &pki.trust()).unwrap());
    assert_eq!(over_tls.len(), 21);
    assert_eq!(over_tls, expected, "HTTP over TLS");
}

#[test]
fn plaintext_clients_of_a_tls_server_fail_cleanly_and_others_are_served() {
    let pki = Authority::new("hardline test CA");
    let server = start_tls("plaintext", &pki, false, &[]);

    // HTTP in plaintext gets a plaintext answer it can read, saying what to do.
    let mut http = HttpClient::connect(server.http).unwrap();
    let refused = http.request("GET", "/healthz", b"").expect("an answer");
    assert_eq!(refused.status, 400);
    let body = refused.json();
    assert_eq!(body["code"], "INVALID_ARGUMENT", "{body}");
    assert!(
        body["message"].as_str().unwrap().contains("https://"),
        "{body}"
    );

    // gRPC in plaintext gets a final status on its call (not a GOAWAY, which gRPC clients
    // may retry transparently until their deadline).
    let e = grpc_call(&format!("http://{}", server.grpc), None)
        .err()
        .expect("a plaintext gRPC client is refused");
    assert_eq!(e.code, Code::InvalidArgument, "{e}");
    assert!(e.message.contains("speaks TLS only"), "{e}");

    // Meanwhile TLS clients are served on both listeners.
    grpc_call(&server.grpc_url(), Some(pki.trust())).expect("a TLS gRPC client");
    assert_eq!(https_healthz(server.http, &pki.trust()).unwrap(), 200);
}

#[test]
fn clients_that_do_not_trust_the_servers_certificate_are_refused() {
    let pki = Authority::new("hardline test CA");
    let stranger = Authority::new("some other CA");
    let server = start_tls("untrusted", &pki, false, &[]);

    let e = grpc_call(&server.grpc_url(), Some(stranger.trust()))
        .err()
        .expect("another CA's client refuses the server");
    assert_eq!(e.code, Code::Unavailable, "{e}");
    assert!(e.message.contains("certificate"), "{e}");
    // No CA given: the platform's roots, which do not hold a CA made a moment ago.
    let e = grpc_call(&server.grpc_url(), None)
        .err()
        .expect("the platform's roots do not trust the test CA");
    assert_eq!(e.code, Code::Unavailable, "{e}");
    // An unknown issuer, or no platform roots at all: either way about certificates, not
    // "TLS is not enabled".
    assert!(e.message.contains("cert"), "{e}");
    // The right CA, but the certificate names other hosts.
    let mut elsewhere = pki.trust();
    elsewhere.server_name = Some("elsewhere.example".into());
    let e = grpc_call(&server.grpc_url(), Some(elsewhere.clone()))
        .err()
        .expect("a certificate for other names is refused");
    assert!(e.message.contains("certificate"), "{e}");

    assert!(HttpClient::connect_tls(server.http, &stranger.trust()).is_err());
    assert!(HttpClient::connect_tls(server.http, &elsewhere).is_err());

    // The server still serves those who trust it, by IP address or by its DNS name.
    grpc_call(&server.grpc_url(), Some(pki.trust())).expect("a trusting gRPC client");
    let mut by_name = pki.trust();
    by_name.server_name = Some("localhost".into());
    grpc_call(&server.grpc_url(), Some(by_name.clone())).expect("by name");
    assert_eq!(https_healthz(server.http, &pki.trust()).unwrap(), 200);
    assert_eq!(https_healthz(server.http, &by_name).unwrap(), 200);
}

#[test]
fn mutual_tls_admits_only_clients_with_a_certificate_from_its_ca() {
    let pki = Authority::new("hardline test CA");
    let stranger = Authority::new("some other CA");
    let server = start_tls("mutual", &pki, true, &[]);
    assert!(server.tls);

    // gRPC: no certificate, or one from another CA, is refused; one from the CA is served.
    let e = grpc_call(&server.grpc_url(), Some(pki.trust()))
        .err()
        .expect("no client certificate");
    // TLS 1.3 ends the client's handshake before the server's verdict, which arrives as the
    // connection closing under the first call: UNAVAILABLE, CANCELLED or UNKNOWN by when it
    // lands, at once each way.
    assert!(
        matches!(e.code, Code::Unavailable | Code::Cancelled | Code::Unknown),
        "{e}"
    );
    let mut foreign = pki.trust();
    foreign.identity = stranger.trust_and_show().identity;
    grpc_call(&server.grpc_url(), Some(foreign.clone()))
        .err()
        .expect("a client certificate from another CA");
    let mut admitted = grpc_call(&server.grpc_url(), Some(pki.trust_and_show()))
        .expect("a client certificate from the CA");
    let handle = admitted.make(ACT, &json!({}), 1, Some(3)).unwrap();
    admitted.reset(&handle.id, Some(3)).unwrap();
    admitted.step(&handle.id, &[0.5], 1).unwrap();

    // HTTP the same way.
    assert!(
        https_healthz(server.http, &pki.trust()).is_err(),
        "no certificate"
    );
    assert!(
        https_healthz(server.http, &foreign).is_err(),
        "another CA's"
    );
    assert_eq!(
        https_healthz(server.http, &pki.trust_and_show()).unwrap(),
        200
    );
}

#[test]
fn tls_handshakes_that_never_finish_are_dropped_within_the_header_timeout() {
    let pki = Authority::new("hardline test CA");
    // Two slots per listener; an idle timeout far away, so only the header timeout can free
    // them.
    let server = start_tls(
        "stalled",
        &pki,
        false,
        &[
            "--max-connections",
            "2",
            "--header-timeout-ms",
            "3000",
            "--conn-idle-timeout-ms",
            "120000",
        ],
    );
    // On each listener: one peer that connects and says nothing, one that starts a TLS
    // record (a ClientHello of 512 bytes) and never sends the rest.
    let mut stalled = vec![];
    for addr in [server.grpc, server.http] {
        stalled.push(TcpStream::connect(addr).unwrap());
        let mut partial = TcpStream::connect(addr).unwrap();
        partial
            .write_all(&[0x16, 0x03, 0x01, 0x02, 0x00, 0x01])
            .unwrap();
        stalled.push(partial);
    }
    // They hold the slots: TLS clients are refused over TLS, at once.
    let e = grpc_call(&server.grpc_url(), Some(pki.trust()))
        .err()
        .expect("the gRPC listener is full");
    assert!(matches!(e.code, Code::Unavailable | Code::Cancelled), "{e}");
    let mut http = HttpClient::connect_tls(server.http, &pki.trust()).expect("TLS handshake");
    let full = http.request("GET", "/healthz", b"").expect("an answer");
    assert_eq!(full.status, 503);
    assert!(
        full.json()["message"]
            .as_str()
            .unwrap()
            .contains("too many connections"),
        "{:?}",
        full.json()
    );

    // The header timeout drops them ...
    for (k, s) in stalled.iter_mut().enumerate() {
        assert!(closed_by_server(s), "stalled connection {k} was not closed");
    }
    // ... and the freed slots serve new clients.
    grpc_call(&server.grpc_url(), Some(pki.trust())).expect("a slot is free again (gRPC)");
    assert_eq!(https_healthz(server.http, &pki.trust()).unwrap(), 200);
}

/// The env-server's exit status and stderr for `args` (it must not start serving).
fn refused_start(args: &[&str]) -> (std::process::ExitStatus, String) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_hardline-test-server"))
        .args(["--grpc-addr", "127.0.0.1:0", "--http-addr", "127.0.0.1:0"])
        .args(args)
        .env("RUST_BACKTRACE", "0")
        .output()
        .expect("run env-server");
    assert!(
        out.stdout.is_empty(),
        "it served: {}",
        String::from_utf8_lossy(&out.stdout)
    );
    (out.status, String::from_utf8_lossy(&out.stderr).to_string())
}

#[test]
fn unusable_tls_files_stop_the_server_at_startup_naming_the_flag() {
    let pki = Authority::new("hardline test CA");
    let stranger = Authority::new("some other CA");
    let dir = folder("startup");
    let cert = write(&dir, "server.pem", &pki.server.cert_pem);
    let key = write(&dir, "server.key", &pki.server.key_pem);
    let other_key = write(&dir, "other.key", &stranger.server.key_pem);
    let not_pem = write(&dir, "not.pem", "not a certificate\n");

    for (args, says) in [
        (vec!["--tls-cert", &cert], "--tls-key"),
        (vec!["--tls-key", &key], "--tls-cert"),
        (vec!["--tls-client-ca", &cert], "--tls-cert"),
        (
            vec!["--tls-cert", &cert, "--tls-key", &other_key],
            "do not fit",
        ),
        (
            vec!["--tls-cert", &not_pem, "--tls-key", &key],
            "--tls-cert",
        ),
        (
            vec!["--tls-cert", &cert, "--tls-key", &not_pem],
            "--tls-key",
        ),
        (vec!["--tls-cert", &key, "--tls-key", &key], "--tls-cert"),
        (
            vec![
                "--tls-cert",
                &cert,
                "--tls-key",
                &key,
                "--tls-client-ca",
                &not_pem,
            ],
            "--tls-client-ca",
        ),
        (
            vec!["--tls-cert", &cert, "--tls-key", "/nonexistent/key.pem"],
            "/nonexistent/key.pem",
        ),
    ] {
        let (status, stderr) = refused_start(&args);
        assert!(!status.success(), "{args:?} started");
        assert!(stderr.contains(says), "{args:?}: {stderr}");
    }
}
