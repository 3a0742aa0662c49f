//! The dynamic state of the flight code as a flat vector of 64-bit words, so a restarted
//! controller can resume where the crashed one stopped (the checkpoint of the controller
//! task). One visitor does both directions: `save` writes every field in a fixed order,
//! `load` reads them back in the same order into an object built from the same
//! configuration. Only state goes in; gains, designs and limits come from the configuration
//! the new instance was built with (the checkpoint carries a digest of it).
//!
//! Allocation-free: the words live in the caller's buffer (the checkpoint message itself).

/// Why a snapshot could not be taken or restored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SnapshotError {
    #[error("the state needs more than the {capacity} words of the checkpoint")]
    Overflow { capacity: usize },
    #[error("the checkpoint holds {len} words, the state reads more")]
    Truncated { len: usize },
    #[error("word {at} of the checkpoint is not a finite number")]
    NotFinite { at: usize },
    #[error("word {at} of the checkpoint is {value}, allowed 0..{bound}")]
    OutOfRange { at: usize, value: u64, bound: u64 },
    #[error("the checkpoint holds {len} words, the state used {used}")]
    LengthMismatch { len: usize, used: usize },
    #[error("the checkpoint's {what} is not consistent")]
    Inconsistent { what: &'static str },
}

enum Mode<'a> {
    Save(&'a mut [u64]),
    Load(&'a [u64]),
}

/// The visitor: `save` or `load`, one field at a time.
pub struct Snapshot<'a> {
    mode: Mode<'a>,
    at: usize,
    fault: Option<SnapshotError>,
}

impl<'a> Snapshot<'a> {
    /// Writes into `words`.
    pub fn save(words: &'a mut [u64]) -> Self {
        Self {
            mode: Mode::Save(words),
            at: 0,
            fault: None,
        }
    }

    /// Reads from `words` (what a `save` wrote).
    pub fn load(words: &'a [u64]) -> Self {
        Self {
            mode: Mode::Load(words),
            at: 0,
            fault: None,
        }
    }

    pub fn is_loading(&self) -> bool {
        matches!(self.mode, Mode::Load(_))
    }

    /// Words visited so far.
    pub fn len(&self) -> usize {
        self.at
    }

    pub fn is_empty(&self) -> bool {
        self.at == 0
    }

    /// The words used, or the first fault. A load must read exactly what was saved.
    pub fn finish(self) -> Result<usize, SnapshotError> {
        if let Some(f) = self.fault {
            return Err(f);
        }
        if let Mode::Load(w) = self.mode {
            if w.len() != self.at {
                return Err(SnapshotError::LengthMismatch {
                    len: w.len(),
                    used: self.at,
                });
            }
        }
        Ok(self.at)
    }

    fn word(&mut self, x: &mut u64) {
        if self.fault.is_some() {
            return;
        }
        match &mut self.mode {
            Mode::Save(w) => match w.get_mut(self.at) {
                Some(slot) => *slot = *x,
                None => {
                    self.fault = Some(SnapshotError::Overflow { capacity: w.len() });
                    return;
                }
            },
            Mode::Load(w) => match w.get(self.at) {
                Some(v) => *x = *v,
                None => {
                    self.fault = Some(SnapshotError::Truncated { len: w.len() });
                    return;
                }
            },
        }
        self.at += 1;
    }

    /// Refuses what was loaded (a consistency check of the caller failed).
    pub fn refuse(&mut self, what: &'static str) {
        if self.fault.is_none() {
            self.fault = Some(SnapshotError::Inconsistent { what });
        }
    }

    pub fn faulted(&self) -> bool {
        self.fault.is_some()
    }

    /// A finite number (a non-finite one on load is a fault and leaves `x` as it was).
    pub fn f64(&mut self, x: &mut f64) {
        let at = self.at;
        let mut w = x.to_bits();
        self.word(&mut w);
        if self.is_loading() && self.fault.is_none() {
            let v = f64::from_bits(w);
            if v.is_finite() {
                *x = v;
            } else {
                self.fault = Some(SnapshotError::NotFinite { at });
            }
        }
    }

    /// Any number, infinities included (NaN refused): times such as "never".
    pub fn f64_or_infinite(&mut self, x: &mut f64) {
        let at = self.at;
        let mut w = x.to_bits();
        self.word(&mut w);
        if self.is_loading() && self.fault.is_none() {
            let v = f64::from_bits(w);
            if v.is_nan() {
                self.fault = Some(SnapshotError::NotFinite { at });
            } else {
                *x = v;
            }
        }
    }

    pub fn f64s(&mut self, xs: &mut [f64]) {
        for x in xs {
            self.f64(x);
        }
    }

    pub fn u64(&mut self, x: &mut u64) {
        self.word(x);
    }

    pub fn u32(&mut self, x: &mut u32) {
        let mut w = *x as u64;
        self.bounded(&mut w, u32::MAX as u64 + 1);
        *x = w as u32;
    }

    pub fn usize(&mut self, x: &mut usize, bound: usize) {
        let mut w = *x as u64;
        self.bounded(&mut w, bound as u64);
        *x = w as usize;
    }

