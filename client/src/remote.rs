//! A server-side handle behind the `VecEnv` trait.

use hardline_envs::{
    Batch, EnvError, EnvSpec, GoalLayout, QueryVecEnv, RolloutOutcome, RolloutPlan, VecEnv,
    MAX_ROLLOUT_STEPS,
};
use hardline_proto::tensor;
use hardline_proto::v1 as pb;
use serde_json::Value;

use crate::{BlockingClient, ClientError, ConnectOptions, RemoteHandle};

/// `num_envs` instances on an env-server, stepped with one `Step` call per batch. Dropping it
/// closes the handle.
pub struct RemoteVecEnv {
    client: BlockingClient,
    handle: RemoteHandle,
    /// Goal pairs per ComputeReward call, fitted to the server's message limit on first use.
    goals_per_call: Option<usize>,
    /// Dropped without a Close call: the server is gone (see [`RemoteVecEnv::abandon`]).
    abandoned: bool,
}

impl RemoteVecEnv {
    /// Connects to `endpoint` and makes a handle.
    pub fn make(
        endpoint: &str,
        env_id: &str,
        config: &Value,
        num_envs: usize,
    ) -> Result<Self, ClientError> {
        Self::make_with(
            endpoint,
            &ConnectOptions::default(),
            env_id,
            config,
            num_envs,
        )
    }

    /// [`RemoteVecEnv::make`] with a token and TLS settings ([`Client::connect_with`](crate::Client::connect_with)).
    pub fn make_with(
        endpoint: &str,
        options: &ConnectOptions,
        env_id: &str,
        config: &Value,
        num_envs: usize,
    ) -> Result<Self, ClientError> {
        let mut client = BlockingClient::connect_with(endpoint, options)?;
        let handle = client.make(env_id, config, num_envs, None)?;
        Ok(Self::new(client, handle))
    }

    /// `num_envs` instances spread over every server of `targets` (as
    /// [`discovery::resolve_servers`](crate::discovery::resolve_servers) lists them, so a
    /// `dns:///name:port` target counts once per address of its name): one handle per server,
    /// as even as possible, in the servers' order. Instance `i` of the result (the handles
    /// side by side) is the same instance `i` whatever the servers: part `k` starts at the sum
    /// of the earlier parts' sizes. A failure names the server (and the name it came from).
    pub fn make_spread(
        targets: &[String],
        options: &ConnectOptions,
        resolver: &dyn crate::discovery::Resolve,
        env_id: &str,
        config: &Value,
        num_envs: usize,
    ) -> Result<Vec<Self>, ClientError> {
        let servers = crate::discovery::resolve_servers(targets, resolver)?;
        let sizes = crate::discovery::spread(num_envs, servers.len())?;
        servers
            .iter()
            .zip(sizes)
            .map(|(server, n)| {
                Self::make_with(
                    &server.endpoint,
                    &server.options(options),
                    env_id,
                    config,
                    n,
                )
                .map_err(|e| ClientError {
                    code: e.code,
                    message: format!(
                        "making {n} × {env_id} on {}: {}",
                        server.describe(),
                        e.message
                    ),
                })
            })
            .collect()
    }

    /// Wraps a handle made with `client`.
    pub fn new(client: BlockingClient, handle: RemoteHandle) -> Self {
        Self {
            client,
            handle,
            goals_per_call: None,
            abandoned: false,
        }
    }

    /// Drops the handle without telling the server: for a server already lost, where a Close
    /// would only wait out the call's deadline.
    pub fn abandon(mut self) {
        self.abandoned = true;
    }

    pub fn handle(&self) -> &RemoteHandle {
        &self.handle
    }

    /// The client, for calls a batch does not cover (cost, snapshot, render).
    pub fn client(&mut self) -> &mut BlockingClient {
        &mut self.client
    }
}

impl Drop for RemoteVecEnv {
    fn drop(&mut self) {
        // Best effort: an unreachable server reclaims the handle after its idle timeout.
        if !self.abandoned {
            let _ = self.client.close(&self.handle.id);
        }
    }
}

fn malformed(what: &str) -> EnvError {
    EnvError::Remote {
        code: "Internal".into(),
        message: format!("malformed response: {what}"),
    }
}

