//! TF: a bounded buffer of the frame transforms seen on `/tf` and `/tf_static`, and lookups
//! between any two connected frames at a stamp, interpolated as tf2 does.
//!
//! Each frame has one parent; a transform `parent ← child` at stamp `t` is the child's pose in
//! the parent (`x_parent = R · x_child + t`, mm inside metapose, metres on the wire). Dynamic
//! transforms are kept for [`TransformBuffer::cache_ns`] behind each frame's newest sample and
//! interpolated between the two samples around a lookup stamp (slerp of the rotation, linear
//! translation); a stamp outside a frame's samples is an extrapolation error, never a guess.
//! Static transforms hold at every stamp. Frame names lose a leading `/` (as tf2 does).

use std::collections::{HashMap, VecDeque};

use nalgebra::{Rotation3, UnitQuaternion};

use crate::geometry::Pose;
use crate::ros::msgs::tf2_msgs::TFMessage;

/// Longest parent chain followed (a longer one is taken as a loop).
const MAX_DEPTH: usize = 64;
/// Most samples kept per dynamic frame, whatever their stamps.
const MAX_SAMPLES: usize = 100_000;

/// Why a lookup failed; [`LookupError::reason`] is the counted name.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LookupError {
    /// A frame that no transform names.
    #[error("frame {0:?} is not in the TF tree")]
    UnknownFrame(String),
    /// Both frames are known but have no common ancestor (or the tree has a loop).
    #[error("frames {target:?} and {from:?} are not connected")]
    NotConnected {
        /// Target frame.
        target: String,
        /// Source frame.
        from: String,
    },
    /// The stamp is outside a link's buffered samples.
    #[error(
        "transform {parent:?} <- {child:?} at {stamp_ns} ns: buffered only {oldest_ns}..={newest_ns} ns"
    )]
    Extrapolation {
        /// The link's parent frame.
        parent: String,
        /// The link's child frame.
        child: String,
        /// Stamp asked for, ns.
        stamp_ns: u64,
        /// Oldest sample kept, ns.
        oldest_ns: u64,
        /// Newest sample, ns.
        newest_ns: u64,
    },
}

impl LookupError {
    /// Stable name for counts and diagnostics: `tf_unknown_frame`, `tf_not_connected`,
    /// `tf_extrapolation`.
    pub fn reason(&self) -> &'static str {
        match self {
            LookupError::UnknownFrame(_) => "tf_unknown_frame",
            LookupError::NotConnected { .. } => "tf_not_connected",
            LookupError::Extrapolation { .. } => "tf_extrapolation",
        }
    }
}

/// Why a transform was not stored.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InsertError {
    /// Empty frame name, or a frame that is its own parent.
    #[error("transform {parent:?} <- {child:?}: bad frame names")]
    BadFrames {
        /// Parent frame.
        parent: String,
        /// Child frame.
        child: String,
    },
    /// Zero or non-finite quaternion, or non-finite translation.
    #[error("transform {parent:?} <- {child:?}: not a rigid transform")]
    NotRigid {
        /// Parent frame.
        parent: String,
        /// Child frame.
        child: String,
    },
}

/// One frame's link to its parent.
#[derive(Debug, Clone)]
struct Link {
    parent: String,
    /// Set for a static link; it holds at every stamp.
    fixed: Option<Pose>,
    /// Dynamic samples `(stamp ns, child → parent)`, stamps ascending.
    samples: VecDeque<(u64, Pose)>,
}

impl Link {
    fn at(&self, child: &str, stamp_ns: u64) -> Result<Pose, LookupError> {
        if let Some(p) = self.fixed {
            return Ok(p);
        }
        let s = &self.samples;
        let (oldest, newest) = match (s.front(), s.back()) {
            (Some(a), Some(b)) => (a.0, b.0),
            _ => (0, 0),
        };
        let outside = || LookupError::Extrapolation {
            parent: self.parent.clone(),
            child: child.to_string(),
            stamp_ns,
            oldest_ns: oldest,
            newest_ns: newest,
        };
        if s.is_empty() || stamp_ns < oldest || stamp_ns > newest {
            return Err(outside());
        }
        let i = s.partition_point(|(t, _)| *t < stamp_ns);
        let (t1, p1) = s[i];
        if t1 == stamp_ns {
            return Ok(p1);
        }
        let (t0, p0) = s[i - 1];
        Ok(interpolate(
            &p0,
            &p1,
            (stamp_ns - t0) as f64 / (t1 - t0) as f64,
        ))
    }
}

