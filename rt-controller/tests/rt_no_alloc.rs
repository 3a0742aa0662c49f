//! The per-cycle path (timer wake-up, ADRC step, deadline accounting) allocates nothing.
//!
//! A counting global allocator counts alloc/realloc calls made by the measuring thread only
//! (a thread-local gate and a thread-local count), so the harness's own threads and the other
//! tests running in parallel cannot disturb the count.

use nalgebra::{Vector3, Vector4};
use rt_controller::rt::{
    self, DeadlineMonitor, MonitorConfig, OverrunInjector, PeriodicTimer, RtConfig, RtLoop,
};
use rt_controller::{
    AdrcController, ControlInput, Controller, ControllerConfig, Measurement, VehicleParams,
};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::hint::black_box;

struct Counting;

thread_local! {
    // const-initialized, no destructor: reading them never allocates. Per thread, so tests
    // running in parallel cannot count each other's allocations.
    static GATED: Cell<bool> = const { Cell::new(false) };
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}

fn count() {
    if GATED.with(|g| g.get()) {
        ALLOCS.with(|a| a.set(a.get() + 1));
    }
}

// SAFETY: forwards every call to `System` unchanged; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        System.alloc(layout)
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        System.alloc_zeroed(layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        System.realloc(ptr, layout, new_size)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout)
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations made by `f` on this thread.
fn allocations_during<R>(f: impl FnOnce() -> R) -> (u64, R) {
    ALLOCS.with(|a| a.set(0));
    GATED.with(|g| g.set(true));
    let r = f();
    GATED.with(|g| g.set(false));
    (ALLOCS.with(|a| a.get()), r)
}

const PERIOD_NS: u64 = 200_000;
const ITERATIONS: usize = 10_000;

#[test]
fn counter_sees_a_deliberate_allocation() {
    let (n, v) = allocations_during(|| black_box(Vec::<u8>::with_capacity(1)));
    drop(v);
    assert_eq!(n, 1, "the counting allocator must see one allocation");
    let (n, _) = allocations_during(|| {
        let mut v = black_box(Vec::<u8>::with_capacity(1));
        v.extend_from_slice(&[1, 2, 3, 4, 5, 6, 7, 8, 9]);
        black_box(v)
    });
    assert!(n >= 2, "alloc + realloc must both count, got {n}");
}

#[test]
fn rt_cycle_path_allocates_nothing() {
    // Set-up (allocation allowed): no privileges needed with priority None.
    let status = rt::apply(&RtConfig::default()).expect("rt setup");
    let design = ControllerConfig::paper()
        .design(&VehicleParams::PAPER, "controller")
        .expect("paper design");
    let mut ctrl = AdrcController::new(&design).expect("controller");
    let hover = Measurement {
        position: Vector3::new(0.0, 0.0, -1.0),
        ..Measurement::default()
    };
    let setpoint = Vector4::new(0.0, 0.0, -1.0, 0.0);
    ctrl.reset(&hover, &setpoint);
    let input = ControlInput {
        measurement: hover,
        setpoint,
    };
    let mut timer = PeriodicTimer::new(PERIOD_NS).expect("timer");
    let mut monitor = DeadlineMonitor::new(MonitorConfig::new(PERIOD_NS)).expect("monitor");
    let mut rt_loop = RtLoop::new(
        PeriodicTimer::new(PERIOD_NS).expect("timer"),
        MonitorConfig::new(PERIOD_NS),
        OverrunInjector::every(100, PERIOD_NS),
    )
    .expect("loop");

    let (allocs, forces) = allocations_during(|| {
        let mut acc = 0.0;
        for i in 0..ITERATIONS {
            let wake = timer.wait_next();
            let out = ctrl.step(black_box(&input));
            acc += out.rotor_forces[0];
            let exec = rt::now_ns().saturating_sub(wake.woke_ns);
            let verdict = monitor.record(&wake, exec, Some(wake.lateness_ns + 1_000));
            black_box(verdict);
            if i % 1000 == 0 {
                // The health-message path: counters and lateness percentiles.
                black_box(monitor.counters());
                black_box(monitor.lateness_p50_p99_max());
            }
        }
        // The glued cycle, with the overrun injector sleeping every 100th cycle.
        for _ in 0..1_000 {
            let v = rt_loop.run_cycle(|_w| {
                let out = ctrl.step(&input);
                black_box(out);
                Some(1_000)
            });
            black_box(v);
        }
        acc
    });

    // Outside the loop: reports may allocate.
    let report = monitor.snapshot();
    eprintln!(
        "rt status {status:?}; {} cycles, misses {}, skipped {}, lateness p50 {} ns, max {} ns",
        report.counters.cycles,
        report.counters.misses,
        report.counters.skipped_periods,
        report.lateness.p50_ns,
        report.lateness.max_ns
    );
    assert!(forces.is_finite());
    assert_eq!(report.counters.cycles, ITERATIONS as u64);
    assert_eq!(rt_loop.injector.injected(), 10);
    assert_eq!(allocs, 0, "the per-cycle path allocated {allocs} times");
}

/// Allocations made by `f` on this thread (no reset: nests inside other counting).
fn gated<R>(f: impl FnOnce() -> R) -> (u64, R) {
    let before = ALLOCS.with(|a| a.get());
    let was = GATED.with(|g| g.replace(true));
    let r = f();
    GATED.with(|g| g.set(was));
    (ALLOCS.with(|a| a.get()) - before, r)
}

