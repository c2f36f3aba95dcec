//! TD3 (Fujimoto, van Hoof & Meger 2018; OmniSafe `off_policy/td3.py`): DDPG (`ddpg.rs`) with
//! three changes against the critic's overestimation, each a field of
//! [`DeterministicOptions`]:
//!
//! - clipped double Q: two critics, both regressed on y = r + γ(1 − terminated)·
//!   min_i Q_targ,i(s', ã');
//! - target policy smoothing: ã' = clip(μ_targ(s') + clip(σ·ε, −c, c), −1, 1), ε ~ N(0, I),
//!   with σ 0.2 and c 0.5 in the actor's `[−1, 1]` units, i.e. fractions of each action
//!   dimension's half-range (Fujimoto's `policy_noise · max_action`);
//! - delayed policy updates: the actor, and every target with it, steps once per
//!   `policy_delay` = 2 critic steps; the actor follows the first critic alone.
//!
//! Everything else is DDPG's: the deterministic tanh actor, exploration noise σ 0.1, Polyak
//! targets. Defaults `[td3]`; sources `docs/algorithms.md` §TD3 and §DDPG.

use candle_core::Tensor;
use rand_chacha::ChaCha8Rng;

use super::ddpg::{Ddpg, DeterministicOptions};
use super::AlgoEntry;
use crate::nets::{randn, DEVICE};
use crate::Result;

pub(super) const ENTRY: AlgoEntry = AlgoEntry {
    name: "td3",
    summary: "TD3: DDPG with twin critics, target policy smoothing and delayed actor updates, unconstrained (costs logged)",
    constrained: false,
    tables: &["off_policy", "ddpg", "td3"],
    build: |b| {
        Ok(Box::new(Ddpg::new(
            ENTRY.name,
            b.cfg,
            b.spec,
            DeterministicOptions::td3(&b.cfg.td3),
        )?))
    },
};

/// One smoothed target action: clip(μ + clip(σ·ε, −clip, clip), −1, 1).
pub fn smooth(mu: f64, eps: f64, sigma: f64, clip: f64) -> f64 {
    (mu + (sigma * eps).clamp(-clip, clip)).clamp(-1.0, 1.0)
}