/// `a` at `s = 0`, `b` at `s = 1`: rotation by slerp, translation linear.
pub fn interpolate(a: &Pose, b: &Pose, s: f64) -> Pose {
    let qa = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(a.rotation));
    let qb = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(b.rotation));
    // `try_slerp` is undefined only for opposite quaternions (same rotation, 180° apart in
    // quaternion space); nlerp is exact enough there.
    let q = qa
        .try_slerp(&qb, s, 1e-12)
        .unwrap_or_else(|| qa.nlerp(&qb, s));
    Pose::new(
        *q.to_rotation_matrix().matrix(),
        a.translation_mm * (1.0 - s) + b.translation_mm * s,
    )
}

/// The transforms of `/tf` and `/tf_static`, for lookups at a stamp.
#[derive(Debug, Clone)]
pub struct TransformBuffer {
    links: HashMap<String, Link>,
    cache_ns: u64,
}

impl Default for TransformBuffer {
    /// [`TransformBuffer::DEFAULT_CACHE_NS`] of history.
    fn default() -> Self {
        Self::new(Self::DEFAULT_CACHE_NS)
    }
}

fn frame_name(s: &str) -> &str {
    s.strip_prefix('/').unwrap_or(s)
}

impl TransformBuffer {
    /// tf2's default history: 10 s behind each frame's newest sample.
    pub const DEFAULT_CACHE_NS: u64 = 10_000_000_000;

    /// A buffer keeping `cache_ns` of history per dynamic frame (`u64::MAX`: everything, for a
    /// whole bag read offline).
    pub fn new(cache_ns: u64) -> Self {
        Self {
            links: HashMap::new(),
            cache_ns,
        }
    }

    /// History kept behind each frame's newest sample, ns.
    pub fn cache_ns(&self) -> u64 {
        self.cache_ns
    }

    /// True when no transform has been stored.
    pub fn is_empty(&self) -> bool {
        self.links.is_empty()
    }

    /// Stores `parent ← child` at `stamp_ns` (`child_to_parent`: the child's pose in the
    /// parent, mm). A static transform replaces the link for all stamps; a dynamic one joins
    /// the link's samples (a new parent restarts them). Samples older than the cache behind the
    /// newest are dropped.
    ///
    /// # Errors
    /// [`InsertError`]; the buffer is unchanged.
    pub fn insert(
        &mut self,
        parent: &str,
        child: &str,
        stamp_ns: u64,
        child_to_parent: Pose,
        is_static: bool,
    ) -> Result<(), InsertError> {
        let (parent, child) = (frame_name(parent), frame_name(child));
        if parent.is_empty() || child.is_empty() || parent == child {
            return Err(InsertError::BadFrames {
                parent: parent.into(),
                child: child.into(),
            });
        }
        if !child_to_parent.is_finite() {
            return Err(InsertError::NotRigid {
                parent: parent.into(),
                child: child.into(),
            });
        }
        let link = self.links.entry(child.to_string()).or_insert_with(|| Link {
            parent: parent.to_string(),
            fixed: None,
            samples: VecDeque::new(),
        });
        if link.parent != parent {
            link.parent = parent.to_string();
            link.fixed = None;
            link.samples.clear();
        }
        if is_static {
            link.fixed = Some(child_to_parent);
            link.samples.clear();
            return Ok(());
        }
        link.fixed = None;
        let s = &mut link.samples;
        let i = s.partition_point(|(t, _)| *t < stamp_ns);
        match s.get_mut(i) {
            Some(x) if x.0 == stamp_ns => x.1 = child_to_parent,
            _ => s.insert(i, (stamp_ns, child_to_parent)),
        }
        let newest = s.back().map_or(0, |x| x.0);
        while s.len() > MAX_SAMPLES
            || s.front()
                .is_some_and(|x| newest.saturating_sub(x.0) > self.cache_ns)
        {
            s.pop_front();
        }
        Ok(())
    }

    /// Stores every transform of a `/tf` (or, `is_static`, `/tf_static`) message; returns the
    /// ones refused, with why.
    pub fn insert_message(&mut self, msg: &TFMessage, is_static: bool) -> Vec<InsertError> {
        let mut refused = Vec::new();
        for t in &msg.transforms {
            let parent = &t.header.frame_id;
            let result = match t.transform.to_pose_mm() {
                Some(p) => self.insert(
                    parent,
                    &t.child_frame_id,
                    t.header.stamp.to_nanos(),
                    p,
                    is_static,
                ),
                None => Err(InsertError::NotRigid {
                    parent: parent.clone(),
                    child: t.child_frame_id.clone(),
                }),
            };
            if let Err(e) = result {
                refused.push(e);
            }
        }
        refused
    }