    pub fn bool(&mut self, x: &mut bool) {
        let mut w = *x as u64;
        self.bounded(&mut w, 2);
        *x = w == 1;
    }

    /// A word below `bound` (an enum's discriminant, an index).
    pub fn bounded(&mut self, x: &mut u64, bound: u64) {
        let at = self.at;
        let mut w = *x;
        self.word(&mut w);
        if self.is_loading() && self.fault.is_none() {
            if w < bound {
                *x = w;
            } else {
                self.fault = Some(SnapshotError::OutOfRange {
                    at,
                    value: w,
                    bound,
                });
            }
        }
    }

    pub fn opt_f64(&mut self, x: &mut Option<f64>) {
        self.option(x, 0.0, Self::f64);
    }

    pub fn opt_u64(&mut self, x: &mut Option<u64>) {
        self.option(x, 0, Self::u64);
    }

    /// A matrix or vector of nalgebra (any shape with contiguous storage).
    pub fn matrix<const R: usize, const C: usize>(&mut self, m: &mut nalgebra::SMatrix<f64, R, C>) {
        self.f64s(m.as_mut_slice());
    }

    /// An optional state with a default to fill when absent.
    pub fn option<T: Copy>(
        &mut self,
        x: &mut Option<T>,
        absent: T,
        mut f: impl FnMut(&mut Self, &mut T),
    ) {
        let mut some = x.is_some();
        let mut v = x.unwrap_or(absent);
        self.bool(&mut some);
        f(self, &mut v);
        if self.is_loading() && self.fault.is_none() {
            *x = some.then_some(v);
        }
    }
}

/// What has dynamic state to checkpoint.
pub trait Snapshotable {
    /// Visits every field of the dynamic state, in a fixed order.
    fn snapshot(&mut self, s: &mut Snapshot);
}

impl<const R: usize, const C: usize> Snapshotable for nalgebra::SMatrix<f64, R, C> {
    fn snapshot(&mut self, s: &mut Snapshot) {
        s.matrix(self);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Clone, PartialEq, Default)]
    struct Toy {
        a: f64,
        never: f64,
        n: u64,
        flag: bool,
        o: Option<f64>,
        v: nalgebra::Vector3<f64>,
    }

    impl Snapshotable for Toy {
        fn snapshot(&mut self, s: &mut Snapshot) {
            s.f64(&mut self.a);
            s.f64_or_infinite(&mut self.never);
            s.u64(&mut self.n);
            s.bool(&mut self.flag);
            s.opt_f64(&mut self.o);
            self.v.snapshot(s);
        }
    }

    fn toy() -> Toy {
        Toy {
            a: 1.5,
            never: f64::NEG_INFINITY,
            n: u64::MAX,
            flag: true,
            o: Some(-2.0),
            v: nalgebra::Vector3::new(1.0, 2.0, 3.0),
        }
    }

    #[test]
    fn what_is_saved_loads_back_exactly() {
        let mut words = [0u64; 16];
        let mut t = toy();
        let mut s = Snapshot::save(&mut words);
        t.snapshot(&mut s);
        let n = s.finish().expect("fits");
        assert_eq!(n, 9);
        let mut back = Toy::default();
        let mut s = Snapshot::load(&words[..n]);
        back.snapshot(&mut s);
        assert_eq!(s.finish(), Ok(n));
        assert_eq!(back, toy());
    }

    #[test]
    fn faults_are_named_and_a_bad_word_is_not_taken() {
        let mut words = [0u64; 16];
        let mut t = toy();
        let mut small = [0u64; 4];
        let mut s = Snapshot::save(&mut small);
        t.snapshot(&mut s);
        assert_eq!(s.finish(), Err(SnapshotError::Overflow { capacity: 4 }));
        let mut s = Snapshot::save(&mut words);
        t.snapshot(&mut s);
        let n = s.finish().expect("fits");
        // Truncated, too long, a NaN, a bool that is not one.
        let mut back = Toy::default();
        let mut s = Snapshot::load(&words[..n - 1]);
        back.snapshot(&mut s);
        assert_eq!(s.finish(), Err(SnapshotError::Truncated { len: n - 1 }));
        let mut s = Snapshot::load(&words[..n + 1]);
        toy().snapshot(&mut s);
        assert!(matches!(
            s.finish(),
            Err(SnapshotError::LengthMismatch { .. })
        ));
        let mut bad = words;
        bad[0] = f64::NAN.to_bits();
        let mut back = Toy::default();
        let mut s = Snapshot::load(&bad[..n]);
        back.snapshot(&mut s);
        assert_eq!(s.finish(), Err(SnapshotError::NotFinite { at: 0 }));
        assert_eq!(back.a, 0.0);
        let mut bad = words;
        bad[3] = 7;
        let mut s = Snapshot::load(&bad[..n]);
        Toy::default().snapshot(&mut s);
        assert_eq!(
            s.finish(),
            Err(SnapshotError::OutOfRange {
                at: 3,
                value: 7,
                bound: 2
            })
        );
    }
}
