//! Server discovery: a `dns:///host:port` target names every env-server behind a DNS name.
//!
//! A Kubernetes headless Service answers its name with one A (or AAAA) record per ready pod,
//! and Docker's embedded DNS does the same for a service with several replicas, so one name
//! finds every server. The syntax is gRPC's naming scheme (`dns:[//authority/]host[:port]`,
//! gRPC's `doc/naming.md`), without the authority: names are looked up with the system
//! resolver (`getaddrinfo`, through [`std::net::ToSocketAddrs`]), which reads the platform's
//! `/etc/hosts` and `/etc/resolv.conf` as every other program on the host does.
//!
//! [`resolve_servers`] turns a list of targets into one [`ServerEndpoint`] per address: each
//! `dns:` target expands to every address its name has (sorted and deduplicated, so every
//! agent sees the same order), any other target stays as it is. A server found through a
//! name keeps that name as its TLS server name, so its certificate is checked against the
//! name the user gave, not the pod's address. [`Resolve`] is the seam: tests resolve names
//! to loopback addresses without touching the system's configuration.

use std::net::{IpAddr, SocketAddr, ToSocketAddrs};

use crate::{ClientError, ConnectOptions};

/// Looks a host name up: every address it has, in any order.
pub trait Resolve {
    fn resolve(&self, host: &str, port: u16) -> std::io::Result<Vec<IpAddr>>;
}

/// The system resolver (`getaddrinfo`: `/etc/hosts`, then DNS as `/etc/resolv.conf` says).
#[derive(Debug, Clone, Copy, Default)]
pub struct SystemResolver;

impl Resolve for SystemResolver {
    fn resolve(&self, host: &str, port: u16) -> std::io::Result<Vec<IpAddr>> {
        Ok((host, port).to_socket_addrs()?.map(|a| a.ip()).collect())
    }
}

/// Any closure `(host, port) -> addresses` resolves (tests map names to loopback addresses).
impl<F> Resolve for F
where
    F: Fn(&str, u16) -> std::io::Result<Vec<IpAddr>>,
{
    fn resolve(&self, host: &str, port: u16) -> std::io::Result<Vec<IpAddr>> {
        self(host, port)
    }
}

/// A parsed `dns:` target.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DnsTarget {
    pub host: String,
    pub port: u16,
}

fn invalid(target: &str, why: &str) -> ClientError {
    ClientError::new(
        tonic::Code::InvalidArgument,
        format!("bad server target `{target}`: {why} (expected dns:///HOST:PORT)"),
    )
}

/// Whether `target` uses the `dns:` scheme (then [`parse_dns`] reads it).
pub fn is_dns(target: &str) -> bool {
    target.starts_with("dns:")
}

/// Reads `dns:///host:port` (or `dns:host:port`); `Ok(None)` for a target of another scheme.
/// The port is required (gRPC's default, 443, is never env-server's), an authority
/// (`dns://8.8.8.8/…`) is refused (the system resolver answers), and an IPv6 address is
/// written in brackets (`dns:///[::1]:50051`).
pub fn parse_dns(target: &str) -> Result<Option<DnsTarget>, ClientError> {
    let Some(rest) = target.strip_prefix("dns:") else {
        return Ok(None);
    };
    let name = match rest.strip_prefix("//") {
        Some(with_authority) => match with_authority.split_once('/') {
            Some(("", name)) => name,
            Some((authority, _)) => {
                return Err(invalid(
                    target,
                    &format!(
                        "a DNS authority (`{authority}`) is not supported: names are looked up with the system resolver"
                    ),
                ))
            }
            None => return Err(invalid(target, "no host after `dns://`")),
        },
        None => rest,
    };
    let (host, port) = if let Some(v6) = name.strip_prefix('[') {
        let (host, after) = v6
            .split_once(']')
            .ok_or_else(|| invalid(target, "an IPv6 address needs its closing `]`"))?;
        let port = after
            .strip_prefix(':')
            .ok_or_else(|| invalid(target, "no port"))?;
        (host, port)
    } else {
        name.rsplit_once(':')
            .ok_or_else(|| invalid(target, "no port"))?
    };
    if host.is_empty() {
        return Err(invalid(target, "no host"));
    }
    if host.contains(['/', '?', '#', '@', ' ']) || (host.contains(':') && !name.starts_with('[')) {
        return Err(invalid(target, &format!("`{host}` is not a host name")));
    }
    let port: u16 = port
        .parse()
        .map_err(|_| invalid(target, &format!("`{port}` is not a port number")))?;
    if port == 0 {
        return Err(invalid(target, "port 0"));
    }
    Ok(Some(DnsTarget {
        host: host.to_string(),
        port,
    }))
}

