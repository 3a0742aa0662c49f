//! A run's record read back as what replay needs: the controller's cycles (each with the exact
//! samples it drained, reassembled from its record parts) and the motor commands and telemetry
//! it published, keyed by their header (sequence, stamp).

use anyhow::Result;
use flight_record::{decode, topic_of, RecordFile};
use msgs::{
    BaroSample, ControllerTelemetry, CycleRecord, CycleStart, GpsSample, ImuSample, Message,
    MotorCommand, StateMeasurement,
};
use std::collections::HashMap;
use std::path::Path;

/// One controller cycle as recorded.
#[derive(Debug, Clone)]
pub struct RecordedCycle {
    /// Part 0 (timing, start, verdict); the samples are in the vectors.
    pub head: CycleRecord,
    /// Record parts of this instance are missing right before this cycle: the cycles between
    /// are lost, and replay cannot continue exactly from here.
    pub hole_before: bool,
    pub imu: Vec<ImuSample>,
    pub gps: Vec<GpsSample>,
    pub baro: Vec<BaroSample>,
    pub measured: Vec<StateMeasurement>,
}

impl RecordedCycle {
    pub fn start(&self) -> CycleStart {
        CycleStart::from_u8(self.head.start).unwrap_or(CycleStart::Continuing)
    }
}

/// Key of a command or telemetry message: its header's (seq, stamp).
pub type OutputKey = (u64, u64);

/// Everything of a record replay reads.
#[derive(Debug, Default)]
pub struct RecordedRun {
    pub cycles: Vec<RecordedCycle>,
    pub commands: HashMap<OutputKey, MotorCommand>,
    pub telemetry: HashMap<OutputKey, ControllerTelemetry>,
    /// Cycle records missing from the record (recorder overflow, a cut file), as text.
    pub gaps: Vec<String>,
    /// Cycles whose parts are not all in the record (not replayable).
    pub incomplete_cycles: Vec<(u32, u64)>,
    pub cut: Option<String>,
    pub messages: u64,
}

fn key<M: Message>(m: &M) -> OutputKey {
    (m.header().seq, m.header().stamp_ns)
}

impl RecordedRun {
    pub fn read(path: &Path) -> Result<Self> {
        let file = RecordFile::open(path)?;
        let (t_cycle, t_motor, t_tel) = (
            topic_of::<CycleRecord>(),
            topic_of::<MotorCommand>(),
            topic_of::<ControllerTelemetry>(),
        );
        let mut run = RecordedRun::default();
        let mut parts: Vec<CycleRecord> = Vec::new();
        let summary = file.for_each(|topic, json| {
            if topic == t_cycle {
                let r: CycleRecord = decode(json)?;
                r.validate_payload()
                    .map_err(|e| format!("cycle record: {e}"))?;
                parts.push(r);
            } else if topic == t_motor {
                let m: MotorCommand = decode(json)?;
                run.commands.insert(key(&m), m);
            } else if topic == t_tel {
                let m: ControllerTelemetry = decode(json)?;
                run.telemetry.insert(key(&m), m);
            }
            Ok(())
        })?;
        run.cut = summary.cut;
        run.messages = summary.messages;
        // By instance, then by part: the recorder may receive a dead instance's last parts after
        // its successor's first.
        parts.sort_by_key(|p| (p.instance, p.header.seq));
        run.assemble(&parts);
        if run.cycles.is_empty() {
            anyhow::bail!(
                "{}: no controller cycle records ({} messages; a record written before cycle \
                 records existed cannot be replayed)",
                path.display(),
                summary.messages
            );
        }
        Ok(run)
    }

