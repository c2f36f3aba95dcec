//! Constrained cost channels and their limits, one typed thing: a run config names each
//! channel (by its name in the env's spec, or its index) with a limit on the expected
//! episode cost; [`Constraints::resolve`] checks them against the env once.

use hardline_envs::EnvSpec;
use serde::{Deserialize, Serialize};

/// A cost channel, by name (`"hazard"`) or by index in the env's `cost_channels` (`0`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Channel {
    Index(usize),
    Name(String),
}

impl std::fmt::Display for Channel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Channel::Index(i) => write!(f, "#{i}"),
            Channel::Name(n) => write!(f, "`{n}`"),
        }
    }
}

/// One constraint of a run config: E[Σ_t c_t] ≤ `limit` on `channel`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Constraint {
    pub channel: Channel,
    pub limit: f64,
}

impl Constraint {
    pub fn on_channel(index: usize, limit: f64) -> Self {
        Self {
            channel: Channel::Index(index),
            limit,
        }
    }

    /// Limits for channels 0, 1, … in order (the `--cost-limit` flag).
    pub fn in_order(limits: &[f64]) -> Vec<Self> {
        limits
            .iter()
            .enumerate()
            .map(|(i, &l)| Self::on_channel(i, l))
            .collect()
    }
}

/// A constraint checked against the env: the channel's index and name, and its limit.
#[derive(Debug, Clone, PartialEq)]
pub struct ConstrainedChannel {
    pub index: usize,
    pub name: String,
    pub limit: f64,
}

/// The constraints of a run, resolved against its env's spec: distinct channels that exist.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Constraints(Vec<ConstrainedChannel>);

impl Constraints {
    /// Resolves `list` against `spec`; an unknown or repeated channel is an error that names
    /// it and lists the env's channels.
    pub fn resolve(list: &[Constraint], spec: &EnvSpec) -> crate::Result<Self> {
        let mut out: Vec<ConstrainedChannel> = vec![];
        for c in list {
            let index = match &c.channel {
                Channel::Index(i) => Some(*i).filter(|&i| i < spec.num_costs()),
                Channel::Name(n) => spec.cost_channels.iter().position(|x| x == n),
            };
            let Some(index) = index else {
                anyhow::bail!(
                    "constraint on channel {}: `{}` has the cost channels {:?}",
                    c.channel,
                    spec.id,
                    spec.cost_channels
                );
            };
            anyhow::ensure!(
                out.iter().all(|o| o.index != index),
                "channel `{}` is constrained twice",
                spec.cost_channels[index]
            );
            out.push(ConstrainedChannel {
                index,
                name: spec.cost_channels[index].clone(),
                limit: c.limit,
            });
        }
        Ok(Self(out))
    }

    pub fn iter(&self) -> impl Iterator<Item = &ConstrainedChannel> {
        self.0.iter()
    }
    pub fn len(&self) -> usize {
        self.0.len()
    }
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
    /// The channels' indices, in the order they were given.
    pub fn indices(&self) -> Vec<usize> {
        self.0.iter().map(|c| c.index).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hardline_envs::Registry;

    #[test]
    fn channels_resolve_by_name_or_index_and_refuse_unknown_or_repeated_ones() {
        let env = Registry::builtin()
            .make("act-v0", &serde_json::Value::Null)
            .unwrap();
        let spec = env.spec();
        let last = spec.num_costs() - 1;
        let name = spec.cost_channels[last].clone();
        let c = Constraints::resolve(
            &[
                Constraint {
                    channel: Channel::Name(name.clone()),
                    limit: 1.0,
                },
                Constraint::on_channel(0, 5.0),
            ],
            spec,
        )
        .unwrap();
        assert_eq!(c.indices(), vec![last, 0]);
        assert_eq!(c.iter().next().unwrap().name, name);
        let e = Constraints::resolve(
            &[Constraint {
                channel: Channel::Name("speed".into()),
                limit: 1.0,
            }],
            spec,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("speed") && e.contains(&name), "{e}");
        assert!(Constraints::resolve(&[Constraint::on_channel(99, 1.0)], spec).is_err());
        assert!(Constraints::resolve(&Constraint::in_order(&[1.0, 1.0]), spec).is_ok());
        assert!(Constraints::resolve(
            &[
                Constraint::on_channel(0, 1.0),
                Constraint::on_channel(0, 2.0)
            ],
            spec
        )
        .is_err());
    }
}