fn fill(
    t: &Option<pb::Tensor>,
    expected: usize,
    out: &mut Vec<f32>,
    what: &str,
) -> Result<(), EnvError> {
    let t = t.as_ref().ok_or_else(|| malformed(what))?;
    tensor::decode_into(t, out).map_err(|e| malformed(&format!("{what}: {e}")))?;
    if out.len() != expected {
        return Err(malformed(&format!(
            "{what} has {} values, expected {expected}",
            out.len()
        )));
    }
    Ok(())
}

impl VecEnv for RemoteVecEnv {
    fn spec(&self) -> &EnvSpec {
        &self.handle.spec
    }

    fn num_envs(&self) -> usize {
        self.handle.num_envs
    }

    fn reset(&mut self, seed: Option<u64>, out: &mut Batch) -> Result<(), EnvError> {
        let n = self.handle.num_envs;
        let r = self.client.reset(&self.handle.id, seed)?;
        fill(
            &r.observations,
            n * out.obs_dim,
            &mut out.obs,
            "observations",
        )?;
        fill(&r.infos, n * out.num_info, &mut out.info, "infos")?;
        out.rewards.fill(0.0);
        out.costs.fill(0.0);
        out.terminated.fill(false);
        out.truncated.fill(false);
        out.has_final.fill(false);
        out.lost.fill(false);
        Ok(())
    }

    fn step(&mut self, actions: &[f32], out: &mut Batch) -> Result<(), EnvError> {
        let n = self.handle.num_envs;
        let r = self.client.step(&self.handle.id, actions, n)?;
        fill(
            &r.observations,
            n * out.obs_dim,
            &mut out.obs,
            "observations",
        )?;
        fill(&r.rewards, n, &mut out.rewards, "rewards")?;
        fill(&r.costs, n * out.num_costs, &mut out.costs, "costs")?;
        fill(&r.infos, n * out.num_info, &mut out.info, "infos")?;
        if r.terminated.len() != n || r.truncated.len() != n {
            return Err(malformed("done flags"));
        }
        out.terminated.copy_from_slice(&r.terminated);
        out.truncated.copy_from_slice(&r.truncated);
        out.has_final.fill(false);
        out.lost.fill(false);
        let (o, k) = (out.obs_dim, out.num_info);
        let (mut fo, mut fi) = (Vec::new(), Vec::new());
        let m = r.final_indices.len();
        fill(&r.final_observations, m * o, &mut fo, "final_observations")?;
        fill(&r.final_infos, m * k, &mut fi, "final_infos")?;
        for (j, &i) in r.final_indices.iter().enumerate() {
            let i = i as usize;
            if i >= n {
                return Err(malformed("final index out of range"));
            }
            out.has_final[i] = true;
            out.final_obs[i * o..(i + 1) * o].copy_from_slice(&fo[j * o..(j + 1) * o]);
            out.final_info[i * k..(i + 1) * k].copy_from_slice(&fi[j * k..(j + 1) * k]);
        }
        Ok(())
    }
}

/// Snapshots scored per `Cost` call, so a request stays well under the server's message limit.
const COST_CHUNK: usize = 1024;

/// Goal bytes (achieved and desired together) per `ComputeReward` call: well under the
/// server's default message limit (16 MiB), as `COST_CHUNK` is.
const GOAL_CHUNK_BYTES: usize = 1 << 20;

