//! TLS for both listeners: the server's certificate chain and key, and for mutual TLS the CAs
//! a client certificate must chain to, loaded once from PEM into the rustls configurations
//! `conn.rs` hands each accepted connection to (ALPN `h2` on the gRPC listener, `http/1.1` on
//! the HTTP one).
//!
//! rustls runs on its `ring` provider, named here rather than taken from a process default, so
//! a dependency that enables another provider cannot make the choice ambiguous.

use std::path::Path;
use std::sync::Arc;

use tokio_rustls::rustls;
use tokio_rustls::rustls::pki_types::pem::PemObject;
use tokio_rustls::rustls::pki_types::{CertificateDer, PrivateKeyDer};
use tokio_rustls::rustls::server::WebPkiClientVerifier;
use tokio_rustls::TlsAcceptor;

use crate::conn::Protocol;

/// A certificate, key or CA file that cannot be used, with what was wrong.
#[derive(Debug)]
pub struct TlsError(String);

impl std::fmt::Display for TlsError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for TlsError {}

/// The server's TLS material, checked: a certificate chain with its private key, and the CAs
/// of client certificates when clients must present one.
#[derive(Clone)]
pub struct ServerTls {
    chain: Vec<CertificateDer<'static>>,
    key: Arc<PrivateKeyDer<'static>>,
    client_roots: Option<Arc<rustls::RootCertStore>>,
}

impl std::fmt::Debug for ServerTls {
    // Never prints the key.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ServerTls")
            .field("chain_len", &self.chain.len())
            .field("mutual", &self.client_roots.is_some())
            .finish()
    }
}

/// ring's cipher suites and key exchanges. rustls deprecates this for lacking post-quantum key
/// exchange; the workspace's Cargo.toml says why it uses ring anyway.
#[allow(deprecated)]
fn provider() -> Arc<rustls::crypto::CryptoProvider> {
    Arc::new(rustls::crypto::ring::default_provider())
}

fn read(path: &Path, what: &str) -> Result<Vec<u8>, TlsError> {
    std::fs::read(path).map_err(|e| TlsError(format!("{what} {}: {e}", path.display())))
}

/// Every certificate in a PEM text; an error if there is none.
fn certificates(pem: &[u8], what: &str) -> Result<Vec<CertificateDer<'static>>, TlsError> {
    let certs = CertificateDer::pem_slice_iter(pem)
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| TlsError(format!("{what}: not PEM certificates: {e}")))?;
    if certs.is_empty() {
        return Err(TlsError(format!(
            "{what}: no `BEGIN CERTIFICATE` block in it"
        )));
    }
    Ok(certs)
}

impl ServerTls {
    /// From PEM texts: `chain_pem` the server's certificate first (then any intermediates),
    /// `key_pem` its private key (PKCS#8, PKCS#1 or SEC1), `client_ca_pem` the CAs a client
    /// certificate must chain to (`None`: clients show no certificate). Checks that the key
    /// fits the certificate and that the client CAs parse, so a bad file fails at startup.
    pub fn from_pem(
        chain_pem: &[u8],
        key_pem: &[u8],
        client_ca_pem: Option<&[u8]>,
    ) -> Result<Self, TlsError> {
        let chain = certificates(chain_pem, "--tls-cert")?;
        let key = PrivateKeyDer::from_pem_slice(key_pem)
            .map_err(|e| TlsError(format!("--tls-key: no usable private key: {e}")))?;
        let client_roots = match client_ca_pem {
            Some(pem) => {
                let mut roots = rustls::RootCertStore::empty();
                for cert in certificates(pem, "--tls-client-ca")? {
                    roots
                        .add(cert)
                        .map_err(|e| TlsError(format!("--tls-client-ca: {e}")))?;
                }
                Some(Arc::new(roots))
            }
            None => None,
        };
        let tls = Self {
            chain,
            key: Arc::new(key),
            client_roots,
        };
        // Build one configuration now: a key that does not match the certificate, or an
        // unusable client CA, is refused here rather than on the first connection.
        tls.acceptor(Protocol::Http1)?;
        Ok(tls)
    }

    /// [`ServerTls::from_pem`] of the files at these paths.
    pub fn from_files(cert: &Path, key: &Path, client_ca: Option<&Path>) -> Result<Self, TlsError> {
        let client_ca_path = client_ca;
        let client_ca = client_ca.map(|p| read(p, "--tls-client-ca")).transpose()?;
        Self::from_pem(
            &read(cert, "--tls-cert")?,
            &read(key, "--tls-key")?,
            client_ca.as_deref(),
        )
        .map_err(|e| {
            let mut files = format!("--tls-cert {}, --tls-key {}", cert.display(), key.display());
            if let Some(ca) = client_ca_path {
                files.push_str(&format!(", --tls-client-ca {}", ca.display()));
            }
            TlsError(format!("{e} ({files})"))
        })
    }

    /// Whether clients must present a certificate (mutual TLS).
    pub fn mutual(&self) -> bool {
        self.client_roots.is_some()
    }

    /// The acceptor of one listener, offering that listener's protocol by ALPN.
    pub fn acceptor(&self, protocol: Protocol) -> Result<TlsAcceptor, TlsError> {
        let builder = rustls::ServerConfig::builder_with_provider(provider())
            .with_safe_default_protocol_versions()
            .map_err(|e| TlsError(format!("TLS versions: {e}")))?;
        let builder = match &self.client_roots {
            Some(roots) => {
                let verifier =
                    WebPkiClientVerifier::builder_with_provider(roots.clone(), provider())
                        .build()
                        .map_err(|e| TlsError(format!("--tls-client-ca: {e}")))?;
                builder.with_client_cert_verifier(verifier)
            }
            None => builder.with_no_client_auth(),
        };
        let mut config = builder
            .with_single_cert(self.chain.clone(), self.key.clone_key())
            .map_err(|e| TlsError(format!("--tls-cert and --tls-key do not fit: {e}")))?;
        config.alpn_protocols = vec![match protocol {
            Protocol::Http1 => b"http/1.1".to_vec(),
            Protocol::Http2 => b"h2".to_vec(),
        }];
        Ok(TlsAcceptor::from(Arc::new(config)))
    }
}
