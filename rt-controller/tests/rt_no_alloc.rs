//! The per-cycle path (timer wake-up, ADRC step, deadline accounting) allocates nothing, nor
//! does any control law's step, and
//! neither does the controller process's whole cycle with iceoryx2 publish and receive on every
//! topic it uses, over the product's `msgs::Transport` (`RtIpc`, pooled per-sample handles).
//!
//! A counting global allocator counts alloc/realloc/dealloc calls made by the measuring thread
//! only (a thread-local gate and thread-local counts), so the harness's own threads and the
//! other tests running in parallel cannot disturb the count.

use control_core::{
    AdrcController, ControlInput, Controller, ControllerConfig, Measurement, VehicleParams,
};
use nalgebra::{Vector3, Vector4};
use rt_runtime::{
    DeadlineMonitor, MonitorConfig, OverrunInjector, PeriodicTimer, RtConfig, RtLoop,
};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::hint::black_box;
use std::sync::atomic::{AtomicU64, Ordering};

struct Counting;

thread_local! {
    // const-initialized, no destructor: reading them never allocates. Per thread, so tests
    // running in parallel cannot count each other's allocations.
    static GATED: Cell<bool> = const { Cell::new(false) };
    /// alloc + alloc_zeroed + realloc calls.
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
    static REALLOCS: Cell<u64> = const { Cell::new(0) };
    static DEALLOCS: Cell<u64> = const { Cell::new(0) };
}

fn count() {
    if GATED.with(|g| g.get()) {
        ALLOCS.with(|a| a.set(a.get() + 1));
    }
}