impl QueryVecEnv for RemoteVecEnv {
    /// One ComputeReward call per 1 MiB of goals (or half the server's message
    /// limit, if less: asked once, with ServerInfo), so that a request fits however large the
    /// batch. Sizes are checked here as the env checks them in process (N = 0 pairs still asks
    /// the server, whose env may refuse); the rest (a config whose reward is measured on other
    /// goal features, non-finite goals) the server refuses.
    fn compute_reward(
        &mut self,
        achieved: &[f32],
        desired: &[f32],
        out: &mut [f32],
    ) -> Result<(), EnvError> {
        let goal_dim = GoalLayout::of(&self.handle.spec.observation_space)
            .map_err(|_| hardline_envs::not_a_goal_env(&self.handle.spec.id))?
            .goal_dim()
            .max(1);
        if achieved.len() != desired.len()
            || achieved.len() % goal_dim != 0
            || out.len() != achieved.len() / goal_dim
        {
            return Err(EnvError::InvalidArgument(format!(
                "compute_reward needs N×{goal_dim} achieved and desired goals and N outputs, got \
                 {}, {} and {}",
                achieved.len(),
                desired.len(),
                out.len()
            )));
        }
        if out.is_empty() {
            // Whether the env answers at all (a learner asks before training): the server's
            // env says, as it would in process.
            let rewards = self.client.compute_reward(&self.handle.id, &[], &[])?;
            if !rewards.is_empty() {
                return Err(malformed("rewards for no goal pairs"));
            }
            return Ok(());
        }
        let per_call = match self.goals_per_call {
            Some(n) => n,
            None => {
                let limit = self
                    .client
                    .server_info()?
                    .limits
                    .map_or(GOAL_CHUNK_BYTES, |l| l.max_message_bytes as usize);
                let bytes = GOAL_CHUNK_BYTES.min(limit / 2);
                let n = (bytes / (8 * goal_dim)).max(1);
                *self.goals_per_call.insert(n)
            }
        };
        for (start, out) in (0..).step_by(per_call).zip(out.chunks_mut(per_call)) {
            let values = start * goal_dim..(start + out.len()) * goal_dim;
            let rewards = self.client.compute_reward(
                &self.handle.id,
                &achieved[values.clone()],
                &desired[values],
            )?;
            if rewards.len() != out.len() {
                return Err(malformed(&format!(
                    "{} rewards for {} goal pairs",
                    rewards.len(),
                    out.len()
                )));
            }
            out.copy_from_slice(&rewards);
        }
        Ok(())
    }

    fn snapshots(&mut self) -> Result<Vec<Vec<u8>>, EnvError> {
        (0..self.handle.num_envs)
            .map(|i| Ok(self.client.snapshot(&self.handle.id, i)?.to_vec()))
            .collect()
    }

    fn cost_at_many(
        &mut self,
        snapshots: &[Vec<u8>],
        actions: &[f32],
        costs: &mut [f32],
        infos: &mut [f32],
    ) -> Result<(), EnvError> {
        let m = snapshots.len().max(1);
        if actions.len() % m != 0 || costs.len() % m != 0 || infos.len() % m != 0 {
            return Err(EnvError::InvalidArgument(format!(
                "{} snapshots need buffers of equal rows",
                snapshots.len()
            )));
        }
        let (a, c, i) = (actions.len() / m, costs.len() / m, infos.len() / m);
        let mut decoded = Vec::new();
        for (chunk, start) in snapshots.chunks(COST_CHUNK).zip((0..).step_by(COST_CHUNK)) {
            let rows = chunk.len();
            let bytes = chunk
                .iter()
                .map(|s| bytes::Bytes::copy_from_slice(s))
                .collect();
            let r = self.client.cost(
                &self.handle.id,
                0,
                &actions[start * a..(start + rows) * a],
                rows,
                bytes,
            )?;
            fill(&r.costs, rows * c, &mut decoded, "costs")?;
            costs[start * c..(start + rows) * c].copy_from_slice(&decoded);
            fill(&r.infos, rows * i, &mut decoded, "infos")?;
            infos[start * i..(start + rows) * i].copy_from_slice(&decoded);
        }
        Ok(())
    }

