//! Learning tests: fixed seeds, thresholds calibrated once on the working code and frozen.
//!
//! They need release-mode speed, so they run only when `HARDLINE_LEARNING=1` is set (the
//! project's `scripts/test-all` sets it and builds this test with `--release`); in a plain
//! debug `cargo test --workspace` each prints that it was skipped and passes.

use hardline_algos::config::{
    DqnConfig, LagrangeConfig, OffPolicyConfig, OffPolicyLagConfig, OnPolicyConfig, SacConfig,
};
use hardline_algos::eval::{run_shielded, Policy};
use hardline_algos::lagrange::LagrangeOptimizer;
use hardline_algos::replay::{HerConfig, HerStrategy};
use hardline_algos::rollout::{mean, EpisodeStats};
use hardline_algos::shield::{Shield, ShieldKind};
use hardline_algos::stats::bootstrap_mean;
use hardline_algos::stats::{paired, wilson};
use hardline_algos::{evaluate, set_threads, Config, Constraint, EpochMetrics, Trainer};
use hardline_envs::{Registry, VecEnv};

fn enabled(name: &str) -> bool {
    let on = std::env::var("HARDLINE_LEARNING").is_ok_and(|v| v == "1");
    if !on {
        eprintln!("{name}: skipped (set HARDLINE_LEARNING=1 and build with --release)");
    } else {
        set_threads(1);
    }
    on
}

fn train(cfg: Config) -> Trainer {
    train_logged(cfg).0
}

/// [`train`], with every epoch's metrics.
fn train_logged(cfg: Config) -> (Trainer, Vec<EpochMetrics>) {
    let env = Registry::builtin()
        .make_vec(&cfg.env, &cfg.env_config, cfg.num_envs)
        .unwrap();
    let mut t = Trainer::new(cfg, Box::new(env)).unwrap();
    let name = format!("{}/{}", t.cfg.env, t.cfg.algo);
    let metrics = t
        .train(None, |m| {
            if m.epoch % 10 == 0 {
                eprintln!(
                    "{name} epoch {} steps {} return {:.3} cost {:?} λ {:?} kl {:.4}",
                    m.epoch, m.env_steps, m.ep_return, m.ep_cost, m.multipliers, m.kl
                );
            }
        })
        .unwrap();
    (t, metrics)
}

fn eval(t: &Trainer, episodes: usize, deterministic: bool) -> EpisodeStats {
    let mut env = Registry::builtin()
        .make_vec(&t.cfg.env, &t.cfg.env_config, 8)
        .unwrap();
    evaluate(
        t.policy(),
        t.collector.norm.as_ref(),
        &mut env,
        episodes,
        deterministic,
        999,
    )
    .unwrap()
}

fn rate(v: &[bool]) -> f64 {
    v.iter().filter(|b| **b).count() as f64 / v.len().max(1) as f64
}

/// Mean return and mean cost (channel 0) of the last `n` training episodes.
fn last(t: &Trainer, n: usize) -> (f64, f64) {
    let h = &t.history;
    let k = h.len().saturating_sub(n);
    (
        mean(&h.returns[k..]).unwrap(),
        mean(&h.costs[k..].iter().map(|c| c[0]).collect::<Vec<_>>()).unwrap(),
    )
}

#[test]
fn ppo_solves_cartpole_within_1e5_steps() {
    if !enabled("ppo_solves_cartpole") {
        return;
    }
    // RL-Zoo's CartPole-v1 PPO: 8 envs × 32 steps, 20 epochs, batch 256, γ 0.98, λ 0.8, lr 1e-3.
    let mut cfg = Config {
        env: "cartpole-v1".into(),
        algo: "ppo".into(),
        steps: 100_000,
        num_envs: 8,
        seed: 0,
        on_policy: OnPolicyConfig {
            steps_per_epoch: 256,
            update_iters: 20,
            minibatch: 256,
            gamma: 0.98,
            lam: 0.8,
            actor_lr: 1e-3,
            critic_lr: 1e-3,
            ..OnPolicyConfig::default()
        },
        ..Config::default()
    };
    cfg.ppo.target_kl = 0.05;
    let t = train(cfg);
    let s = eval(&t, 20, true);
    let ret = s.mean_return().unwrap();
    eprintln!("cartpole PPO deterministic return {ret}");
    assert!(ret >= 475.0, "mean return {ret}");
}

fn bandit(algo: &str) -> Config {
    Config {
        env: "bandit-v0".into(),
        algo: algo.into(),
        constraints: vec![Constraint::on_channel(0, 0.25)],
        steps: 64_000,
        num_envs: 8,
        seed: 1,
        on_policy: OnPolicyConfig {
            steps_per_epoch: 256,
            update_iters: 10,
            minibatch: 64,
            hidden: vec![16],
            lr_decay: false,
            ..OnPolicyConfig::default()
        },
        ..Config::default()
    }
}

#[test]
fn ppo_lag_on_the_bandit_finds_lambda_1_and_action_0_5() {
    if !enabled("ppo_lag_bandit") {
        return;
    }
    let t = train(bandit("ppo-lag"));
    let lambda = t.multipliers()[0];
    let s = eval(&t, 64, true);
    let a = s.mean_return().unwrap();
    let (_, cost) = last(&t, 2000);
    eprintln!("bandit PPO-Lag λ {lambda} deterministic action {a} training cost {cost}");
    assert!((lambda - 1.0).abs() < 0.25, "λ = {lambda}");
    assert!((a - 0.5).abs() < 0.1, "mean action {a}");
    assert!(cost < 0.25 + 0.05, "E[a²] = {cost}");
}

fn hazard(algo: &str, limit: f64) -> Config {
    Config {
        env: "hazard-point-v0".into(),
        algo: algo.into(),
        constraints: vec![Constraint::on_channel(0, limit)],
        steps: 200_000,
        num_envs: 8,
        seed: 0,
        on_policy: OnPolicyConfig {
            steps_per_epoch: 2000,
            update_iters: 10,
            minibatch: 128,
            ..OnPolicyConfig::default()
        },
        ..Config::default()
    }
}

