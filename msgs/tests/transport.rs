//! `RtIpc` (the product's `Transport`) against plain `iceoryx2::service::ipc::Service`: the two
//! differ only in a process-local handle type, so they must share services, shared memory and
//! node files. Both directions, in one process (two nodes) and across two processes.

mod common;

use common::*;
use msgs::iceoryx2::node::{Node, NodeState, NodeView};
use msgs::iceoryx2::prelude::*;
use msgs::*;
use std::time::{Duration, Instant};

fn names(test: &str) -> ServiceNames {
    ServiceNames::new(&format!("x{}_{test}", std::process::id())).expect("names")
}

fn quiet() {
    set_log_level(LogLevel::Error);
}

/// Sends `msg` from a node of service type `P` to a node of type `S`, both ways of loaning.
fn deliver<P: Service, S: Service, M: Message + PartialEq>(
    from: &Node<P>,
    to: &Node<S>,
    n: &ServiceNames,
    msg: M,
) {
    let svc_to = open_service::<S, M>(to, n).expect("service (subscriber side)");
    let svc_from = open_service::<P, M>(from, n).expect("service (publisher side)");
    let sub = subscriber(&svc_to).expect("subscriber");
    let publ = publisher(&svc_from).expect("publisher");
    assert_eq!(publ.send_copy(msg).expect("send"), 1, "{:?}", M::TOPIC);
    let got = *sub.receive().expect("receive").expect("a sample").payload();
    assert_eq!(got, msg);
    let mut next = msg;
    next.header_mut().seq += 1;
    let s = publ.loan_uninit().expect("loan").write_payload(next);
    assert_eq!(s.send().expect("send"), 1);
    let got = *sub.receive().expect("receive").expect("a sample").payload();
    assert_eq!(got, next);
    assert_eq!(got.validate(RUN), Ok(()));
}

#[test]
fn rtipc_and_ipc_service_nodes_exchange_every_message_type() {
    quiet();
    let n = names("both");
    let rt = NodeBuilder::new().create::<RtIpc>().expect("RtIpc node");
    let plain = NodeBuilder::new()
        .create::<ipc::Service>()
        .expect("ipc node");
    // RtIpc publishes, ipc::Service receives ...
    deliver(&rt, &plain, &n, imu(1));
    deliver(&rt, &plain, &n, truth(1));
    deliver(&rt, &plain, &n, telemetry(1));
    deliver(&rt, &plain, &n, control(1));
    // ... and the other way round.
    deliver(&plain, &rt, &n, gps(1));
    deliver(&plain, &rt, &n, motor(1));
    deliver(&plain, &rt, &n, health(1));
    deliver(&plain, &rt, &n, measured(1));
    deliver(&plain, &rt, &n, baro(1));
}

#[test]
fn events_and_node_listing_cross_the_service_types() {
    quiet();
    let n = names("event");
    let rt = NodeBuilder::new().create::<RtIpc>().expect("RtIpc node");
    let plain = NodeBuilder::new()
        .create::<ipc::Service>()
        .expect("ipc node");
    let name = ServiceName::new(n.imu()).expect("name");
    let ev_rt = rt
        .service_builder(&name)
        .event()
        .open_or_create()
        .expect("event");
    let ev_plain = plain
        .service_builder(&name)
        .event()
        .open()
        .expect("open event");
    let listener = ev_plain.listener_builder().create().expect("listener");
    let notifier = ev_rt.notifier_builder().create().expect("notifier");
    notifier
        .notify_with_custom_event_id(EventId::new(7))
        .expect("notify");
    let mut ids = Vec::new();
    listener
        .timed_wait(|e| ids.push(e.id.as_value()), Duration::from_secs(5))
        .expect("wait");
    assert_eq!(ids, vec![7]);
    // The node registry is shared: a plain listing sees the RtIpc node alive.
    let mut alive = Vec::new();
    Node::<ipc::Service>::list(Config::global_config(), |s| {
        if let NodeState::Alive(v) = s {
            alive.push(*v.id());
        }
        CallbackProgression::Continue
    })
    .expect("list");
    assert!(
        alive.contains(rt.id()),
        "RtIpc node not listed by ipc::Service"
    );
}

const CHILD_ENV: &str = "MSGS_INTEROP_CHILD_PREFIX";

/// The other process of [`rtipc_process_and_ipc_service_process_exchange`]: plain
/// `ipc::Service`. Receives an IMU sample, answers with a control message carrying its seq.
/// Does nothing unless started by that test.
#[test]
#[ignore = "helper process, started by rtipc_process_and_ipc_service_process_exchange"]
fn interop_child() {
    let Ok(prefix) = std::env::var(CHILD_ENV) else {
        return;
    };
    quiet();
    let n = ServiceNames::new(&prefix).expect("names");
    let node = NodeBuilder::new().create::<ipc::Service>().expect("node");
    let imu_sub = subscriber(&open_service::<_, ImuSample>(&node, &n).expect("imu")).expect("sub");
    let ctl_pub = publisher(&open_service::<_, RunControl>(&node, &n).expect("ctl")).expect("pub");
    let deadline = Instant::now() + Duration::from_secs(30);
    let got = loop {
        if let Some(s) = imu_sub.receive().expect("receive") {
            break *s.payload();
        }
        assert!(Instant::now() < deadline, "child: no IMU sample");
        std::thread::sleep(Duration::from_millis(2));
    };
    assert_eq!(got, imu(got.header.seq), "child: payload differs");
    for _ in 0..500 {
        ctl_pub.send_copy(control(got.header.seq)).expect("send");
        std::thread::sleep(Duration::from_millis(10));
        if std::path::Path::new(&format!("/tmp/{prefix}.done")).exists() {
            break;
        }
    }
}

#[test]
fn rtipc_process_and_ipc_service_process_exchange() {
    quiet();
    let n = names("proc");
    let done = format!("/tmp/{}.done", n.prefix());
    let _ = std::fs::remove_file(&done);
    let node = NodeBuilder::new().create::<Transport>().expect("node");
    let imu_pub = publisher(&open_service::<_, ImuSample>(&node, &n).expect("imu")).expect("pub");
    let ctl_sub = subscriber(&open_service::<_, RunControl>(&node, &n).expect("ctl")).expect("sub");
    let mut child = std::process::Command::new(std::env::current_exe().expect("exe"))
        .args(["--exact", "interop_child", "--ignored", "--nocapture"])
        .env(CHILD_ENV, n.prefix())
        .stdout(std::process::Stdio::null())
        .spawn()
        .expect("spawn child");
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut seq = 0;
    let answer = loop {
        imu_pub.send_copy(imu(seq)).expect("send");
        if let Some(s) = ctl_sub.receive().expect("receive") {
            break Some(*s.payload());
        }
        if Instant::now() > deadline {
            break None;
        }
        if let Some(status) = child.try_wait().expect("wait") {
            panic!("child exited early: {status}");
        }
        seq += 1;
        std::thread::sleep(Duration::from_millis(10));
    };
    std::fs::write(&done, b"").expect("done file");
    let status = child.wait().expect("child");
    let _ = std::fs::remove_file(&done);
    let answer = answer.expect("no answer from the ipc::Service process");
    assert_eq!(answer, control(answer.header.seq));
    assert!(answer.header.seq <= seq);
    assert!(status.success(), "child failed: {status}");
}
