//! The same seed and config train to identical metrics in process and over gRPC.

use hardline_algos::bench::time;
use hardline_algos::{Algo, Config};
use hardline_envs::Registry;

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
    let url = hardline_algos::bench::start_local_server().unwrap();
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
        let a = time(cfg.clone(), Box::new(local)).unwrap();
        let b = time(cfg.clone(), Box::new(remote)).unwrap();
        assert_eq!(a.metrics.len(), 2);
        assert_eq!(a.untimed(), b.untimed(), "{}", cfg.env);
    }
}
