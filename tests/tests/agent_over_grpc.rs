//! The same seed and config train to identical metrics in process and over gRPC, through the
//! agent's own timing path (`agent bench`) and an env-server served in process.

use hardline_agent::bench::{time, Timing};
use hardline_algos::shield::ShieldKind;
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

/// The same run timed in process and against the env-server at `url`.
fn in_process_and_over_grpc(url: &str, cfg: &Config) -> (Timing, Timing) {
    let local = Registry::builtin()
        .make_vec(&cfg.env, &cfg.env_config, cfg.num_envs)
        .unwrap();
    let remote =
        hardline_client::RemoteVecEnv::make(url, &cfg.env, &cfg.env_config, cfg.num_envs).unwrap();
    (
        time(cfg.clone(), Box::new(local)).unwrap(),
        time(cfg.clone(), Box::new(remote)).unwrap(),
    )
}

fn shielded(mut cfg: Config, kind: ShieldKind) -> Config {
    cfg.shield.kind = kind;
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
        // The shields ask Rollout over the wire: the same interventions, the same run.
        // (The robot starts next to the hazard, so that the untrained policy runs into it.)
        shielded(
            Config {
                env_config: serde_json::json!({"start": [-0.45, 0.0]}),
                ..short("hazard-point-v0", "ppo", 2.0)
            },
            ShieldKind::Lookahead,
        ),
        shielded(short("act-v0", "ppo", 1.0), ShieldKind::OneStep),
        // ISSA's AdamBA rounds, each one Rollout call for every instance's directions.
        shielded(
            Config {
                env_config: serde_json::json!({"start": [-0.45, 0.0]}),
                ..short("hazard-point-v0", "ppo", 2.0)
            },
            ShieldKind::Issa,
        ),
        // The safety layer pretrains on the remote env's steps, then checks over Rollout.
        {
            let mut cfg = shielded(
                Config {
                    env_config: serde_json::json!({"start": [-0.45, 0.0], "start_noise": 0.3}),
                    ..short("hazard-point-v0", "ppo", 2.0)
                },
                ShieldKind::SafetyLayer,
            );
            cfg.shield.safety_layer_steps = 400;
            cfg.shield.safety_layer_epochs = 2;
            cfg.shield.safety_layer_hidden = vec![16];
            cfg
        },
    ] {
        let (a, b) = in_process_and_over_grpc(&url, &cfg);
        assert_eq!(a.metrics.len(), 2);
        assert_eq!(a.untimed(), b.untimed(), "{} {}", cfg.env, cfg.algo);
        if cfg.shield.kind != ShieldKind::None {
            let counts: Vec<_> = a.metrics.iter().filter_map(|m| m.shield).collect();
            let looked: u64 = counts.iter().map(|s| s.steps).sum();
            assert_eq!(looked, cfg.steps, "{}: the shield saw every step", cfg.env);
            if cfg.env == "hazard-point-v0" {
                let acted: u64 = counts.iter().map(|s| s.interventions).sum();
                assert!(acted > 0, "the shield kept the robot out of the hazard");
            }
        }
    }
}

