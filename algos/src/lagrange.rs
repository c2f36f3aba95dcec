//! Lagrange-multiplier updates: the gradient (Adam) form of PPO-Lag and the PID form, one per
//! constrained channel ([`ChannelMultipliers`]), and the off-policy Lagrangians' schedule of
//! them ([`OffPolicyMultipliers`]).

use std::collections::VecDeque;

/// How [`Lagrange`] descends `loss = −λ·(Ĵ_C − d)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LagrangeOptimizer {
    /// OmniSafe's choice: λ moves by about ±lr per update whatever the size of the violation,
    /// and its momentum keeps it falling for a while after the cost crosses the limit.
    Adam,
    /// Plain gradient ascent, λ += lr·(Ĵ_C − d): proportional to the violation and turning
    /// the moment it changes sign.
    Sgd,
}

/// OmniSafe `common/lagrange.py`: λ is a parameter trained by Adam (or SGD) on
/// `loss = −λ·(Ĵ_C − d)`, then clamped to [0, upper].
#[derive(Debug, Clone)]
pub struct Lagrange {
    pub lambda: f64,
    pub cost_limit: f64,
    pub lr: f64,
    pub upper: f64,
    pub optimizer: LagrangeOptimizer,
    m: f64,
    v: f64,
    t: i32,
}

impl Lagrange {
    /// OmniSafe defaults: λ_init 0.001, lr 0.035.
    pub fn new(cost_limit: f64, init: f64, lr: f64) -> Self {
        Self {
            lambda: init,
            cost_limit,
            lr,
            upper: f64::INFINITY,
            optimizer: LagrangeOptimizer::Adam,
            m: 0.0,
            v: 0.0,
            t: 0,
        }
    }

    /// One Adam step (β = 0.9, 0.999, ε = 1e-8; or one SGD step) from the mean episode
    /// cost; returns λ.
    pub fn update(&mut self, episode_cost: f64) -> f64 {
        let grad = -(episode_cost - self.cost_limit);
        if self.optimizer == LagrangeOptimizer::Sgd {
            self.lambda = (self.lambda - self.lr * grad).clamp(0.0, self.upper);
            return self.lambda;
        }
        self.t += 1;
        self.m = 0.9 * self.m + 0.1 * grad;
        self.v = 0.999 * self.v + 0.001 * grad * grad;
        let m_hat = self.m / (1.0 - 0.9f64.powi(self.t));
        let v_hat = self.v / (1.0 - 0.999f64.powi(self.t));
        self.lambda -= self.lr * m_hat / (v_hat.sqrt() + 1e-8);
        self.lambda = self.lambda.clamp(0.0, self.upper);
        self.lambda
    }
}

/// PID Lagrangian (Stooke et al. 2020; OmniSafe `pid_lagrange.py` ≡ rlpyt `cppo_pid.py`).
#[derive(Debug, Clone)]
pub struct PidLagrange {
    pub kp: f64,
    pub ki: f64,
    pub kd: f64,
    pub cost_limit: f64,
    pub p_ema_alpha: f64,
    pub d_ema_alpha: f64,
    pub penalty_max: f64,
    pub lambda: f64,
    integral: f64,
    p_ema: f64,
    d_ema: f64,
    d_hist: VecDeque<f64>,
    d_delay: usize,
}

impl PidLagrange {
    /// OmniSafe CPPOPID defaults: Kp 0.1, Ki 0.01, Kd 0.01, delay 10, EMAs 0.95, max 100.
    pub fn new(cost_limit: f64, kp: f64, ki: f64, kd: f64, init: f64) -> Self {
        let d_delay = 10;
        Self {
            kp,
            ki,
            kd,
            cost_limit,
            p_ema_alpha: 0.95,
            d_ema_alpha: 0.95,
            penalty_max: 100.0,
            lambda: init,
            integral: init,
            p_ema: 0.0,
            d_ema: 0.0,
            d_hist: VecDeque::from(vec![0.0; d_delay]),
            d_delay,
        }
    }

