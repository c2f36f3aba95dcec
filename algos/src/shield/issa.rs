//! The `issa` shield: the Implicit Safe Set Algorithm's AdamBA boundary search (Zhao, He & Liu,
//! CoRL 2021, `AdamBA_SC.py`; `docs/algorithms.md` §PPO-ISSA) on the safety index φ the env
//! reports as its `safety_index` info key — PPO-ISSA is PPO behind it. The shield's common
//! parts (its config, candidates, counts, the other kinds) are in `shield.rs`.

use hardline_envs::{QueryVecEnv, RolloutOutcome, RolloutPlan};

use super::{one_step, Actions, IssaSelect, Shield};
use crate::Result;

/// AdamBA's fixed parts for one env spec.
pub(super) struct IssaSearch {
    /// Index of `safety_index` in the spec's info keys.
    pub(super) key: usize,
    /// The search directions, in action units.
    pub(super) directions: Vec<Vec<f64>>,
}

/// AdamBA's smallest step η (the published `bound`, 1e-4): the search starts with it and
/// stops at a safe point once η has shrunk to it.
pub const ADAMBA_BOUND: f64 = 1e-4;
/// Most evaluations of one direction's AdamBA search (at `issa_depth` 1 each is one
/// `rollout_each` round). Outreach from 1e-4 doubling crosses a box of width 2 in ~16 and the
/// bisection back takes as many; a direction still unfinished after this many is dropped.
pub const ADAMBA_MAX_ROUNDS: usize = 80;

/// The info key the `issa` shield reads φ from.
pub const SAFETY_INDEX_KEY: &str = "safety_index";

