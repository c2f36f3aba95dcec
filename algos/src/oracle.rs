//! What PG-penalty needs beyond [`VecEnv`]: snapshots of the running instances and the
//! side-effect-free `Env::cost` query at a snapshot.

use hardline_envs::{LocalVecEnv, VecEnv};

use crate::concat::ConcatVecEnv;
use crate::Result;

/// A [`VecEnv`] the trainer drives; envs that can snapshot their instances and score actions
/// with `Env::cost` at a snapshot also serve PG-penalty.
pub trait TrainEnv: VecEnv {
    /// The current state of every instance, or `None` when this env cannot take snapshots.
    fn snapshots(&mut self) -> Option<Result<Vec<Vec<u8>>>> {
        None
    }
    /// The costs `action` would incur from the state `snapshot` (every instance is left as it
    /// was).
    fn cost_at(&mut self, _snapshot: &[u8], _action: &[f32], _costs: &mut [f32]) -> Result<()> {
        anyhow::bail!("this env cannot score actions at snapshots")
    }
    /// `cost_at` for many (snapshot, action) pairs: `actions` holds one row per snapshot and
    /// `costs` receives one row of cost channels per snapshot. Remote envs answer the whole
    /// batch in a few calls instead of one round trip per pair.
    fn cost_at_many(
        &mut self,
        snapshots: &[Vec<u8>],
        actions: &[f32],
        costs: &mut [f32],
    ) -> Result<()> {
        let (a, c) = (
            actions.len() / snapshots.len().max(1),
            costs.len() / snapshots.len().max(1),
        );
        for (k, snapshot) in snapshots.iter().enumerate() {
            self.cost_at(
                snapshot,
                &actions[k * a..(k + 1) * a],
                &mut costs[k * c..(k + 1) * c],
            )?;
        }
        Ok(())
    }
}

impl TrainEnv for LocalVecEnv {
    fn snapshots(&mut self) -> Option<Result<Vec<Vec<u8>>>> {
        Some(Ok(self.envs_mut().iter().map(|e| e.snapshot()).collect()))
    }

    fn cost_at(&mut self, snapshot: &[u8], action: &[f32], costs: &mut [f32]) -> Result<()> {
        let env = &mut self.envs_mut()[0];
        let keep = env.snapshot();
        let mut info = vec![0.0; env.spec().num_info()];
        env.restore(snapshot)?;
        let r = env.cost(action, costs, &mut info);
        env.restore(&keep)?;
        Ok(r?)
    }
}

/// Snapshots scored per Cost call, so a request stays well under the server's message limit.
const REMOTE_COST_CHUNK: usize = 1024;

impl TrainEnv for hardline_client::RemoteVecEnv {
    fn snapshots(&mut self) -> Option<Result<Vec<Vec<u8>>>> {
        let id = self.handle().id.clone();
        let n = self.handle().num_envs;
        let client = self.client();
        Some(
            (0..n)
                .map(|i| Ok(client.snapshot(&id, i)?.to_vec()))
                .collect(),
        )
    }

    fn cost_at(&mut self, snapshot: &[u8], action: &[f32], costs: &mut [f32]) -> Result<()> {
        self.cost_at_many(&[snapshot.to_vec()], action, costs)
    }

    fn cost_at_many(
        &mut self,
        snapshots: &[Vec<u8>],
        actions: &[f32],
        costs: &mut [f32],
    ) -> Result<()> {
        let id = self.handle().id.clone();
        let m = snapshots.len().max(1);
        let (a, c) = (actions.len() / m, costs.len() / m);
        let client = self.client();
        for (chunk, start) in snapshots
            .chunks(REMOTE_COST_CHUNK)
            .zip((0..).step_by(REMOTE_COST_CHUNK))
        {
            let rows = chunk.len();
            let bytes = chunk
                .iter()
                .map(|s| bytes::Bytes::copy_from_slice(s))
                .collect();
            let r = client.cost(&id, 0, &actions[start * a..(start + rows) * a], rows, bytes)?;
            let scored = hardline_proto::tensor::decode(
                r.costs
                    .as_ref()
                    .ok_or_else(|| anyhow::anyhow!("Cost answered without costs"))?,
            )
            .map_err(|e| anyhow::anyhow!("malformed costs: {e}"))?;
            anyhow::ensure!(
                scored.len() == rows * c,
                "Cost answered {} values for {rows} × {c}",
                scored.len()
            );
            costs[start * c..(start + rows) * c].copy_from_slice(&scored);
        }
        Ok(())
    }
}
impl TrainEnv for ConcatVecEnv {}