/// One env-server to connect to.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServerEndpoint {
    /// What [`Client::connect_with`](crate::Client::connect_with) takes: the target as given,
    /// or, for an address found through a name, `ip:port` (`[ip]:port` for IPv6).
    pub endpoint: String,
    /// The DNS name the address was found through: the name a TLS certificate must carry.
    pub server_name: Option<String>,
    /// The target this endpoint came from, for messages.
    pub target: String,
}

impl ServerEndpoint {
    /// `options` for this endpoint: with TLS, a server found through a name is checked
    /// against that name (unless the options already name one).
    pub fn options(&self, options: &ConnectOptions) -> ConnectOptions {
        let mut options = options.clone();
        if let (Some(tls), Some(name)) = (options.tls.as_mut(), &self.server_name) {
            tls.server_name.get_or_insert_with(|| name.clone());
        }
        options
    }

    /// Where the endpoint came from, e.g. `10.0.0.5:50051 (dns:///env-server:50051)`.
    pub fn describe(&self) -> String {
        if self.endpoint == self.target {
            self.endpoint.clone()
        } else {
            format!("{} (from {})", self.endpoint, self.target)
        }
    }
}

/// Every address behind one `dns:` target, sorted and without repeats.
pub fn resolve_dns(
    target: &str,
    dns: &DnsTarget,
    resolver: &dyn Resolve,
) -> Result<Vec<SocketAddr>, ClientError> {
    let mut addrs = resolver.resolve(&dns.host, dns.port).map_err(|e| {
        ClientError::new(
            tonic::Code::Unavailable,
            format!("cannot resolve `{}` ({target}): {e}", dns.host),
        )
    })?;
    addrs.sort();
    addrs.dedup();
    if addrs.is_empty() {
        return Err(ClientError::new(
            tonic::Code::Unavailable,
            format!("`{}` ({target}) resolves to no address", dns.host),
        ));
    }
    Ok(addrs
        .into_iter()
        .map(|ip| SocketAddr::new(ip, dns.port))
        .collect())
}

/// `targets` as the servers to use: each `dns:` target becomes one endpoint per address of its
/// name, in address order; any other target (`http://…`, `https://…`, `host:port`) is one
/// endpoint as written. Fails on a malformed `dns:` target (INVALID_ARGUMENT) or a name that
/// does not resolve (UNAVAILABLE), naming it.
pub fn resolve_servers(
    targets: &[String],
    resolver: &dyn Resolve,
) -> Result<Vec<ServerEndpoint>, ClientError> {
    let mut out = vec![];
    for target in targets {
        match parse_dns(target)? {
            None => out.push(ServerEndpoint {
                endpoint: target.clone(),
                server_name: None,
                target: target.clone(),
            }),
            Some(dns) => {
                // An address literal names no certificate: leave TLS to check the address.
                let name = dns
                    .host
                    .parse::<IpAddr>()
                    .is_err()
                    .then(|| dns.host.clone());
                for addr in resolve_dns(target, &dns, resolver)? {
                    out.push(ServerEndpoint {
                        endpoint: addr.to_string(),
                        server_name: name.clone(),
                        target: target.clone(),
                    });
                }
            }
        }
    }
    Ok(out)
}

