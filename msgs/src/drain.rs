//! A fixed buffer one subscriber is drained into, validated by its [`Inbox`]: a real-time cycle
//! empties its subscribers without allocating, and a data-triggered wait can drain before the
//! cycle that uses the messages.

use crate::header::Message;
use crate::inbox::Inbox;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::service::Service;

/// Fixed-size buffer the drained messages of one topic land in.
#[derive(Debug, Clone)]
pub struct Drained<M: Copy + Default, const N: usize> {
    buf: [M; N],
    len: usize,
    /// Messages that did not fit (a drain always empties the subscriber; the newest are kept).
    pub overflow: u64,
}

impl<M: Copy + Default, const N: usize> Default for Drained<M, N> {
    fn default() -> Self {
        Self {
            buf: [M::default(); N],
            len: 0,
            overflow: 0,
        }
    }
}

impl<M: Copy + Default, const N: usize> Drained<M, N> {
    pub fn push(&mut self, m: M) {
        if self.len < N {
            self.buf[self.len] = m;
            self.len += 1;
        } else {
            // Keep the newest: shift is O(N) but happens only after a long stall.
            self.buf.copy_within(1.., 0);
            self.buf[N - 1] = m;
            self.overflow += 1;
        }
    }

    pub fn as_slice(&self) -> &[M] {
        &self.buf[..self.len]
    }

    pub fn clear(&mut self) {
        self.len = 0;
    }
}

/// Receives everything `sub` holds; messages `inbox` accepts as fresh at `now_ns` (not older
/// than `max_age_ns`) are appended to `out`. Returns false on a receive error.
pub fn drain_into<S: Service, M: Message + Default, const N: usize>(
    sub: &Subscriber<S, M, ()>,
    inbox: &mut Inbox<M>,
    out: &mut Drained<M, N>,
    now_ns: u64,
    max_age_ns: u64,
) -> bool {
    loop {
        match sub.receive() {
            Ok(Some(sample)) => {
                let m = *sample.payload();
                if inbox.accept_fresh(&m, now_ns, max_age_ns).is_ok() {
                    out.push(m);
                }
            }
            Ok(None) => return true,
            Err(_) => return false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_buffer_keeps_the_newest() {
        let mut d = Drained::<u32, 3>::default();
        for v in 1..=5 {
            d.push(v);
        }
        assert_eq!(d.as_slice(), &[3, 4, 5]);
        assert_eq!(d.overflow, 2);
        d.clear();
        assert!(d.as_slice().is_empty());
    }
}
