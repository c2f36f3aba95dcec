use serde_json::Value;

use crate::{act, driving, dvml, testbed, Env, EnvError, LocalVecEnv};

/// One registered environment.
#[derive(Clone, Copy)]
pub struct EnvEntry {
    pub id: &'static str,
    /// One line for listings.
    pub description: &'static str,
    default_config: fn() -> Value,
    make: fn(&Value) -> Result<Box<dyn Env>, EnvError>,
}

impl EnvEntry {
    /// The complete default config, every key present: the template a user edits.
    pub fn default_config(&self) -> Value {
        (self.default_config)()
    }

    /// Builds an instance from a config; absent keys take their defaults.
    pub fn make(&self, config: &Value) -> Result<Box<dyn Env>, EnvError> {
        (self.make)(config)
    }
}

/// Env id → description, default config and constructor.
pub struct Registry {
    entries: Vec<EnvEntry>,
}

impl Registry {
    /// Every environment this crate provides.
    pub fn builtin() -> Self {
        Self {
            entries: [act::entry(), dvml::entry(), dvml::hallway_entry()]
                .into_iter()
                .chain(driving::entries())
                .chain(testbed::entries())
                .collect(),
        }
    }

    pub fn entries(&self) -> &[EnvEntry] {
        &self.entries
    }

    pub fn get(&self, id: &str) -> Result<&EnvEntry, EnvError> {
        self.entries
            .iter()
            .find(|e| e.id == id)
            .ok_or_else(|| EnvError::UnknownEnv {
                id: id.to_string(),
                known: self
                    .entries
                    .iter()
                    .map(|e| e.id)
                    .collect::<Vec<_>>()
                    .join(", "),
            })
    }

    pub fn make(&self, id: &str, config: &Value) -> Result<Box<dyn Env>, EnvError> {
        self.get(id)?.make(config)
    }

    /// `num_envs` instances of one id and config, in process.
    pub fn make_vec(
        &self,
        id: &str,
        config: &Value,
        num_envs: usize,
    ) -> Result<LocalVecEnv, EnvError> {
        let entry = self.get(id)?;
        let envs = (0..num_envs)
            .map(|_| entry.make(config))
            .collect::<Result<Vec<_>, _>>()?;
        LocalVecEnv::new(envs)
    }
}

impl EnvEntry {
    pub(crate) const fn new(
        id: &'static str,
        description: &'static str,
        default_config: fn() -> Value,
        make: fn(&Value) -> Result<Box<dyn Env>, EnvError>,
    ) -> Self {
        Self {
            id,
            description,
            default_config,
            make,
        }
    }
}
