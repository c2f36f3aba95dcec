//! Proving what was unavoidable: for a violation at step t of an episode, search the env's
//! action sequences from the episode's first state for one that keeps the shielded channels at
//! zero on every step up to t (or ends the episode cleanly before it). Found: the violation was
//! *avoidable*, and the sequence says how. The whole tree searched (over the discretised
//! actions) without one: *unavoidable*. Out of time first: *unknown*.
//!
//! The search is a depth-first branch and bound through [`QueryVecEnv::rollout_at`] from the
//! start snapshot: a node is an action prefix; one rollout of every one-action extension (K
//! candidates × the prefix length + 1 steps) tells which children are still clean, and only
//! those are expanded (a prefix that violated anywhere is cut with its whole subtree). It needs
//! nothing but the protocol, so it certifies episodes of a remote env-server as well.

use std::time::{Duration, Instant};

use hardline_envs::{QueryVecEnv, RolloutOutcome, RolloutPlan, Space};
use serde::Serialize;

use crate::Result;

/// What the search concluded about one violation.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// A clean sequence exists: its actions, one row per step.
    Avoidable(Vec<Vec<f32>>),
    /// No sequence over the discretised actions avoids it.
    Unavoidable,
    /// The time budget ran out first.
    Unknown,
}

/// The search's discretisation of an action space: every index of a Discrete space; for a
/// Box, `per_axis` evenly spaced values per dimension (bounds included), their product.
pub fn discretise(space: &Space, per_axis: usize) -> Result<Vec<Vec<f32>>> {
    match space {
        Space::Discrete { n } => Ok((0..*n).map(|i| vec![i as f32]).collect()),
        Space::Box(b) => {
            anyhow::ensure!(per_axis >= 2, "certify needs ≥ 2 values per axis");
            anyhow::ensure!(
                b.low.iter().chain(&b.high).all(|x| x.is_finite()),
                "certify needs a bounded action box"
            );
            let total = per_axis
                .checked_pow(b.low.len() as u32)
                .filter(|&t| t <= 4096)
                .ok_or_else(|| anyhow::anyhow!("certify: more than 4096 discrete actions"))?;
            Ok((0..total)
                .map(|mut k| {
                    (0..b.low.len())
                        .map(|j| {
                            let i = k % per_axis;
                            k /= per_axis;
                            b.low[j] + (b.high[j] - b.low[j]) * i as f32 / (per_axis - 1) as f32
                        })
                        .collect()
                })
                .collect())
        }
        other => anyhow::bail!("certify cannot discretise {other:?}"),
    }
}

/// Is a violation at step `t` (1-based: the t-th step of the episode) avoidable from
/// `start` (the episode's first state)? `channels` are the shielded ones, `actions` the
/// discretised action set, tried in this order at every depth.
pub fn certify(
    env: &mut dyn QueryVecEnv,
    start: &[u8],
    t: usize,
    channels: &[usize],
    actions: &[Vec<f32>],
    budget: Duration,
) -> Result<Verdict> {
    anyhow::ensure!(
        t >= 1 && !actions.is_empty(),
        "certify needs t ≥ 1 and actions"
    );
    let deadline = Instant::now() + budget;
    let a = actions[0].len();
    let k = actions.len();
    let mut out = RolloutOutcome::default();
    // The stack holds prefixes (as indices into `actions`) whose every step was clean.
    let mut stack: Vec<Vec<usize>> = vec![vec![]];
    let mut plan_actions = Vec::new();
    while let Some(prefix) = stack.pop() {
        if Instant::now() >= deadline {
            return Ok(Verdict::Unknown);
        }
        let h = prefix.len() + 1;
        plan_actions.clear();
        for child in 0..k {
            for &p in &prefix {
                plan_actions.extend_from_slice(&actions[p]);
            }
            plan_actions.extend_from_slice(&actions[child]);
        }
        debug_assert_eq!(plan_actions.len(), k * h * a);
        env.rollout_at(
            start,
            &RolloutPlan {
                actions: &plan_actions,
                candidates: k,
                horizon: h,
                backup: None,
                include_backup: false,
            },
            &mut out,
        )?;
        // Children pushed in reverse so that the first action is tried first.
        for child in (0..k).rev() {
            let len = out.lengths[child] as usize;
            let clean = out.total_cost(child, Some(channels)) <= 0.0;
            if !clean {
                continue;
            }
            let mut seq = prefix.clone();
            seq.push(child);
            // Clean through step t, or an episode that ended cleanly before it.
            if h >= t || len < h {
                return Ok(Verdict::Avoidable(
                    seq[..len.min(h)]
                        .iter()
                        .map(|&i| actions[i].clone())
                        .collect(),
                ));
            }
            stack.push(seq);
        }
    }
    Ok(Verdict::Unavoidable)
}

