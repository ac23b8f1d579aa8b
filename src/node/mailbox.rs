//! Hand-over from the node's input side to its worker: at most `depth` complete frames wait, in
//! arrival order, and a frame that would make one too many displaces the oldest waiting one,
//! handed back as stale. Depth 1 (the node's default) means the newest frame wins, so latency
//! never builds up behind a slow network; a deeper mailbox scores every frame of a short burst
//! at the cost of latency. Unscorable work, which is cheap and must still be reported, queues
//! in order beside the frames.

use std::collections::VecDeque;
use std::sync::{Condvar, Mutex};

/// What the worker takes next.
#[derive(Debug, PartialEq)]
pub enum Next<F, U> {
    /// Queued unscorable work (taken before frames: it is cheap).
    Unscorable(U),
    /// The oldest waiting frame.
    Frame(F),
}

#[derive(Debug)]
struct Slots<F, U> {
    frames: VecDeque<F>,
    unscorable: VecDeque<U>,
    closed: bool,
}

/// A mailbox of at most `depth` waiting frames plus a bounded queue of unscorable work.
#[derive(Debug)]
pub struct Mailbox<F, U> {
    slots: Mutex<Slots<F, U>>,
    ready: Condvar,
    depth: usize,
    capacity: usize,
}

impl<F, U> Mailbox<F, U> {
    /// An empty mailbox holding at most `depth` frames and `capacity` unscorable items (both at
    /// least 1).
    pub fn new(depth: usize, capacity: usize) -> Self {
        Self {
            slots: Mutex::new(Slots {
                frames: VecDeque::new(),
                unscorable: VecDeque::new(),
                closed: false,
            }),
            ready: Condvar::new(),
            depth: depth.max(1),
            capacity: capacity.max(1),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Slots<F, U>> {
        self.slots.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Puts the newest frame; returns the oldest waiting frame when that made one too many
    /// (stale, not yet started).
    pub fn put_frame(&self, frame: F) -> Option<F> {
        let mut s = self.lock();
        s.frames.push_back(frame);
        let old = if s.frames.len() > self.depth {
            s.frames.pop_front()
        } else {
            None
        };
        drop(s);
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
            if let Some(f) = s.frames.pop_front() {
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
        let m: Mailbox<u32, &str> = Mailbox::new(1, 2);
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
    fn a_deeper_mailbox_keeps_frames_in_order_and_displaces_the_oldest() {
        let m: Mailbox<u32, ()> = Mailbox::new(3, 1);
        assert_eq!(m.put_frame(1), None);
        assert_eq!(m.put_frame(2), None);
        assert_eq!(m.put_frame(3), None);
        assert_eq!(m.put_frame(4), Some(1));
        assert_eq!(m.take(), Some(Next::Frame(2)));
        assert_eq!(m.put_frame(5), None);
        m.close();
        let rest: Vec<_> = std::iter::from_fn(|| m.take()).collect();
        assert_eq!(rest, [Next::Frame(3), Next::Frame(4), Next::Frame(5)]);
    }

    #[test]
    fn take_waits_for_a_producer() {
        let m = std::sync::Arc::new(Mailbox::<u32, ()>::new(1, 4));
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