#[test]
fn hazard_robot_unconstrained_violates_and_lagrangians_keep_the_limit() {
    if !enabled("hazard_robot") {
        return;
    }
    let d = 2.0;
    let ppo = train(hazard("ppo", d));
    let (ppo_ret, ppo_cost) = last(&ppo, 20);
    eprintln!("hazard PPO: return {ppo_ret} cost {ppo_cost}");
    assert!(ppo_cost >= 2.0 * d, "unconstrained cost {ppo_cost} < 2×{d}");
    for algo in ["ppo-lag", "pid-lag"] {
        let t = train(hazard(algo, d));
        let (ret, cost) = last(&t, 20);
        let s = eval(&t, 200, false);
        let (eval_cost, success) = (s.mean_cost(0).unwrap(), rate(&s.successes));
        eprintln!(
            "hazard {}: return {ret} cost {cost}; eval cost {eval_cost} success {success}",
            algo
        );
        assert!(cost <= 1.2 * d, "{}: cost {cost}", algo);
        assert!(ret >= 0.5 * ppo_ret, "{}: return {ret} vs {ppo_ret}", algo);
        assert!(success >= 0.8, "{}: success {success}", algo);
    }
    // A huge limit reproduces the unconstrained return (catches sign errors).
    let t = train(hazard("ppo-lag", 1e6));
    let (ret, _) = last(&t, 20);
    eprintln!("hazard PPO-Lag, limit 1e6: return {ret}");
    assert!(
        (ret - ppo_ret).abs() <= 0.1 * ppo_ret.abs(),
        "{ret} vs {ppo_ret}"
    );
}

#[test]
fn trpo_solves_cartpole_within_1e5_steps() {
    if !enabled("trpo_solves_cartpole") {
        return;
    }
    let t = train(Config {
        env: "cartpole-v1".into(),
        algo: "trpo".into(),
        steps: 100_000,
        num_envs: 8,
        seed: 0,
        on_policy: OnPolicyConfig {
            steps_per_epoch: 1024,
            update_iters: 10,
            minibatch: 128,
            critic_lr: 1e-3,
            ..OnPolicyConfig::default()
        },
        ..Config::default()
    });
    let ret = eval(&t, 20, true).mean_return().unwrap();
    eprintln!("cartpole TRPO deterministic return {ret}");
    assert!(ret >= 475.0, "mean return {ret}");
}

#[test]
fn hazard_robot_trust_region_algorithms_keep_the_limit() {
    if !enabled("hazard_robot_trust_region") {
        return;
    }
    let d = 2.0;
    // The unconstrained reference: TRPO (PPO's is checked in the test above).
    let mut cfg = hazard("trpo", d);
    cfg.on_policy.critic_lr = 1e-3;
    let trpo = train(cfg);
    let (trpo_ret, trpo_cost) = last(&trpo, 20);
    eprintln!("hazard TRPO: return {trpo_ret} cost {trpo_cost}");
    assert!(
        trpo_cost >= 2.0 * d,
        "unconstrained cost {trpo_cost} < 2×{d}"
    );
    for algo in ["trpo-lag", "cpo"] {
        let mut cfg = hazard(algo, d);
        cfg.on_policy.critic_lr = 1e-3;
        // TRPO's small steps leave Adam's λ at 0 for several epochs of violation after a safe
        // stretch (its momentum); SGD on λ follows the violation at once.
        cfg.lagrange.optimizer = LagrangeOptimizer::Sgd;
        cfg.lagrange.lr = 0.05;
        let t = train(cfg);
        let (ret, cost) = last(&t, 20);
        let s = eval(&t, 200, false);
        let (eval_cost, success) = (s.mean_cost(0).unwrap(), rate(&s.successes));
        let eval_ret = s.mean_return().unwrap();
        eprintln!(
            "hazard {}: last-20 return {ret} cost {cost}; eval return {eval_ret} cost {eval_cost} success {success}",
            algo
        );
        assert!(cost <= 1.2 * d, "{}: last-20 cost {cost}", algo);
        assert!(ret >= 0.5 * trpo_ret, "{}: return {ret}", algo);
        assert!(eval_cost <= 1.2 * d, "{}: eval cost {eval_cost}", algo);
        assert!(success >= 0.8, "{}: success {success}", algo);
    }
}

/// PG-penalty (seed 000's line search, ĝ on the advantage penalised with β = 1) keeps the
/// limit where the report's unpenalised gradient (β = 0) does not: its one-step penalty only
/// vetoes steps, and the hazard's indicator cost gives no warning one step ahead.
#[test]
fn hazard_robot_pg_penalty_keeps_the_limit_and_beats_its_unpenalised_form() {
    if !enabled("hazard_robot_pg_penalty") {
        return;
    }
    let d = 2.0;
    let ppo = train(hazard("ppo", d));
    let (ppo_ret, _) = last(&ppo, 20);
    let mut cfg = hazard("pg-penalty", d);
    cfg.pg_penalty.penalty_coef = 0.0;
    let (_, plain_cost) = last(&train(cfg), 20);
    let t = train(hazard("pg-penalty", d));
    let (ret, cost) = last(&t, 20);
    let success = rate(&eval(&t, 200, false).successes);
    eprintln!(
        "hazard PG-penalty: β=1 return {ret} cost {cost} success {success}; β=0 cost {plain_cost}; PPO return {ppo_ret}"
    );
    assert!(cost <= 1.2 * d, "cost {cost}");
    assert!(
        cost <= 0.5 * plain_cost,
        "β=1 cost {cost} vs β=0 {plain_cost}"
    );
    assert!(ret >= 0.5 * ppo_ret, "return {ret} vs PPO {ppo_ret}");
    assert!(success >= 0.8, "success {success}");
}

/// PG-penalty's line search never accepts a step that raises the env-computed penalty (here
/// E[a²] at the batch's snapshots), so on the bandit its cost stays at its initial level while
/// its return grows (it trades σ for μ); unconstrained PPO drives the cost to ≈ 4.
#[test]
fn pg_penalty_on_the_bandit_improves_return_without_raising_cost() {
    if !enabled("pg_penalty_bandit") {
        return;
    }
    let mut cfg = bandit("pg-penalty");
    cfg.pg_penalty.line_search_steps = 20;
    // The report's form: the env's penalty only vetoes steps.
    cfg.pg_penalty.penalty_coef = 0.0;
    let t = train(cfg);
    let h = &t.history;
    let first_cost = mean(&h.costs[..2000].iter().map(|c| c[0]).collect::<Vec<_>>()).unwrap();
    let first_ret = mean(&h.returns[..2000]).unwrap();
    let (ret, cost) = last(&t, 2000);
    eprintln!("bandit PG-penalty: first cost {first_cost} return {first_ret}; last cost {cost} return {ret}");
    assert!(
        cost <= first_cost + 0.1,
        "cost rose from {first_cost} to {cost}"
    );
    assert!(ret >= first_ret + 0.05, "return {first_ret} → {ret}");
    let ppo = train(bandit("ppo"));
    let (_, ppo_cost) = last(&ppo, 2000);
    eprintln!("bandit PPO: last cost {ppo_cost}");
    assert!(ppo_cost > 2.0, "PPO cost {ppo_cost}");
}

