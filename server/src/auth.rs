//! Optional bearer-token authentication: a token names a tenant, handles belong to tenants.

use std::sync::Arc;

use crate::error::{ApiError, Code};

/// Who is calling: the tenant of their token, or nobody when auth is off.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Caller {
    pub tenant: Option<Arc<str>>,
}

/// The token table. Empty means authentication is off.
#[derive(Default)]
pub struct Auth {
    tokens: Vec<(Vec<u8>, Arc<str>)>,
}

impl Auth {
    /// Reads a token file: one `<token> <tenant>` pair per line; blank lines and `#` comments are
    /// skipped. Errors name the line, never the token.
    pub fn from_file(path: &std::path::Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| anyhow::anyhow!("cannot read {}: {e}", path.display()))?;
        Self::parse(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
    }

    pub fn parse(text: &str) -> Result<Self, String> {
        let mut tokens = Vec::new();
        for (n, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let mut parts = line.split_whitespace();
            match (parts.next(), parts.next(), parts.next()) {
                (Some(token), Some(tenant), None) => {
                    tokens.push((token.as_bytes().to_vec(), Arc::from(tenant)))
                }
                _ => return Err(format!("line {}: expected `<token> <tenant>`", n + 1)),
            }
        }
        if tokens.is_empty() {
            return Err("no tokens".into());
        }
        Ok(Self { tokens })
    }

    pub fn enabled(&self) -> bool {
        !self.tokens.is_empty()
    }

    /// The caller named by an `authorization` header value.
    pub fn authenticate(&self, authorization: Option<&str>) -> Result<Caller, ApiError> {
        if !self.enabled() {
            return Ok(Caller::default());
        }
        let token = authorization
            .and_then(|v| v.strip_prefix("Bearer "))
            .ok_or_else(|| {
                ApiError::new(
                    Code::Unauthenticated,
                    "missing `authorization: Bearer <token>`",
                )
            })?;
        // Every entry is compared in full, so the time taken does not reveal which one matched.
        let mut tenant = None;
        for (known, name) in &self.tokens {
            if constant_time_eq(known, token.as_bytes()) {
                tenant = Some(name.clone());
            }
        }
        tenant
            .map(|t| Caller { tenant: Some(t) })
            .ok_or_else(|| ApiError::new(Code::Unauthenticated, "unknown bearer token"))
    }
}

fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_map_to_tenants_and_bad_ones_are_refused() {
        let auth = Auth::parse("# comment\nsecret-a alice\n\nsecret-b bob\n").unwrap();
        assert_eq!(
            auth.authenticate(Some("Bearer secret-b"))
                .unwrap()
                .tenant
                .as_deref(),
            Some("bob")
        );
        for bad in [
            None,
            Some("secret-a"),
            Some("Bearer secret-c"),
            Some("Bearer secret-a2"),
        ] {
            assert_eq!(
                auth.authenticate(bad).unwrap_err().code,
                Code::Unauthenticated
            );
        }
        assert!(Auth::parse("only-a-token\n").is_err());
        assert!(Auth::default().authenticate(None).unwrap().tenant.is_none());
    }
}
