//! `env-health` (the binary is one call to [`run`]): asks an env-server's gRPC health service (`grpc.health.v1.Health/Check`)
//! whether it serves, for container health checks (Docker's `HEALTHCHECK`, a Kubernetes exec
//! probe over TLS) where no other gRPC tool is in the image. Exit status 0: SERVING; 1:
//! anything else (NOT_SERVING, unreachable, refused, past the timeout); 2: bad arguments.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use crate::{ClientTls, ConnectOptions};
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;
use tonic_health::pb::HealthCheckRequest;

const USAGE: &str = "usage: env-health [ENDPOINT] [--service NAME] [--timeout-ms MS] [--wait-ms MS]
                  [--tls-ca PEM] [--tls-cert PEM --tls-key PEM] [--tls-server-name NAME]

Asks the gRPC health service of the env-server at ENDPOINT (default 127.0.0.1:50051;
http://, https:// or dns:/// as the clients take it) whether SERVICE (default \"\", the whole
server; \"hardline.v1.EnvService\" for the env service) is SERVING. Exit status 0 if it is,
1 if not or if the server cannot be reached within the timeout (default 2000 ms), 2 on bad
arguments. With --wait-ms it asks again every 500 ms until the answer is SERVING or MS have
passed (an init container waiting for servers). With a --tls-* flag a bare HOST:PORT is
reached over TLS.";

#[derive(Debug)]
struct Args {
    endpoint: String,
    service: String,
    timeout: Duration,
    wait: Duration,
    tls_ca: Option<PathBuf>,
    tls_cert: Option<PathBuf>,
    tls_key: Option<PathBuf>,
    tls_server_name: Option<String>,
}

fn parse(mut argv: impl Iterator<Item = String>) -> Result<Args, String> {
    let mut args = Args {
        endpoint: "127.0.0.1:50051".into(),
        service: String::new(),
        timeout: Duration::from_millis(2000),
        wait: Duration::ZERO,
        tls_ca: None,
        tls_cert: None,
        tls_key: None,
        tls_server_name: None,
    };
    let mut endpoint = None;
    while let Some(arg) = argv.next() {
        let mut value = |flag: &str| argv.next().ok_or_else(|| format!("{flag} needs a value"));
        match arg.as_str() {
            "--service" => args.service = value("--service")?,
            "--timeout-ms" => {
                let v = value("--timeout-ms")?;
                let ms: u64 = v
                    .parse()
                    .ok()
                    .filter(|&ms| ms > 0)
                    .ok_or_else(|| format!("--timeout-ms: `{v}` is not a positive integer"))?;
                args.timeout = Duration::from_millis(ms);
            }
            "--wait-ms" => {
                let v = value("--wait-ms")?;
                let ms: u64 = v
                    .parse()
                    .map_err(|_| format!("--wait-ms: `{v}` is not a whole number"))?;
                args.wait = Duration::from_millis(ms);
            }
            "--tls-ca" => args.tls_ca = Some(value("--tls-ca")?.into()),
            "--tls-cert" => args.tls_cert = Some(value("--tls-cert")?.into()),
            "--tls-key" => args.tls_key = Some(value("--tls-key")?.into()),
            "--tls-server-name" => args.tls_server_name = Some(value("--tls-server-name")?),
            "-h" | "--help" => return Err(String::new()),
            flag if flag.starts_with('-') => return Err(format!("unknown flag {flag}")),
            _ if endpoint.is_some() => return Err(format!("a second endpoint `{arg}`")),
            _ => endpoint = Some(arg),
        }
    }
    if let Some(e) = endpoint {
        args.endpoint = e;
    }
    Ok(args)
}

async fn check(args: &Args) -> Result<ServingStatus, String> {
    let any_tls = args.tls_ca.is_some()
        || args.tls_cert.is_some()
        || args.tls_key.is_some()
        || args.tls_server_name.is_some();
    let tls = any_tls
        .then(|| {
            ClientTls::from_files(
                args.tls_ca.as_deref(),
                args.tls_cert.as_deref(),
                args.tls_key.as_deref(),
            )
            .map(|mut tls| {
                tls.server_name = args.tls_server_name.clone();
                tls
            })
        })
        .transpose()
        .map_err(|e| e.message)?;
    let options = ConnectOptions {
        token: None,
        tls,
        timeout: None,
    };
    let channel = crate::channel(&args.endpoint, &options)
        .await
        .map_err(|e| e.message)?;
    let reply = HealthClient::new(channel)
        .check(HealthCheckRequest {
            service: args.service.clone(),
        })
        .await
        .map_err(|s| format!("{:?}: {}", s.code(), s.message()))?;
    Ok(reply.into_inner().status())
}

/// The `env-health` command line: `argv` without the program name.
pub fn run(argv: impl Iterator<Item = String>) -> ExitCode {
    let args = match parse(argv) {
        Ok(args) => args,
        Err(why) => {
            if why.is_empty() {
                println!("{USAGE}");
                return ExitCode::SUCCESS;
            }
            eprintln!("env-health: {why}\n{USAGE}");
            return ExitCode::from(2);
        }
    };
    let runtime = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(r) => r,
        Err(e) => {
            eprintln!("env-health: cannot start a runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    let service = if args.service.is_empty() {
        "the server".to_string()
    } else {
        format!("`{}`", args.service)
    };
    let deadline = std::time::Instant::now() + args.wait;
    let answer = loop {
        let answer =
            runtime.block_on(async { tokio::time::timeout(args.timeout, check(&args)).await });
        if matches!(answer, Ok(Ok(ServingStatus::Serving))) || std::time::Instant::now() >= deadline
        {
            break answer;
        }
        std::thread::sleep(Duration::from_millis(500));
    };
    match answer {
        Ok(Ok(ServingStatus::Serving)) => {
            println!("{}: {service} is SERVING", args.endpoint);
            ExitCode::SUCCESS
        }
        Ok(Ok(status)) => {
            println!("{}: {service} is {}", args.endpoint, status.as_str_name());
            ExitCode::FAILURE
        }
        Ok(Err(why)) => {
            println!("{}: {why}", args.endpoint);
            ExitCode::FAILURE
        }
        Err(_) => {
            println!(
                "{}: no answer within {} ms",
                args.endpoint,
                args.timeout.as_millis()
            );
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(v: &[&str]) -> Result<Args, String> {
        parse(v.iter().map(|s| s.to_string()))
    }

    #[test]
    fn flags_parse_and_bad_ones_are_named() {
        let a = args(&["http://h:1", "--service", "hardline.v1.EnvService"]).unwrap();
        assert_eq!(a.endpoint, "http://h:1");
        assert_eq!(a.service, "hardline.v1.EnvService");
        assert_eq!(args(&[]).unwrap().endpoint, "127.0.0.1:50051");
        assert!(args(&["--timeout-ms", "0"])
            .unwrap_err()
            .contains("--timeout-ms"));
        assert_eq!(
            args(&["--wait-ms", "1500"]).unwrap().wait,
            Duration::from_millis(1500)
        );
        assert!(args(&["--wait-ms", "-1"])
            .unwrap_err()
            .contains("--wait-ms"));
        assert!(args(&["--service"]).unwrap_err().contains("needs a value"));
        assert!(args(&["--bogus"]).unwrap_err().contains("--bogus"));
        assert!(args(&["a:1", "b:2"])
            .unwrap_err()
            .contains("second endpoint"));
    }
}
