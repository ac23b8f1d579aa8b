//! Matches images, camera infos and detection arrays into frames by header stamp: the one
//! matcher the live node and the bag replay share, so a replay pairs exactly what the node
//! would have paired.
//!
//! An image and a detection array form a frame when their stamps differ by at most the slop;
//! the frame takes the camera info nearest in stamp among those received (at most
//! `max_info_age_ns` away). It waits for a camera info only when none within the slop or
//! earlier within the age limit has arrived. Inputs that can no longer be matched (everything newer has passed
//! them by more than the slop, or a queue overflowed) come out as [`SyncEvent::Dropped`] with the
//! reason, so that no detection disappears silently.

use std::collections::VecDeque;

/// What the matcher emits.
#[derive(Debug, Clone, PartialEq)]
pub enum SyncEvent<I, C, D> {
    /// A complete frame.
    Frame {
        /// Stamp of the image, ns.
        stamp_ns: u64,
        /// The image.
        image: I,
        /// The camera info nearest in stamp.
        info: C,
        /// The detections.
        detections: D,
    },
    /// A frame whose image and detections matched, but no camera info was near enough.
    NoCameraInfo {
        /// Stamp of the image, ns.
        stamp_ns: u64,
        /// The detections, to be reported unscored.
        detections: D,
    },
    /// Detections that found no image (or an image that found no detections).
    Dropped {
        /// Stamp, ns.
        stamp_ns: u64,
        /// The detections, when it was a detection array that was dropped.
        detections: Option<D>,
        /// Why it was dropped.
        reason: DropReason,
    },
}

/// Why the matcher dropped an input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DropReason {
    /// Detections that no image matched within the slop.
    NoImage,
    /// An image that no detections matched within the slop.
    NoDetections,
    /// The oldest pending input, pushed out by a full queue.
    QueueFull,
}

impl DropReason {
    /// The reason's name in counters and records (`no_image`, `no_detections`, `queue_full`).
    pub fn name(self) -> &'static str {
        match self {
            DropReason::NoImage => "no_image",
            DropReason::NoDetections => "no_detections",
            DropReason::QueueFull => "queue_full",
        }
    }
}

/// Matcher settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SyncConfig {
    /// Largest stamp difference between an image and its detections, ns.
    pub slop_ns: u64,
    /// Largest stamp difference between an image and the camera info it uses, ns.
    pub max_info_age_ns: u64,
    /// Pending images / detection arrays kept at most (oldest dropped first).
    pub queue: usize,
}

impl Default for SyncConfig {
    fn default() -> Self {
        Self {
            slop_ns: 5_000_000,
            max_info_age_ns: 1_000_000_000,
            queue: 8,
        }
    }
}

/// The matcher; `I`, `C`, `D` are the image, camera info and detections types.
#[derive(Debug)]
pub struct FrameSync<I, C, D> {
    config: SyncConfig,
    images: VecDeque<(u64, I)>,
    infos: VecDeque<(u64, C)>,
    detections: VecDeque<(u64, D)>,
    out: Vec<SyncEvent<I, C, D>>,
    flushing: bool,
}

impl<I, C: Clone, D> FrameSync<I, C, D> {
    /// An empty matcher.
    pub fn new(config: SyncConfig) -> Self {
        Self {
            config,
            images: VecDeque::new(),
            infos: VecDeque::new(),
            detections: VecDeque::new(),
            out: Vec::new(),
            flushing: false,
        }
    }

    /// Adds an image stamped `stamp_ns`; returns what became ready.
    pub fn push_image(&mut self, stamp_ns: u64, image: I) -> Vec<SyncEvent<I, C, D>> {
        if self.images.len() >= self.config.queue {
            if let Some((s, _)) = self.images.pop_front() {
                self.out.push(SyncEvent::Dropped {
                    stamp_ns: s,
                    detections: None,
                    reason: DropReason::QueueFull,
                });
            }
        }
        self.images.push_back((stamp_ns, image));
        self.settle()
    }