/// [`smooth`] of every element of the `[−1, 1]` actions `mu`, with ε ~ N(0, 1) drawn from
/// `rng` in row-major order; held constant.
pub fn smoothed(mu: &Tensor, sigma: f64, clip: f64, rng: &mut ChaCha8Rng) -> Result<Tensor> {
    let mu_rows: Vec<f32> = mu.flatten_all()?.to_vec1()?;
    let out: Vec<f32> = mu_rows
        .iter()
        .map(|&m| smooth(m as f64, randn(rng), sigma, clip) as f32)
        .collect();
    Ok(Tensor::from_vec(out, mu.shape(), &DEVICE)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::ddpg::tests::{
        filled_buffer, pendulum_spec, set_linear_in_action, small_config,
    };
    use crate::algo::ddpg::DeterministicNets;
    use crate::off_policy::BatchTensors;
    use crate::replay::{Minibatch, Sampler};
    use rand::SeedableRng;

    #[test]
    fn smoothing_clips_the_noise_then_the_action() {
        // σ·ε inside the clip: added as is.
        assert!((smooth(-0.2, 1.0, 0.2, 0.5) - 0.0).abs() < 1e-12);
        // σ·ε = −1.0 is clipped to −0.5 before it is added: 0.9 − 0.5.
        assert!((smooth(0.9, -5.0, 0.2, 0.5) - 0.4).abs() < 1e-12);
        // σ·ε = 0.4 fits the clip, but 0.9 + 0.4 leaves the box.
        assert_eq!(smooth(0.9, 2.0, 0.2, 0.5), 1.0);
        assert_eq!(smooth(-0.8, -3.0, 0.2, 0.5), -1.0);
    }

    /// The target of a hand-built case: μ_targ ≡ 0.6, Q_targ,0(s', a) = 3(a − 0.5) and
    /// Q_targ,1(s', a) = −(a − 0.5), so the min switches critic where the smoothed action
    /// crosses 0.5; σ 0.6 makes both clips bite often. The noise is replayed from a copy of
    /// the stream.
    #[test]
    fn the_td3_target_is_the_min_of_the_twin_targets_at_the_smoothed_action() {
        let spec = pendulum_spec();
        let mut cfg = small_config(vec![4]);
        cfg.td3.policy_noise = 0.6;
        let options = DeterministicOptions::td3(&cfg.td3);
        assert_eq!(options.target_noise, Some((0.6, 0.5)));
        let nets = DeterministicNets::new(&cfg, &spec, options, &[]).unwrap();
        assert_eq!(nets.q.len(), 2);
        let obs_dim = spec.obs_dim();
        set_linear_in_action(&nets.q[0].target, obs_dim, 3.0, -31.5);
        set_linear_in_action(&nets.q[1].target, obs_dim, -1.0, 10.5);
        // The online critics differ from their targets: the target must not read them.
        set_linear_in_action(&nets.q[0].online, obs_dim, 100.0, 0.0);
        let (w, b) = nets.actor.target.layers().last().unwrap();
        w.set(&w.as_tensor().zeros_like().unwrap()).unwrap();
        b.set(&Tensor::new(&[0.6f32.atanh()], &DEVICE).unwrap())
            .unwrap();

        let buf = filled_buffer(&spec, 64);
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut mb = Minibatch::default();
        let n = 64;
        let b = BatchTensors::sample(
            &mut Sampler::Plain(&buf),
            n,
            &nets.actor.scale,
            &mut rng,
            &mut mb,
        )
        .unwrap();
        let mut replay = rng.clone();
        let next = nets.target_action(&b.next_obs, &mut rng).unwrap();
        let y: Vec<f32> = nets.critic_target(&b, &next).unwrap().to_vec1().unwrap();
        let (mut noise_clipped, mut box_clipped, mut first_is_min) = (0, 0, 0);
        for (k, y) in y.iter().enumerate() {
            let noise = 0.6 * randn(&mut replay);
            noise_clipped += usize::from(noise.abs() > 0.5);
            let a = 0.6 + noise.clamp(-0.5, 0.5);
            box_clipped += usize::from(a > 1.0);
            let a = a.min(1.0);
            let (q0, q1) = (3.0 * (a - 0.5), -(a - 0.5));
            first_is_min += usize::from(q0 < q1);
            let want = mb.rewards[k] as f64 + 0.99 * (1.0 - mb.terminated[k] as f64) * q0.min(q1);
            assert!((*y as f64 - want).abs() < 1e-4, "{k}: {y} vs {want}");
        }
        // The case exercises every branch.
        assert!(
            noise_clipped > 0 && box_clipped > 0,
            "{noise_clipped} {box_clipped}"
        );
        assert!(first_is_min > 0 && first_is_min < n, "{first_is_min}");
    }

    /// With policy delay d, the critics step every time and the actor and every target only
    /// at critic steps d, 2d, …
    #[test]
    fn the_actor_and_the_targets_step_only_every_policy_delay_critic_steps() {
        let flat = |vars: Vec<candle_core::Var>| -> Vec<f32> {
            vars.iter()
                .flat_map(|v| {
                    v.as_tensor()
                        .flatten_all()
                        .unwrap()
                        .to_vec1::<f32>()
                        .unwrap()
                })
                .collect()
        };
        let spec = pendulum_spec();
        for delay in [2, 3] {
            let mut cfg = small_config(vec![8]);
            cfg.td3.policy_delay = delay;
            let mut nets =
                DeterministicNets::new(&cfg, &spec, DeterministicOptions::td3(&cfg.td3), &[])
                    .unwrap();
            let buf = filled_buffer(&spec, 32);
            let mut rng = ChaCha8Rng::seed_from_u64(2);
            let snapshot = |nets: &DeterministicNets| {
                (
                    flat(nets.actor.net.vars()),
                    flat(nets.actor.target.vars()),
                    flat(nets.q.iter().flat_map(|q| q.online.vars()).collect()),
                    flat(nets.q.iter().flat_map(|q| q.target.vars()).collect()),
                )
            };
            for step in 1..=2 * delay {
                let before = snapshot(&nets);
                let r = nets
                    .steps(&mut Sampler::Plain(&buf), 1, &[], &mut rng)
                    .unwrap();
                let after = snapshot(&nets);
                let actor_step = step % delay == 0;
                assert_ne!(after.2, before.2, "delay {delay} step {step}: critics");
                assert_eq!(
                    after.0 != before.0,
                    actor_step,
                    "delay {delay} step {step}: actor"
                );
                assert_eq!(
                    after.1 != before.1,
                    actor_step,
                    "delay {delay} step {step}: actor target"
                );
                assert_eq!(
                    after.3 != before.3,
                    actor_step,
                    "delay {delay} step {step}: critic targets"
                );
                // Before the first actor step there is no actor loss to report.
                assert_eq!(r.actor_loss.is_finite(), step >= delay, "step {step}");
            }
        }
    }
}
