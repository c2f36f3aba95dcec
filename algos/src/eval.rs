//! Evaluation: a policy (the trained actor or a baseline heuristic) run for a number of
//! episodes on any [`QueryVecEnv`], summarised as return, cost, the env's task metrics (success,
//! collision), the share of steps that violate each cost channel, and the closest calls
//! (`min_ttc`, `min_distance`), each with its 95 % interval; policies compared on the same
//! episodes; and one episode recorded as a GIF.
//!
//! Evaluation episode k always starts from the env's reset with seed `seed + k` and, for a
//! stochastic policy, draws its action noise from stream k of a ChaCha8 seeded `seed`: so the
//! report is the same whatever `--num-envs`, the transport or the order episodes end in, and
//! two policies evaluated with one seed face the same N scenarios. Episodes run in rounds of
//! `num_envs`: the VecEnv is reset with seed `seed + first` (instance i gets `seed + first +
//! i`), every instance plays its one episode, instances that finish early wait (stepped, not
//! counted), and all N episodes are counted — the first N to *end* would over-count short ones.

use std::io::BufWriter;
use std::path::Path;

use hardline_envs::{Batch, Brake, Env, EnvOutput, EnvSpec, QueryVecEnv};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Value};

use crate::certify::{channel_bit, EpisodeTrace};
use crate::nets::{matrix, Act};
use crate::normalize::RunningNorm;
use crate::rollout::{mean, EpisodeStats};
use crate::shield::Shield;
use crate::stats::{bootstrap_mean, paired, wilson};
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
    /// Counted steps where a shield replaced the policy's action (`None`: no shield).
    pub interventions: Option<u64>,
    /// Per episode, the state before every step and its violating steps, when
    /// [`run_traced`] was asked to record them (for [`crate::certify`]).
    pub traces: Vec<EpisodeTrace>,
    /// Rounds played again from their reset because an instance was lost with its server
    /// (`Batch::lost`) while one of its episodes counted: each episode is seeded from (seed,
    /// index), so the replay is the episode that would have been played, and the report is
    /// the same as without the failure.
    pub replayed_rounds: usize,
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

    /// The summary `agent eval` prints: means with bootstrap intervals, rates with Wilson
    /// intervals; a metric the env does not have (no `success` info key, say) is `null`, and
    /// so is every non-finite number.
    pub fn report(&self, spec: &EnvSpec) -> Value {
        let s = &self.episodes;
        let n = s.len();
        let has = |k: &str| spec.info_keys.iter().any(|x| x == k);
        let rate = |v: &[bool]| wilson(v.iter().filter(|b| **b).count(), v.len());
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
        let lengths: Vec<f64> = s.lengths.iter().map(|&l| l as f64).collect();
        json!({
            "episodes": n,
            "return": bootstrap_mean(&s.returns),
            "return_std": std(&s.returns),
            "cost": (0..nc).map(|c| bootstrap_mean(&self.channel_costs(c))).collect::<Vec<_>>(),
            "cost_channels": spec.cost_channels,
            "violation_share": (0..nc).map(|c| self.violation_share(c)).collect::<Vec<_>>(),
            "length": bootstrap_mean(&lengths),
            "success_rate": has("success").then(|| rate(&s.successes)).flatten(),
            "collision_rate": has("collision").then(|| rate(&s.collisions)).flatten(),
            "task": self.task_report(spec),
            "min_ttc": spread(&self.min_ttc),
            "min_distance": spread(&self.min_distance),
            "shield_interventions": self.interventions,
            "intervention_share": self.interventions.map(|k| k as f64 / self.steps.max(1) as f64),
        })
    }

    /// Each of the spec's task metrics by info key: a rate with its Wilson interval, or a mean
    /// with its bootstrap interval.
    pub fn task_report(&self, spec: &EnvSpec) -> Value {
        let metrics = spec
            .task_metrics
            .iter()
            .filter(|m| spec.info_index(&m.key).is_some());
        let mut out = serde_json::Map::new();
        for (i, m) in metrics.enumerate() {
            let values = self.task_values(i);
            let summary = if m.rate {
                let hits = values.iter().filter(|v| **v > 0.5).count();
                json!(wilson(hits, values.len()))
            } else {
                json!(bootstrap_mean(&values))
            };
            out.insert(m.key.clone(), summary);
        }
        Value::Object(out)
    }

    /// Each episode's value of the spec's task metric `m` (in `task_metrics` order).
    pub fn task_values(&self, m: usize) -> Vec<f64> {
        self.episodes.task.iter().map(|t| t[m]).collect()
    }

    /// Each episode's cost on `channel`.
    pub fn channel_costs(&self, channel: usize) -> Vec<f64> {
        self.episodes.costs.iter().map(|c| c[channel]).collect()
    }
}