    /// Adds a camera info; returns what became ready.
    pub fn push_info(&mut self, stamp_ns: u64, info: C) -> Vec<SyncEvent<I, C, D>> {
        if self.infos.len() >= self.config.queue {
            self.infos.pop_front();
        }
        self.infos.push_back((stamp_ns, info));
        self.settle()
    }

    /// Adds a detection array; returns what became ready.
    pub fn push_detections(&mut self, stamp_ns: u64, dets: D) -> Vec<SyncEvent<I, C, D>> {
        if self.detections.len() >= self.config.queue {
            if let Some((s, d)) = self.detections.pop_front() {
                self.out.push(SyncEvent::Dropped {
                    stamp_ns: s,
                    detections: Some(d),
                    reason: DropReason::QueueFull,
                });
            }
        }
        self.detections.push_back((stamp_ns, dets));
        self.settle()
    }

    /// Everything still pending, as dropped (end of a bag, node shutdown).
    pub fn flush(&mut self) -> Vec<SyncEvent<I, C, D>> {
        self.flushing = true;
        let mut out = self.settle();
        self.flushing = false;
        for (s, _) in self.images.drain(..) {
            out.push(SyncEvent::Dropped {
                stamp_ns: s,
                detections: None,
                reason: DropReason::NoDetections,
            });
        }
        for (s, d) in self.detections.drain(..) {
            out.push(SyncEvent::Dropped {
                stamp_ns: s,
                detections: Some(d),
                reason: DropReason::NoImage,
            });
        }
        out
    }

    fn nearest_info(&self, stamp: u64) -> Option<C> {
        self.infos
            .iter()
            .min_by_key(|(s, _)| s.abs_diff(stamp))
            .filter(|(s, _)| s.abs_diff(stamp) <= self.config.max_info_age_ns)
            .map(|(_, c)| c.clone())
    }

    fn settle(&mut self) -> Vec<SyncEvent<I, C, D>> {
        let slop = self.config.slop_ns;
        while let (Some(si), Some(sd)) = (
            self.images.front().map(|(s, _)| *s),
            self.detections.front().map(|(s, _)| *s),
        ) {
            if si.abs_diff(sd) <= slop {
                // Without a camera info within the slop, an earlier one within the age limit
                // serves at once (a camera publishing camera_info slower than images must not
                // delay every frame). With none at all, one stamped after the image may still
                // come (bags may write it after the image): wait until newer inputs pass.
                let exact = self.infos.iter().any(|(s, _)| s.abs_diff(si) <= slop);
                let earlier = self
                    .infos
                    .iter()
                    .any(|(s, _)| *s <= si && si - s <= self.config.max_info_age_ns);
                let passed = self.flushing
                    || self.infos.back().is_some_and(|(s, _)| *s > si + slop)
                    || self.images.len() > 1
                    || self.detections.len() > 1;
                if !exact && !earlier && !passed {
                    break;
                }
                let info = self.nearest_info(si);
                let (_, image) = self.images.pop_front().expect("front exists");
                let (_, dets) = self.detections.pop_front().expect("front exists");
                self.out.push(match info {
                    Some(info) => SyncEvent::Frame {
                        stamp_ns: si,
                        image,
                        info,
                        detections: dets,
                    },
                    None => SyncEvent::NoCameraInfo {
                        stamp_ns: si,
                        detections: dets,
                    },
                });
            } else if si < sd {
                self.images.pop_front();
                self.out.push(SyncEvent::Dropped {
                    stamp_ns: si,
                    detections: None,
                    reason: DropReason::NoDetections,
                });
            } else {
                let (_, d) = self.detections.pop_front().expect("front exists");
                self.out.push(SyncEvent::Dropped {
                    stamp_ns: sd,
                    detections: Some(d),
                    reason: DropReason::NoImage,
                });
            }
        }
        std::mem::take(&mut self.out)
    }
}