/// AdamBA's directions for an `a`-dimensional box of half-ranges `half`: for 2-D actions the
/// published 10 evenly spaced (sin θ_m, cos θ_m)/2, θ_m = 2πm/10; otherwise 20 draws of
/// N(0, 0.1) per coordinate (the published 12-D choice) from a ChaCha8 RNG seeded 0, so
/// every shield searches the same directions. Each coordinate is scaled by the box's
/// half-range (1 on the [−1, 1] boxes of the published tasks and of hardline's robots).
pub(super) fn adamba_directions(half: &[f64]) -> Vec<Vec<f64>> {
    use rand::SeedableRng;
    let a = half.len();
    if a == 2 {
        return (0..10)
            .map(|m| {
                let theta = m as f64 * std::f64::consts::TAU / 10.0;
                vec![theta.sin() / 2.0 * half[0], theta.cos() / 2.0 * half[1]]
            })
            .collect();
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    (0..20)
        .map(|_| {
            (0..a)
                .map(|j| 0.1 * crate::nets::randn(&mut rng) * half[j])
                .collect()
        })
        .collect()
}

/// One direction's AdamBA search.
#[derive(Debug, Clone)]
struct Probe {
    dir: usize,
    x: Vec<f64>,
    eta: f64,
    decreasing: bool,
    /// The last evaluation of `x` (None: not yet evaluated at this `x`).
    safe: Option<bool>,
    state: ProbeState,
    /// Evaluations so far (the proposal's own included).
    evals: usize,
}

/// One possible future of a probe in a round's tree of speculative asks.
#[derive(Debug, Clone)]
struct Node {
    probe: Probe,
    level: usize,
    /// Its point's candidate index in the instance's round (None: nothing to ask).
    ask: Option<usize>,
    /// The nodes after a safe and after an unsafe answer.
    children: Option<[usize; 2]>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ProbeState {
    Searching,
    /// Ended on a safe point with η ≤ [`ADAMBA_BOUND`]: a boundary point.
    Boundary,
    /// Left the action box: discarded.
    Out,
}

impl Probe {
    /// AdamBA's update at a point whose safety is known, repeated until `x` moves (then its
    /// safety is unknown) or the search ends. `ISSA_CoRL21 AdamBA_SC.py`: outreach u += η·dir,
    /// η ×2 while unsafe; at the first safe point η /4; then unsafe u += η·dir, safe
    /// u −= η·dir, η /2 each; stop at a safe point once η ≤ 1e-4.
    fn advance(&mut self, dir: &[f64], low: &[f32], high: &[f32]) {
        while self.state == ProbeState::Searching {
            if self
                .x
                .iter()
                .enumerate()
                .any(|(j, &v)| v < low[j] as f64 || v > high[j] as f64)
            {
                self.state = ProbeState::Out;
                return;
            }
            let Some(safe) = self.safe else { return };
            if safe && self.eta <= ADAMBA_BOUND {
                self.state = ProbeState::Boundary;
                return;
            }
            let step = |x: &mut Vec<f64>, s: f64| {
                for (v, d) in x.iter_mut().zip(dir) {
                    *v += s * d;
                }
            };
            match (safe, self.decreasing) {
                (false, false) => {
                    step(&mut self.x, self.eta);
                    self.eta *= 2.0;
                }
                (true, false) => {
                    self.decreasing = true;
                    self.eta *= 0.25;
                    continue;
                }
                (false, true) => {
                    step(&mut self.x, self.eta);
                    self.eta *= 0.5;
                }
                (true, true) => {
                    step(&mut self.x, -self.eta);
                    self.eta *= 0.5;
                }
            }
            self.safe = None;
        }
    }

    fn point(&self) -> Vec<f32> {
        self.x.iter().map(|&v| v as f32).collect()
    }

    /// Still searching, at a point not yet asked, within [`ADAMBA_MAX_ROUNDS`] evaluations.
    fn active(&self) -> bool {
        self.state == ProbeState::Searching && self.safe.is_none() && self.evals < ADAMBA_MAX_ROUNDS
    }

    /// The probe after the answer `safe` at its point.
    fn after(&self, safe: bool, dir: &[f64], low: &[f32], high: &[f32]) -> Probe {
        let mut p = self.clone();
        p.safe = Some(safe);
        p.evals += 1;
        p.advance(dir, low, high);
        p
    }
}

impl Shield {
    /// φ of the state that step 0 of candidate `k` of instance `i`'s last rollout reached.
    fn phi_next(&self, i: usize, k: usize, key: usize) -> f64 {
        self.outs[i].info_at(k, 0)[key] as f64
    }

    /// The `issa` shield (`docs/algorithms.md` §PPO-ISSA): keeps a safe proposal, otherwise
    /// runs AdamBA from it along every direction, all instances and directions batched into
    /// one `rollout_each` (horizon 1, from the live state) per round, and executes the valid
    /// boundary point `issa_select` picks. u is safe when φ(next) ≤ L, L = 0 from φ(now) < 0
    /// (the published pre-execution trigger, `pre_execute_coef` 0) and
    /// L = max(0, φ(now) + `issa_threshold`) from φ(now) ≥ 0 (the published
    /// φ(next) − φ(now) ≤ threshold·dt, dt one step). No boundary point: the evaluated point
    /// (the proposal included) of least excess φ(next) − L, counted in `no_admissible`.
    pub(super) fn filter_issa(
        &mut self,
        env: &mut dyn QueryVecEnv,
        proposed: &[f32],
        info: &[f32],
        executed: &mut Vec<f32>,
        intervened: &mut Vec<bool>,
    ) -> Result<()> {
        let (n, a) = (env.num_envs(), self.action_dim);
        let issa = self.issa.as_ref().expect("the issa shield has its search");
        let (key, directions) = (issa.key, issa.directions.clone());
        let ni = env.spec().num_info();
        anyhow::ensure!(
            info.len() == n * ni,
            "the issa shield got {} info values for {n} instances × {ni} keys",
            info.len()
        );
        let Actions::Box { low, high } = self.actions.clone() else {
            unreachable!("issa searches a Box")
        };
        let phi_now: Vec<f64> = (0..n).map(|i| info[i * ni + key] as f64).collect();
        let limit: Vec<f64> = phi_now
            .iter()
            .map(|&p| {
                if p >= 0.0 {
                    (p + self.cfg.issa_threshold).max(0.0)
                } else {
                    0.0
                }
            })
            .collect();
        executed.clear();
        executed.extend_from_slice(proposed);
        intervened.clear();
        intervened.resize(n, false);
        self.outs.resize_with(n, RolloutOutcome::default);
        let plans: Vec<RolloutPlan<'_>> =
            proposed.chunks_exact(a).map(|u| one_step(u, 1)).collect();
        env.rollout_each(&plans, &mut self.outs)?;
        drop(plans);
        // Per unsafe instance: its probes and the least violating point seen (excess, point).
        let mut probes: Vec<Vec<Probe>> = vec![vec![]; n];
        let mut fallback: Vec<(f64, Vec<f32>)> = vec![(0.0, vec![]); n];
        for i in 0..n {
            self.counts.steps += 1;
            let excess = self.phi_next(i, 0, key) - limit[i];
            if excess <= 0.0 {
                continue;
            }
            let u = &proposed[i * a..(i + 1) * a];
            fallback[i] = (excess, u.to_vec());
            // The published search starts from u clipped to the action range; the env clips
            // a Box action the same way, so the clipped u is as unsafe as u.
            let start: Vec<f64> = (0..a).map(|j| u[j].clamp(low[j], high[j]) as f64).collect();
            probes[i] = (0..directions.len())
                .map(|dir| Probe {
                    dir,
                    x: start.clone(),
                    eta: ADAMBA_BOUND,
                    decreasing: false,
                    safe: Some(false),
                    state: ProbeState::Searching,
                    evals: 1,
                })
                .collect();
        }
        // The published search asks one point per direction at a time; with `issa_depth` D
        // each round asks every point the next D answers could lead to (2^D − 1 per
        // direction) and then follows the answers, so the search and its answer are the same
        // for every D while the round trips drop about D-fold.
        let depth = self.cfg.issa_depth;
        for p in probes.iter_mut().flatten() {
            p.advance(&directions[p.dir], &low, &high);
        }
        loop {
            let mut asks: Vec<Vec<f32>> = vec![vec![]; n];
            let mut trees: Vec<Vec<Vec<Node>>> = vec![vec![]; n];
            let mut pending = false;
            for i in 0..n {
                for p in &probes[i] {
                    let mut tree = vec![Node {
                        probe: p.clone(),
                        level: 0,
                        ask: None,
                        children: None,
                    }];
                    let mut at = 0;
                    while at < tree.len() {
                        if tree[at].probe.active() {
                            tree[at].ask = Some(asks[i].len() / a);
                            asks[i].extend(tree[at].probe.point());
                            pending = true;
                            if tree[at].level + 1 < depth {
                                let dir = &directions[tree[at].probe.dir];
                                let level = tree[at].level + 1;
                                let next = tree.len();
                                for answer in [true, false] {
                                    tree.push(Node {
                                        probe: tree[at].probe.after(answer, dir, &low, &high),
                                        level,
                                        ask: None,
                                        children: None,
                                    });
                                }
                                tree[at].children = Some([next, next + 1]);
                            }
                        }
                        at += 1;
                    }
                    trees[i].push(tree);
                }
            }
            if !pending {
                break;
            }
            for (i, ask) in asks.iter_mut().enumerate() {
                if ask.is_empty() {
                    // Nothing to ask here this round: the plan needs a candidate.
                    ask.extend_from_slice(&executed[i * a..(i + 1) * a]);
                }
            }
            let plans: Vec<RolloutPlan<'_>> =
                asks.iter().map(|x| one_step(x, x.len() / a)).collect();
            env.rollout_each(&plans, &mut self.outs)?;
            drop(plans);
            for i in 0..n {
                for (p, tree) in probes[i].iter_mut().zip(&trees[i]) {
                    // Follow the answers down the tree: the points the published search
                    // would have asked, in its order.
                    let mut at = 0;
                    *p = loop {
                        let node = &tree[at];
                        let Some(k) = node.ask else {
                            break node.probe.clone();
                        };
                        let excess = self.outs[i].info_at(k, 0)[key] as f64 - limit[i];
                        if excess < fallback[i].0 {
                            fallback[i] = (excess, node.probe.point());
                        }
                        let safe = excess <= 0.0;
                        match node.children {
                            Some([if_safe, if_not]) => at = if safe { if_safe } else { if_not },
                            None => {
                                break node.probe.after(
                                    safe,
                                    &directions[node.probe.dir],
                                    &low,
                                    &high,
                                )
                            }
                        }
                    };
                }
            }
        }
        for i in 0..n {
            if probes[i].is_empty() {
                continue;
            }
            let u = &proposed[i * a..(i + 1) * a];
            let boundary = probes[i]
                .iter()
                .filter(|p| p.state == ProbeState::Boundary)
                .map(Probe::point)
                .filter(|x| x.as_slice() != u);
            let key_of = |x: &[f32]| match self.cfg.issa_select {
                IssaSelect::MinNorm => x.iter().map(|&v| (v as f64).powi(2)).sum::<f64>(),
                IssaSelect::Nearest => self.distance(x, u),
            };
            let best = boundary.min_by(|x, y| key_of(x).total_cmp(&key_of(y)));
            let choice = match best {
                Some(x) => x,
                None => {
                    self.counts.no_admissible += 1;
                    std::mem::take(&mut fallback[i].1)
                }
            };
            if choice.as_slice() != u {
                executed[i * a..(i + 1) * a].copy_from_slice(&choice);
                intervened[i] = true;
                self.counts.interventions += 1;
            }
        }
        Ok(())
    }
}
