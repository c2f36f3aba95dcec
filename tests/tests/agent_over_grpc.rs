//! The same seed and config train to identical metrics in process and over gRPC, through the
//! agent's own timing path (`agent bench`) and an env-server served in process.

use hardline_agent::bench::time;
use hardline_algos::{Config, Constraint};
use hardline_envs::Registry;

fn short(env: &str, algo: &str, limit: f64) -> Config {
    let mut cfg = Config {
        env: env.into(),
        algo: algo.into(),
        constraints: vec![Constraint::on_channel(0, limit)],
        steps: 256,
        num_envs: 4,
        seed: 11,
        ..Config::default()
    };
    cfg.on_policy.steps_per_epoch = 128;
    cfg.on_policy.update_iters = 2;
    cfg.on_policy.minibatch = 64;
    cfg.on_policy.hidden = vec![16, 16];
    cfg
}

#[test]
fn in_process_and_grpc_training_give_identical_metrics() {
    let server = hardline_server::LocalServer::start().unwrap();
    let url = server.grpc_url();
    for cfg in [
        short("hazard-point-v0", "ppo-lag", 2.0),
        short("cartpole-v1", "ppo", 0.0),
        // PG-penalty scores the batch's snapshots with the server's Cost call.
        short("act-v0", "pg-penalty", 1.0),
        // CPO's trust-region step and TRPO-Lag's multiplier, over the wire too.
        short("hazard-point-v0", "cpo", 2.0),
    ] {
        let local = Registry::builtin()
            .make_vec(&cfg.env, &cfg.env_config, cfg.num_envs)
            .unwrap();
        let remote =
            hardline_client::RemoteVecEnv::make(&url, &cfg.env, &cfg.env_config, cfg.num_envs)
                .unwrap();
        let a = time(cfg.clone(), Box::new(local)).unwrap();
        let b = time(cfg.clone(), Box::new(remote)).unwrap();
        assert_eq!(a.metrics.len(), 2);
        assert_eq!(a.untimed(), b.untimed(), "{} {}", cfg.env, cfg.algo);
    }
}