/// How the violations of a set of episodes were classified.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Certificate {
    pub violations: usize,
    pub avoidable: usize,
    pub unavoidable: usize,
    pub unknown: usize,
}

/// One evaluation episode as the certifier needs it: the state before every step, and the
/// steps (1-based) with a positive cost with a bit per channel (channels ≥ 64 share bit 63).
#[derive(Debug, Clone, Default)]
pub struct EpisodeTrace {
    pub snapshots: Vec<Vec<u8>>,
    pub violations: Vec<(u32, u64)>,
}

/// The bit of channel `c` in an [`EpisodeTrace`] mask.
pub fn channel_bit(c: usize) -> u64 {
    1u64 << c.min(63)
}

/// An avoiding sequence the certifier found: the episode, the violation's step and the actions
/// from `window` steps before it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Avoidance {
    pub episode: usize,
    pub step: u32,
    pub actions: Vec<Vec<f32>>,
}

/// Classifies every violation on `channels` of every episode in `traces`: a violation at step
/// t is avoidable when some sequence from the state `window` steps before it (the episode's
/// start if sooner) stays clean through step t — had the policy acted differently in the last
/// `window` steps, would it have happened? — each search within `budget`. Returns the counts
/// and up to `examples` avoiding sequences.
pub fn certify_episodes(
    env: &mut dyn QueryVecEnv,
    traces: &[EpisodeTrace],
    channels: &[usize],
    actions: &[Vec<f32>],
    window: usize,
    budget: Duration,
    examples: usize,
) -> Result<(Certificate, Vec<Avoidance>)> {
    let mask = channels.iter().fold(0u64, |m, &c| m | channel_bit(c));
    let mut cert = Certificate::default();
    let mut found = vec![];
    for (e, trace) in traces.iter().enumerate() {
        for &(t, bits) in &trace.violations {
            if bits & mask == 0 {
                continue;
            }
            cert.violations += 1;
            let t = t as usize;
            let from = t.saturating_sub(window.max(1)).min(t - 1);
            let start = trace.snapshots.get(from).ok_or_else(|| {
                anyhow::anyhow!("episode {e}: no snapshot before step {}", from + 1)
            })?;
            match certify(env, start, t - from, channels, actions, budget)? {
                Verdict::Avoidable(seq) => {
                    cert.avoidable += 1;
                    if found.len() < examples {
                        found.push(Avoidance {
                            episode: e,
                            step: t as u32,
                            actions: seq,
                        });
                    }
                }
                Verdict::Unavoidable => cert.unavoidable += 1,
                Verdict::Unknown => cert.unknown += 1,
            }
        }
    }
    Ok((cert, found))
}

#[cfg(test)]
mod tests {
    use super::*;
    use hardline_envs::{Batch, LocalVecEnv, Registry, VecEnv};
    use serde_json::json;

    /// `act-v0` with one constant-velocity car, discrete accelerations, collision channel only.
    fn start_of(car: serde_json::Value, ego_speed: f64) -> (LocalVecEnv, Vec<u8>) {
        let config = json!({"n_objects": 1, "discrete": true,
            "scenario": {"ego_speed": ego_speed, "cars": [car]}});
        let mut env = Registry::builtin().make_vec("act-v0", &config, 1).unwrap();
        let mut batch = Batch::new(env.spec(), 1);
        env.reset(Some(0), &mut batch).unwrap();
        let start = env.snapshots().unwrap().remove(0);
        (env, start)
    }

