//! Every message type through iceoryx2 in one process, via the shared service function.
//! Each test uses its own run prefix, so parallel tests share no service.

mod common;

use common::*;
use msgs::iceoryx2::node::Node;
use msgs::iceoryx2::prelude::*;
use msgs::*;

fn names(test: &str) -> ServiceNames {
    ServiceNames::new(&format!("t{}_{test}", std::process::id())).expect("names")
}

fn quiet() {
    set_log_level(LogLevel::Error);
}

fn roundtrip<S: Service, M: Message + PartialEq>(node: &Node<S>, names: &ServiceNames, msg: M) {
    let svc = open_service::<S, M>(node, names).expect("service");
    // Subscriber first: samples sent before a subscriber exists are not delivered to it.
    let sub = subscriber(&svc).expect("subscriber");
    let publ = publisher(&svc).expect("publisher");
    assert_eq!(publ.send_copy(msg).expect("send"), 1, "{:?}", M::TOPIC);
    let got = *sub.receive().expect("receive").expect("a sample").payload();
    assert_eq!(got, msg);
    assert_eq!(got.validate(RUN), Ok(()));
    // The zero-copy path: loan, write in place, send.
    let mut next = msg;
    next.header_mut().seq += 1;
    let sample = publ.loan_uninit().expect("loan").write_payload(next);
    assert_eq!(sample.send().expect("send"), 1);
    let mut inbox = Inbox::<M>::new(RUN);
    assert_eq!(inbox.drain(&sub).expect("drain"), 1);
    assert_eq!(inbox.latest(), Some(&next));
    assert_eq!(inbox.rejected, 0);
}

#[test]
fn every_message_round_trips_over_ipc() {
    quiet();
    let node = NodeBuilder::new().create::<Transport>().expect("node");
    let n = names("ipc");
    roundtrip(&node, &n, truth(7));
    roundtrip(&node, &n, imu(7));
    roundtrip(&node, &n, gps(7));
    roundtrip(&node, &n, motor(7));
    roundtrip(&node, &n, telemetry(7));
    roundtrip(&node, &n, health(7));
    roundtrip(&node, &n, control(7));
    roundtrip(&node, &n, measured(7));
    roundtrip(&node, &n, baro(7));
}

#[test]
fn every_message_round_trips_over_local() {
    quiet();
    let node = NodeBuilder::new().create::<local::Service>().expect("node");
    let n = names("local");
    roundtrip(&node, &n, truth(1));
    roundtrip(&node, &n, imu(1));
    roundtrip(&node, &n, gps(1));
    roundtrip(&node, &n, motor(1));
    roundtrip(&node, &n, telemetry(1));
    roundtrip(&node, &n, health(1));
    roundtrip(&node, &n, control(1));
    roundtrip(&node, &n, measured(1));
    roundtrip(&node, &n, baro(1));
}

#[test]
fn a_second_node_opens_the_same_service_and_receives() {
    quiet();
    let n = names("open");
    let a = NodeBuilder::new().create::<Transport>().expect("node a");
    let b = NodeBuilder::new().create::<Transport>().expect("node b");
    let svc_a = open_service::<_, ImuSample>(&a, &n).expect("create");
    let svc_b = open_service::<_, ImuSample>(&b, &n).expect("open with the same QoS");
    let sub = subscriber(&svc_b).expect("subscriber");
    let publ = publisher(&svc_a).expect("publisher");
    publ.send_copy(imu(3)).expect("send");
    let got = *sub.receive().expect("receive").expect("sample").payload();
    assert_eq!(got, imu(3));
}

#[test]
fn asking_for_more_than_the_creator_fails_to_open() {
    // The pitfall open_service exists for: on open, requested values are minimums.
    quiet();
    let n = names("minimums");
    let node = NodeBuilder::new().create::<Transport>().expect("node");
    let _svc = open_service::<_, GpsSample>(&node, &n).expect("create");
    let q = Topic::Gps.qos();
    let open = |buffer: usize| {
        node.service_builder(&ServiceName::new(n.gps()).expect("name"))
            .publish_subscribe::<GpsSample>()
            .subscriber_max_buffer_size(buffer)
            .history_size(q.history_size)
            .subscriber_max_borrowed_samples(q.subscriber_max_borrowed_samples)
            .max_publishers(q.max_publishers)
            .max_subscribers(q.max_subscribers)
            .max_nodes(q.max_nodes)
            .enable_safe_overflow(q.safe_overflow)
            .open()
    };
    assert!(
        open(q.subscriber_max_buffer_size / 2).is_ok(),
        "a smaller request opens"
    );
    let bigger = open(q.subscriber_max_buffer_size * 4);
    eprintln!("{bigger:?}");
    assert!(bigger.is_err(), "a larger buffer request must not open");
}

#[test]
fn overflow_drops_the_oldest_and_the_gap_is_counted() {
    quiet();
    let n = names("overflow");
    let node = NodeBuilder::new().create::<Transport>().expect("node");
    let svc = open_service::<_, GpsSample>(&node, &n).expect("service");
    let sub = subscriber(&svc).expect("subscriber");
    let publ = publisher(&svc).expect("publisher");
    let mut inbox = Inbox::<GpsSample>::new(RUN);
    publ.send_copy(gps(0)).expect("send");
    assert_eq!(inbox.drain(&sub).expect("drain"), 1);
    // The reader stalls while 40 more are sent into a 16-deep buffer.
    let depth = Topic::Gps.qos().subscriber_max_buffer_size as u64;
    for seq in 1..=40 {
        publ.send_copy(gps(seq)).expect("send");
    }
    assert_eq!(inbox.drain(&sub).expect("drain") as u64, depth);
    assert_eq!(inbox.seq.gaps, 1);
    assert_eq!(inbox.seq.lost, 40 - depth);
    assert_eq!(inbox.latest().map(|m| m.header.seq), Some(40));
}

#[test]
fn invalid_messages_are_dropped_and_counted_by_the_inbox() {
    quiet();
    let n = names("reject");
    let node = NodeBuilder::new().create::<Transport>().expect("node");
    let svc = open_service::<_, ImuSample>(&node, &n).expect("service");
    let sub = subscriber(&svc).expect("subscriber");
    let publ = publisher(&svc).expect("publisher");
    let mut nan = imu(1);
    nan.gyro[1] = f64::NAN;
    let mut stale = imu(2);
    stale.header.run_id = RUN + 1;
    publ.send_copy(imu(0)).expect("send");
    publ.send_copy(nan).expect("send");
    publ.send_copy(stale).expect("send");
    publ.send_copy(imu(3)).expect("send");
    let mut inbox = Inbox::<ImuSample>::new(RUN);
    assert_eq!(inbox.drain(&sub).expect("drain"), 2);
    assert_eq!(inbox.rejected, 2);
    assert!(matches!(
        inbox.last_rejection,
        Some(InvalidReason::WrongRunId { .. })
    ));
    assert_eq!(inbox.latest().map(|m| m.header.seq), Some(3));
    // Rejected messages are not part of the accepted stream: 0 then 3 is a gap of 2.
    assert_eq!(inbox.seq.lost, 2);
}