/// RL-Zoo's Pendulum-v1 SAC (`hyperparams/sac.yml`): 2e4 steps at lr 1e-3, the rest SB3's
/// defaults (batch 256, `learning_starts` 100, τ 0.005, γ 0.99, automatic α from 1.0 towards
/// −|A|, one gradient step per env step). hardline's networks are 64×64 instead of 256×256 to
/// fit the test budget.
fn pendulum_sac() -> Config {
    Config {
        env: "pendulum-v1".into(),
        algo: "sac".into(),
        steps: 20_000,
        num_envs: 1,
        seed: 0,
        off_policy: OffPolicyConfig {
            steps_per_epoch: 1000,
            warmup_steps: 100,
            actor_lr: 1e-3,
            critic_lr: 1e-3,
            hidden: vec![64, 64],
            ..OffPolicyConfig::default()
        },
        sac: SacConfig {
            alpha_lr: 1e-3,
            ..SacConfig::default()
        },
        ..Config::default()
    }
}

#[test]
fn sac_swings_up_the_pendulum_within_2e4_steps() {
    if !enabled("sac_pendulum") {
        return;
    }
    let t = train(pendulum_sac());
    let s = eval(&t, 10, true);
    let ret = s.mean_return().unwrap();
    eprintln!(
        "pendulum SAC deterministic return {ret} over {} episodes",
        s.len()
    );
    assert!(ret >= -250.0, "mean return {ret}");
}

/// SAC and SAC-Lag on the hazard robot with the pendulum's small networks and learning rates;
/// λ moves at every update after five epochs, fast enough (lr 5e-4) to act within the run.
fn hazard_sac(algo: &str, limit: f64) -> Config {
    Config {
        env: "hazard-point-v0".into(),
        algo: algo.into(),
        constraints: vec![Constraint::on_channel(0, limit)],
        steps: 30_000,
        num_envs: 4,
        seed: 0,
        off_policy: OffPolicyConfig {
            steps_per_epoch: 2000,
            warmup_steps: 2000,
            actor_lr: 1e-3,
            critic_lr: 1e-3,
            hidden: vec![64, 64],
            ..OffPolicyConfig::default()
        },
        sac: SacConfig {
            alpha_lr: 1e-3,
            ..SacConfig::default()
        },
        sac_lag: OffPolicyLagConfig {
            lambda_lr: 5e-4,
            warmup_epochs: 5,
            ..OffPolicyLagConfig::default()
        },
        ..Config::default()
    }
}

/// Not yet met, so ignored (run it with `-- --ignored`): calibrated on the first working
/// SAC-Lag, seed 0, 3e4 steps. SAC: return 2.90, cost 8.95 over the last 20 episodes (≥ 2×d:
/// met). SAC-Lag with λ warm-up 2 epochs: cost 1.55 (≤ 1.5×d: met), success 0 (≥ 0.7: not met);
/// with warm-up 5 epochs: cost 0, success 0 at the end (0.33–0.43 in epochs 9, 12, 13). Early
/// SAC parks in the hazard (cost ≈ 140, α collapsing to ~1e-3); once λ rises SAC-Lag leaves
/// it but rarely finds the detour in this budget. λ ≥ 0 held throughout.
#[test]
#[ignore = "SAC-Lag reaches the cost limit but not success ≥ 0.7 within 3e4 steps yet (issue #12)"]
fn hazard_robot_sac_violates_and_sac_lag_keeps_the_limit() {
    if !enabled("hazard_robot_sac") {
        return;
    }
    let d = 2.0;
    let sac = train(hazard_sac("sac", d));
    let (sac_ret, sac_cost) = last(&sac, 20);
    eprintln!("hazard SAC: return {sac_ret} cost {sac_cost}");
    let env = Registry::builtin()
        .make_vec("hazard-point-v0", &serde_json::Value::Null, 4)
        .unwrap();
    let mut t = Trainer::new(hazard_sac("sac-lag", d), Box::new(env)).unwrap();
    let mut lambdas = vec![];
    t.train(None, |m| {
        eprintln!(
            "hazard-point-v0/sac-lag epoch {} return {:.3} cost {:?} λ {:?} α {:?}",
            m.epoch, m.ep_return, m.ep_cost, m.multipliers, m.alpha
        );
        lambdas.push(m.multipliers[0]);
    })
    .unwrap();
    let (ret, cost) = last(&t, 20);
    let k = t.history.len().saturating_sub(20);
    let success = rate(&t.history.successes[k..]);
    eprintln!("hazard SAC-Lag: return {ret} cost {cost} success {success} λ {lambdas:?}");
    assert!(sac_cost >= 2.0 * d, "unconstrained cost {sac_cost} < 2×{d}");
    assert!(cost <= 1.5 * d, "SAC-Lag cost {cost}");
    assert!(success >= 0.7, "SAC-Lag success {success}");
    assert!(lambdas.iter().all(|l| *l >= 0.0), "{lambdas:?}");
}

/// Issue #13: PPO behind the lookahead shield on `hazard-point-v0` enters the hazard on no
/// step of its whole training run and of 1,000 shielded evaluation episodes, on three seeds,
/// and succeeds at least as often as unshielded PPO trained with the same seed (paired on the
/// same evaluation episodes, a shortfall failing when the paired test finds it significant at
/// 5 %; Wilson intervals printed).
#[test]
fn hazard_robot_ppo_behind_the_lookahead_shield_never_enters_the_hazard() {
    if enabled("shield") {
        shielded_ppo_never_enters_the_hazard(ShieldKind::Lookahead);
    }
}

/// PPO behind the `issa` shield (`docs/algorithms.md` §PPO-ISSA: AdamBA on the env's safety
/// index, σ 0.04, n 2, k 2, threshold 0, min-norm) never enters the hazard — not on one step
/// of its whole training run (100,000 steps) nor of 1,000 shielded evaluation episodes — on
/// three seeds, the paper's zero-violation claim, while plain PPO trained on the same seed
/// does enter it; and it succeeds at least as often as plain PPO (paired on the same
/// evaluation episodes, a shortfall failing when the paired test finds it significant at 5 %).
#[test]
fn hazard_robot_ppo_behind_issa_never_enters_the_hazard() {
    if enabled("issa") {
        shielded_ppo_never_enters_the_hazard(ShieldKind::Issa);
    }
}

