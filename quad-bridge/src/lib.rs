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

/// How the link is watched and re-made after a loss. Zenoh's defaults (a 10 s lease, a 10 s
/// open timeout, retries 1 s, 2 s, 4 s apart) kept a controller blind 1 s to 10 s past the
/// end of a 1 s cut; with these the link is back within a lease of the cut's start, or a
/// retry of its end, whichever is later. In the bridge's report.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct LinkTiming {
    /// The first wait before the connecting side tries a lost link again (ms); doubled after
    /// each failed attempt.
    pub reconnect_first_ms: u64,
    /// The longest wait between two attempts (ms).
    pub reconnect_max_ms: u64,
    /// How long an attempt may take (ms): a handshake datagram lost (the link still down) is
    /// never resent, so this is what a lost attempt costs.
    pub open_timeout_ms: u64,
    /// How long a link may stay silent before it is taken for dead (ms).
    pub lease_ms: u64,
}

/// What every bridge and probe uses.
pub const LINK_TIMING: LinkTiming = LinkTiming {
    reconnect_first_ms: 50,
    reconnect_max_ms: 250,
    // Zenoh's handshake (two round trips) and QUIC's (one or two more) over a link of up to
    // about 200 ms round trip.
    open_timeout_ms: 1000,
    // Longer than a short silent outage (a Wi-Fi hiccup, a 1 s cut in the middle), which the
    // transport then rides out without a new handshake.
    lease_ms: 2000,
};

/// A Zenoh peer on exactly the endpoints named (no multicast scouting, no gossip to other
/// locators), on [`LINK_TIMING`], with `extra` configuration entries (key, JSON5 value) on
/// top: the TLS and access-control entries of `bridge::credentials`.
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
    // A link whose send fails (a cable pulled at this host, a local firewall: EPERM,
    // ENETUNREACH) is closed at once, and the connecting side opens a new one: retry from
    // 50 ms, doubling to at most 250 ms (four handshake datagrams a second while the peer is
    // away). Zenoh's default waits 1 s after a failed attempt, then 2 s, 4 s: one unlucky
    // first attempt after a 1 s cut kept the controller blind a second more (link_loss, CI of
    // 50b656a).
    let t = LINK_TIMING;
    set(
        "connect/retry",
        &format!(
            "{{ period_init_ms: {}, period_max_ms: {}, period_increase_factor: 2 }}",
            t.reconnect_first_ms, t.reconnect_max_ms
        ),
    )?;
    set(
        "transport/unicast/open_timeout",
        &t.open_timeout_ms.to_string(),
    )?;
    // The peer whose sends did not fail keeps its transport until the lease runs out, and
    // refuses the reconnect meanwhile (MAX_LINKS): with Zenoh's 10 s lease, a 1 s cable pull
    // at the controller host blinded it for 10 s. Keep-alives every lease / 4 when idle (the
    // stream itself is 1 kHz).
    set("transport/link/tx/lease", &t.lease_ms.to_string())?;
    set("transport/link/tx/keep_alive", "4")?;
    for (k, v) in extra {
        set(&k, &v)?;
    }
    Ok(c)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_peer_config_carries_the_link_timing() {
        let e = Endpoint::parse("--connect", "udp/127.0.0.1:7447").expect("endpoint");
        let c = peer_config(&[], &[e], []).expect("config");
        let get = |k: &str| -> serde_json::Value {
            serde_json::from_str(&c.get_json(k).expect(k)).expect("json")
        };
        let t = LINK_TIMING;
        let retry = get("connect/retry");
        assert_eq!(retry["period_init_ms"], t.reconnect_first_ms, "{retry}");
        assert_eq!(retry["period_max_ms"], t.reconnect_max_ms, "{retry}");
        assert_eq!(retry["period_increase_factor"], 2.0, "{retry}");
        assert_eq!(get("transport/unicast/open_timeout"), t.open_timeout_ms);
        assert_eq!(get("transport/link/tx/lease"), t.lease_ms);
        assert_eq!(get("transport/link/tx/keep_alive"), 4);
        assert_eq!(get("scouting/multicast/enabled"), false);
    }
}
