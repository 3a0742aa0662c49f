//! What the crate's two binaries share (`quad-bridge`, the bridge process, and `quad-probe`,
//! the diagnostic): the Zenoh session they open and the side they are told to act as.

use anyhow::Result;
use bridge::endpoint::Endpoint;
use bridge::role::Role;

/// A side of a split run, as a command-line value.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum RoleArg {
    Controller,
    Plant,
}

impl From<RoleArg> for Role {
    fn from(r: RoleArg) -> Self {
        match r {
            RoleArg::Controller => Role::Controller,
            RoleArg::Plant => Role::Plant,
        }
    }
}

/// A Zenoh peer on exactly the endpoints named (no multicast scouting, no gossip to other
/// locators), with `extra` configuration entries (key, JSON5 value) on top: the TLS and
/// access-control entries of `bridge::credentials`.
pub fn peer_config(
    listen: &[Endpoint],
    connect: &[Endpoint],
    extra: impl IntoIterator<Item = (String, String)>,
) -> Result<zenoh::Config> {
    let mut c = zenoh::Config::default();
    let list = |e: &[Endpoint]| {
        serde_json::to_string(&e.iter().map(|e| e.to_string()).collect::<Vec<_>>())
            .unwrap_or_else(|_| "[]".into())
    };
    let mut set = |k: &str, v: &str| {
        c.insert_json5(k, v)
            .map_err(|e| anyhow::anyhow!("zenoh config {k} = {v}: {e}"))
    };
    set("mode", r#""peer""#)?;
    set("listen/endpoints", &list(listen))?;
    set("connect/endpoints", &list(connect))?;
    set("scouting/multicast/enabled", "false")?;
    set("scouting/gossip/enabled", "false")?;
    for (k, v) in extra {
        set(&k, &v)?;
    }
    Ok(c)
}
