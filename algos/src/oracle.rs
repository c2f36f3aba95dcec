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
    /// The costs `action` would incur from the state `snapshot`, and the info its step would
    /// produce (every instance is left as it was).
    fn cost_at(
        &mut self,
        _snapshot: &[u8],
        _action: &[f32],
        _costs: &mut [f32],
        _info: &mut [f32],
    ) -> Result<()> {
        anyhow::bail!("this env cannot score actions at snapshots")
    }
    /// `cost_at` for many (snapshot, action) pairs: `actions` holds one row per snapshot,
    /// `costs` and `infos` receive one row of cost channels and of info values per snapshot.
    /// Remote envs answer the whole batch in a few calls instead of one round trip per pair.
    fn cost_at_many(
        &mut self,
        snapshots: &[Vec<u8>],
        actions: &[f32],
        costs: &mut [f32],
        infos: &mut [f32],
    ) -> Result<()> {
        let m = snapshots.len().max(1);
        let (a, c, i) = (actions.len() / m, costs.len() / m, infos.len() / m);
        for (k, snapshot) in snapshots.iter().enumerate() {
            self.cost_at(
                snapshot,
                &actions[k * a..(k + 1) * a],
                &mut costs[k * c..(k + 1) * c],
                &mut infos[k * i..(k + 1) * i],
            )?;
        }
        Ok(())
    }
}

impl TrainEnv for LocalVecEnv {
    fn snapshots(&mut self) -> Option<Result<Vec<Vec<u8>>>> {
        Some(Ok(self.envs_mut().iter().map(|e| e.snapshot()).collect()))
    }

    fn cost_at(
        &mut self,
        snapshot: &[u8],
        action: &[f32],
        costs: &mut [f32],
        info: &mut [f32],
    ) -> Result<()> {
        let env = &mut self.envs_mut()[0];
        let keep = env.snapshot();
        env.restore(snapshot)?;
        let r = env.cost(action, costs, info);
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

    fn cost_at(
        &mut self,
        snapshot: &[u8],
        action: &[f32],
        costs: &mut [f32],
        info: &mut [f32],
    ) -> Result<()> {
        self.cost_at_many(&[snapshot.to_vec()], action, costs, info)
    }

    fn cost_at_many(
        &mut self,
        snapshots: &[Vec<u8>],
        actions: &[f32],
        costs: &mut [f32],
        infos: &mut [f32],
    ) -> Result<()> {
        let id = self.handle().id.clone();
        let m = snapshots.len().max(1);
        let (a, c, i) = (actions.len() / m, costs.len() / m, infos.len() / m);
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
            let decode = |t: Option<&hardline_proto::v1::Tensor>, what: &str, width: usize| {
                let v = hardline_proto::tensor::decode(
                    t.ok_or_else(|| anyhow::anyhow!("Cost answered without {what}"))?,
                )
                .map_err(|e| anyhow::anyhow!("malformed {what}: {e}"))?;
                anyhow::ensure!(
                    v.len() == rows * width,
                    "Cost answered {} {what} for {rows} × {width}",
                    v.len()
                );
                Ok(v)
            };
            costs[start * c..(start + rows) * c].copy_from_slice(&decode(
                r.costs.as_ref(),
                "costs",
                c,
            )?);
            infos[start * i..(start + rows) * i].copy_from_slice(&decode(
                r.infos.as_ref(),
                "infos",
                i,
            )?);
        }
        Ok(())
    }
}
impl TrainEnv for ConcatVecEnv {}
