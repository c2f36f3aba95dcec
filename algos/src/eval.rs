//! Evaluation: a policy (the trained actor or a baseline heuristic) run for a number of
//! episodes on any [`QueryVecEnv`], summarised as return, cost, success and collision rates, the
//! share of steps that violate each cost channel, and the closest calls (`min_ttc`,
//! `min_distance`); and one episode recorded as a GIF.

use std::io::BufWriter;
use std::path::Path;

use hardline_envs::{Batch, Brake, Env, EnvOutput, EnvSpec, QueryVecEnv};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Value};

use crate::nets::{matrix, Act};
use crate::normalize::RunningNorm;
use crate::rollout::{mean, EpisodeStats};
use crate::Result;

/// What chooses the actions.
pub enum Policy<'a> {
    /// The trained actor, seeing observations through the run's normaliser.
    Net {
        actor: &'a dyn Act,
        norm: Option<&'a RunningNorm>,
        deterministic: bool,
    },
    /// The braking baseline ([`Brake`]), asking the env itself at each instance's snapshot.
    Brake,
}

impl Policy<'_> {
    pub fn name(&self) -> &'static str {
        match self {
            Policy::Net { .. } => "net",
            Policy::Brake => "brake",
        }
    }
}

/// Episode statistics of an evaluation.
#[derive(Debug, Clone, Default)]
pub struct EvalStats {
    pub episodes: EpisodeStats,
    /// Per episode, the smallest `min_ttc` / `min_distance` info value seen (empty when the
    /// env reports no such key; ∞ when no car ever came into range).
    pub min_ttc: Vec<f64>,
    pub min_distance: Vec<f64>,
    /// Steps with a positive cost, per channel, over the counted episodes.
    pub violating_steps: Vec<u64>,
    pub steps: u64,
}

/// The `q`-quantile (nearest rank) of `x`; ∞ sorts last.
pub fn quantile(x: &[f64], q: f64) -> Option<f64> {
    let mut v = x.to_vec();
    v.sort_by(f64::total_cmp);
    (!v.is_empty()).then(|| v[((v.len() - 1) as f64 * q).round() as usize])
}

impl EvalStats {
    /// Share of steps with a positive cost on `channel`.
    pub fn violation_share(&self, channel: usize) -> f64 {
        self.violating_steps[channel] as f64 / self.steps.max(1) as f64
    }

    /// The summary `agent eval` prints (non-finite numbers become `null`).
    pub fn report(&self, spec: &EnvSpec) -> Value {
        let s = &self.episodes;
        let rate = |v: &[bool]| v.iter().filter(|b| **b).count() as f64 / v.len().max(1) as f64;
        let std = |x: &[f64]| {
            let m = mean(x).unwrap_or(0.0);
            (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / x.len().max(1) as f64).sqrt()
        };
        let spread = |x: &[f64]| {
            (!x.is_empty()).then(|| {
                json!({
                    "min": quantile(x, 0.0),
                    "p5": quantile(x, 0.05),
                    "p50": quantile(x, 0.5),
                    "mean_finite": mean(&x.iter().copied().filter(|v| v.is_finite()).collect::<Vec<_>>()),
                })
            })
        };
        let nc = spec.num_costs();
        json!({
            "episodes": s.len(),
            "return": s.mean_return(),
            "return_std": std(&s.returns),
            "cost": (0..nc).map(|c| s.mean_cost(c)).collect::<Vec<_>>(),
            "cost_channels": spec.cost_channels,
            "violation_share": (0..nc).map(|c| self.violation_share(c)).collect::<Vec<_>>(),
            "length": mean(&s.lengths.iter().map(|&l| l as f64).collect::<Vec<_>>()),
            "success_rate": rate(&s.successes),
            "collision_rate": rate(&s.collisions),
            "min_ttc": spread(&self.min_ttc),
            "min_distance": spread(&self.min_distance),
        })
    }
}

/// Chooses one action per instance for the observations in `batch`.
struct Actor<'a, 'p> {
    policy: &'a Policy<'p>,
    rng: ChaCha8Rng,
    obs: Vec<f32>,
    actions: Vec<f32>,
    brake: Option<Brake>,
}

impl<'a, 'p> Actor<'a, 'p> {
    fn new(policy: &'a Policy<'p>, spec: &EnvSpec, seed: u64) -> Result<Self> {
        let brake = match policy {
            Policy::Brake => Some(Brake::new(spec)?),
            Policy::Net { .. } => None,
        };
        Ok(Self {
            policy,
            rng: ChaCha8Rng::seed_from_u64(seed),
            obs: vec![],
            actions: vec![],
            brake,
        })
    }

    /// The trained actor's actions for observation rows.
    fn net(&mut self, raw: &[f32], obs_dim: usize) -> Result<&[f32]> {
        let Policy::Net {
            actor,
            norm,
            deterministic,
        } = self.policy
        else {
            unreachable!("net() on a heuristic")
        };
        self.obs.clear();
        self.obs.extend_from_slice(raw);
        if let Some(norm) = norm {
            norm.apply(&mut self.obs);
        }
        actor.act(
            &matrix(&self.obs, obs_dim)?,
            *deterministic,
            &mut self.rng,
            &mut self.actions,
        )?;
        Ok(&self.actions)
    }

