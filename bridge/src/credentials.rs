//! A split run's credentials over TLS (`tls/` endpoints): one certificate authority of the
//! run's own, a certificate per side signed by it, and what Zenoh is told to do with them:
//! mutual TLS (each side proves itself with its certificate; a host without one signed by
//! this CA cannot open a link at all) and access control keyed on the certificate's common
//! name (each side may put only its own topics; any other name is denied everything).
//!
//! The files (`quadctl` creates them on first use; never committed):
//!
//! | file | where |
//! |---|---|
//! | `ca.pem` | both hosts |
//! | `ca.key` | the host that created them only (it signs) |
//! | `plant.pem`, `plant.key` | the plant side |
//! | `controller.pem`, `controller.key` | the controller side |

use crate::endpoint::Endpoint;
use crate::key::{key_expr, VehicleId};
use crate::role::Role;
use std::path::Path;

pub const CA_CERT: &str = "ca.pem";
pub const CA_KEY: &str = "ca.key";

pub fn cert_file(role: Role) -> &'static str {
    match role {
        Role::Plant => "plant.pem",
        Role::Controller => "controller.pem",
    }
}

pub fn key_file(role: Role) -> &'static str {
    match role {
        Role::Plant => "plant.key",
        Role::Controller => "controller.key",
    }
}

/// The common name of a side's certificate: what the access control knows it by.
pub fn common_name(role: Role) -> &'static str {
    match role {
        Role::Plant => "quad-plant",
        Role::Controller => "quad-controller",
    }
}

/// The files a host of `role` needs.
pub fn needed(role: Role) -> [&'static str; 3] {
    [CA_CERT, cert_file(role), key_file(role)]
}

/// Whether a side's link is TLS: every endpoint `tls/` or `quic/` (TLS 1.3 over UDP: QUIC
/// datagrams) (true) or none (false). A mix is refused: a plain link beside a TLS one would
/// bypass the credentials.
pub fn uses_tls<'a>(endpoints: impl IntoIterator<Item = &'a Endpoint>) -> Result<bool, String> {
    let (mut tls, mut all) = (0, 0);
    for e in endpoints {
        all += 1;
        tls += usize::from(e.protocol.secured());
    }
    if tls > 0 && tls != all {
        return Err("--listen / --connect: either every endpoint is tls/ or quic/, or none is (a plain link beside a TLS one would bypass the credentials)".into());
    }
    Ok(tls > 0)
}

/// The first file a side of `role` needs that `dir` lacks.
pub fn missing(dir: &Path, role: Role) -> Option<&'static str> {
    needed(role).into_iter().find(|f| !dir.join(f).is_file())
}

/// The other side.
pub fn peer(role: Role) -> Role {
    match role {
        Role::Plant => Role::Controller,
        Role::Controller => Role::Plant,
    }
}

/// The topics `role` puts on the link.
fn put_keys(role: Role, vehicle: &VehicleId) -> Vec<String> {
    role.sends().map(|t| key_expr(vehicle, t)).collect()
}

/// Zenoh configuration entries (key, JSON5 value) for a host of `role` with its credentials in
/// `dir`: mutual TLS and the access control. Server names are not checked (hosts are reached
/// by address, which changes). The listening side trusts only the run's CA for the client
/// certificate it demands; the connecting side's trust store is Zenoh's: the run's CA *and*
/// the public web CAs, so a listener with any publicly signed certificate completes the
/// handshake. The access control is what stops it there: its certificate's name is not the
/// other side's, and that name is granted nothing.
pub fn zenoh_entries(dir: &Path, role: Role, vehicle: &VehicleId) -> Vec<(String, String)> {
    let path = |f: &str| {
        serde_json::to_string(&dir.join(f).to_string_lossy()).unwrap_or_else(|_| "\"\"".into())
    };
    let tls = "transport/link/tls";
    let mut e = vec![
        (format!("{tls}/root_ca_certificate"), path(CA_CERT)),
        (format!("{tls}/listen_certificate"), path(cert_file(role))),
        (format!("{tls}/listen_private_key"), path(key_file(role))),
        (format!("{tls}/connect_certificate"), path(cert_file(role))),
        (format!("{tls}/connect_private_key"), path(key_file(role))),
        (format!("{tls}/enable_mtls"), "true".into()),
        (format!("{tls}/verify_name_on_connect"), "false".into()),
    ];
    let other = peer(role);
    let all = format!("quad/{vehicle}/**");
    let acl = serde_json::json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": [
            {
                // What the other side may send us: its own topics only (the plant's certificate
                // cannot command the motors).
                "id": "peer-puts",
                "messages": ["put"],
                "flows": ["ingress"],
                "permission": "allow",
                "key_exprs": put_keys(other, vehicle),
            },
            {
                "id": "own-puts",
                "messages": ["put"],
                "flows": ["egress"],
                "permission": "allow",
                "key_exprs": put_keys(role, vehicle),
            },
            {
                // Subscriptions, the session offer and the clock pings, both ways.
                "id": "declarations-and-queries",
                "messages": ["declare_subscriber", "declare_queryable", "query", "reply"],
                "flows": ["ingress", "egress"],
                "permission": "allow",
                "key_exprs": [all],
            },
        ],
        "subjects": [
            { "id": "peer", "cert_common_names": [common_name(other)] },
        ],
        "policies": [
            { "rules": ["peer-puts", "own-puts", "declarations-and-queries"], "subjects": ["peer"] },
        ],
    });
    e.push(("access_control".into(), acl.to_string()));
    e
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_link_is_all_tls_or_none() {
        let e = |v: &str| Endpoint::parse("--listen", v).expect("endpoint");
        let (t, u) = (e("tls/0.0.0.0:7447"), e("udp/0.0.0.0:7448"));
        assert_eq!(uses_tls([&t, &t]), Ok(true));
        assert_eq!(uses_tls([&u]), Ok(false));
        assert_eq!(uses_tls([]), Ok(false));
        assert!(uses_tls([&t, &u])
            .expect_err("a mix")
            .contains("every endpoint is tls/ or quic/, or none"));
        let q = e("quic/0.0.0.0:7447");
        assert_eq!(uses_tls([&q, &t]), Ok(true));
        assert!(uses_tls([&q, &u]).is_err());
    }

    #[test]
    fn each_side_may_put_only_its_own_topics() {
        let v = VehicleId::new("v3").expect("id");
        let e = zenoh_entries(Path::new("/c"), Role::Plant, &v);
        let acl: serde_json::Value = serde_json::from_str(&e.last().expect("acl").1).expect("json");
        assert_eq!(acl["default_permission"], "deny");
        let rule = |id: &str| {
            acl["rules"]
                .as_array()
                .and_then(|r| r.iter().find(|r| r["id"] == id))
                .expect(id)
                .clone()
        };
        let inbound = rule("peer-puts")["key_exprs"].to_string();
        assert!(inbound.contains("quad/v3/motor"), "{inbound}");
        assert!(!inbound.contains("quad/v3/imu"), "{inbound}");
        let outbound = rule("own-puts")["key_exprs"].to_string();
        assert!(outbound.contains("quad/v3/imu") && !outbound.contains("motor"));
        assert_eq!(
            acl["subjects"][0]["cert_common_names"][0],
            common_name(Role::Controller)
        );
        let keys: Vec<&str> = e.iter().map(|(k, _)| k.as_str()).collect();
        assert!(keys.contains(&"transport/link/tls/enable_mtls"));
        assert!(e
            .iter()
            .any(|(k, v)| k.ends_with("listen_private_key") && v == "\"/c/plant.key\""));
    }
}