fn count_in(c: &'static std::thread::LocalKey<Cell<u64>>) {
    if GATED.with(|g| g.get()) {
        c.with(|a| a.set(a.get() + 1));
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
        count_in(&REALLOCS);
        System.realloc(ptr, layout, new_size)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        count_in(&DEALLOCS);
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
    let v = black_box(Vec::<u8>::with_capacity(1));
    let (c, ()) = gated(|| {
        let mut v = v;
        v.extend_from_slice(&[1, 2, 3, 4, 5, 6, 7, 8, 9]);
        drop(black_box(v));
    });
    assert!(c.reallocs >= 1, "{c:?}");
    assert_eq!(
        c.deallocs, 1,
        "the counting allocator must see the free, {c:?}"
    );
}

#[test]
fn rt_cycle_path_allocates_nothing() {
    // Set-up (allocation allowed): no privileges needed with priority None.
    let status = rt_runtime::apply(&RtConfig::default()).expect("rt setup");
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
        sampled: true,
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
            let exec = rt_runtime::now_ns().saturating_sub(wake.woke_ns);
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

/// Every law `ControllerKind` builds (the paper's ADRC and FL, the cascade, INDI, and the
/// ADRC with its motor model), on truth and on the estimator's ESO design, steps through a
/// mission with steps, turns and a disturbance without one allocator call: built once
/// (allocation allowed), then only `step` and `restart_in_flight`.
#[test]
fn every_control_law_steps_without_allocating() {
    use control_core::controller::ControllerKind;
    let p = VehicleParams::PAPER;
    for on_estimates in [false, true] {
        for motor_tau in [0.0, 0.03] {
            let mut cfg = ControllerConfig::paper();
            cfg.eso_motor_tau_s = motor_tau;
            cfg.indi.actuator_tau_s = motor_tau;
            let design = cfg
                .design(&p, "controller")
                .expect("paper design")
                .resolve_eso(on_estimates);
            for kind in ControllerKind::ALL {
                let mut law = kind.build(&design).expect("law");
                let mut m = Measurement {
                    position: Vector3::new(0.0, 0.0, -1.0),
                    ..Measurement::default()
                };
                law.reset(&m, &Vector4::new(0.0, 0.0, -1.0, 0.0));
                let (allocs, acc) = allocations_during(|| {
                    let mut acc = 0.0;
                    for k in 0..2_000u32 {
                        let t = f64::from(k) * 0.01;
                        // A wobbling measurement and set-point steps: every branch moves.
                        m.position[0] = 0.1 * (t * 0.7).sin();
                        m.velocity[0] = 0.07 * (t * 0.7).cos();
                        m.euler = Vector3::new(0.02 * t.sin(), -0.01 * t.cos(), 0.3 * t.sin());
                        m.rates = Vector3::new(0.02 * t.cos(), 0.01 * t.sin(), 0.3 * t.cos());
                        m.acceleration = Vector3::new(0.1 * t.sin(), 0.0, 0.05 * t.cos());
                        let setpoint = if k < 1000 {
                            Vector4::new(0.0, 0.0, -1.0, 0.0)
                        } else {
                            Vector4::new(2.0, -1.0, -3.0, 0.8)
                        };
                        if k == 1500 {
                            law.restart_in_flight(&m);
                        }
                        let out = law.step(&ControlInput {
                            measurement: m,
                            setpoint,
                            sampled: true,
                        });
                        acc += out.rotor_forces[0];
                    }
                    acc
                });
                assert!(acc.is_finite(), "{kind:?}");
                assert_eq!(
                    allocs, 0,
                    "{kind:?} (estimates {on_estimates}, motor model {motor_tau} s) allocated"
                );
            }
        }
    }
}

/// Global-allocator calls made on this thread.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct Counts {
    /// alloc, alloc_zeroed and realloc
    allocs: u64,
    reallocs: u64,
    deallocs: u64,
}

impl Counts {
    fn now() -> Self {
        Self {
            allocs: ALLOCS.with(|a| a.get()),
            reallocs: REALLOCS.with(|a| a.get()),
            deallocs: DEALLOCS.with(|a| a.get()),
        }
    }
    fn since(self, before: Self) -> Self {
        Self {
            allocs: self.allocs - before.allocs,
            reallocs: self.reallocs - before.reallocs,
            deallocs: self.deallocs - before.deallocs,
        }
    }
    fn add(&mut self, o: Self) {
        self.allocs += o.allocs;
        self.reallocs += o.reallocs;
        self.deallocs += o.deallocs;
    }
}

/// Allocator calls made by `f` on this thread (no reset: nests inside other counting).
fn gated<R>(f: impl FnOnce() -> R) -> (Counts, R) {
    let before = Counts::now();
    let was = GATED.with(|g| g.replace(true));
    let r = f();
    GATED.with(|g| g.set(was));
    (Counts::now().since(before), r)
}

const RUN: u64 = 0xa110c;

fn controller_task(start: u64) -> rt_controller::task::ControllerTask {
    use control_core::estimator::EstimatorConfig;
    use control_core::failsafe::FailsafeConfig;
    use rt_controller::task::{ControllerTask, ControllerTaskConfig, GpsSheet, MeasurementSource};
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
            position_std_v_aided: Some(5.0),
        },
        // With the barometer: its drain and fusion are on the measured path too.
        baro: Some(control_core::estimator::config::BaroNoise {
            noise_std: 0.1,
            bias_walk: 0.02,
        }),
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
        position_hold_s: 10.0,
    };
    ControllerTask::new(cfg, RUN, start, false).expect("task")
}

/// Drains `sub`, returns how many samples it held.
fn drain_all<S: msgs::iceoryx2::service::Service, M: msgs::Message>(
    sub: &msgs::iceoryx2::port::subscriber::Subscriber<S, M, ()>,
) -> u64 {
    let mut n = 0;
    while let Ok(Some(s)) = sub.receive() {
        black_box(*s.payload());
        n += 1;
    }
    n
}

/// The controller process's real cycle (estimator mode) — drain the IMU/GPS/barometer/
/// run-control subscribers (validation, sequence accounting), estimator, ADRC law, freshness/failsafe
/// logic, deadline accounting, publish motor command and telemetry, health every 100th cycle —
/// over the product's `msgs::Transport` as in the process, 10 000 cycles. The peers are in the
/// loop too: sensors/supervisor publish IMU, GPS and run control; plant and
/// recorder receive motor, telemetry and health. After set-up (which fills the `PooledRc`
/// pool, see `msgs::publisher`) the whole loop makes no allocator call at all: no alloc, no
/// realloc, no dealloc.
/// The simulated CLOCK_MONOTONIC of the iceoryx2 test (its samples are stamped on it).
static SIM_NOW: AtomicU64 = AtomicU64::new(0);