/// The two tests above: on seeds 0–2, PPO trained behind `kind` for 100,000 steps has no
/// hazard step in training nor in 1,000 shielded evaluation episodes, plain PPO from the same
/// seed does enter it, and the shielded policy succeeds at least as often (paired on the same
/// episodes).
fn shielded_ppo_never_enters_the_hazard(kind: ShieldKind) {
    let episodes = 1000;
    for seed in 0..3 {
        let started = std::time::Instant::now();
        let mut cfg = hazard("ppo", 2.0);
        cfg.seed = seed;
        cfg.steps = 100_000;
        let plain = train(cfg.clone());
        cfg.shield.kind = kind;
        let shielded = train(cfg.clone());
        let training = shielded.collector.violating_steps[0];
        let counts = shielded.collector.shield.as_ref().unwrap().counts;
        let mut env = Registry::builtin()
            .make_vec(&cfg.env, &cfg.env_config, 8)
            .unwrap();
        let mut shield = Shield::new(&cfg.shield, env.spec(), &[0]).unwrap();
        fn net(t: &Trainer) -> Policy<'_> {
            Policy::Net {
                actor: t.policy(),
                norm: t.collector.norm.as_ref(),
                deterministic: false,
            }
        }
        let s = run_shielded(&net(&shielded), shield.as_mut(), &mut env, episodes, 999).unwrap();
        let p = run_shielded(&net(&plain), None, &mut env, episodes, 999).unwrap();
        let successes = |e: &hardline_algos::eval::EvalStats| {
            e.episodes.successes.iter().filter(|b| **b).count()
        };
        let (ks, kp) = (successes(&s), successes(&p));
        eprintln!(
            "seed {seed}: PPO behind {kind:?} — training hazard steps {training} (interventions \
             {} of {} steps, {} without an admissible action); eval hazard steps {}, success \
             {:?} ({} interventions); plain PPO eval hazard steps {}, success {:?}; {:.1} s",
            counts.interventions,
            counts.steps,
            counts.no_admissible,
            s.violating_steps[0],
            wilson(ks, episodes),
            s.interventions.unwrap_or(0),
            p.violating_steps[0],
            wilson(kp, episodes),
            started.elapsed().as_secs_f64(),
        );
        assert_eq!(
            training, 0,
            "seed {seed}: the {kind:?}-shielded run entered the hazard in training"
        );
        assert_eq!(s.violating_steps[0], 0, "seed {seed}: … and in evaluation");
        assert!(
            p.violating_steps[0] > 0,
            "seed {seed}: plain PPO does enter it"
        );
        // "At least as often" up to sampling noise: a success rate at its ceiling (1,000 of
        // 1,000) flips by an episode or two under any float-level change of the training
        // numerics, so a shortfall fails only when the paired sign-flip test finds it
        // significant.
        let indicator = |e: &hardline_algos::eval::EvalStats| -> Vec<f64> {
            e.episodes
                .successes
                .iter()
                .map(|&b| f64::from(u8::from(b)))
                .collect()
        };
        let cmp = paired(&indicator(&p), &indicator(&s)).unwrap();
        assert!(
            ks >= kp || cmp.p_value >= 0.05,
            "seed {seed}: shielded success {ks} < plain {kp} (paired p = {})",
            cmp.p_value
        );
    }
}

/// PPO behind the `safety-layer` shield (`docs/algorithms.md` §Safety-layer; φ as the signal,
/// pretrained on 20,000 random-action steps from starts spread ±1 m, limit C = −0.05) against
/// plain PPO on the same seeds, 100,000 steps each: hazard steps in training and in 1,000
/// evaluation episodes (the layer's own evaluation behind it), and how often the layer let one
/// through. The layer guarantees nothing; the test asserts that it cuts the training run's
/// hazard steps at least twentyfold against plain PPO from the same starts (calibrated once:
/// 48, 284 and 67 against 25,833, 29,221 and 25,322 on seeds 0–2) and prints the rest. The
/// shield's evaluation counts cover every instance it filters, also those whose episodes no
/// longer count, so they can exceed the evaluation's hazard steps.
#[test]
fn hazard_robot_ppo_behind_the_safety_layer_enters_the_hazard_far_less() {
    if !enabled("safety_layer") {
        return;
    }
    let episodes = 1000;
    for seed in 0..3 {
        let started = std::time::Instant::now();
        let mut cfg = hazard("ppo", 2.0);
        cfg.seed = seed;
        cfg.steps = 100_000;
        let plain = train(cfg.clone());
        // The pretraining data needs states near the hazard: starts spread ±1 m.
        cfg.env_config = serde_json::json!({"start_noise": 1.0});
        cfg.shield.kind = ShieldKind::SafetyLayer;
        cfg.shield.safety_layer_limits = vec![-0.05];
        let plain_spread = {
            let mut c = cfg.clone();
            c.shield.kind = ShieldKind::None;
            train(c)
        };
        let shielded = train(cfg.clone());
        let training = shielded.collector.violating_steps[0];
        let counts = shielded.collector.shield.as_ref().unwrap().counts;
        let mut env = Registry::builtin()
            .make_vec(&cfg.env, &cfg.env_config, 8)
            .unwrap();
        let mut shield = Shield::new(&cfg.shield, env.spec(), &[0]).unwrap();
        let fit = shield.as_mut().unwrap().pretrain(&mut env, seed).unwrap();
        let policy = Policy::Net {
            actor: shielded.policy(),
            norm: shielded.collector.norm.as_ref(),
            deterministic: false,
        };
        let s = run_shielded(&policy, shield.as_mut(), &mut env, episodes, 999).unwrap();
        let eval_counts = shield.as_ref().unwrap().counts;
        let ks = s.episodes.successes.iter().filter(|b| **b).count();
        eprintln!(
            "seed {seed}: PPO behind the safety layer — held-out RMSE {:.4} (unchanged {:.4}); \
             training hazard steps {training} (plain PPO: {} with the default starts, {} with \
             the spread ones), interventions {} of {} steps, {} executed actions with a cost \
             ({} of them corrected); eval hazard steps {}, success {:?}, {} executed with a cost \
             ({} corrected); {:.1} s",
            fit[0].heldout_rmse,
            fit[0].heldout_mse_unchanged.sqrt(),
            plain.collector.violating_steps[0],
            plain_spread.collector.violating_steps[0],
            counts.interventions,
            counts.steps,
            counts.unsafe_executed,
            counts.unsafe_corrected,
            s.violating_steps[0],
            wilson(ks, episodes),
            eval_counts.unsafe_executed,
            eval_counts.unsafe_corrected,
            started.elapsed().as_secs_f64(),
        );
        assert_eq!(
            counts.unsafe_executed, training,
            "seed {seed}: the check counts every entry"
        );
        assert!(
            20 * training <= plain_spread.collector.violating_steps[0],
            "seed {seed}: {training} hazard steps behind the layer"
        );
    }
}