/// How many of `num_envs` instances each of `servers` servers gets: as even as possible, the
/// first ones taking one more. Fails if some server would get none.
pub fn spread(num_envs: usize, servers: usize) -> Result<Vec<usize>, ClientError> {
    if servers == 0 || num_envs < servers {
        return Err(ClientError::new(
            tonic::Code::InvalidArgument,
            format!("{num_envs} instances cannot be spread over {servers} servers"),
        ));
    }
    Ok((0..servers)
        .map(|k| num_envs / servers + usize::from(k < num_envs % servers))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ClientTls;

    fn dns(host: &str, port: u16) -> Option<DnsTarget> {
        Some(DnsTarget {
            host: host.into(),
            port,
        })
    }

    #[test]
    fn dns_targets_parse_in_every_form_grpc_names() {
        assert_eq!(
            parse_dns("dns:///env-server.ns.svc:50051").unwrap(),
            dns("env-server.ns.svc", 50051)
        );
        assert_eq!(parse_dns("dns:env-server:7").unwrap(), dns("env-server", 7));
        assert_eq!(parse_dns("dns:///[::1]:9").unwrap(), dns("::1", 9));
        assert_eq!(
            parse_dns("dns:///127.0.0.1:9").unwrap(),
            dns("127.0.0.1", 9)
        );
        assert_eq!(parse_dns("http://h:1").unwrap(), None);
        assert_eq!(parse_dns("h:1").unwrap(), None);
    }

    #[test]
    fn malformed_dns_targets_are_refused_naming_what_is_wrong() {
        for (target, why) in [
            ("dns:///env-server", "no port"),
            ("dns:///:50051", "no host"),
            ("dns:///h:http", "not a port number"),
            ("dns:///h:70000", "not a port number"),
            ("dns:///h:0", "port 0"),
            ("dns://8.8.8.8/h:1", "authority"),
            ("dns://h:1", "no host after"),
            ("dns:///[::1:1", "closing"),
            ("dns:///::1:1", "not a host name"),
            ("dns:///a/b:1", "not a host name"),
        ] {
            let e = parse_dns(target).unwrap_err();
            assert_eq!(e.code, tonic::Code::InvalidArgument, "{target}");
            assert!(
                e.message.contains(why) && e.message.contains(target),
                "{target}: {e}"
            );
        }
    }

    fn two_pods(host: &str, _port: u16) -> std::io::Result<Vec<IpAddr>> {
        match host {
            // Out of order and repeated, as DNS answers may be.
            "env-server.test" => Ok(vec![
                "10.0.0.7".parse().unwrap(),
                "10.0.0.5".parse().unwrap(),
                "10.0.0.7".parse().unwrap(),
            ]),
            "empty.test" => Ok(vec![]),
            _ => Err(std::io::Error::other("no such name")),
        }
    }

    #[test]
    fn a_name_expands_to_every_address_sorted_and_keeps_its_name_for_tls() {
        let targets = vec![
            "dns:///env-server.test:50051".to_string(),
            "http://127.0.0.1:1".to_string(),
        ];
        let servers = resolve_servers(&targets, &two_pods).unwrap();
        let endpoints: Vec<_> = servers.iter().map(|s| s.endpoint.as_str()).collect();
        assert_eq!(
            endpoints,
            ["10.0.0.5:50051", "10.0.0.7:50051", "http://127.0.0.1:1"]
        );
        assert_eq!(servers[0].server_name.as_deref(), Some("env-server.test"));
        assert_eq!(servers[2].server_name, None);
        assert_eq!(
            servers[0].describe(),
            "10.0.0.5:50051 (from dns:///env-server.test:50051)"
        );
        // With TLS the certificate is checked against the name; without, nothing changes.
        let tls = ConnectOptions {
            token: None,
            tls: Some(ClientTls::with_ca(b"ca".to_vec())),
            timeout: None,
        };
        let o = servers[0].options(&tls);
        assert_eq!(
            o.tls.unwrap().server_name.as_deref(),
            Some("env-server.test")
        );
        assert!(servers[0].options(&ConnectOptions::default()).tls.is_none());
        // An address literal keeps no name; IPv6 addresses are bracketed.
        let v6 = |_: &str, _: u16| Ok(vec!["::1".parse().unwrap()]);
        let s = resolve_servers(&["dns:///[::1]:9".to_string()], &v6).unwrap();
        assert_eq!(s[0].endpoint, "[::1]:9");
        assert_eq!(s[0].server_name, None);
    }

    #[test]
    fn names_that_do_not_resolve_fail_unavailable_naming_the_name() {
        for target in ["dns:///missing.test:1", "dns:///empty.test:1"] {
            let e = resolve_servers(&[target.to_string()], &two_pods).unwrap_err();
            assert_eq!(e.code, tonic::Code::Unavailable, "{target}");
            assert!(e.message.contains(target), "{e}");
        }
    }

    #[test]
    fn instances_spread_as_evenly_as_possible() {
        assert_eq!(spread(5, 2).unwrap(), [3, 2]);
        assert_eq!(spread(8, 4).unwrap(), [2, 2, 2, 2]);
        assert_eq!(spread(3, 3).unwrap(), [1, 1, 1]);
        assert_eq!(spread(1, 2).unwrap_err().code, tonic::Code::InvalidArgument);
        assert!(spread(1, 0).is_err());
    }
}