/// The controller process's real cycle — drain the IMU/GPS subscribers (validation, sequence
/// accounting), estimator, ADRC law, freshness/failsafe logic, deadline accounting, run
/// control and health — over iceoryx2 `ipc::Service` as in the process, 10 000 cycles:
/// no allocation. Publishing the two messages of a cycle allocates exactly one small
/// reference count per message inside iceoryx2 0.10 (`Publisher::loan_uninit` builds an
/// `Rc<ChunkMutSharedState>`); that is counted exactly, so any further allocation fails.
#[test]
fn controller_node_cycle_allocates_nothing_but_iceoryx2s_loan() {
    use msgs::iceoryx2::prelude::*;
    use msgs::{GpsSample, Header, ImuSample, ServiceNames, GPS_POS_VALID, GPS_VEL_VALID};
    use rt_controller::estimator::EstimatorConfig;
    use rt_controller::failsafe::FailsafeConfig;
    use rt_controller::node::ControllerNode;
    use rt_controller::rt::Wake;
    use rt_controller::task::{ControllerTask, ControllerTaskConfig, GpsSheet, MeasurementSource};

    const RUN: u64 = 0xa110c;
    const P: u64 = 10_000_000;
    const START: u64 = 1_000_000_000;
    set_log_level(LogLevel::Error);
    let cfg = ControllerTaskConfig {
        controller_kind: "adrc".into(),
        vehicle: VehicleParams::PAPER,
        controller: ControllerConfig::paper(),
        estimator: EstimatorConfig::default(),
        source: MeasurementSource::Estimator,
        sensors_profile: "paper".into(),
        gps_noise: GpsSheet {
            position_std_h: 0.02,
            position_std_v: 0.02,
            velocity_std: 0.02,
        },
        gps_latency_s: 0.0,
        gps_period_s: 0.1,
        mag_field_ned: [0.5, 0.0, 0.866],
        imu_ranges: None,
        initial_position: [0.0, 0.0, -1.0],
        initial_yaw: 0.0,
        setpoints: Vec::new(),
        mission_period_s: None,
        failsafe: FailsafeConfig::default(),
        stale_periods: 3.0,
        failsafe_hold_s: 0.1,
        recovery_cycles: 5,
        reinit_after_s: 1.0,
    };
    let mut task = ControllerTask::new(cfg, RUN, START, false).expect("task");
    let node = NodeBuilder::new().create::<ipc::Service>().expect("node");
    let names = ServiceNames::new(&format!("alloc{}", std::process::id())).expect("names");
    let mut ports = ControllerNode::new(&node, &names, RUN, 0).expect("ports");
    let imu_pub = msgs::publisher(&msgs::open_service::<_, ImuSample>(&node, &names).expect("svc"))
        .expect("imu pub");
    let gps_pub = msgs::publisher(&msgs::open_service::<_, GpsSample>(&node, &names).expect("svc"))
        .expect("gps pub");
    let mut monitor = DeadlineMonitor::new(MonitorConfig::new(P)).expect("monitor");
    let (mut in_cycle, mut in_publish, mut published) = (0u64, 0u64, 0u64);
    let mut counting = false;
    for k in 0..200 + ITERATIONS as u64 {
        if k == 200 {
            // Warm-up done (first fix, first law step, port connections).
            counting = true;
        }
        // The sensors' side (not the controller's loop): one IMU sample per cycle, a GPS
        // fix every 10th, published before the IMU sample of the same instant.
        let stamp = START + k * P;
        let w = (k as f64 * 0.37).sin() * 0.05;
        if k.is_multiple_of(10) {
            let _ = gps_pub.send_copy(GpsSample {
                header: Header::new(RUN, k / 10, stamp, stamp + 200_000),
                pos_ned: [0.001 * w, 0.0, -1.0],
                vel_ned: [0.0; 3],
                valid: GPS_POS_VALID | GPS_VEL_VALID,
                reserved: [0; 7],
            });
        }
        let _ = imu_pub.send_copy(ImuSample {
            header: Header::new(RUN, k, stamp, stamp + 300_000),
            gyro: [0.01 * w, -0.01 * w, 0.0],
            accel: [w, -w, -9.81 + w],
            mag: [0.5, 0.0, 0.866],
        });
        let wake = Wake {
            scheduled_ns: stamp + 600_000,
            woke_ns: stamp + 650_000,
            lateness_ns: 50_000,
            skipped: 0,
            index: k,
        };
        // The controller's loop body, as in the process.
        let (n, out) = gated(|| {
            let out = ports.compute(&mut task, &wake, 20_000);
            let v = monitor.record(&wake, 20_000, out.input_age_ns);
            task.note_deadline(v.missed);
            ports.poll_control();
            // The health message's percentiles (its publication is counted below).
            std::hint::black_box(monitor.lateness_p50_p99_max());
            out
        });
        let (mut p, ()) = gated(|| ports.publish(&out));
        if k.is_multiple_of(100) {
            let (h, ()) = gated(|| {
                ports.publish_health(&monitor.counters(), monitor.lateness_p50_p99_max(), 0, 1)
            });
            p += h;
            if counting {
                published += 1;
            }
        }
        if counting {
            in_cycle += n;
            in_publish += p;
            published += 2;
        }
    }
    let c = task.counters;
    eprintln!("controller cycle: {c:?}; allocations: cycle {in_cycle}, publish {in_publish} for {published} messages");
    assert_eq!(c.cycles, 200 + ITERATIONS as u64);
    assert_eq!(c.failsafe_entries, 0, "{c:?}");
    assert!(c.law_steps >= ITERATIONS as u64, "{c:?}");
    assert!(c.gps_used >= (ITERATIONS / 10) as u64, "{c:?}");
    assert!(ports.imu.seq.received >= ITERATIONS as u64);
    assert_eq!(ports.send_errors, 0);
    assert_eq!(
        in_cycle, 0,
        "the controller cycle allocated {in_cycle} times"
    );
    assert_eq!(
        in_publish, published,
        "publishing must allocate exactly iceoryx2's one Rc per loan"
    );
}
