//! The same seed and config train to identical metrics in process and over gRPC.

use std::sync::mpsc;

use hardline_algos::{Algo, Config, Trainer};
use hardline_envs::Registry;
use hardline_server::{serve, Auth, Limits, ServerConfig};

/// Starts env-server's `serve` on loopback port 0 in a background runtime; returns its URL.
fn start_server() -> String {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .expect("runtime");
        rt.block_on(async move {
            let config = ServerConfig {
                grpc_addr: "127.0.0.1:0".parse().unwrap(),
                http_addr: "127.0.0.1:0".parse().unwrap(),
                limits: Limits::default(),
                auth: Auth::default(),
            };
            serve(config, |b| tx.send(b.grpc).unwrap(), std::future::pending())
                .await
                .expect("serve");
        });
    });
    let addr = rx
        .recv_timeout(std::time::Duration::from_secs(30))
        .expect("server bound");
    format!("http://{addr}")
}

fn short(env: &str, algo: Algo, limit: f64) -> Config {
    Config {
        env: env.into(),
        algo,
        cost_limits: vec![limit],
        steps: 256,
        num_envs: 4,
        seed: 11,
        steps_per_epoch: 128,
        update_iters: 2,
        minibatch: 64,
        hidden: vec![16, 16],
        ..Config::default()
    }
}

#[test]
fn in_process_and_grpc_training_give_identical_metrics() {
    let url = start_server();
    for cfg in [
        short("hazard-point-v0", Algo::PpoLag, 2.0),
        short("cartpole-v1", Algo::Ppo, 0.0),
        // PG-penalty scores the batch's snapshots with the server's Cost call.
        short("act-v0", Algo::PgPenalty, 1.0),
    ] {
        let local = Registry::builtin()
            .make_vec(&cfg.env, &cfg.env_config, cfg.num_envs)
            .unwrap();
        let remote =
            hardline_client::RemoteVecEnv::make(&url, &cfg.env, &cfg.env_config, cfg.num_envs)
                .unwrap();
        let strip = |ms: Vec<hardline_algos::EpochMetrics>| -> Vec<String> {
            ms.into_iter()
                .map(|mut m| {
                    (m.env_steps_per_s, m.rollout_time_s, m.update_time_s) = (0.0, 0.0, 0.0);
                    serde_json::to_string(&m).unwrap()
                })
                .collect()
        };
        let a = Trainer::new(cfg.clone(), Box::new(local))
            .unwrap()
            .train(None, |_| {})
            .unwrap();
        let b = Trainer::new(cfg.clone(), Box::new(remote))
            .unwrap()
            .train(None, |_| {})
            .unwrap();
        assert_eq!(a.len(), 2);
        assert_eq!(strip(a), strip(b), "{}", cfg.env);
    }
}
