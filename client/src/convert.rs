//! Wire types to `hardline-envs` types.

use hardline_envs::{BoxSpace, EnvSpec, Space};
use hardline_proto::v1 as pb;

use crate::ClientError;

fn bad(what: &str) -> ClientError {
    ClientError {
        code: tonic::Code::Internal,
        message: format!("malformed spec from server: {what}"),
    }
}

pub fn spec_from_pb(s: &pb::EnvSpec) -> Result<EnvSpec, ClientError> {
    Ok(EnvSpec {
        id: s.env_id.clone(),
        observation_space: space(
            s.observation_space
                .as_ref()
                .ok_or_else(|| bad("no observation space"))?,
        )?,
        action_space: space(
            s.action_space
                .as_ref()
                .ok_or_else(|| bad("no action space"))?,
        )?,
        cost_channels: s.cost_channels.clone(),
        info_keys: s.info_keys.clone(),
        reward_range: (s.reward_min, s.reward_max),
        max_episode_steps: s.max_episode_steps,
        backup_policies: s.backup_policies.clone(),
        task_metrics: s
            .task_metrics
            .iter()
            .map(|m| hardline_envs::TaskMetric {
                key: m.info_key.clone(),
                rate: m.rate,
            })
            .collect(),
    })
}

fn boxed(b: &pb::BoxSpace) -> BoxSpace {
    BoxSpace {
        shape: b.shape.iter().map(|&d| d as usize).collect(),
        low: b.low.clone(),
        high: b.high.clone(),
    }
}

fn space(s: &pb::Space) -> Result<Space, ClientError> {
    use pb::space::Kind;
    Ok(match s.kind.as_ref().ok_or_else(|| bad("empty space"))? {
        Kind::Box(b) => Space::Box(boxed(b)),
        Kind::Discrete(n) => Space::Discrete { n: *n },
        Kind::Dict(d) => Space::Dict {
            parts: d
                .parts
                .iter()
                .map(|p| {
                    Ok((
                        p.name.clone(),
                        boxed(
                            p.space
                                .as_ref()
                                .ok_or_else(|| bad("dict part without a box"))?,
                        ),
                    ))
                })
                .collect::<Result<_, ClientError>>()?,
        },
    })
}
