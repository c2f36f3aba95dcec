//! `hardline-envs` types to their wire form.

use hardline_envs::{BoxSpace, EnvSpec, Space};
use hardline_proto::v1 as pb;

pub fn spec_to_pb(spec: &EnvSpec) -> pb::EnvSpec {
    pb::EnvSpec {
        env_id: spec.id.clone(),
        observation_space: Some(space_to_pb(&spec.observation_space)),
        action_space: Some(space_to_pb(&spec.action_space)),
        cost_channels: spec.cost_channels.clone(),
        info_keys: spec.info_keys.clone(),
        reward_min: spec.reward_range.0,
        reward_max: spec.reward_range.1,
        max_episode_steps: spec.max_episode_steps,
        obs_dim: spec.obs_dim() as u32,
        action_dim: spec.action_dim() as u32,
        backup_policies: spec.backup_policies.clone(),
        task_metrics: spec
            .task_metrics
            .iter()
            .map(|m| pb::TaskMetric {
                info_key: m.key.clone(),
                rate: m.rate,
            })
            .collect(),
    }
}

fn box_to_pb(b: &BoxSpace) -> pb::BoxSpace {
    pb::BoxSpace {
        shape: b.shape.iter().map(|&d| d as u32).collect(),
        low: b.low.clone(),
        high: b.high.clone(),
    }
}

fn space_to_pb(space: &Space) -> pb::Space {
    use pb::space::Kind;
    let kind = match space {
        Space::Box(b) => Kind::Box(box_to_pb(b)),
        Space::Discrete { n } => Kind::Discrete(*n),
        Space::Dict { parts } => Kind::Dict(pb::DictSpace {
            parts: parts
                .iter()
                .map(|(name, b)| pb::NamedBox {
                    name: name.clone(),
                    space: Some(box_to_pb(b)),
                })
                .collect(),
        }),
    };
    pb::Space { kind: Some(kind) }
}