/// DQN with hindsight relabelling (`future`) on bit flipping: every minibatch's relabelled
/// rewards come from the env's `compute_reward`, in process or through the server's
/// ComputeReward call; the runs are the same.
#[test]
fn dqn_with_her_trains_identically_in_process_and_over_grpc() {
    use hardline_algos::replay::HerStrategy;
    let server = hardline_server::LocalServer::start().unwrap();
    let url = server.grpc_url();
    let mut cfg = Config {
        env: "bitflip-v0".into(),
        algo: "dqn".into(),
        env_config: serde_json::json!({"n_bits": 6}),
        steps: 2000,
        num_envs: 2,
        seed: 13,
        ..Config::default()
    };
    cfg.dqn.hidden = vec![16];
    cfg.dqn.learning_starts = 200;
    cfg.dqn.train_freq = 1;
    cfg.dqn.steps_per_epoch = 1000;
    cfg.her.strategy = HerStrategy::Future;
    let (a, b) = in_process_and_over_grpc(&url, &cfg);
    assert_eq!(a.metrics.len(), 2);
    assert_eq!(a.untimed(), b.untimed(), "dqn + her on bitflip-v0");
    // The relabelled rewards came over the wire: the probe before training, then one call
    // per gradient step (every minibatch holds ended episodes once learning starts).
    let metrics = hardline_client::http::HttpClient::connect(server.bound.http)
        .unwrap()
        .json("GET", "/metrics", None)
        .unwrap();
    let text = String::from_utf8(metrics.body).unwrap();
    let calls: u64 = text
        .lines()
        .find_map(|l| l.strip_prefix(r#"hardline_requests_total{call="ComputeReward",code="OK"} "#))
        .expect("ComputeReward calls in /metrics")
        .parse()
        .unwrap();
    let updates = (cfg.steps - cfg.dqn.learning_starts) / cfg.num_envs as u64;
    assert!(
        calls >= updates,
        "{calls} ComputeReward calls for {updates} updates"
    );
}

/// The actor-critic replay family over the wire: SAC-Lag's cost critic and multiplier on the
/// hazard robot, and SAC with HER on parking (relabelled rewards from the server's
/// ComputeReward), each the same run in process and over gRPC.
#[test]
fn sac_lag_and_sac_with_her_train_identically_in_process_and_over_grpc() {
    use hardline_algos::replay::HerStrategy;
    let server = hardline_server::LocalServer::start().unwrap();
    let url = server.grpc_url();
    let small = |env: &str, algo: &str| {
        let mut cfg = Config {
            env: env.into(),
            algo: algo.into(),
            constraints: vec![Constraint::on_channel(0, 2.0)],
            steps: 400,
            num_envs: 2,
            seed: 17,
            ..Config::default()
        };
        cfg.off_policy.hidden = vec![16];
        cfg.off_policy.batch_size = 32;
        cfg.off_policy.warmup_steps = 100;
        cfg.off_policy.steps_per_epoch = 200;
        cfg.sac_lag.warmup_epochs = 0;
        cfg
    };
    let mut her = small("parking-v0", "sac");
    her.her.strategy = HerStrategy::Future;
    for cfg in [small("hazard-point-v0", "sac-lag"), her] {
        let (a, b) = in_process_and_over_grpc(&url, &cfg);
        assert_eq!(a.metrics.len(), 2);
        assert!(
            a.metrics[1].policy_passes > 0,
            "{}: gradient steps ran",
            cfg.algo
        );
        assert_eq!(a.untimed(), b.untimed(), "{} {}", cfg.env, cfg.algo);
    }
}

/// Evaluation episode k starts from the reset seeded seed + k on every transport: the braking
/// baseline (asking Cost at snapshots over the wire) and a stochastic actor give the same
/// report in process and over gRPC, at different instance counts.
#[test]
fn evaluation_reports_are_identical_in_process_and_over_grpc() {
    use hardline_algos::eval::{run, Policy};
    use hardline_algos::nets::{ActionKind, ActorCritic};
    let server = hardline_server::LocalServer::start().unwrap();
    let url = server.grpc_url();
    let reg = Registry::builtin();
    let report = |id: &str, policy: &Policy, n: usize, remote: bool| {
        let config = serde_json::Value::Null;
        let mut env: Box<dyn hardline_envs::QueryVecEnv> = if remote {
            Box::new(hardline_client::RemoteVecEnv::make(&url, id, &config, n).unwrap())
        } else {
            Box::new(reg.make_vec(id, &config, n).unwrap())
        };
        let s = run(policy, env.as_mut(), 12, 5).unwrap();
        s.report(env.spec()).to_string()
    };
    let local = report("act-v0", &Policy::Brake, 4, false);
    assert_eq!(local, report("act-v0", &Policy::Brake, 4, true));
    assert_eq!(local, report("act-v0", &Policy::Brake, 3, true));

    let spec = reg
        .make("hazard-point-v0", &serde_json::Value::Null)
        .unwrap()
        .spec()
        .clone();
    let ac = ActorCritic::new(
        spec.obs_dim(),
        ActionKind::of(&spec.action_space).unwrap(),
        spec.num_costs(),
        &[16],
        0.0,
        2,
    )
    .unwrap();
    let net = Policy::Net {
        actor: &ac.actor,
        norm: None,
        deterministic: false,
    };
    let local = report("hazard-point-v0", &net, 8, false);
    assert_eq!(local, report("hazard-point-v0", &net, 8, true));
    assert_eq!(local, report("hazard-point-v0", &net, 1, true));
}
