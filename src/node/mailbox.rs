//! Hand-over from the node's input side to its worker: the newest complete frame wins (an older
//! one still waiting is handed back as stale, so latency never builds up behind a slow
//! network), while unscorable work, which is cheap and must still be reported, queues in order.

use std::collections::VecDeque;
use std::sync::{Condvar, Mutex};

/// What the worker takes next.
#[derive(Debug, PartialEq)]
pub enum Next<F, U> {
    /// Queued unscorable work (taken before frames: it is cheap).
    Unscorable(U),
    /// The newest frame.
    Frame(F),
}

#[derive(Debug)]
struct Slots<F, U> {
    frame: Option<F>,
    unscorable: VecDeque<U>,
    closed: bool,
}

/// A one-frame mailbox plus a bounded queue of unscorable work.
#[derive(Debug)]
pub struct Mailbox<F, U> {
    slots: Mutex<Slots<F, U>>,
    ready: Condvar,
    capacity: usize,
}

impl<F, U> Mailbox<F, U> {
    /// An empty mailbox holding at most `capacity` unscorable items.
    pub fn new(capacity: usize) -> Self {
        Self {
            slots: Mutex::new(Slots {
                frame: None,
                unscorable: VecDeque::new(),
                closed: false,
            }),
            ready: Condvar::new(),
            capacity: capacity.max(1),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Slots<F, U>> {
        self.slots.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Puts the newest frame; returns the frame it displaced (stale, not yet started).
    pub fn put_frame(&self, frame: F) -> Option<F> {
        let old = self.lock().frame.replace(frame);
        self.ready.notify_one();
        old
    }

    /// Queues unscorable work; returns it back when the queue is full.
    pub fn put_unscorable(&self, work: U) -> Result<(), U> {
        let mut s = self.lock();
        if s.unscorable.len() >= self.capacity {
            return Err(work);
        }
        s.unscorable.push_back(work);
        drop(s);
        self.ready.notify_one();
        Ok(())
    }

    /// No more input: the worker drains what is there, then [`Mailbox::take`] returns `None`.
    pub fn close(&self) {
        self.lock().closed = true;
        self.ready.notify_all();
    }

    /// Blocks until there is work; `None` once closed and empty.
    pub fn take(&self) -> Option<Next<F, U>> {
        let mut s = self.lock();
        loop {
            if let Some(u) = s.unscorable.pop_front() {
                return Some(Next::Unscorable(u));
            }
            if let Some(f) = s.frame.take() {
                return Some(Next::Frame(f));
            }
            if s.closed {
                return None;
            }
            s = self.ready.wait(s).unwrap_or_else(|p| p.into_inner());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn newest_frame_wins_and_unscorable_work_queues() {
        let m: Mailbox<u32, &str> = Mailbox::new(2);
        assert_eq!(m.put_frame(1), None);
        assert_eq!(m.put_frame(2), Some(1));
        m.put_unscorable("a").unwrap();
        m.put_unscorable("b").unwrap();
        assert_eq!(m.put_unscorable("c"), Err("c"));
        m.close();
        assert_eq!(m.take(), Some(Next::Unscorable("a")));
        assert_eq!(m.take(), Some(Next::Unscorable("b")));
        assert_eq!(m.take(), Some(Next::Frame(2)));
        assert_eq!(m.take(), None);
    }

    #[test]
    fn take_waits_for_a_producer() {
        let m = std::sync::Arc::new(Mailbox::<u32, ()>::new(4));
        let p = m.clone();
        let h = std::thread::spawn(move || {
            std::thread::sleep(std::time::Duration::from_millis(20));
            p.put_frame(7);
            p.close();
        });
        assert_eq!(m.take(), Some(Next::Frame(7)));
        assert_eq!(m.take(), None);
        h.join().unwrap();
    }
}