    /// `frame` and its ancestors, `frame` first.
    fn chain<'a>(&'a self, frame: &'a str) -> Vec<&'a str> {
        let mut out = vec![frame];
        let mut at = frame;
        while let Some(link) = self.links.get(at) {
            if out.len() > MAX_DEPTH {
                break;
            }
            at = &link.parent;
            out.push(at);
        }
        out
    }

    /// `frame → ancestor` at `stamp_ns`, composed along the chain (`chain[..=upto]`).
    fn to_ancestor(&self, chain: &[&str], upto: usize, stamp_ns: u64) -> Result<Pose, LookupError> {
        let mut acc = Pose::identity();
        for child in &chain[..upto] {
            let link = &self.links[*child];
            acc = link.at(child, stamp_ns)?.compose(&acc);
        }
        Ok(acc)
    }

    /// The transform that maps points of `source` into `target` at `stamp_ns` (`x_target = R ·
    /// x_source + t`, mm): the source frame's pose in the target frame, as tf2's
    /// `lookupTransform(target, source, stamp)`.
    ///
    /// # Errors
    /// [`LookupError`]: an unknown frame, frames not connected, or a stamp outside a link's
    /// samples.
    pub fn lookup(&self, target: &str, source: &str, stamp_ns: u64) -> Result<Pose, LookupError> {
        let (target, source) = (frame_name(target), frame_name(source));
        if target == source {
            return Ok(Pose::identity());
        }
        let known =
            |f: &str| self.links.contains_key(f) || self.links.values().any(|l| l.parent == f);
        for f in [target, source] {
            if !known(f) {
                return Err(LookupError::UnknownFrame(f.to_string()));
            }
        }
        let up_s = self.chain(source);
        let up_t = self.chain(target);
        let not_connected = || LookupError::NotConnected {
            target: target.to_string(),
            from: source.to_string(),
        };
        if up_s.len() > MAX_DEPTH || up_t.len() > MAX_DEPTH {
            return Err(not_connected());
        }
        let (i_s, i_t) = up_s
            .iter()
            .enumerate()
            .find_map(|(i, f)| up_t.iter().position(|g| g == f).map(|j| (i, j)))
            .ok_or_else(not_connected)?;
        let ancestor_from_source = self.to_ancestor(&up_s, i_s, stamp_ns)?;
        let ancestor_from_target = self.to_ancestor(&up_t, i_t, stamp_ns)?;
        Ok(ancestor_from_target
            .inverse()
            .compose(&ancestor_from_source))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{axis_angle, rotation_error_deg};
    use nalgebra::Vector3;
    use proptest::prelude::*;

    fn pose(axis: [f64; 3], deg: f64, t: [f64; 3]) -> Pose {
        Pose::new(
            axis_angle(Vector3::from(axis), deg.to_radians()),
            Vector3::from(t),
        )
    }

    fn close(a: &Pose, b: &Pose) -> bool {
        rotation_error_deg(&a.rotation, &b.rotation) < 1e-9
            && (a.translation_mm - b.translation_mm).norm() < 1e-6
    }

    #[test]
    fn a_point_follows_a_chain_of_known_transforms() {
        // world ← base: base 1 m along world x, turned 90° about z.
        // base ← camera: camera 0.5 m up (z) from the base, no turn.
        let mut tf = TransformBuffer::default();
        tf.insert(
            "world",
            "base",
            0,
            pose([0., 0., 1.], 90.0, [1000., 0., 0.]),
            true,
        )
        .unwrap();
        tf.insert(
            "base",
            "camera",
            0,
            pose([0., 0., 1.], 0.0, [0., 0., 500.]),
            true,
        )
        .unwrap();
        let world_from_camera = tf.lookup("world", "camera", 42).unwrap();
        // The camera's point (100, 0, 0) mm: in base (100, 0, 500), in world (1000, 100, 500).
        let x = world_from_camera.transform(&Vector3::new(100.0, 0.0, 0.0));
        assert!(
            (x - Vector3::new(1000.0, 100.0, 500.0)).norm() < 1e-9,
            "{x}"
        );
        // And back: camera ← world is the inverse.
        let camera_from_world = tf.lookup("/camera", "world", 42).unwrap();
        assert!(close(&camera_from_world, &world_from_camera.inverse()));
        // Siblings meet at their common ancestor.
        tf.insert(
            "base",
            "gripper",
            0,
            pose([1., 0., 0.], 0.0, [0., 200., 0.]),
            true,
        )
        .unwrap();
        let camera_from_gripper = tf.lookup("camera", "gripper", 0).unwrap();
        let x = camera_from_gripper.transform(&Vector3::zeros());
        assert!((x - Vector3::new(0.0, 200.0, -500.0)).norm() < 1e-9, "{x}");
    }

    #[test]
    fn dynamic_links_interpolate_between_samples_and_refuse_to_extrapolate() {
        let mut tf = TransformBuffer::default();
        let a = pose([0., 0., 1.], 0.0, [0., 0., 0.]);
        let b = pose([0., 0., 1.], 90.0, [100., 0., 0.]);
        tf.insert("world", "camera", 1_000, a, false).unwrap();
        tf.insert("world", "camera", 2_000, b, false).unwrap();
        let mid = tf.lookup("world", "camera", 1_500).unwrap();
        assert!(close(&mid, &pose([0., 0., 1.], 45.0, [50., 0., 0.])));
        let quarter = tf.lookup("world", "camera", 1_250).unwrap();
        assert!(close(&quarter, &pose([0., 0., 1.], 22.5, [25., 0., 0.])));
        assert!(close(&tf.lookup("world", "camera", 2_000).unwrap(), &b));
        let e = tf.lookup("world", "camera", 2_001).unwrap_err();
        assert_eq!(e.reason(), "tf_extrapolation");
        assert_eq!(
            e,
            LookupError::Extrapolation {
                parent: "world".into(),
                child: "camera".into(),
                stamp_ns: 2_001,
                oldest_ns: 1_000,
                newest_ns: 2_000
            }
        );
        assert_eq!(
            tf.lookup("world", "camera", 999).unwrap_err().reason(),
            "tf_extrapolation"
        );
    }

    #[test]
    fn unknown_and_unconnected_frames_are_told_apart() {
        let mut tf = TransformBuffer::default();
        tf.insert("world", "camera", 0, Pose::identity(), true)
            .unwrap();
        tf.insert("map", "robot", 0, Pose::identity(), true)
            .unwrap();
        assert_eq!(
            tf.lookup("base_link", "camera", 0).unwrap_err().reason(),
            "tf_unknown_frame"
        );
        assert_eq!(
            tf.lookup("map", "camera", 0).unwrap_err().reason(),
            "tf_not_connected"
        );
        assert!(close(
            &tf.lookup("camera", "camera", 0).unwrap(),
            &Pose::identity()
        ));
    }

    #[test]
    fn old_samples_leave_the_cache_and_bad_transforms_are_refused() {
        let mut tf = TransformBuffer::new(1_000);
        for t in [0u64, 500, 1_000, 1_500, 2_000] {
            tf.insert("world", "camera", t, Pose::identity(), false)
                .unwrap();
        }
        assert!(tf.lookup("world", "camera", 1_000).is_ok());
        assert_eq!(
            tf.lookup("world", "camera", 500).unwrap_err().reason(),
            "tf_extrapolation"
        );
        let mut bad = Pose::identity();
        bad.translation_mm.x = f64::NAN;
        assert!(matches!(
            tf.insert("world", "camera", 3_000, bad, false),
            Err(InsertError::NotRigid { .. })
        ));
        assert!(matches!(
            tf.insert("world", "/world", 0, Pose::identity(), false),
            Err(InsertError::BadFrames { .. })
        ));
        // A loop does not hang a lookup.
        tf.insert("camera", "world", 0, Pose::identity(), true)
            .unwrap();
        assert_eq!(
            tf.lookup("world", "camera", 0).unwrap_err().reason(),
            "tf_not_connected"
        );
    }

    proptest! {
        #[test]
        fn lookup_then_its_reverse_is_the_identity(
            ax in prop::array::uniform3(-1.0f64..1.0), deg in -179.0f64..179.0,
            t in prop::array::uniform3(-5000.0f64..5000.0),
            bx in prop::array::uniform3(-1.0f64..1.0), deg2 in -179.0f64..179.0,
            stamp in 0u64..1_000,
        ) {
            prop_assume!(Vector3::from(ax).norm() > 0.1 && Vector3::from(bx).norm() > 0.1);
            let mut tf = TransformBuffer::default();
            tf.insert("world", "base", 0, pose(ax, deg, t), false).unwrap();
            tf.insert("world", "base", 1_000, pose(bx, deg2, t), false).unwrap();
            tf.insert("base", "camera", 0, pose(bx, deg, [1., 2., 3.]), true).unwrap();
            let there = tf.lookup("world", "camera", stamp).unwrap();
            let back = tf.lookup("camera", "world", stamp).unwrap();
            prop_assert!(close(&there.compose(&back), &Pose::identity()));
        }
    }
}