    /// Groups parts into cycles, checking each instance's part sequence for holes.
    fn assemble(&mut self, parts: &[CycleRecord]) {
        let mut next_seq: HashMap<u32, u64> = HashMap::new();
        let mut current: Option<(RecordedCycle, u8)> = None;
        // A hole (missing parts, an incomplete cycle) marks the next whole cycle.
        let mut hole = false;
        let finish = |c: Option<(RecordedCycle, u8)>, run: &mut RecordedRun| {
            if let Some((cycle, got)) = c {
                if got == cycle.head.parts {
                    run.cycles.push(cycle);
                    false
                } else {
                    run.incomplete_cycles
                        .push((cycle.head.instance, cycle.head.cycle_index));
                    true
                }
            } else {
                false
            }
        };
        for p in parts {
            let expected = next_seq.get(&p.instance).copied().unwrap_or(0);
            if p.header.seq != expected {
                self.gaps.push(format!(
                    "instance {}: cycle record parts {}..{} missing (before cycle {})",
                    p.instance, expected, p.header.seq, p.cycle_index
                ));
                hole = true;
            }
            next_seq.insert(p.instance, p.header.seq.saturating_add(1));
            let continues = current.as_ref().is_some_and(|(c, got)| {
                c.head.instance == p.instance
                    && c.head.cycle_index == p.cycle_index
                    && p.part == *got
            });
            if !continues {
                hole |= finish(current.take(), self);
                if p.part != 0 {
                    let this = (p.instance, p.cycle_index);
                    if self.incomplete_cycles.last() != Some(&this) {
                        self.incomplete_cycles.push(this);
                    }
                    hole = true;
                    continue;
                }
                current = Some((
                    RecordedCycle {
                        head: *p,
                        hole_before: std::mem::take(&mut hole),
                        imu: Vec::new(),
                        gps: Vec::new(),
                        baro: Vec::new(),
                        measured: Vec::new(),
                    },
                    0,
                ));
            }
            if let Some((c, got)) = current.as_mut() {
                c.imu.extend(p.imu());
                c.gps.extend(p.gps());
                c.baro.extend(p.baro());
                c.measured.extend(p.measured());
                *got += 1;
            }
        }
        finish(current.take(), self);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use msgs::{CycleSamples, Header, MAX_CYCLE_PARTS};

    fn cycle(instance: u32, index: u64, imus: usize) -> Vec<CycleRecord> {
        let imu: Vec<ImuSample> = (0..imus)
            .map(|i| ImuSample {
                header: Header::new(1, i as u64, 10 + i as u64, 20),
                ..ImuSample::default()
            })
            .collect();
        let mut parts = [CycleRecord::default(); MAX_CYCLE_PARTS];
        let t = CycleRecord {
            instance,
            cycle_index: index,
            ..CycleRecord::default()
        };
        let n = t
            .pack(
                &CycleSamples {
                    imu: &imu,
                    ..CycleSamples::default()
                },
                &mut parts,
            )
            .expect("fits");
        parts[..n].to_vec()
    }

    fn numbered(cycles: Vec<Vec<CycleRecord>>) -> Vec<CycleRecord> {
        let mut seq: HashMap<u32, u64> = HashMap::new();
        let mut out: Vec<CycleRecord> = cycles.into_iter().flatten().collect();
        for p in &mut out {
            let s = seq.entry(p.instance).or_default();
            p.header.seq = *s;
            *s += 1;
        }
        out
    }

    #[test]
    fn parts_reassemble_into_cycles_and_holes_are_named() {
        let parts = numbered(vec![cycle(0, 0, 1), cycle(0, 1, 9), cycle(0, 2, 1)]);
        assert_eq!(parts.len(), 5, "cycle 1 takes three parts");
        let mut run = RecordedRun::default();
        run.assemble(&parts);
        assert_eq!(run.cycles.len(), 3);
        assert!(run.cycles.iter().all(|c| !c.hole_before));
        assert_eq!(run.cycles[1].imu.len(), 9);
        assert!(run.gaps.is_empty() && run.incomplete_cycles.is_empty());

        // The middle part of cycle 1 lost: cycle 1 is incomplete, the others are whole.
        let mut holed = parts.clone();
        holed.remove(2);
        let mut run = RecordedRun::default();
        run.assemble(&holed);
        assert_eq!(run.cycles.len(), 2);
        assert_eq!(run.incomplete_cycles, vec![(0, 1)]);
        assert_eq!(run.gaps.len(), 1, "{:?}", run.gaps);
        assert!(!run.cycles[0].hole_before && run.cycles[1].hole_before);

        // A restarted instance counts its own parts from 0.
        let parts = numbered(vec![cycle(0, 0, 1), cycle(1, 40, 2)]);
        let mut run = RecordedRun::default();
        run.assemble(&parts);
        assert_eq!(run.cycles.len(), 2);
        assert!(run.gaps.is_empty());
    }
}