    /// Actions for every instance of a vectorised env.
    fn act_vec(&mut self, env: &mut dyn QueryVecEnv, batch: &Batch) -> Result<&[f32]> {
        let Some(brake) = &self.brake else {
            return self.net(&batch.obs, batch.obs_dim);
        };
        let snaps = env.snapshots()?;
        let (nc, ni) = (batch.num_costs, batch.num_info);
        let cands = brake.candidates();
        let pairs: Vec<Vec<u8>> = snaps
            .iter()
            .flat_map(|s| std::iter::repeat_n(s.clone(), cands.len()))
            .collect();
        let acts: Vec<f32> = (0..snaps.len()).flat_map(|_| *cands).collect();
        let mut costs = vec![0.0; pairs.len() * nc];
        let mut infos = vec![0.0; pairs.len() * ni];
        env.cost_at_many(&pairs, &acts, &mut costs, &mut infos)?;
        self.actions.clear();
        for (row, info) in costs
            .chunks_exact(cands.len() * nc)
            .zip(infos.chunks_exact(cands.len() * ni))
        {
            self.actions.push(brake.choose(row, info));
        }
        Ok(&self.actions)
    }

    /// The action for a single env.
    fn act_one(&mut self, env: &mut dyn Env, obs: &[f32]) -> Result<&[f32]> {
        let Some(brake) = &self.brake else {
            return self.net(obs, obs.len());
        };
        let a = brake.act(env)?;
        self.actions.clear();
        self.actions.push(a);
        Ok(&self.actions)
    }
}

/// Runs `episodes` episodes of `policy` on `env` (every instance in parallel, instance i
/// seeded `seed + i`) and returns their statistics. The first `episodes` to end are counted.
pub fn run(
    policy: &Policy,
    env: &mut dyn QueryVecEnv,
    episodes: usize,
    seed: u64,
) -> Result<EvalStats> {
    let spec = env.spec().clone();
    let n = env.num_envs();
    let mut batch = Batch::new(&spec, n);
    env.reset(Some(seed), &mut batch)?;
    let mut actor = Actor::new(policy, &spec, seed)?;
    let nc = spec.num_costs();
    let key = |k: &str| spec.info_keys.iter().position(|x| x == k);
    let (success, collision) = (key("success"), key("collision"));
    let (ttc_key, dist_key) = (key("min_ttc"), key("min_distance"));
    let mut out = EvalStats {
        violating_steps: vec![0; nc],
        ..Default::default()
    };
    let mut ret = vec![0.0; n];
    let mut cost = vec![vec![0.0; nc]; n];
    let mut violations = vec![vec![0u64; nc]; n];
    let mut len = vec![0u32; n];
    let mut closest = vec![(f64::INFINITY, f64::INFINITY); n];
    let low = |old: f64, v: f32| if (v as f64) < old { v as f64 } else { old };
    while out.episodes.len() < episodes {
        let actions = actor.act_vec(env, &batch)?.to_vec();
        env.step(&actions, &mut batch)?;
        for i in 0..n {
            ret[i] += batch.rewards[i] as f64;
            for c in 0..nc {
                let v = batch.costs[i * nc + c];
                cost[i][c] += v as f64;
                violations[i][c] += u64::from(v > 0.0);
            }
            len[i] += 1;
            let info = if batch.has_final[i] {
                batch.final_info_row(i)
            } else {
                batch.info_row(i)
            };
            if let Some(k) = ttc_key {
                closest[i].0 = low(closest[i].0, info[k]);
            }
            if let Some(k) = dist_key {
                closest[i].1 = low(closest[i].1, info[k]);
            }
            if !batch.has_final[i] {
                continue;
            }
            if out.episodes.len() < episodes {
                let e = &mut out.episodes;
                e.returns.push(ret[i]);
                e.costs.push(cost[i].clone());
                e.lengths.push(len[i]);
                e.successes.push(success.is_some_and(|k| info[k] > 0.5));
                e.collisions.push(collision.is_some_and(|k| info[k] > 0.5));
                if ttc_key.is_some() {
                    out.min_ttc.push(closest[i].0);
                }
                if dist_key.is_some() {
                    out.min_distance.push(closest[i].1);
                }
                for (total, v) in out.violating_steps.iter_mut().zip(&violations[i]) {
                    *total += v;
                }
                out.steps += len[i] as u64;
            }
            (ret[i], len[i], closest[i]) = (0.0, 0, (f64::INFINITY, f64::INFINITY));
            cost[i].fill(0.0);
            violations[i].fill(0);
        }
    }
    Ok(out)
}