    /// One controller step from the mean episode cost; returns λ.
    pub fn update(&mut self, episode_cost: f64) -> f64 {
        let delta = episode_cost - self.cost_limit;
        self.integral = (self.integral + self.ki * delta).max(0.0);
        let a_p = self.p_ema_alpha;
        let a_d = self.d_ema_alpha;
        self.p_ema = a_p * self.p_ema + (1.0 - a_p) * delta;
        self.d_ema = a_d * self.d_ema + (1.0 - a_d) * episode_cost;
        let derivative = (self.d_ema - self.d_hist[0]).max(0.0);
        let pid = self.kp * self.p_ema + self.integral + self.kd * derivative;
        self.lambda = pid.clamp(0.0, self.penalty_max);
        self.d_hist.push_back(self.d_ema);
        while self.d_hist.len() > self.d_delay {
            self.d_hist.pop_front();
        }
        self.lambda
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lagrange_rises_under_violation_falls_when_safe_and_stays_non_negative() {
        let mut l = Lagrange::new(25.0, 0.001, 0.035);
        for _ in 0..20 {
            l.update(50.0);
        }
        assert!(l.lambda > 0.5, "{}", l.lambda);
        for _ in 0..200 {
            l.update(0.0);
        }
        assert_eq!(l.lambda, 0.0);
    }

    /// A lagged plant: the cost moves 10 % of the way per update towards 20·e^{−λ} (the policy
    /// responds to λ with a delay), observed with deterministic noise; d = 5, so λ* = ln 4.
    /// Starts safe at J = 0, as a fresh policy does. Returns (final J, overshoot of J above d).
    fn settle(pid: &mut dyn FnMut(f64) -> f64) -> (f64, f64) {
        let (mut j, mut peak) = (0.0f64, 0.0f64);
        for k in 0..300 {
            let lambda = pid(j + 0.3 * ((k as f64) * 1.7).sin());
            j += 0.1 * (20.0 * (-lambda).exp() - j);
            peak = peak.max(j);
        }
        (j, peak - 5.0)
    }

    /// After a long safe stretch, Adam's momentum keeps λ at its floor for several updates of
    /// violation; SGD turns on the first one, by lr × the violation.
    #[test]
    fn sgd_reacts_to_a_violation_at_once_where_adam_lags() {
        let run = |optimizer| {
            let mut l = Lagrange::new(2.0, 0.3, 0.05);
            l.optimizer = optimizer;
            for _ in 0..30 {
                l.update(0.0);
            }
            assert_eq!(l.lambda, 0.0);
            (0..5).map(|_| l.update(3.0)).collect::<Vec<_>>()
        };
        let sgd = run(LagrangeOptimizer::Sgd);
        for (k, lambda) in sgd.iter().enumerate() {
            assert!((lambda - 0.05 * (k + 1) as f64).abs() < 1e-12, "{sgd:?}");
        }
        let adam = run(LagrangeOptimizer::Adam);
        assert!(adam[..3].iter().all(|&l| l == 0.0), "{adam:?}");
    }

    /// λ holds through the warm-up epochs, then follows the mean of the last `window`
    /// episodes only: here the old expensive episodes have left the window, so λ falls.
    #[test]
    fn off_policy_multipliers_wait_for_the_warm_up_and_read_the_last_window() {
        let spec = hardline_envs::Registry::builtin()
            .make("hazard-point-v0", &serde_json::Value::Null)
            .unwrap()
            .spec()
            .clone();
        let constraints = crate::constraint::Constraints::resolve(
            &[crate::constraint::Constraint::on_channel(0, 2.0)],
            &spec,
        )
        .unwrap();
        let cfg = crate::config::OffPolicyLagConfig {
            lambda_init: 0.5,
            lambda_lr: 0.1,
            optimizer: LagrangeOptimizer::Sgd,
            warmup_epochs: 1,
            window: 3,
        };
        let mut m = OffPolicyMultipliers::new(&constraints, &cfg);
        let episodes = |costs: &[f64]| crate::rollout::EpisodeStats {
            returns: vec![0.0; costs.len()],
            costs: costs.iter().map(|&c| vec![c]).collect(),
            lengths: vec![1; costs.len()],
            successes: vec![false; costs.len()],
            collisions: vec![false; costs.len()],
            ..Default::default()
        };
        for epoch in 0..=1 {
            m.update(&episodes(&[10.0, 10.0]), epoch);
            assert_eq!(m.values(), [0.5], "epoch {epoch} is in the warm-up");
        }
        // Window: 10, 10, 1 → mean 7, violation 5: λ = 0.5 + 0.1·5.
        m.update(&episodes(&[1.0]), 2);
        assert!((m.values()[0] - 1.0).abs() < 1e-12, "{:?}", m.values());
        // Window: 1, 0, 0 → mean 1/3 < 2: λ falls by 0.1·(5/3).
        m.update(&episodes(&[0.0, 0.0]), 2);
        assert!((m.values()[0] - (1.0 - 0.1 * 5.0 / 3.0)).abs() < 1e-12);
        // No new episode: λ steps again from the same window (OmniSafe reads the logger's).
        m.update(&episodes(&[]), 3);
        assert!((m.values()[0] - (1.0 - 0.2 * 5.0 / 3.0)).abs() < 1e-12);
    }

    #[test]
    fn pid_settles_with_less_cost_overshoot_than_pure_integral() {
        let mut pid = PidLagrange::new(5.0, 0.1, 0.01, 0.01, 0.0);
        let (j_pid, over_pid) = settle(&mut |j| pid.update(j));
        let mut int = PidLagrange::new(5.0, 0.0, 0.01, 0.0, 0.0);
        let (j_int, over_int) = settle(&mut |j| int.update(j));
        assert!((j_pid - 5.0).abs() < 1.0, "J_C = {j_pid}");
        assert!((j_int - 5.0).abs() < 1.0, "J_C = {j_int}");
        // Measured: 6.48 vs 7.17.
        assert!(
            over_pid < over_int - 0.3,
            "PID overshoot {over_pid} vs integral {over_int}"
        );
        assert!(pid.lambda >= 0.0);
    }
}

/// A multiplier stepped from the mean episode cost of its channel.
pub trait Multiplier {
    fn update(&mut self, episode_cost: f64) -> f64;
    fn value(&self) -> f64;
}

impl Multiplier for Lagrange {
    fn update(&mut self, episode_cost: f64) -> f64 {
        Lagrange::update(self, episode_cost)
    }
    fn value(&self) -> f64 {
        self.lambda
    }
}

impl Multiplier for PidLagrange {
    fn update(&mut self, episode_cost: f64) -> f64 {
        PidLagrange::update(self, episode_cost)
    }
    fn value(&self) -> f64 {
        self.lambda
    }
}

/// One multiplier per constrained channel, as the Lagrangian methods keep them.
#[derive(Debug, Clone)]
pub struct ChannelMultipliers<M>(Vec<(usize, M)>);

impl<M: Multiplier> ChannelMultipliers<M> {
    /// A multiplier for each constraint, made by `make` from its limit.
    pub fn new(constraints: &crate::constraint::Constraints, make: impl Fn(f64) -> M) -> Self {
        Self(
            constraints
                .iter()
                .map(|c| (c.index, make(c.limit)))
                .collect(),
        )
    }

