//! What a client trusts and shows when env-server serves TLS (`--tls-cert`), and how an
//! endpoint's scheme picks plaintext or TLS.

use std::path::Path;

use crate::ClientError;

/// TLS settings of a connection to a TLS env-server.
#[derive(Clone, Debug, Default)]
pub struct ClientTls {
    /// CA certificates (PEM) the server's certificate must chain to, and no others; `None`:
    /// the platform's trusted roots (a server with a publicly issued certificate).
    pub ca_pem: Option<Vec<u8>>,
    /// The certificate to show a server that requires one (mutual TLS, `--tls-client-ca`).
    pub identity: Option<ClientIdentity>,
    /// The name the server's certificate must carry, when it is not the endpoint's host (e.g.
    /// connecting by IP address to a certificate issued for a DNS name).
    pub server_name: Option<String>,
}

/// A client certificate chain and its private key, both PEM.
#[derive(Clone)]
pub struct ClientIdentity {
    pub cert_pem: Vec<u8>,
    pub key_pem: Vec<u8>,
}

impl std::fmt::Debug for ClientIdentity {
    // Never prints the key.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ClientIdentity")
            .field("cert_pem_bytes", &self.cert_pem.len())
            .finish_non_exhaustive()
    }
}

fn read(path: &Path, what: &str) -> Result<Vec<u8>, ClientError> {
    std::fs::read(path).map_err(|e| {
        ClientError::new(
            tonic::Code::InvalidArgument,
            format!("{what} {}: {e}", path.display()),
        )
    })
}

impl ClientTls {
    /// Trusts the CAs in `ca_pem` only.
    pub fn with_ca(ca_pem: impl Into<Vec<u8>>) -> Self {
        Self {
            ca_pem: Some(ca_pem.into()),
            ..Self::default()
        }
    }

    /// Also shows this client certificate (mutual TLS).
    pub fn identity(mut self, cert_pem: impl Into<Vec<u8>>, key_pem: impl Into<Vec<u8>>) -> Self {
        self.identity = Some(ClientIdentity {
            cert_pem: cert_pem.into(),
            key_pem: key_pem.into(),
        });
        self
    }

    /// From files, as command lines take them: an optional CA file, and a client certificate
    /// and key that come together or not at all.
    pub fn from_files(
        ca: Option<&Path>,
        cert: Option<&Path>,
        key: Option<&Path>,
    ) -> Result<Self, ClientError> {
        let identity = match (cert, key) {
            (Some(cert), Some(key)) => Some(ClientIdentity {
                cert_pem: read(cert, "client certificate")?,
                key_pem: read(key, "client key")?,
            }),
            (None, None) => None,
            _ => {
                return Err(ClientError::new(
                    tonic::Code::InvalidArgument,
                    "a client certificate and its key come together: give both or neither",
                ))
            }
        };
        Ok(Self {
            ca_pem: ca.map(|p| read(p, "CA certificate")).transpose()?,
            identity,
            server_name: None,
        })
    }
}

/// How to reach a server: a bearer token for auth, TLS settings for https.
#[derive(Clone, Debug, Default)]
pub struct ConnectOptions {
    /// Sent as `authorization: Bearer <token>` with every call.
    pub token: Option<String>,
    /// TLS settings; an `https://` endpoint without them trusts the platform's roots.
    pub tls: Option<ClientTls>,
    /// Each call's deadline, and the connection's: a call not answered in time fails with
    /// CANCELLED ("Timeout expired", tonic's own timer), which is how a server cut off by the
    /// network — no reset, no GOAWAY — is noticed. `None`: no deadline.
    pub timeout: Option<std::time::Duration>,
}

/// `endpoint` as a URL with its scheme: `https://` and `http://` as written, a bare
/// `host:port` over TLS when TLS settings are given and plaintext otherwise. TLS settings on an
/// `http://` URL are refused: the caller asked for both.
pub(crate) fn endpoint_url(endpoint: &str, tls: Option<&ClientTls>) -> Result<String, ClientError> {
    if endpoint.starts_with("http://") && tls.is_some() {
        return Err(ClientError::new(
            tonic::Code::InvalidArgument,
            format!("`{endpoint}` is plaintext but TLS settings were given: use https://"),
        ));
    }
    Ok(if endpoint.contains("://") {
        endpoint.to_string()
    } else if tls.is_some() {
        format!("https://{endpoint}")
    } else {
        format!("http://{endpoint}")
    })
}

/// tonic's TLS settings for `tls` (the platform's roots when it names no CA).
pub(crate) fn tonic_config(tls: &ClientTls) -> tonic::transport::ClientTlsConfig {
    let mut config = tonic::transport::ClientTlsConfig::new();
    config = match &tls.ca_pem {
        Some(ca) => config.ca_certificate(tonic::transport::Certificate::from_pem(ca)),
        None => config.with_native_roots(),
    };
    if let Some(id) = &tls.identity {
        config = config.identity(tonic::transport::Identity::from_pem(
            &id.cert_pem,
            &id.key_pem,
        ));
    }
    if let Some(name) = &tls.server_name {
        config = config.domain_name(name.clone());
    }
    config
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scheme_follows_the_url_then_the_tls_settings() {
        let tls = ClientTls::with_ca(b"pem".to_vec());
        assert_eq!(endpoint_url("h:1", None).unwrap(), "http://h:1");
        assert_eq!(endpoint_url("h:1", Some(&tls)).unwrap(), "https://h:1");
        assert_eq!(endpoint_url("https://h:1", None).unwrap(), "https://h:1");
        assert_eq!(
            endpoint_url("https://h:1", Some(&tls)).unwrap(),
            "https://h:1"
        );
        assert_eq!(endpoint_url("http://h:1", None).unwrap(), "http://h:1");
        let e = endpoint_url("http://h:1", Some(&tls)).unwrap_err();
        assert_eq!(e.code, tonic::Code::InvalidArgument);
        assert!(e.message.contains("https://"), "{e}");
    }

    #[test]
    fn a_client_certificate_needs_its_key() {
        let e = ClientTls::from_files(None, Some(Path::new("cert.pem")), None).unwrap_err();
        assert_eq!(e.code, tonic::Code::InvalidArgument);
        assert!(ClientTls::from_files(None, None, None)
            .unwrap()
            .identity
            .is_none());
    }
}