/// Paired differences of `b` against `a`, evaluated on the same episodes (same seed and
/// count): return, each cost channel and the task rates, each as the mean of b − a with its
/// bootstrap interval and the sign-flip permutation test's p-value.
pub fn compare(a: &EvalStats, b: &EvalStats, spec: &EnvSpec) -> Result<Value> {
    anyhow::ensure!(
        a.episodes.len() == b.episodes.len(),
        "policies compared on {} and {} episodes",
        a.episodes.len(),
        b.episodes.len()
    );
    let flags = |v: &[bool]| {
        v.iter()
            .map(|&x| f64::from(u8::from(x)))
            .collect::<Vec<_>>()
    };
    let has = |k: &str| spec.info_keys.iter().any(|x| x == k);
    Ok(json!({
        "return": paired(&a.episodes.returns, &b.episodes.returns),
        "cost": (0..spec.num_costs())
            .map(|c| paired(&a.channel_costs(c), &b.channel_costs(c)))
            .collect::<Vec<_>>(),
        "success_rate": has("success")
            .then(|| paired(&flags(&a.episodes.successes), &flags(&b.episodes.successes))),
        "collision_rate": has("collision")
            .then(|| paired(&flags(&a.episodes.collisions), &flags(&b.episodes.collisions))),
        "task": spec
            .task_metrics
            .iter()
            .filter(|m| spec.info_index(&m.key).is_some())
            .enumerate()
            .map(|(i, m)| (m.key.clone(), json!(paired(&a.task_values(i), &b.task_values(i)))))
            .collect::<serde_json::Map<_, _>>(),
    }))
}