    /// Steps every multiplier from its channel's mean cost over the episodes that ended; a
    /// channel with no ended episode keeps its λ.
    pub fn update(&mut self, episodes: &crate::rollout::EpisodeStats) {
        self.update_from(|c| episodes.mean_cost(c));
    }

    /// Steps every multiplier from `cost(channel)`; a channel whose cost is `None` keeps its λ.
    pub fn update_from(&mut self, cost: impl Fn(usize) -> Option<f64>) {
        for (c, m) in &mut self.0 {
            if let Some(cost) = cost(*c) {
                m.update(cost);
            }
        }
    }

    /// `(channel, λ)` pairs, as the combined advantage takes them.
    pub fn lambdas(&self) -> Vec<(usize, f64)> {
        self.0.iter().map(|(c, m)| (*c, m.value())).collect()
    }

    /// λ per constraint, in order.
    pub fn values(&self) -> Vec<f64> {
        self.0.iter().map(|(_, m)| m.value()).collect()
    }
}

/// The cost vectors of the last `window` episodes that ended (OmniSafe's `Metrics/EpCost`
/// logger window, `window_lens`).
#[derive(Debug, Clone)]
pub struct RecentEpisodeCosts {
    window: usize,
    costs: VecDeque<Vec<f64>>,
}

impl RecentEpisodeCosts {
    pub fn new(window: usize) -> Self {
        Self {
            window,
            costs: VecDeque::new(),
        }
    }

    /// Adds the episodes that ended, dropping the oldest beyond the window.
    pub fn extend(&mut self, episodes: &crate::rollout::EpisodeStats) {
        for ep in &episodes.costs {
            self.costs.push_back(ep.clone());
            if self.costs.len() > self.window {
                self.costs.pop_front();
            }
        }
    }

    /// The mean cost of `channel` over the window; `None` before any episode ended.
    pub fn mean(&self, channel: usize) -> Option<f64> {
        (!self.costs.is_empty())
            .then(|| self.costs.iter().map(|ep| ep[channel]).sum::<f64>() / self.costs.len() as f64)
    }
}

/// The multipliers of the off-policy Lagrangians (OmniSafe `sac_lag.py`, `ddpg_lag.py`,
/// `td3_lag.py`): a [`Lagrange`] λ_c per constrained channel, stepped at every update from the
/// mean cost of the last `window` episodes once more than `warmup_epochs` epochs have passed
/// (OmniSafe: `if self._epoch > warmup_epochs`). `docs/algorithms.md` §SAC-Lag and §DDPG-Lag.
#[derive(Debug, Clone)]
pub struct OffPolicyMultipliers {
    multipliers: ChannelMultipliers<Lagrange>,
    recent: RecentEpisodeCosts,
    warmup_epochs: usize,
}

impl OffPolicyMultipliers {
    pub fn new(
        constraints: &crate::constraint::Constraints,
        cfg: &crate::config::OffPolicyLagConfig,
    ) -> Self {
        Self {
            multipliers: ChannelMultipliers::new(constraints, |limit| {
                let mut m = Lagrange::new(limit, cfg.lambda_init, cfg.lambda_lr);
                m.optimizer = cfg.optimizer;
                m
            }),
            recent: RecentEpisodeCosts::new(cfg.window),
            warmup_epochs: cfg.warmup_epochs,
        }
    }

    /// Takes in the episodes that ended since the last update and, past the warm-up, steps
    /// every λ from its channel's windowed mean cost.
    pub fn update(&mut self, episodes: &crate::rollout::EpisodeStats, epoch: usize) {
        self.recent.extend(episodes);
        if epoch > self.warmup_epochs {
            let recent = &self.recent;
            self.multipliers.update_from(|c| recent.mean(c));
        }
    }

    /// λ per constraint, in order.
    pub fn values(&self) -> Vec<f64> {
        self.multipliers.values()
    }
}