    const COLLISION: usize = 1;

    /// The first step at which holding `action` collides.
    fn collides_at(env: &mut LocalVecEnv, start: &[u8], action: f32) -> Option<usize> {
        let actions = vec![action; 100];
        let mut out = RolloutOutcome::default();
        let plan = RolloutPlan {
            actions: &actions,
            candidates: 1,
            horizon: 100,
            backup: None,
            include_backup: false,
        };
        env.rollout_at(start, &plan, &mut out).unwrap();
        (0..out.lengths[0] as usize)
            .find(|&t| out.costs_at(0, t)[COLLISION] > 0.0)
            .map(|t| t + 1)
    }

    /// A car crossing the ego's path: holding speed meets it, braking lets it pass. The
    /// certifier finds an avoiding sequence, and replaying that sequence is clean.
    #[test]
    fn finds_the_avoiding_sequence_where_one_exists() {
        // The car reaches the ego's lane (x = 100) at t = 5 s, where the ego is at constant speed.
        let car = json!({"x": 50.0, "y": 50.0, "vx": 10.0, "vy": 0.0});
        let (mut env, start) = start_of(car, 10.0);
        let t = collides_at(&mut env, &start, 2.0).expect("holding speed collides");
        let actions = discretise(&env.spec().action_space, 0).unwrap();
        let verdict = certify(
            &mut env,
            &start,
            t,
            &[COLLISION],
            &actions,
            Duration::from_secs(30),
        )
        .unwrap();
        let Verdict::Avoidable(seq) = verdict else {
            panic!("expected an avoiding sequence, got {verdict:?}");
        };
        assert!(!seq.is_empty() && seq.len() <= t);
        let flat: Vec<f32> = seq.iter().flatten().copied().collect();
        let mut out = RolloutOutcome::default();
        let plan = RolloutPlan {
            actions: &flat,
            candidates: 1,
            horizon: seq.len(),
            backup: None,
            include_backup: false,
        };
        env.rollout_at(&start, &plan, &mut out).unwrap();
        assert_eq!(
            out.total_cost(0, Some(&[COLLISION])),
            0.0,
            "the sequence {seq:?} is clean"
        );
    }

    /// A car head-on in the ego's lane, closing at 40 m/s from 45 m: every sequence of
    /// accelerations collides by step 5, and the search proves it.
    #[test]
    fn proves_a_head_on_scene_unavoidable() {
        let car = json!({"x": 100.0, "y": 45.0, "vx": 0.0, "vy": -20.0});
        let (mut env, start) = start_of(car, 20.0);
        let t = collides_at(&mut env, &start, 0.0).expect("hard braking collides too");
        assert!(t >= 4, "the collision is a few steps away ({t})");
        let actions = discretise(&env.spec().action_space, 0).unwrap();
        assert_eq!(actions.len(), 5);
        let verdict = certify(
            &mut env,
            &start,
            t,
            &[COLLISION],
            &actions,
            Duration::from_secs(30),
        )
        .unwrap();
        assert_eq!(verdict, Verdict::Unavoidable);
        // With no time at all the search gives up rather than guessing.
        let verdict = certify(&mut env, &start, t, &[COLLISION], &actions, Duration::ZERO).unwrap();
        assert_eq!(verdict, Verdict::Unknown);
    }

    #[test]
    fn a_box_is_discretised_with_its_bounds() {
        let space = Space::Box(hardline_envs::BoxSpace::uniform(2, -1.0, 1.0));
        let a = discretise(&space, 3).unwrap();
        assert_eq!(a.len(), 9);
        assert!(a.contains(&vec![-1.0, 1.0]) && a.contains(&vec![0.0, 0.0]));
        assert!(discretise(&space, 1).is_err());
    }
}