/// Pairs detection arrays with an external segmenter's masks of the same stamp, before
/// [`FrameSync`]: detections wait for their mask until detections more than the slop newer
/// arrive (their mask is then taken as lost), masks wait for their detections in a bounded
/// queue. Only in use when masks are expected.
#[derive(Debug)]
pub struct MaskPairing<D, M> {
    slop_ns: u64,
    queue: usize,
    detections: VecDeque<(u64, D)>,
    masks: VecDeque<(u64, M)>,
}

impl<D, M> MaskPairing<D, M> {
    /// An empty pairing; `queue` bounds each side.
    pub fn new(slop_ns: u64, queue: usize) -> Self {
        Self {
            slop_ns,
            queue: queue.max(1),
            detections: VecDeque::new(),
            masks: VecDeque::new(),
        }
    }

    /// Adds detections; returns the detections that are ready, with their mask or `None`.
    pub fn push_detections(&mut self, stamp_ns: u64, dets: D) -> Vec<(u64, D, Option<M>)> {
        let mut out = self.release_older_than(stamp_ns.saturating_sub(self.slop_ns));
        if let Some(i) = self.masks.iter().position(|(s, _)| *s == stamp_ns) {
            let (_, m) = self.masks.remove(i).expect("index from position");
            out.push((stamp_ns, dets, Some(m)));
        } else {
            if self.detections.len() >= self.queue {
                if let Some((s, d)) = self.detections.pop_front() {
                    out.push((s, d, None));
                }
            }
            self.detections.push_back((stamp_ns, dets));
        }
        out
    }

    /// Adds a mask; returns the detections it completes (if they were waiting).
    pub fn push_mask(&mut self, stamp_ns: u64, mask: M) -> Vec<(u64, D, Option<M>)> {
        if let Some(i) = self.detections.iter().position(|(s, _)| *s == stamp_ns) {
            let (_, d) = self.detections.remove(i).expect("index from position");
            return vec![(stamp_ns, d, Some(mask))];
        }
        if self.masks.len() >= self.queue {
            self.masks.pop_front();
        }
        self.masks.push_back((stamp_ns, mask));
        Vec::new()
    }

    /// Every waiting detection array, without mask (end of a bag, shutdown).
    pub fn flush(&mut self) -> Vec<(u64, D, Option<M>)> {
        self.masks.clear();
        self.detections
            .drain(..)
            .map(|(s, d)| (s, d, None))
            .collect()
    }