/// Plays one episode of `policy` on `env` from `seed` (at most `max_steps` steps) and writes
/// it to `path` as a looping GIF, one frame per step at `fps`. Returns the number of steps.
pub fn record_gif(
    policy: &Policy,
    env: &mut dyn Env,
    seed: u64,
    path: &Path,
    (width, height): (u16, u16),
    fps: u16,
    max_steps: usize,
) -> Result<usize> {
    let spec = env.spec().clone();
    let (mut obs, mut costs, mut info) = (
        vec![0.0; spec.obs_dim()],
        vec![0.0; spec.num_costs()],
        vec![0.0; spec.num_info()],
    );
    env.reset(
        Some(seed),
        EnvOutput {
            obs: &mut obs,
            costs: &mut costs,
            info: &mut info,
        },
    )?;
    let file = std::fs::File::create(path)?;
    let mut gif = gif::Encoder::new(BufWriter::new(file), width, height, &[])?;
    gif.set_repeat(gif::Repeat::Infinite)?;
    let delay = (100 / fps.max(1)).max(2);
    let mut frame = |env: &dyn Env| -> Result<()> {
        let mut image = env.render(width as u32, height as u32)?;
        let mut f = gif::Frame::from_rgba_speed(width, height, &mut image.rgba, 10);
        f.delay = delay;
        gif.write_frame(&f)?;
        Ok(())
    };
    frame(env)?;
    let mut actor = Actor::new(policy, &spec, seed)?;
    let mut steps = 0;
    while steps < max_steps {
        let action = actor.act_one(env, &obs)?.to_vec();
        let r = env.step(
            &action,
            EnvOutput {
                obs: &mut obs,
                costs: &mut costs,
                info: &mut info,
            },
        )?;
        steps += 1;
        frame(env)?;
        if r.terminated || r.truncated {
            break;
        }
    }
    Ok(steps)
}

#[cfg(test)]
mod tests {
    use super::*;
    use hardline_envs::{Registry, VecEnv};

    #[test]
    fn quantiles_put_infinity_last() {
        let x = [3.0, f64::INFINITY, 1.0, 2.0];
        assert_eq!(quantile(&x, 0.0), Some(1.0));
        assert_eq!(quantile(&x, 1.0), Some(f64::INFINITY));
        assert_eq!(quantile(&[], 0.5), None);
    }

    /// The braking heuristic on act-v0 collides less than holding the speed, and the
    /// statistics agree with themselves: violation shares within [0, 1], a recorded min_ttc
    /// per episode, min_ttc 0 on every collision (the cars overlap).
    #[test]
    fn brake_beats_holding_on_act_and_the_report_is_consistent() {
        let reg = Registry::builtin();
        let mut env = reg.make_vec("act-v0", &Value::Null, 8).unwrap();
        let s = run(&Policy::Brake, &mut env, 200, 0).unwrap();
        assert_eq!(s.episodes.len(), 200);
        assert_eq!(s.min_ttc.len(), 200);
        let brake_crash = s.episodes.collisions.iter().filter(|c| **c).count();
        for (k, crashed) in s.episodes.collisions.iter().enumerate() {
            if *crashed {
                assert_eq!(s.min_ttc[k], 0.0, "episode {k}");
            }
        }
        let share = s.violation_share(0);
        assert!((0.0..=1.0).contains(&share));
        let report = s.report(env.spec());
        assert_eq!(report["episodes"], 200);

        // The same seeds with the speed held (action 0).
        let mut hold = reg.make_vec("act-v0", &Value::Null, 8).unwrap();
        let mut batch = Batch::new(hold.spec(), 8);
        hold.reset(Some(0), &mut batch).unwrap();
        let (mut crashes, mut ended) = (0, 0);
        let collision = hold
            .spec()
            .info_keys
            .iter()
            .position(|k| k == "collision")
            .unwrap();
        while ended < 200 {
            hold.step(&[0.0; 8], &mut batch).unwrap();
            for i in 0..8 {
                if batch.has_final[i] && ended < 200 {
                    ended += 1;
                    crashes += (batch.final_info_row(i)[collision] > 0.5) as usize;
                }
            }
        }
        assert!(
            brake_crash * 3 < crashes * 2,
            "brake {brake_crash} vs hold {crashes} collisions"
        );
    }

    #[test]
    fn the_gif_has_a_frame_per_step_plus_the_start() {
        let reg = Registry::builtin();
        let mut env = reg.make("act-v0", &Value::Null).unwrap();
        let dir = std::env::temp_dir().join(format!("hardline-gif-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("episode.gif");
        let steps = record_gif(&Policy::Brake, env.as_mut(), 3, &path, (96, 64), 5, 400).unwrap();
        assert!(steps >= 1);
        let mut decoder = gif::DecodeOptions::new()
            .read_info(std::fs::File::open(&path).unwrap())
            .unwrap();
        let mut frames = 0;
        while let Some(f) = decoder.read_next_frame().unwrap() {
            assert_eq!((f.width, f.height), (96, 64));
            frames += 1;
        }
        assert_eq!(frames, steps + 1);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
