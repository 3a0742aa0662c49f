//! Zenoh endpoints as `quad-bridge --listen/--connect` take them: `<proto>/<host>:<port>`, with
//! the protocols the bridge is built with (an IPv6 host in brackets). Checked here, before a session is opened, so a typo
//! is a clear error naming the flag, the value and what is allowed.

use std::fmt;

pub const ALLOWED: &str =
    "tcp/<host>:<port>, tls/<host>:<port>, udp/<host>:<port> or quic/<host>:<port>, port 1-65535";

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Protocol {
    Tcp,
    Tls,
    Udp,
    /// QUIC datagrams: UDP's behaviour (unreliable, no head-of-line blocking) with TLS 1.3.
    Quic,
}

impl Protocol {
    pub fn name(self) -> &'static str {
        match self {
            Protocol::Tcp => "tcp",
            Protocol::Tls => "tls",
            Protocol::Udp => "udp",
            Protocol::Quic => "quic",
        }
    }

    /// Whether the link carries the run's credentials (TLS: `tls/`, `quic/`).
    pub fn secured(self) -> bool {
        matches!(self, Protocol::Tls | Protocol::Quic)
    }
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Endpoint {
    pub protocol: Protocol,
    pub host: String,
    pub port: u16,
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{flag} {value:?}: {reason} (allowed: {ALLOWED})")]
pub struct EndpointError {
    pub flag: String,
    pub value: String,
    pub reason: String,
}

impl Endpoint {
    /// Parses `value` given to `flag` (the flag names the error).
    pub fn parse(flag: &str, value: &str) -> Result<Self, EndpointError> {
        let err = |reason: &str| EndpointError {
            flag: flag.to_string(),
            value: value.to_string(),
            reason: reason.to_string(),
        };
        let (proto, rest) = value.split_once('/').ok_or_else(|| err("no protocol"))?;
        let protocol = match proto {
            "tcp" => Protocol::Tcp,
            "tls" => Protocol::Tls,
            "udp" => Protocol::Udp,
            "quic" => Protocol::Quic,
            _ => return Err(err(&format!("unknown protocol {proto:?}"))),
        };
        let (host, port) = rest.rsplit_once(':').ok_or_else(|| err("no port"))?;
        // An IPv6 literal comes in brackets: [::1]:7447.
        let bare = host
            .strip_prefix('[')
            .and_then(|h| h.strip_suffix(']'))
            .unwrap_or(host);
        if bare.is_empty() {
            return Err(err("no host"));
        }
        if bare.len() == host.len() && host.contains(':') {
            return Err(err("an IPv6 host goes in brackets, [::1]"));
        }
        if let Some(c) = bare
            .chars()
            .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | ':' | '_')))
        {
            return Err(err(&format!("{c:?} in the host")));
        }
        let port: u16 = port
            .parse()
            .ok()
            .filter(|p| *p > 0)
            .ok_or_else(|| err(&format!("port {port:?}")))?;
        Ok(Self {
            protocol,
            host: host.to_string(),
            port,
        })
    }
}

impl fmt::Display for Endpoint {
    /// Zenoh's own locator syntax.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}:{}", self.protocol.name(), self.host, self.port)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_parse_and_print_as_zenoh_locators() {
        for v in [
            "tcp/10.0.0.2:7447",
            "tls/pi.local:7448",
            "quic/10.0.0.2:7447",
            "udp/[::1]:7447",
            "tcp/0.0.0.0:7447",
        ] {
            let e = Endpoint::parse("--connect", v).expect(v);
            assert_eq!(e.to_string(), v);
        }
        assert_eq!(
            Endpoint::parse("--listen", "tls/gcs:1")
                .expect("tls")
                .protocol,
            Protocol::Tls
        );
    }

    #[test]
    fn a_bad_endpoint_names_the_flag_the_value_and_the_reason() {
        for (v, why) in [
            ("10.0.0.2:7447", "no protocol"),
            ("tcp10.0.0.2", "no protocol"),
            ("ws/h:1", "unknown protocol"),
            ("tcp/h", "no port"),
            ("tcp/:7447", "no host"),
            ("tcp/h:0", "port"),
            ("tcp/h:70000", "port"),
            ("tcp/h st:1", "in the host"),
            ("tcp/::1:7447", "in brackets"),
            ("tcp/fe80::1", "in brackets"),
        ] {
            let e = Endpoint::parse("--connect", v).expect_err(v);
            let s = e.to_string();
            assert!(s.starts_with(&format!("--connect {v:?}")), "{s}");
            assert!(s.contains(why) && s.contains(ALLOWED), "{v}: {s}");
        }
    }
}