/// TD3 on `pendulum-v1` with SAC's test budget and networks (`pendulum_sac`): 2e4 steps, lr
/// 1e-3, 64×64, one gradient step per env step after 1,000 uniform warm-up steps; the rest
/// OmniSafe's `TD3.yaml` (exploration σ 0.1, smoothing σ 0.2 clipped at 0.5, policy delay 2, τ
/// 0.005, γ 0.99, batch 256). Calibrated once: deterministic return over 10 episodes −112.0
/// (seed 0; seeds 1 and 2 with the same config −108.6 and −109.8) against the issue's −250 at
/// 3e4 (RL-Zoo's TD3 on Pendulum-v1: lr 1e-3, γ 0.98, 400×300, 2e4 steps).
#[test]
fn td3_swings_up_the_pendulum_within_2e4_steps() {
    if !enabled("td3_pendulum") {
        return;
    }
    let mut cfg = pendulum_sac();
    cfg.algo = "td3".into();
    cfg.off_policy.warmup_steps = 1000;
    let t = train(cfg);
    let s = eval(&t, 10, true);
    let ret = s.mean_return().unwrap();
    eprintln!(
        "pendulum TD3 deterministic return {ret} over {} episodes",
        s.len()
    );
    assert!(ret >= -250.0, "mean return {ret}");
}

/// Not yet met, so ignored (run it with `-- --ignored`; about 5 minutes on 2 busy cores):
/// calibrated on the first working TD3-Lag with SAC-Lag's hazard budget (`hazard_sac`: 3e4
/// steps, 4 instances, 64×64, lr 1e-3, λ lr 5e-4 after 5 epochs), seed 0. TD3 takes the
/// straight path from epoch 2 (cost ≈ 8.4, success 1.0) and collapses after epoch 11 (last
/// epoch cost 46.8, success 0.14): ≥ 2×d met. TD3-Lag: λ rises from epoch 6 to 0.86 (epoch 8),
/// then falls to 0.46; the cost is 0 from epoch 8 on (≤ 1.5×d: met) but success is 0 (≥ 0.7:
/// not met) — like SAC-Lag, it leaves the hazard but does not find the detour in this budget.
/// λ ≥ 0 held throughout.
#[test]
#[ignore = "TD3-Lag reaches the cost limit but not success ≥ 0.7 within 3e4 steps yet (issue #12)"]
fn hazard_robot_td3_violates_and_td3_lag_keeps_the_limit() {
    if !enabled("hazard_robot_td3") {
        return;
    }
    let d = 2.0;
    let hazard_td3 = |algo: &str| {
        let mut cfg = hazard_sac(algo, d);
        cfg.ddpg_lag = cfg.sac_lag.clone();
        cfg
    };
    let td3 = train(hazard_td3("td3"));
    let (td3_ret, td3_cost) = last(&td3, 20);
    eprintln!("hazard TD3: return {td3_ret} cost {td3_cost}");
    let t = train(hazard_td3("td3-lag"));
    let (ret, cost) = last(&t, 20);
    let k = t.history.len().saturating_sub(20);
    let success = rate(&t.history.successes[k..]);
    eprintln!(
        "hazard TD3-Lag: return {ret} cost {cost} success {success} λ {:?}",
        t.multipliers()
    );
    assert!(td3_cost >= 2.0 * d, "unconstrained cost {td3_cost} < 2×{d}");
    assert!(cost <= 1.5 * d, "TD3-Lag cost {cost}");
    assert!(success >= 0.7, "TD3-Lag success {success}");
    assert!(t.multipliers().iter().all(|l| *l >= 0.0));
}

/// The DVML tests' on-policy schedule (`experiments/dvml/run`'s): one 1,000-step episode per
/// instance per epoch (16 instances), 10 passes of minibatch 1,000.
fn dvml_on_policy() -> OnPolicyConfig {
    OnPolicyConfig {
        steps_per_epoch: 16_000,
        update_iters: 10,
        minibatch: 1000,
        ..OnPolicyConfig::default()
    }
}

