//! A split run (issue 15) across two network namespaces joined by a veth pair, over UDP, on a
//! bad link: every packet delayed 2 ms ± 1 ms each way and 1 % of them lost each way. The
//! vehicle does not diverge, and the bridges' reports show what the link did: the transit
//! (delay) and the frames lost. Loss: an nftables `numgen random` rule on the plant side's
//! veth. Delay: netem where this kernel has it, else (this VM: "Specified qdisc kind is
//! unknown") a delaying UDP relay in the controller's namespace, in the path between the two
//! bridges; the test says which. Root only; addresses only inside its own namespaces. The
//! bounds are physical (the delay injected, the loss rate drawn), never a timing of this
//! host: a stalled VM pauses the relay with everything else.

mod common;

use common::netns::{wait_for_plant_side, DelayRelay, NetnsPair, ADDR_A};
use common::{json, serial, short_scenario, text};
use serde_json::Value;
use std::net::SocketAddr;
use std::time::Duration;

const DELAY: Duration = Duration::from_millis(2);
const JITTER: Duration = Duration::from_millis(1);
const LOSS_PERCENT: u32 = 1;

/// Frames and frames lost (gaps in the sender's sequence) over every topic one side received.
fn received(report: &Value) -> (u64, u64) {
    let mut t = (0, 0);
    for c in report["received"]
        .as_object()
        .into_iter()
        .flat_map(|o| o.values())
    {
        t.0 += c["frames"].as_u64().unwrap_or(0);
        t.1 += c["gaps"].as_u64().unwrap_or(0);
    }
    t
}

#[test]
fn a_delayed_lossy_link_costs_frames_not_the_vehicle() {
    let _g = serial();
    let Some(net) = NetnsPair::for_link_test() else {
        return;
    };
    let (_tmp, dir) = common::scratch_dir();
    let d = dir.as_path();
    let scen = short_scenario(d, 20.0);
    let q = common::quadctl_bin();
    let (plant, ctrl) = (d.join("plant"), d.join("ctrl"));

    net.lose(LOSS_PERCENT);
    let plant_endpoint = format!("udp/{ADDR_A}:7447");
    // The delay: netem if the kernel has it, else the relay (the controller then connects to
    // the relay in its own namespace, which forwards over the veth).
    let (how, connect, relay) = if net.netem_delay(2, 1) {
        ("netem", plant_endpoint.clone(), None)
    } else {
        let listen: SocketAddr = "127.0.0.1:7448".parse().expect("addr");
        let up: SocketAddr = format!("{ADDR_A}:7447").parse().expect("addr");
        let r = DelayRelay::start(&net.b, listen, up, DELAY, JITTER, 15)
            .expect("the delaying relay starts in the controller's namespace");
        (
            "a delaying UDP relay (no netem here)",
            format!("udp/{listen}"),
            Some(r),
        )
    };
    eprintln!(
        "link: {} ms ± {} ms each way by {how}; {LOSS_PERCENT} % loss each way by nftables",
        DELAY.as_millis(),
        JITTER.as_millis()
    );

    let mut p = net.side(
        &net.a,
        &q,
        common::plant_side_args(&scen, &plant, &plant_endpoint),
    );
    wait_for_plant_side(&plant);
    // The sample's wait covers the link: 3 ms at most here, on top of the default 2.5 ms
    // for the sensors' own pipeline (docs/hil.md).
    let mut c = net.side(
        &net.b,
        &q,
        common::controller_side_args(&ctrl, &connect)
            .into_iter()
            .chain(["--imu-grace-us", "6000"].map(Into::into)),
    );
    let co = c.take().wait_with_output().expect("controller side ends");
    let po = p.take().wait_with_output().expect("plant side ends");
    assert!(co.status.success(), "controller side: {}", text(&co));
    assert!(po.status.success(), "plant side: {}", text(&po));
    let lost_by_rule = net.lost_packets();
    eprintln!("nftables dropped {lost_by_rule} packets");
    if let Some(r) = &relay {
        for (way, s) in [
            ("to plant", &r.to_upstream),
            ("to controller", &r.to_client),
        ] {
            let s = s.lock().expect("stats");
            eprintln!(
                "relay {way}: {} datagrams held p5/p50/p95 {:.2}/{:.2}/{:.2} ms",
                s.datagrams,
                s.held_quantile_ms(0.05),
                s.held_quantile_ms(0.5),
                s.held_quantile_ms(0.95)
            );
        }
    }

    // No divergence: both records within 1 m of the reference throughout (the soak's bound).
    for side in [&plant, &ctrl] {
        let s = json(&side.join("summary.json"));
        for axis in ["x", "y", "z"] {
            let m = s["adrc"][axis]["max_abs_error"].as_f64().expect("max");
            let r = s["adrc"][axis]["rms_error"].as_f64().expect("rms");
            eprintln!("{}: {axis} rms {r:.4} m, max {m:.3} m", side.display());
            assert!(m < 1.0, "{axis}: max error {m} m on {}", side.display());
        }
    }

    // The report shows the delay: each side's transit median within the delay injected
    // (every datagram held 1..3 ms; in order, so a burst's later ones wait for the earlier
    // ones, still within 3 ms), with 0.5 ms for Zenoh's own time and the clock estimate's
    // error (tens of µs), the loss: gaps near 1 % of the frames (20 000 truth frames at
    // 1 kHz: 200 ± 14 expected; the bound is 0.2..3 %), and the run's table prints both.
    for (side, out) in [(&plant, &po), (&ctrl, &co)] {
        let t = json(&side.join("timing.json"));
        let r = &t["bridge"]["report"];
        let (frames, gaps) = received(r);
        let share = gaps as f64 / (frames + gaps) as f64;
        eprintln!(
            "{}: {frames} frames received, {gaps} lost ({:.2} %)",
            side.display(),
            share * 100.0
        );
        assert!(
            (0.002..=0.03).contains(&share),
            "{}: {gaps} of {} frames lost on a {LOSS_PERCENT} % link: {r:#}",
            side.display(),
            frames + gaps
        );
        for (topic, tr) in r["received_transit"].as_object().expect("transit") {
            let n = tr["count"].as_u64().unwrap_or(0);
            if n < 100 {
                continue;
            }
            let p50 = tr["p50_ns"].as_f64().expect("p50") * 1e-6;
            eprintln!(
                "{}: {topic} transit p50 {p50:.2} ms, p99 {:.2} ms, max {:.2} ms ({n} frames)",
                side.display(),
                tr["p99_ns"].as_f64().unwrap_or(f64::NAN) * 1e-6,
                tr["max_ns"].as_f64().unwrap_or(f64::NAN) * 1e-6
            );
            assert!(
                (1.0..=3.5).contains(&p50),
                "{}: {topic} transit median {p50} ms on a 2 ± 1 ms link: {tr:#}",
                side.display()
            );
        }
        let table = String::from_utf8_lossy(&out.stdout);
        assert!(
            table.contains("transit p50/p99/max µs"),
            "{}: the run's table shows no link line:\n{table}",
            side.display()
        );
    }
}