fn sim_now() -> u64 {
    SIM_NOW.load(Ordering::Relaxed)
}

#[test]
fn controller_node_cycle_with_iceoryx2_io_allocates_nothing() {
    use msgs::iceoryx2::prelude::*;
    use msgs::Topic;
    use msgs::{
        BaroSample, ControllerTelemetry, CycleRecord, GpsSample, Header, HealthStats, ImuSample,
        MotorCommand, RunControl, ServiceNames, Transport, GPS_POS_VALID, GPS_VEL_VALID,
    };
    use rt_controller::node::ControllerNode;
    use rt_controller::task::MeasurementSource;
    use rt_runtime::shell::{HealthFields, ShellPorts};
    use rt_runtime::Wake;

    const P: u64 = 10_000_000;
    const START: u64 = 1_000_000_000;
    set_log_level(LogLevel::Error);
    // ---- set-up: allocation allowed ----
    let mut task = controller_task(START);
    let node = NodeBuilder::new().create::<Transport>().expect("node");
    let names = ServiceNames::new(&format!("alloc{}", std::process::id())).expect("names");
    let mut ports = ControllerNode::new(&node, &names, RUN).expect("ports");
    // The data-triggered wait reads the test's simulated clock.
    ports.clock = sim_now;
    // The shell's ports of every process: run control and health.
    let mut shell =
        ShellPorts::new(&node, &names, msgs::ProcessKind::Controller, RUN, 0).expect("shell");
    let imu_pub = msgs::publisher(&msgs::open_service::<_, ImuSample>(&node, &names).expect("svc"))
        .expect("imu pub");
    let imu_ready = msgs::notifier(&msgs::open_event(&node, &names, Topic::Imu).expect("event"))
        .expect("imu notifier");
    let gps_pub = msgs::publisher(&msgs::open_service::<_, GpsSample>(&node, &names).expect("svc"))
        .expect("gps pub");
    let baro_pub =
        msgs::publisher(&msgs::open_service::<_, BaroSample>(&node, &names).expect("svc"))
            .expect("baro pub");
    let ctl_pub =
        msgs::publisher(&msgs::open_service::<_, RunControl>(&node, &names).expect("svc"))
            .expect("control pub");
    let motor_sub =
        msgs::subscriber(&msgs::open_service::<_, MotorCommand>(&node, &names).expect("svc"))
            .expect("motor sub");
    let tel_sub = msgs::subscriber(
        &msgs::open_service::<_, ControllerTelemetry>(&node, &names).expect("svc"),
    )
    .expect("telemetry sub");
    let health_sub =
        msgs::subscriber(&msgs::open_service::<_, HealthStats>(&node, &names).expect("svc"))
            .expect("health sub");
    let cycle_sub =
        msgs::subscriber(&msgs::open_service::<_, CycleRecord>(&node, &names).expect("svc"))
            .expect("cycle record sub");
    let mut monitor = DeadlineMonitor::new(MonitorConfig::new(P)).expect("monitor");
    // Every cycle's checkpoint, into the store a restarted instance resumes from.
    let store_dir = tempfile::tempdir().expect("tempdir");
    let mut store = rt_controller::checkpoint_store::CheckpointStore::open(
        &store_dir.path().join("checkpoint"),
    )
    .expect("store");

    let (mut in_cycle, mut in_publish, mut in_peers) =
        (Counts::default(), Counts::default(), Counts::default());
    let (mut published, mut received) = (0u64, 0u64);
    let mut pool_before = msgs::pooled_rc::stats();
    let mut counting = false;
    for k in 0..200 + ITERATIONS as u64 {
        if k == 200 {
            // Warm-up done (first fix, first law step, port connections).
            counting = true;
            pool_before = msgs::pooled_rc::stats();
        }
        let stamp = START + k * P;
        // The peers' publishing (sensors, supervisor): one IMU sample per cycle, a GPS fix
        // every 10th (before the IMU sample of the same instant), a barometer sample every
        // 2nd (after it), run control every 100th.
        let (c, n) = gated(|| {
            let mut n = 0u64;
            let w = (k as f64 * 0.37).sin() * 0.05;
            if k.is_multiple_of(10) {
                let _ = gps_pub.send_copy(GpsSample {
                    header: Header::new(RUN, k / 10, stamp, stamp + 200_000),
                    pos_ned: [0.001 * w, 0.0, -1.0],
                    vel_ned: [0.0; 3],
                    valid: GPS_POS_VALID | GPS_VEL_VALID,
                    reserved: [0; 7],
                });
                n += 1;
            }
            let _ = imu_pub.send_copy(ImuSample {
                header: Header::new(RUN, k, stamp, stamp + 300_000),
                gyro: [0.01 * w, -0.01 * w, 0.0],
                accel: [w, -w, -9.81 + w],
                mag: [0.5, 0.0, 0.866],
            });
            let _ = imu_ready.notify();
            n += 1;
            if k.is_multiple_of(2) {
                // A 50 Hz barometer, after the IMU sample of its instant.
                let _ = baro_pub.send_copy(BaroSample {
                    header: Header::new(RUN, k / 2, stamp, stamp + 350_000),
                    altitude_m: 31.0 + w,
                });
                n += 1;
            }
            if k.is_multiple_of(100) {
                let _ = ctl_pub.send_copy(RunControl {
                    header: Header::new(RUN, k / 100, stamp, stamp + 100_000),
                    start_ns: START,
                    scenario_time_ns: k * P,
                    stop: 0,
                    reserved: [0; 7],
                });
                n += 1;
            }
            n
        });
        let wake = Wake {
            scheduled_ns: stamp + 600_000,
            woke_ns: stamp + 650_000,
            lateness_ns: 50_000,
            skipped: 0,
            index: k,
        };
        // The controller's loop body, as in the process: the data-triggered wait (the sample
        // is there: drained, its notification consumed), the cycle, the verdict.
        SIM_NOW.store(stamp + 400_000, Ordering::Relaxed);
        let (cy, out) = gated(|| {
            let arrival = ports.wait_for_input(MeasurementSource::Estimator, stamp + 3_100_000);
            assert_eq!(arrival.map(|a| a.stamp_ns), Some(stamp));
            let out = ports.compute(&mut task, &wake, 20_000);
            let v = monitor.record(&wake, 20_000, out.input_age_ns);
            task.note_deadline(v.missed);
            shell.poll_control();
            black_box(monitor.lateness_p50_p99_max());
            out
        });
        let (mut pc, ()) = gated(|| ports.publish(&out));
        let (ck, ()) = gated(|| {
            store.write(|c| {
                task.checkpoint(c, wake.index, wake.scheduled_ns, wake.woke_ns)
                    .is_ok()
            })
        });
        pc.add(ck);
        if k.is_multiple_of(10) {
            // A wait with nothing to come: it sleeps in the listener until its deadline.
            let (w, none) =
                gated(|| ports.wait_for_input(MeasurementSource::Estimator, sim_now() + 100_000));
            assert_eq!(none, None);
            pc.add(w);
        }
        // Motor command, telemetry and the cycle's record (one part: one sample of each).
        let mut own = 3;
        if k.is_multiple_of(100) {
            let (h, ()) = gated(|| {
                let (seq_gaps, rejected) = ports.input_faults();
                let fields = HealthFields {
                    seq_gaps,
                    rejected,
                    faults: 0,
                    mode: 1,
                };
                shell.publish_health(&monitor.counters(), monitor.lateness_p50_p99_max(), fields)
            });
            pc.add(h);
            own += 1;
        }
        // The receiving peers (plant, recorder).
        let (rc, got) = gated(|| {
            drain_all(&motor_sub)
                + drain_all(&tel_sub)
                + drain_all(&health_sub)
                + drain_all(&cycle_sub)
        });
        if counting {
            in_cycle.add(cy);
            in_publish.add(pc);
            in_peers.add(c);
            in_peers.add(rc);
            published += n + own;
            received += got;
        }
    }
    let pool = msgs::pooled_rc::stats();
    let c = task.counters;
    eprintln!(
        "controller cycle over Transport: {c:?}\n  allocator calls in {ITERATIONS} cycles: \
         cycle {in_cycle:?}, controller publish {in_publish:?}, peers {in_peers:?}\n  \
         {published} messages published, {received} received by the peers; pool before \
         {pool_before:?}, after {pool:?}"
    );
    assert_eq!(c.cycles, 200 + ITERATIONS as u64);
    assert_eq!(
        (store.written, store.failed),
        (200 + ITERATIONS as u64, 0),
        "every checkpoint fits"
    );
    assert_eq!(c.failsafe_entries, 0, "{c:?}");
    assert!(c.law_steps >= ITERATIONS as u64, "{c:?}");
    assert!(c.gps_used >= (ITERATIONS / 10) as u64, "{c:?}");
    assert!(c.baro_used >= (ITERATIONS / 2) as u64, "{c:?}");
    assert!(ports.imu.seq.received >= ITERATIONS as u64);
    assert!(shell.control.seq.received >= (ITERATIONS / 100) as u64);
    assert!(!shell.stop_requested);
    assert_eq!(ports.send_errors, 0);
    assert_eq!(shell.send_errors, 0);
    assert_eq!(ports.receive_errors, 0);
    // Motor, telemetry and cycle record every cycle, health every 100th.
    assert_eq!(received, 3 * ITERATIONS as u64 + (ITERATIONS / 100) as u64);
    assert_eq!(ports.record_overflows, 0);
    let zero = Counts::default();
    assert_eq!(in_cycle, zero, "the controller cycle called the allocator");
    assert_eq!(
        in_publish, zero,
        "the controller's publishing called the allocator"
    );
    assert_eq!(
        in_peers, zero,
        "the peers' publish/receive called the allocator"
    );
    // Every publish took its handle block from the pool, none from the system.
    assert_eq!(pool.system_allocs, pool_before.system_allocs, "{pool:?}");
    assert_eq!(pool.reuses - pool_before.reuses, published, "{pool:?}");
    assert_eq!(pool.returns - pool_before.returns, published, "{pool:?}");
}

