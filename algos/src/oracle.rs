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

impl TrainEnv for hardline_client::RemoteVecEnv {}
impl TrainEnv for ConcatVecEnv {}