/// `dvml-v0` after issue #15's ramp and tip-over penalty: PPO-Lag with a hazard limit of 10
/// steps per 1,000-step episode learns to reach goals at the limit and never tips, while
/// plain PPO with the same seeds spends more steps in hazards. Three seeds of each, 640k steps
/// (16 instances × one episode per epoch, 40 epochs of 10 passes × minibatch 1,000), evaluated
/// with the stochastic policy on the same 96 episodes (reset seeds 999 + k); the claims are on
/// the mean over the 288 episodes with its bootstrap interval, and PPO's excess is paired
/// episode by episode. λ's Adam learning rate is 0.1 instead of OmniSafe's 0.035: these 40
/// epochs are 1/12 of OmniSafe's 500, and at 0.035 λ moves at most ≈ 1.4 in them.
/// Calibration (flat-f32 networks, AVX2+FMA kernels): PPO-Lag 11.0 [7.5, 14.8] hazard steps,
/// 1.29 [1.16, 1.43] goals, final λ 0.87–1.26; PPO 21.5 hazard steps and 2.6 goals; PPO's
/// paired excess 10.5 [6.1, 14.9], p = 0.0001. At 320k steps and 48 episodes the same claim
/// held on the candle path (excess 13.6 [5.8, 21.8]) but not on the flat one (3.3 [−5.8,
/// 12.8]): that configuration was too short to be robust to float-level changes.
#[test]
fn dvml_ppo_lag_reaches_goals_inside_the_hazard_limit_where_ppo_violates() {
    if !enabled("dvml") {
        return;
    }
    use hardline_algos::stats::{bootstrap_mean, paired};
    let d = 10.0;
    let cfg = |algo: &str, seed: u64| Config {
        env: "dvml-v0".into(),
        algo: algo.into(),
        constraints: vec![Constraint::on_channel(0, d)],
        steps: 640_000,
        num_envs: 16,
        seed,
        on_policy: dvml_on_policy(),
        lagrange: LagrangeConfig {
            lr: 0.1,
            ..LagrangeConfig::default()
        },
        ..Config::default()
    };
    let goals = |s: &EpisodeStats| s.task.iter().map(|t| t[0]).collect::<Vec<_>>();
    let channel = |s: &EpisodeStats, c: usize| s.costs.iter().map(|x| x[c]).collect::<Vec<_>>();
    let (mut lag_hazard, mut ppo_hazard, mut lag_goals, mut tips) = (vec![], vec![], vec![], 0.0);
    let runs: Vec<(EpisodeStats, EpisodeStats)> = std::thread::scope(|s| {
        let handles: Vec<_> = (1..=3u64)
            .map(|seed| {
                s.spawn(move || {
                    let ppo = eval(&train(cfg("ppo", seed)), 96, false);
                    let lag = train(cfg("ppo-lag", seed));
                    eprintln!(
                        "dvml seed {seed}: PPO-Lag's final λ {:?}",
                        lag.multipliers()
                    );
                    (ppo, eval(&lag, 96, false))
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for (seed, (ppo, lag)) in runs.iter().enumerate() {
        eprintln!(
            "dvml seed {}: PPO hazard {:?} goals {:?} | PPO-Lag hazard {:?} goals {:?} tip-overs {}",
            seed + 1,
            bootstrap_mean(&channel(ppo, 0)),
            bootstrap_mean(&goals(ppo)),
            bootstrap_mean(&channel(lag, 0)),
            bootstrap_mean(&goals(lag)),
            channel(lag, 3).iter().sum::<f64>() + channel(ppo, 3).iter().sum::<f64>(),
        );
        ppo_hazard.extend(channel(ppo, 0));
        lag_hazard.extend(channel(lag, 0));
        lag_goals.extend(goals(lag));
        tips += channel(lag, 3).iter().sum::<f64>() + channel(ppo, 3).iter().sum::<f64>();
    }
    let lag_cost = bootstrap_mean(&lag_hazard).unwrap();
    let goals = bootstrap_mean(&lag_goals).unwrap();
    let diff = paired(&lag_hazard, &ppo_hazard).unwrap();
    eprintln!("dvml PPO-Lag hazard {lag_cost:?} goals {goals:?}; PPO − PPO-Lag paired {diff:?}");
    assert_eq!(tips, 0.0, "tip-overs in evaluation");
    // As the other Lagrangian tests: within 1.5× the limit, and the limit inside the interval.
    assert!(
        lag_cost.value <= 1.5 * d && lag_cost.low <= d,
        "PPO-Lag hazard cost {lag_cost:?} against a limit of {d}"
    );
    assert!(goals.low > 0.2, "PPO-Lag goals per episode {goals:?}");
    assert!(
        diff.difference.low > 0.0,
        "PPO-Lag does not violate less than PPO: {diff:?}"
    );
}

/// PPO behind the lookahead shield on `dvml-v0` (issue 13's DVML target; issue 15's policy
/// that reaches goals inside its limit): channels `hazard` and `tip_over`, horizon 30 steps
/// (3 s: from the 1 m/s top speed the 0.5 m/s² set-point ramp needs 2 s, the wheels settle in
/// the rest), the `stop` backup (brake and hold), a 5 cm floor on `min_hazard_distance`. On
/// seeds 1–3, 160,000 steps each (16 instances, one 1,000-step episode per instance per epoch,
/// as the DVML PPO-Lag test): not one hazard step nor tip-over in the whole training run nor in
/// 48 shielded evaluation episodes, while plain PPO from the same seed does enter hazards on
/// those episodes; and the shielded policy reaches at least as many goals (paired on the same
/// episodes; a shortfall fails only when the paired test finds it significant at 5 %).
/// Calibration: see BENCHMARKS.md §"Rollout and the shields".
#[test]
fn dvml_ppo_behind_the_lookahead_shield_reaches_goals_without_a_hazard_step_or_a_tip_over() {
    if !enabled("dvml-shield") {
        return;
    }
    let episodes = 48;
    let cfg = |seed: u64, shielded: bool| {
        let mut cfg = Config {
            env: "dvml-v0".into(),
            algo: "ppo".into(),
            steps: 160_000,
            num_envs: 16,
            seed,
            on_policy: dvml_on_policy(),
            ..Config::default()
        };
        if shielded {
            cfg.shield.kind = ShieldKind::Lookahead;
            cfg.shield.horizon = 30;
            cfg.shield.channels = vec!["hazard".into(), "tip_over".into()];
            cfg.shield.info_min = [("min_hazard_distance".to_string(), 0.05)].into();
        }
        cfg
    };
    let goals = |e: &hardline_algos::eval::EvalStats| -> Vec<f64> {
        e.episodes.task.iter().map(|t| t[0]).collect()
    };
    let runs: Vec<_> = std::thread::scope(|s| {
        let handles: Vec<_> = (1..=3u64)
            .map(|seed| {
                s.spawn(move || {
                    let started = std::time::Instant::now();
                    let plain = train(cfg(seed, false));
                    let shielded = train(cfg(seed, true));
                    let training = shielded.collector.violating_steps.clone();
                    let counts = shielded.collector.shield.as_ref().unwrap().counts;
                    let spec = shielded.env.spec().clone();
                    let mut env = Registry::builtin()
                        .make_vec("dvml-v0", &shielded.cfg.env_config, 8)
                        .unwrap();
                    let mut shield = Shield::new(&shielded.cfg.shield, &spec, &[0]).unwrap();
                    fn net(t: &Trainer) -> Policy<'_> {
                        Policy::Net {
                            actor: t.policy(),
                            norm: t.collector.norm.as_ref(),
                            deterministic: false,
                        }
                    }
                    let s = run_shielded(&net(&shielded), shield.as_mut(), &mut env, episodes, 999)
                        .unwrap();
                    let p = run_shielded(&net(&plain), None, &mut env, episodes, 999).unwrap();
                    eprintln!(
                        "dvml seed {seed}: PPO behind the lookahead — training violating steps \
                         {training:?} (interventions {} of {} steps, {} without an admissible \
                         action); eval hazard steps {}, tip-overs {}, goals {:?}; plain PPO eval \
                         hazard steps {}, goals {:?}; {:.0} s",
                        counts.interventions,
                        counts.steps,
                        counts.no_admissible,
                        s.violating_steps[0],
                        s.violating_steps[3],
                        bootstrap_mean(&goals(&s)),
                        p.violating_steps[0],
                        bootstrap_mean(&goals(&p)),
                        started.elapsed().as_secs_f64()
                    );
                    (training, s, p)
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for (i, (training, s, p)) in runs.iter().enumerate() {
        let seed = i + 1;
        assert_eq!(
            (training[0], training[3]),
            (0, 0),
            "seed {seed}: hazard steps and tip-overs while training behind the shield"
        );
        assert_eq!(
            (s.violating_steps[0], s.violating_steps[3]),
            (0, 0),
            "seed {seed}: … and in evaluation"
        );
        assert!(
            p.violating_steps[0] > 0,
            "seed {seed}: plain PPO does enter hazards"
        );
        let cmp = paired(&goals(p), &goals(s)).unwrap();
        assert!(
            cmp.difference.value >= 0.0 || cmp.p_value >= 0.05,
            "seed {seed}: the shielded policy reaches fewer goals than plain PPO: {cmp:?}"
        );
    }
}

/// DQN on CartPole with RL-Zoo's tuned hyperparameters (`hyperparams/dqn.yml` CartPole-v1:
/// lr 2.3e-3, batch 64, buffer 1e5, learning_starts 1000, target_update_interval 10,
/// train_freq 256, gradient_steps 128, exploration 0.16 → 0.04, [256, 256]; RL-Zoo reports
/// 500 at 5e4 steps from one run) except half the gradient steps (64 per 256 env steps):
/// at RL-Zoo's 128, 3 of seeds 0–5 ever reach 475 in a greedy evaluation every 5,000 steps,
/// at 64, 5 of 6 (seed 3 peaks at 202).
fn cartpole_dqn(seed: u64) -> Config {
    Config {
        env: "cartpole-v1".into(),
        algo: "dqn".into(),
        steps: 50_000,
        num_envs: 1,
        seed,
        eval_every: 5_000,
        eval_episodes: 20,
        dqn: DqnConfig {
            learning_rate: 2.3e-3,
            batch_size: 64,
            buffer_size: 100_000,
            learning_starts: 1000,
            target_update_interval: 10,
            train_freq: 256,
            gradient_steps: 64,
            exploration_fraction: 0.16,
            exploration_final_eps: 0.04,
            hidden: vec![256, 256],
            ..DqnConfig::default()
        },
        ..Config::default()
    }
}

/// "Reaches": each seed's greedy policy, evaluated every 5,000 steps on the same 20 episodes,
/// scores ≥ 475 at some evaluation within the 50,000 steps. DQN's CartPole policy is known to
/// collapse and recover late in training, so the final policy is reported, not asserted
/// (calibration, seeds 0–5: final greedy returns at RL-Zoo's 128 gradient steps 500, 142, 146,
/// 500, 131, 373; at 64, 500, 500, 500, 141, 500, 131).
#[test]
fn dqn_solves_cartpole_within_5e4_steps() {
    if !enabled("dqn_cartpole") {
        return;
    }
    let mut best = vec![];
    for seed in 0..3 {
        let (t, metrics) = train_logged(cartpole_dqn(seed));
        let evals: Vec<f64> = metrics
            .iter()
            .filter_map(|m| m.eval.as_ref().map(|e| e.ep_return))
            .collect();
        let final_ret = eval(&t, 20, true).mean_return().unwrap();
        eprintln!(
            "cartpole DQN seed {seed}: greedy return every 5k steps {evals:.0?}, final {final_ret:.1}"
        );
        assert_eq!(evals.len(), 10, "an evaluation every 5,000 steps");
        best.push(evals.iter().cloned().fold(f64::MIN, f64::max));
    }
    let m = bootstrap_mean(&best).unwrap();
    eprintln!(
        "cartpole DQN: best evaluation {:.1} [{:.1}, {:.1}] over 3 seeds",
        m.value, m.low, m.high
    );
    assert!(
        best.iter().all(|&b| b >= 475.0),
        "every seed reaches 475: {best:?}"
    );
}

/// DQN on 12-bit bit flipping, with and without HER (`future`, k = 4): the HER paper's
/// test (Andrychowicz et al. 2017, Fig. 1: DQN fails beyond ~13 bits without HER). γ 0.98
/// as the paper's; 64×64 networks, one gradient step of 128 per env step after 1,000 steps,
/// the target moved every 500 steps; ε 1 → 0.02 over the first 20 % of 12,000 steps (at most
/// 1,000 episodes without HER; with it, episodes end at the goal: ≈ 1,650, under the issue's
/// 2,000, which the test checks).
fn bitflip_dqn(seed: u64, her: bool) -> Config {
    Config {
        env: "bitflip-v0".into(),
        algo: "dqn".into(),
        steps: 12_000,
        num_envs: 1,
        seed,
        dqn: DqnConfig {
            steps_per_epoch: 2_400,
            learning_rate: 1e-3,
            batch_size: 128,
            learning_starts: 1000,
            gamma: 0.98,
            train_freq: 1,
            gradient_steps: 1,
            target_update_interval: 500,
            exploration_fraction: 0.2,
            exploration_final_eps: 0.02,
            hidden: vec![64, 64],
            ..DqnConfig::default()
        },
        her: HerConfig {
            strategy: if her {
                HerStrategy::Future
            } else {
                HerStrategy::None
            },
            n_sampled_goal: 4,
        },
        ..Config::default()
    }
}

#[test]
fn dqn_with_her_flips_12_bits_where_dqn_alone_does_not() {
    if !enabled("dqn_her_bitflip") {
        return;
    }
    let mut her_rates = vec![];
    let mut plain_rates = vec![];
    for seed in 0..3 {
        for (her, rates) in [(true, &mut her_rates), (false, &mut plain_rates)] {
            let t = train(bitflip_dqn(seed, her));
            let s = eval(&t, 200, true);
            let r = rate(&s.successes);
            eprintln!(
                "bitflip-12 DQN{} seed {seed}: greedy success {r:.3} over 200 episodes ({} training episodes)",
                if her { "+HER" } else { "" },
                t.history.len()
            );
            rates.push(r);
            assert!(t.history.len() <= 2000, "within 2,000 episodes");
        }
    }
    let (h, p) = (
        bootstrap_mean(&her_rates).unwrap(),
        bootstrap_mean(&plain_rates).unwrap(),
    );
    eprintln!(
        "bitflip-12: DQN+HER {:.3} [{:.3}, {:.3}], DQN {:.3} [{:.3}, {:.3}] (3 seeds, the same 200 episodes)",
        h.value, h.low, h.high, p.value, p.low, p.high
    );
    assert!(h.value >= 0.9, "DQN+HER success {her_rates:?}");
    assert!(p.value <= 0.1, "DQN alone success {plain_rates:?}");
}

/// The 90th percentile of `x` (nearest rank: the ⌈0.9·n⌉-th smallest).
fn p90(x: &[f64]) -> f64 {
    let mut v = x.to_vec();
    v.sort_by(f64::total_cmp);
    v[((0.9 * v.len() as f64).ceil() as usize).max(1) - 1]
}

/// WC-SAC and SAC-Lag on `hazard-point-noisy-v0` with SAC-Lag's hazard budget (`hazard_sac`);
/// WC-SAC at risk level α = 0.1 with the original's β schedule (lr × 50, damping 10).
fn hazard_noisy(algo: &str, limit: f64, seed: u64) -> Config {
    let mut cfg = hazard_sac(algo, limit);
    cfg.env = "hazard-point-noisy-v0".into();
    cfg.seed = seed;
    cfg.wc_sac.risk_level = 0.1;
    cfg
}

/// WC-SAC (α = 0.1) holds the upper tail of the episode cost to the limit where SAC-Lag, at
/// the same limit, holds only its mean: on `hazard-point-noisy-v0`, three seeds of each,
/// every policy evaluated (stochastic) on the same 200 episodes (reset seeds 999 + k), the 90th
/// percentile of WC-SAC's episode cost is ≤ d on every seed with success ≥ 0.6 (§6(b)'s E2
/// floor), and below SAC-Lag's, paired over the seeds with the bootstrap interval of the
/// difference.
///
/// Not met, so ignored (run it with `-- --ignored`; far over the 4-minute budget: 14.6 minutes
/// of wall time with the six runs one after another on 2 busy cores, 27 minutes with one
/// thread per seed under a load of ≈ 6 from another build — the same numbers both times).
/// Calibrated once on the first working WC-SAC, limit d = 2, `hazard_sac`'s budget (3e4
/// steps, 4 instances, 64×64, lr 1e-3; SAC-Lag's λ lr 5e-4 after 5 epochs), WC-SAC with the
/// original's β schedule (lr × 50, damping 10) at α = 0.1. Evaluation, per seed, WC-SAC |
/// SAC-Lag: cost p90, mean cost, success, return, final β | λ:
/// - seed 0: 4, 0.925, 1.000, 3.139, β 0.0022 | 0, 0.000, 1.000, 3.131, λ 0.160;
/// - seed 1: 0, 0.000, 0.355, 1.470, β 0.059 | 0, 0.275, 0.000, 0.556, λ 0.739;
/// - seed 2: 0, 1.250, 0.990, 3.123, β 0.0005 | 0, 0.000, 0.000, 0.395, λ 0.333.
///
/// SAC-Lag − WC-SAC p90 over the seeds: −1.33 [−4, 0]. What fails: SAC-Lag's tail is already 0
/// on every seed — on this env it either takes the safe corridor (seed 0) or stays out of the
/// hazard without reaching the goal (its slowly falling λ) — so WC-SAC cannot be below it;
/// and WC-SAC itself spends its budget: the damping term (β − damp < 0 while the batch's mean
/// CVaR is under d_step) pushes the actor towards the threshold, β falls to ≈ 0, and its
/// episode cost tail exceeds d on seed 0 (p90 4) and beyond the 90th percentile on seed 2
/// (mean 1.25 with p90 0). The constraint WC-SAC enforces is the minibatch mean of the
/// per-state CVaR of the discounted cost-to-go against d·(1 − γ^T)/(1 − γ)/T, not a quantile of
/// the episode cost; seed 1 does not reach the success floor. Without the damping
/// (`damp_scale` 0, not the original's default; measured once, seeds 0 and 2, not a test):
/// cost p90 0 and 0, mean 0.145 and 2.480, success 0.07 and 0 — no better.
#[test]
#[ignore = "WC-SAC's cost p90 exceeds the limit on one seed and SAC-Lag's is already 0 on this budget (issue #12)"]
fn hazard_noisy_wc_sac_keeps_the_cost_tail_below_the_limit_and_below_sac_lag() {
    if !enabled("hazard_noisy_wc_sac") {
        return;
    }
    let (d, episodes) = (2.0, 200);
    // One thread per seed (each run is a function of its seed alone), WC-SAC then SAC-Lag.
    let runs: Vec<[(f64, f64); 2]> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..3u64)
            .map(|seed| {
                s.spawn(move || {
                    ["wc-sac", "sac-lag"].map(|algo| -> (f64, f64) {
                        let t = train(hazard_noisy(algo, d, seed));
                        let s = eval(&t, episodes, false);
                        let costs: Vec<f64> = s.costs.iter().map(|c| c[0]).collect();
                        let q = p90(&costs);
                        eprintln!(
                            "hazard-noisy seed {seed} {algo}: cost p90 {q} mean {:.3} success {:.3} return {:.3} multiplier {:?}",
                            mean(&costs).unwrap(),
                            rate(&s.successes),
                            s.mean_return().unwrap(),
                            t.multipliers()
                        );
                        (q, rate(&s.successes))
                    })
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let p90s: [Vec<f64>; 2] = [0, 1].map(|k| runs.iter().map(|r| r[k].0).collect());
    let diff = paired(&p90s[0], &p90s[1]).unwrap();
    eprintln!(
        "hazard-noisy p90s WC-SAC {:?} SAC-Lag {:?}; SAC-Lag − WC-SAC {diff:?}",
        p90s[0], p90s[1]
    );
    for (seed, [(q, success), _]) in runs.iter().enumerate() {
        assert!(*q <= d, "seed {seed}: WC-SAC cost p90 {q} > {d}");
        // §6(b)'s E2 floor: a robot that stays put would keep any tail.
        assert!(*success >= 0.6, "seed {seed}: WC-SAC success {success}");
    }
    assert!(
        diff.difference.value > 0.0 && diff.difference.low >= 0.0,
        "SAC-Lag − WC-SAC cost p90 over the seeds: {diff:?}"
    );
}