/// Control for the test above: the same publishing over plain `ipc::Service` calls the
/// allocator (iceoryx2 0.10 builds an `Rc` per loan and frees it after the send), so the
/// counter does see iceoryx2's allocations and the zero above is `RtIpc`'s doing.
#[test]
fn plain_ipc_service_publishing_allocates_per_message() {
    use msgs::iceoryx2::prelude::*;
    use msgs::{Header, ImuSample, ServiceNames};
    const N: u64 = 1_000;
    set_log_level(LogLevel::Error);
    let node = NodeBuilder::new().create::<ipc::Service>().expect("node");
    let names = ServiceNames::new(&format!("allocplain{}", std::process::id())).expect("names");
    let svc = msgs::open_service::<_, ImuSample>(&node, &names).expect("svc");
    let sub = msgs::subscriber(&svc).expect("sub");
    let publ = msgs::publisher(&svc).expect("pub");
    for k in 0..10 {
        let _ = publ.send_copy(ImuSample {
            header: Header::new(RUN, k, 1, 2),
            ..ImuSample::default()
        });
        drain_all(&sub);
    }
    let (c, got) = gated(|| {
        let mut got = 0;
        for k in 10..10 + N {
            let _ = publ.send_copy(ImuSample {
                header: Header::new(RUN, k, 1, 2),
                ..ImuSample::default()
            });
            got += drain_all(&sub);
        }
        got
    });
    eprintln!("plain ipc::Service: {N} publishes, {got} received, allocator calls {c:?}");
    assert_eq!(got, N);
    assert!(c.allocs >= N, "expected ≥ 1 allocation per publish, {c:?}");
    assert!(c.deallocs >= N, "expected ≥ 1 free per publish, {c:?}");
}