    fn release_older_than(&mut self, stamp_ns: u64) -> Vec<(u64, D, Option<M>)> {
        let mut out = Vec::new();
        while self.detections.front().is_some_and(|(s, _)| *s < stamp_ns) {
            let (s, d) = self.detections.pop_front().expect("front exists");
            out.push((s, d, None));
        }
        self.masks.retain(|(s, _)| *s >= stamp_ns);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn masks_pair_with_detections_of_their_stamp_in_either_order() {
        let mut p: MaskPairing<&str, u8> = MaskPairing::new(5, 4);
        // Mask first, then its detections.
        assert!(p.push_mask(100, 1).is_empty());
        assert_eq!(p.push_detections(100, "a"), [(100, "a", Some(1))]);
        // Detections first, then the mask.
        assert!(p.push_detections(200, "b").is_empty());
        assert_eq!(p.push_mask(200, 2), [(200, "b", Some(2))]);
        // A mask that never comes: released without one when detections > slop newer arrive.
        assert!(p.push_detections(300, "c").is_empty());
        assert!(p.push_detections(303, "d").is_empty());
        assert_eq!(
            p.push_detections(310, "e"),
            [(300, "c", None), (303, "d", None)]
        );
        assert_eq!(p.flush(), [(310, "e", None)]);
        // Stale masks do not pair with later detections of another stamp.
        assert!(p.push_mask(400, 4).is_empty());
        assert!(p.push_detections(500, "f").is_empty());
        assert_eq!(p.push_mask(500, 5), [(500, "f", Some(5))]);
    }

    type Ev = SyncEvent<&'static str, u32, &'static str>;

    fn sync() -> FrameSync<&'static str, u32, &'static str> {
        FrameSync::new(SyncConfig {
            slop_ns: 10,
            max_info_age_ns: 1000,
            queue: 4,
        })
    }

    #[test]
    fn bag_order_image_info_detections_makes_one_frame() {
        let mut s = sync();
        assert!(s.push_image(100, "img").is_empty());
        assert!(s.push_info(100, 7).is_empty());
        let ev = s.push_detections(100, "dets");
        assert_eq!(
            ev,
            vec![Ev::Frame {
                stamp_ns: 100,
                image: "img",
                info: 7,
                detections: "dets"
            }]
        );
        assert!(s.flush().is_empty());
    }

    #[test]
    fn detections_first_and_within_slop_match_and_info_waits() {
        let mut s = sync();
        assert!(s.push_detections(105, "d").is_empty());
        assert!(s.push_image(100, "i").is_empty(), "waits for a camera info");
        let ev = s.push_info(103, 1);
        assert!(matches!(ev.as_slice(), [Ev::Frame { info: 1, .. }]));
    }

    #[test]
    fn unmatched_inputs_are_dropped_with_reasons_never_lost() {
        let mut s = sync();
        s.push_info(0, 1);
        assert!(s.push_image(100, "lonely image").is_empty());
        let ev = s.push_detections(200, "d200");
        assert_eq!(
            ev,
            vec![Ev::Dropped {
                stamp_ns: 100,
                detections: None,
                reason: DropReason::NoDetections
            }]
        );
        let ev = s.push_image(300, "i300");
        assert_eq!(
            ev,
            vec![Ev::Dropped {
                stamp_ns: 200,
                detections: Some("d200"),
                reason: DropReason::NoImage
            }]
        );
        // The info 300 ns earlier is within the age limit: used at once, no waiting.
        let ev = s.push_detections(300, "d300");
        assert!(
            matches!(ev.as_slice(), [Ev::Frame { stamp_ns: 300, .. }]),
            "{ev:?}"
        );
        assert!(s.flush().is_empty());
    }

    #[test]
    fn camera_info_slower_than_images_does_not_delay_frames() {
        let mut s = sync();
        s.push_info(0, 1);
        for t in [100u64, 200, 300] {
            s.push_image(t, "i");
            let ev = s.push_detections(t, "d");
            assert!(
                matches!(ev.as_slice(), [Ev::Frame { stamp_ns, info: 1, .. }] if *stamp_ns == t),
                "frame {t} waited: {ev:?}"
            );
        }
        // Beyond the age limit it waits for a newer one instead.
        s.push_image(1500, "i");
        assert!(s.push_detections(1500, "d").is_empty());
        let ev = s.push_info(1502, 2);
        assert!(
            matches!(ev.as_slice(), [Ev::Frame { info: 2, .. }]),
            "{ev:?}"
        );
    }

    #[test]
    fn no_camera_info_at_all_reports_the_detections() {
        let mut s = sync();
        s.push_image(100, "i");
        s.push_detections(100, "d");
        let ev = s.push_image(5000, "later");
        assert_eq!(
            ev,
            vec![Ev::NoCameraInfo {
                stamp_ns: 100,
                detections: "d"
            }]
        );
    }

    #[test]
    fn overflow_drops_the_oldest_detections_with_their_payload() {
        let mut s = sync();
        for t in 0..4 {
            s.push_detections(1000 + t, "d");
        }
        let ev = s.push_detections(2000, "d");
        assert_eq!(
            ev,
            vec![Ev::Dropped {
                stamp_ns: 1000,
                detections: Some("d"),
                reason: DropReason::QueueFull
            }]
        );
    }
}