    /// One Rollout call per plan shape (candidates, horizon, backup; a learner's plans usually
    /// share one, a shield's have two), its instances in order, split so that no call exceeds
    /// the server's [`MAX_ROLLOUT_STEPS`]; instances with [`RolloutPlan::SKIP`] are not sent.
    fn rollout_each(
        &mut self,
        plans: &[RolloutPlan<'_>],
        outs: &mut [RolloutOutcome],
    ) -> Result<(), EnvError> {
        let n = self.handle.num_envs;
        if plans.len() != n || outs.len() != n {
            return Err(EnvError::InvalidArgument(format!(
                "rollout_each needs one plan and one outcome per instance ({n}); got {} plans \
                 and {} outcomes",
                plans.len(),
                outs.len()
            )));
        }
        let shape = |p: &RolloutPlan<'_>| (p.candidates, p.horizon, p.backup, p.include_backup);
        let mut pending = Vec::with_capacity(n);
        for (i, (plan, out)) in plans.iter().zip(outs.iter_mut()).enumerate() {
            if plan.is_skip() {
                out.clear();
            } else {
                pending.push(i);
            }
        }
        let mut outs: Vec<Option<&mut RolloutOutcome>> = outs.iter_mut().map(Some).collect();
        while let Some(&first) = pending.first() {
            let p = &plans[first];
            let per_call = (MAX_ROLLOUT_STEPS / (p.outcome_candidates() * p.horizon).max(1)).max(1);
            let (group, rest): (Vec<usize>, Vec<usize>) =
                pending.iter().partition(|&&i| shape(&plans[i]) == shape(p));
            pending = rest;
            for chunk in group.chunks(per_call) {
                let sources = Sources::Live(chunk.iter().map(|&i| i as u32).collect());
                let chunk_plans: Vec<RolloutPlan<'_>> = chunk.iter().map(|&i| plans[i]).collect();
                let mut chunk_outs: Vec<&mut RolloutOutcome> = chunk
                    .iter()
                    .map(|&i| outs[i].take().expect("each instance is asked once"))
                    .collect();
                self.rollout_call(sources, &chunk_plans, &mut chunk_outs)?;
            }
        }
        Ok(())
    }

    fn rollout_at(
        &mut self,
        snapshot: &[u8],
        plan: &RolloutPlan<'_>,
        out: &mut RolloutOutcome,
    ) -> Result<(), EnvError> {
        let sources = Sources::Snapshots(vec![bytes::Bytes::copy_from_slice(snapshot)]);
        self.rollout_call(sources, std::slice::from_ref(plan), &mut [out])
    }
}

/// Where a Rollout call's plans start.
enum Sources {
    Live(Vec<u32>),
    Snapshots(Vec<bytes::Bytes>),
}

impl RemoteVecEnv {
    /// One Rollout call for `plans` (same candidates, horizon and backup), its answer split
    /// into `outs`.
    fn rollout_call(
        &mut self,
        sources: Sources,
        plans: &[RolloutPlan<'_>],
        outs: &mut [&mut RolloutOutcome],
    ) -> Result<(), EnvError> {
        let first = &plans[0];
        let h = first.horizon;
        // The reply's candidates per plan (the backup's own included).
        let k = first.outcome_candidates();
        let actions: Vec<f32> = plans
            .iter()
            .flat_map(|p| p.actions.iter().copied())
            .collect();
        let (indices, snapshots) = match sources {
            Sources::Live(i) => (i, vec![]),
            Sources::Snapshots(s) => (vec![], s),
        };
        let r = self.client.rollout(pb::RolloutRequest {
            handle: self.handle.id.clone(),
            indices,
            snapshots,
            candidates: first.candidates as u32,
            horizon: h as u32,
            backup: first.backup.map(|b| b as u32),
            include_backup: first.include_backup,
            actions: Some(tensor::encode(&[actions.len()], &actions)),
        })?;
        let spec = &self.handle.spec;
        let (a, c, i) = (spec.action_dim(), spec.num_costs(), spec.num_info());
        let (m, steps) = (plans.len(), plans.len() * k * h);
        let mut decoded = Vec::new();
        let flags_ok = r.terminated.len() == steps && r.truncated.len() == steps;
        if !flags_ok || r.lengths.len() != m * k || r.lengths.iter().any(|&l| l as usize > h) {
            return Err(malformed("rollout flags or lengths"));
        }
        type Field = fn(&mut RolloutOutcome) -> &mut Vec<f32>;
        let fields: [(&Option<pb::Tensor>, usize, &str, Field); 4] = [
            (&r.actions, a, "actions", |o| &mut o.actions),
            (&r.rewards, 1, "rewards", |o| &mut o.rewards),
            (&r.costs, c, "costs", |o| &mut o.costs),
            (&r.infos, i, "infos", |o| &mut o.info),
        ];
        for (tensor, width, what, field) in fields {
            fill(tensor, steps * width, &mut decoded, what)?;
            let per_plan = k * h * width;
            for (p, out) in outs.iter_mut().enumerate() {
                let part = &decoded[p * per_plan..(p + 1) * per_plan];
                let dst = field(out);
                dst.clear();
                dst.extend_from_slice(part);
            }
        }
        for (p, out) in outs.iter_mut().enumerate() {
            (out.candidates, out.horizon) = (k, h);
            (out.action_dim, out.num_costs, out.num_info) = (a, c, i);
            let rows = p * k * h..(p + 1) * k * h;
            out.terminated.clear();
            out.terminated
                .extend_from_slice(&r.terminated[rows.clone()]);
            out.truncated.clear();
            out.truncated.extend_from_slice(&r.truncated[rows]);
            out.lengths.clear();
            out.lengths
                .extend_from_slice(&r.lengths[p * k..(p + 1) * k]);
        }
        Ok(())
    }
}