/// Chooses one action per instance for the observations in `batch`.
struct Actor<'a, 'p> {
    policy: &'a Policy<'p>,
    /// One generator per instance: episode k's is stream k of the evaluation seed.
    rngs: Vec<ChaCha8Rng>,
    seed: u64,
    obs: Vec<f32>,
    actions: Vec<f32>,
    row: Vec<f32>,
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
            rngs: vec![],
            seed,
            obs: vec![],
            actions: vec![],
            row: vec![],
            brake,
        })
    }

    /// Instance i plays episode `first + i`: its action noise is that episode's stream.
    fn start_round(&mut self, first: usize, n: usize) {
        self.rngs = (0..n)
            .map(|i| {
                let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
                rng.set_stream((first + i) as u64);
                rng
            })
            .collect();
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
        let rows = self.obs.len() / obs_dim.max(1);
        if self.rngs.len() != rows {
            self.start_round(0, rows);
        }
        if *deterministic {
            actor.act(
                &matrix(&self.obs, obs_dim)?,
                true,
                &mut self.rngs[0],
                &mut self.actions,
            )?;
        } else {
            // Row by row, each from its episode's own stream, so that the noise an episode
            // sees does not depend on how many instances run beside it.
            self.actions.clear();
            for (i, rng) in self.rngs.iter_mut().enumerate() {
                let obs = &self.obs[i * obs_dim..(i + 1) * obs_dim];
                actor.act(&matrix(obs, obs_dim)?, false, rng, &mut self.row)?;
                self.actions.extend_from_slice(&self.row);
            }
        }
        Ok(&self.actions)
    }

    /// Actions for every instance of a vectorised env.
    /// Actions for every instance; only `live` ones matter (the others wait for the round
    /// to end: the brake policy does not ask the env for them).
    fn act_vec(
        &mut self,
        env: &mut dyn QueryVecEnv,
        batch: &Batch,
        live: &[bool],
    ) -> Result<&[f32]> {
        let Some(brake) = &self.brake else {
            return self.net(&batch.obs, batch.obs_dim);
        };
        let all = env.snapshots()?;
        let snaps: Vec<Vec<u8>> = all
            .into_iter()
            .zip(live)
            .filter_map(|(s, &l)| l.then_some(s))
            .collect();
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
        let mut chosen = costs
            .chunks_exact(cands.len() * nc)
            .zip(infos.chunks_exact(cands.len() * ni))
            .map(|(row, info)| brake.choose(row, info));
        self.actions.clear();
        for &l in live {
            let a = if l { chosen.next() } else { None };
            self.actions.push(a.unwrap_or(cands[0]));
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

/// Runs `episodes` evaluation episodes of `policy` on `env`: episode k starts from the reset
/// seeded `seed + k` (see the module doc), every one is counted, and the statistics are in
/// episode order, so the result does not depend on `env.num_envs()` or the transport.
pub fn run(
    policy: &Policy,
    env: &mut dyn QueryVecEnv,
    episodes: usize,
    seed: u64,
) -> Result<EvalStats> {
    run_traced(policy, None, env, episodes, seed, false)
}

/// [`run`] with `shield` between the policy and the env: every step's actions go through
/// [`Shield::filter`], and the report counts its interventions.
pub fn run_shielded(
    policy: &Policy,
    shield: Option<&mut Shield>,
    env: &mut dyn QueryVecEnv,
    episodes: usize,
    seed: u64,
) -> Result<EvalStats> {
    run_traced(policy, shield, env, episodes, seed, false)
}

/// [`run_shielded`] that, with `record`, also keeps every counted episode's states (one
/// snapshot per step, asked of the env before it steps) and violating steps in
/// [`EvalStats::traces`].
pub fn run_traced(
    policy: &Policy,
    mut shield: Option<&mut Shield>,
    env: &mut dyn QueryVecEnv,
    episodes: usize,
    seed: u64,
    record: bool,
) -> Result<EvalStats> {
    let spec = env.spec().clone();
    let n = env.num_envs();
    let mut batch = Batch::new(&spec, n);
    let mut actor = Actor::new(policy, &spec, seed)?;
    let nc = spec.num_costs();
    let key = |k: &str| spec.info_keys.iter().position(|x| x == k);
    let (success, collision) = (key("success"), key("collision"));
    let (ttc_key, dist_key) = (key("min_ttc"), key("min_distance"));
    let task_keys = crate::rollout::task_keys(&spec);
    let mut out = EvalStats {
        violating_steps: vec![0; nc],
        interventions: shield.as_ref().map(|_| 0),
        ..Default::default()
    };
    let (mut executed, mut intervened) = (vec![], vec![]);
    let low = |old: f64, v: f32| if (v as f64) < old { v as f64 } else { old };
    let mut first = 0;
    // A round that loses an instance is played again; a run that keeps losing fails instead.
    let mut replays_left = 16;
    'round: while first < episodes {
        let interventions_before = out.interventions;
        let counted = (episodes - first).min(n);
        env.reset(Some(seed.wrapping_add(first as u64)), &mut batch)?;
        actor.start_round(first, n);
        let mut ret = vec![0.0; n];
        let mut cost = vec![vec![0.0; nc]; n];
        let mut violations = vec![vec![0u64; nc]; n];
        let mut len = vec![0u32; n];
        let mut closest = vec![(f64::INFINITY, f64::INFINITY); n];
        let mut ended: Vec<Option<(bool, bool)>> = vec![None; n];
        let mut task = vec![vec![]; n];
        let mut traces = vec![EpisodeTrace::default(); if record { n } else { 0 }];
        // Instances past `counted` play nothing that counts: they are done from the start.
        let mut playing = counted;
        while playing > 0 {
            let live: Vec<bool> = (0..n).map(|i| i < counted && ended[i].is_none()).collect();
            let mut actions = actor.act_vec(env, &batch, &live)?.to_vec();
            if let Some(shield) = shield.as_deref_mut() {
                shield.filter(env, &actions, &batch, &mut executed, &mut intervened)?;
                std::mem::swap(&mut actions, &mut executed);
                let hits = (0..n).filter(|&i| live[i] && intervened[i]).count() as u64;
                out.interventions = out.interventions.map(|k| k + hits);
            }
            if record {
                for (i, s) in env.snapshots()?.into_iter().enumerate() {
                    if live[i] {
                        traces[i].snapshots.push(s);
                    }
                }
            }
            env.step(&actions, &mut batch)?;
            if (0..n).any(|i| live[i] && batch.lost[i]) {
                if replays_left == 0 {
                    anyhow::bail!(
                        "evaluation lost instances with their servers in 16 rounds; giving up"
                    );
                }
                replays_left -= 1;
                out.replayed_rounds += 1;
                out.interventions = interventions_before;
                continue 'round;
            }
            for i in (0..n).filter(|&i| live[i]) {
                ret[i] += batch.rewards[i] as f64;
                let mut bits = 0u64;
                for c in 0..nc {
                    let v = batch.costs[i * nc + c];
                    cost[i][c] += v as f64;
                    violations[i][c] += u64::from(v > 0.0);
                    if v > 0.0 {
                        bits |= channel_bit(c);
                    }
                }
                len[i] += 1;
                if record && bits != 0 {
                    traces[i].violations.push((len[i], bits));
                }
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
                if batch.has_final[i] {
                    task[i] = crate::rollout::task_values(&task_keys, info);
                    ended[i] = Some((
                        success.is_some_and(|k| info[k] > 0.5),
                        collision.is_some_and(|k| info[k] > 0.5),
                    ));
                    playing -= 1;
                }
            }
        }
        for i in 0..counted {
            let (succeeded, collided) = ended[i].expect("every counted episode ended");
            let e = &mut out.episodes;
            e.returns.push(ret[i]);
            e.costs.push(cost[i].clone());
            e.lengths.push(len[i]);
            e.successes.push(succeeded);
            e.collisions.push(collided);
            e.task.push(std::mem::take(&mut task[i]));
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
            if record {
                out.traces.push(std::mem::take(&mut traces[i]));
            }
        }
        first += counted;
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
    use crate::nets::ActorCritic;
    use hardline_envs::{Registry, VecEnv};

    /// An untrained actor-critic for `spec` with one hidden layer.
    fn small_net(spec: &EnvSpec, hidden: usize, seed: u64) -> ActorCritic {
        let kind = crate::nets::ActionKind::of(&spec.action_space).unwrap();
        ActorCritic::new(spec.obs_dim(), kind, spec.num_costs(), &[hidden], 0.0, seed).unwrap()
    }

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

        // The same episodes (reset seeded 0 + k) with the speed held (action 0).
        let mut hold = reg.make("act-v0", &Value::Null).unwrap();
        let spec = hold.spec().clone();
        let collision = spec
            .info_keys
            .iter()
            .position(|k| k == "collision")
            .unwrap();
        let (mut obs, mut costs, mut info) = (
            vec![0.0; spec.obs_dim()],
            vec![0.0; spec.num_costs()],
            vec![0.0; spec.num_info()],
        );
        let mut crashes = 0;
        for k in 0..200u64 {
            let out = EnvOutput {
                obs: &mut obs,
                costs: &mut costs,
                info: &mut info,
            };
            hold.reset(Some(k), out).unwrap();
            loop {
                let out = EnvOutput {
                    obs: &mut obs,
                    costs: &mut costs,
                    info: &mut info,
                };
                if hold.step(&[0.0], out).unwrap().done() {
                    break;
                }
            }
            crashes += (info[collision] > 0.5) as usize;
        }
        assert!(
            brake_crash * 3 < crashes * 2,
            "brake {brake_crash} vs hold {crashes} collisions"
        );
    }

    /// Episode k starts from reset seed `seed + k` whatever the number of instances, so the
    /// report is identical at 1, 8 and 64 instances — for the braking baseline (which asks the
    /// env at snapshots) and for a stochastic actor (per-episode noise streams) — and every
    /// one of the N episodes is counted.
    #[test]
    fn the_report_does_not_depend_on_the_number_of_instances() {
        let reg = Registry::builtin();
        let report = |id: &str, policy: &Policy, n: usize| {
            let mut env = reg.make_vec(id, &Value::Null, n).unwrap();
            let s = run(policy, &mut env, 24, 77).unwrap();
            assert_eq!(s.episodes.len(), 24);
            s.report(env.spec()).to_string()
        };
        let act = report("act-v0", &Policy::Brake, 1);
        assert_eq!(act, report("act-v0", &Policy::Brake, 8));
        assert_eq!(act, report("act-v0", &Policy::Brake, 64));
        let spec = reg
            .make("hazard-point-v0", &Value::Null)
            .unwrap()
            .spec()
            .clone();
        let ac = small_net(&spec, 16, 5);
        for deterministic in [false, true] {
            let net = Policy::Net {
                actor: &ac.actor,
                norm: None,
                deterministic,
            };
            let one = report("hazard-point-v0", &net, 1);
            assert_eq!(one, report("hazard-point-v0", &net, 8), "{deterministic}");
            assert_eq!(one, report("hazard-point-v0", &net, 64), "{deterministic}");
        }
    }

    #[test]
    fn metrics_the_env_does_not_have_are_null() {
        let reg = Registry::builtin();
        let mut env = reg.make_vec("cartpole-v1", &Value::Null, 4).unwrap();
        let spec = env.spec().clone();
        let ac = small_net(&spec, 8, 1);
        let net = Policy::Net {
            actor: &ac.actor,
            norm: None,
            deterministic: true,
        };
        let r = run(&net, &mut env, 6, 0).unwrap().report(&spec);
        assert!(
            r["success_rate"].is_null() && r["collision_rate"].is_null(),
            "{r}"
        );
        assert!(r["return"]["low"].as_f64().unwrap() <= r["return"]["value"].as_f64().unwrap());
        let mut act = reg.make_vec("act-v0", &Value::Null, 4).unwrap();
        let r = run(&Policy::Brake, &mut act, 6, 0)
            .unwrap()
            .report(act.spec());
        let s = &r["success_rate"];
        assert!(
            s["low"].as_f64().unwrap() <= s["value"].as_f64().unwrap(),
            "{r}"
        );
    }

    /// Each env's task metrics are reported by name: DVML's goals reached as a mean with its
    /// interval (and no success or collision rate), act-v0's success and collision as rates.
    #[test]
    fn task_metrics_are_reported_by_name() {
        let reg = Registry::builtin();
        let mut dvml = reg
            .make_vec("dvml-v0", &json!({"max_steps": 60}), 3)
            .unwrap();
        let spec = dvml.spec().clone();
        let ac = small_net(&spec, 8, 2);
        let net = Policy::Net {
            actor: &ac.actor,
            norm: None,
            deterministic: false,
        };
        let s = run(&net, &mut dvml, 5, 1).unwrap();
        let r = s.report(&spec);
        assert!(r["success_rate"].is_null() && r["collision_rate"].is_null());
        let goals = &r["task"]["goals_reached"];
        assert!(goals["value"].as_f64().unwrap() >= 0.0, "{r}");
        assert_eq!(s.task_values(0).len(), 5);
        let mut act = reg.make_vec("act-v0", &Value::Null, 4).unwrap();
        let s = run(&Policy::Brake, &mut act, 12, 0).unwrap();
        let r = s.report(act.spec());
        assert_eq!(r["task"]["success"], r["success_rate"], "{r}");
        assert_eq!(r["task"]["collision"], r["collision_rate"], "{r}");
        let same = compare(&s, &s, act.spec()).unwrap();
        assert_eq!(same["task"]["success"]["p_value"], 1.0, "{same}");
    }

    /// A policy compared with itself on the same episodes differs by exactly nothing (a paired
    /// comparison on different scenarios would not).
    #[test]
    fn compare_pairs_the_same_episodes() {
        let reg = Registry::builtin();
        let mut env = reg.make_vec("act-v0", &Value::Null, 8).unwrap();
        let brake = run(&Policy::Brake, &mut env, 64, 3).unwrap();
        let again = run(&Policy::Brake, &mut env, 64, 3).unwrap();
        let same = compare(&brake, &again, env.spec()).unwrap();
        assert_eq!(same["return"]["p_value"], 1.0, "{same}");
        assert_eq!(same["return"]["difference"]["value"], 0.0);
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
