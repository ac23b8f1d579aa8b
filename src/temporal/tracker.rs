//! Tracks of static objects in the fixed frame: association, per-track windows of poses,
//! their consensus, aging.

use std::collections::{BTreeMap, VecDeque};

use super::consensus::{consensus, nearest_equivalent, symmetric_distance_deg, Consensus};
use super::{ObjectGeometry, TemporalConfig, TemporalEstimate, TemporalFeatures};
use crate::camera::Intrinsics;
use crate::geometry::{rotation_error_deg, Pose};

/// One estimate of a frame, as the tracker sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    /// BOP object id (the class).
    pub obj_id: u32,
    /// The estimated pose, model → camera, mm.
    pub pose_camera: Pose,
    /// The detection box `[x, y, w, h]`, px.
    pub bbox_px: [f64; 4],
}

#[derive(Debug, Clone)]
struct Track {
    id: u64,
    obj_id: u32,
    /// Recent poses, model → fixed frame, oldest first.
    poses: VecDeque<Pose>,
    last_stamp_ns: u64,
    /// Consensus of `poses`.
    consensus: Option<Consensus>,
}

impl Track {
    /// The pose the track expects the object at: its consensus, else its latest pose.
    fn reference(&self) -> Option<&Pose> {
        self.consensus
            .as_ref()
            .map(|c| &c.pose)
            .or(self.poses.back())
    }
}

/// Tracks per object class in one fixed frame.
#[derive(Debug, Clone)]
pub struct Tracker {
    config: TemporalConfig,
    objects: BTreeMap<u32, ObjectGeometry>,
    tracks: Vec<Track>,
    created: u64,
}

/// IoU of two `[x, y, w, h]` boxes (0 when either is empty).
fn iou(a: [f64; 4], b: [f64; 4]) -> f64 {
    let w = (a[0] + a[2]).min(b[0] + b[2]) - a[0].max(b[0]);
    let h = (a[1] + a[3]).min(b[1] + b[3]) - a[1].max(b[1]);
    if !(w > 0.0 && h > 0.0) {
        return 0.0;
    }
    let inter = w * h;
    inter / (a[2] * a[3] + b[2] * b[3] - inter)
}

/// The box `[x, y, w, h]` (px) of the model's bounding-box corners at `pose` (model →
/// camera), `None` when a corner is behind the camera.
fn projected_box(
    geometry: &ObjectGeometry,
    pose: &Pose,
    intrinsics: &Intrinsics,
) -> Option<[f64; 4]> {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for c in &geometry.corners_mm {
        let p = intrinsics.project(&pose.transform(c))?;
        lo = [lo[0].min(p.x), lo[1].min(p.y)];
        hi = [hi[0].max(p.x), hi[1].max(p.y)];
    }
    Some([lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1]])
}

impl Tracker {
    /// A tracker for the objects given by BOP id; estimates of other objects get no features.
    pub fn new(config: TemporalConfig, objects: BTreeMap<u32, ObjectGeometry>) -> Self {
        Self {
            config,
            objects,
            tracks: Vec::new(),
            created: 0,
        }
    }

    /// Tracks created so far.
    pub fn tracks_created(&self) -> u64 {
        self.created
    }

    /// Ids of the tracks alive now, ascending.
    pub fn live_track_ids(&self) -> std::collections::BTreeSet<u64> {
        self.tracks.iter().map(|t| t.id).collect()
    }

    /// Forgets every track (a new scene, a relocalised fixed frame).
    pub fn reset(&mut self) {
        self.tracks.clear();
    }

    /// The geometry of an object, when tracked.
    pub fn object(&self, obj_id: u32) -> Option<&ObjectGeometry> {
        self.objects.get(&obj_id)
    }

    /// One frame: ages tracks out, associates `observations` (one frame's estimates, camera at
    /// `world_from_camera` at `stamp_ns`) with tracks, and answers each with its features
    /// against the track's earlier frames; `None` for an object the tracker does not know.
    pub fn update(
        &mut self,
        stamp_ns: u64,
        world_from_camera: &Pose,
        intrinsics: &Intrinsics,
        observations: &[Observation],
    ) -> Vec<Option<TemporalEstimate>> {
        let max_age_ns = (self.config.max_age_s.max(0.0) * 1e9) as u64;
        self.tracks
            .retain(|t| stamp_ns <= t.last_stamp_ns.saturating_add(max_age_ns));
        let camera_from_world = world_from_camera.inverse();
        let world: Vec<Pose> = observations
            .iter()
            .map(|o| world_from_camera.compose(&o.pose_camera))
            .collect();
        // Candidate pairs (score, observation, track); the best first, each used once.
        let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
        // Per class: (estimates in this frame, live tracks).
        let mut per_class: BTreeMap<u32, (usize, usize)> = BTreeMap::new();
        for o in observations {
            per_class.entry(o.obj_id).or_default().0 += 1;
        }
        for t in &self.tracks {
            per_class.entry(t.obj_id).or_default().1 += 1;
        }
        for (i, o) in observations.iter().enumerate() {
            let Some(geometry) = self.objects.get(&o.obj_id) else {
                continue;
            };
            // One estimate of a class and one track of it: nothing to confuse them with, so
            // the distance gate widens (views far apart carry larger position errors).
            let unambiguous = per_class.get(&o.obj_id) == Some(&(1, 1));
            let share = if unambiguous {
                self.config.gate_share_unambiguous
            } else {
                self.config.gate_share
            };
            let gate_mm = share * geometry.diameter_mm;
            for (j, t) in self.tracks.iter().enumerate() {
                let Some(reference) = t.reference().filter(|_| t.obj_id == o.obj_id) else {
                    continue;
                };
                let in_camera = camera_from_world.compose(reference);
                let overlap = projected_box(geometry, &in_camera, intrinsics)
                    .map_or(0.0, |b| iou(b, o.bbox_px));
                // Where the track's centre falls in this image, relative to the box: 0 at its
                // centre, 1 on its edge (depth errors of the reference move it little).
                let [x, y, w, h] = o.bbox_px;
                let offset =
                    intrinsics
                        .project(&in_camera.translation_mm)
                        .map_or(f64::INFINITY, |c| {
                            (2.0 * (c.x - x - 0.5 * w) / w.max(1e-9))
                                .abs()
                                .max((2.0 * (c.y - y - 0.5 * h) / h.max(1e-9)).abs())
                        });
                let distance = (reference.translation_mm - world[i].translation_mm).norm();
                if overlap >= self.config.min_iou || offset <= 1.0 || distance <= gate_mm {
                    let score =
                        overlap + (1.0 - offset).max(0.0) + (1.0 - distance / gate_mm).max(0.0);
                    pairs.push((score, i, j));
                }
            }
        }
        pairs.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
        let mut track_of: Vec<Option<usize>> = vec![None; observations.len()];
        let mut taken = vec![false; self.tracks.len()];
        for &(_, i, j) in &pairs {
            if track_of[i].is_none() && !taken[j] {
                track_of[i] = Some(j);
                taken[j] = true;
            }
        }
        let mut out = Vec::with_capacity(observations.len());
        for (i, o) in observations.iter().enumerate() {
            let Some(geometry) = self.objects.get(&o.obj_id) else {
                out.push(None);
                continue;
            };
            let j = match track_of[i] {
                Some(j) => j,
                None => {
                    self.created += 1;
                    self.tracks.push(Track {
                        id: self.created,
                        obj_id: o.obj_id,
                        poses: VecDeque::new(),
                        last_stamp_ns: stamp_ns,
                        consensus: None,
                    });
                    self.tracks.len() - 1
                }
            };
            let track = &mut self.tracks[j];
            let estimate = features_against(track, &world[i], o, geometry, &camera_from_world);
            track.poses.push_back(world[i]);
            while track.poses.len() > self.config.window.max(1) {
                track.poses.pop_front();
            }
            track.last_stamp_ns = track.last_stamp_ns.max(stamp_ns);
            track.consensus = consensus(
                track.poses.make_contiguous(),
                &geometry.symmetries,
                self.config.agree_deg,
                self.config.agree_share * geometry.diameter_mm,
            );
            out.push(Some(estimate));
        }
        out
    }
}

/// The features of `world` (one estimate, model → fixed frame) against the track's frames so
/// far.
fn features_against(
    track: &Track,
    world: &Pose,
    o: &Observation,
    geometry: &ObjectGeometry,
    camera_from_world: &Pose,
) -> TemporalEstimate {
    let history = track.poses.len();
    let mut f = TemporalFeatures {
        track_id: track.id,
        history,
        consensus_deg: f64::NAN,
        consensus_plain_deg: f64::NAN,
        consensus_mm: f64::NAN,
        consensus_share: f64::NAN,
        agreement: 0.0,
        previous_deg: f64::NAN,
        previous_plain_deg: f64::NAN,
    };
    if let Some(previous) = track.poses.back() {
        f.previous_deg =
            symmetric_distance_deg(&world.rotation, &previous.rotation, &geometry.symmetries);
        f.previous_plain_deg = rotation_error_deg(&world.rotation, &previous.rotation);
    }
    let mut canonical_camera = o.pose_camera;
    let consensus_world = track.consensus.as_ref().map(|c| c.pose);
    if let Some(c) = &track.consensus {
        let (canonical, sym_deg) =
            nearest_equivalent(world, &c.pose.rotation, &geometry.symmetries);
        f.consensus_deg = sym_deg;
        f.consensus_plain_deg = rotation_error_deg(&world.rotation, &c.pose.rotation);
        f.consensus_mm = (world.translation_mm - c.pose.translation_mm).norm();
        f.consensus_share = f.consensus_mm / geometry.diameter_mm.max(1e-9);
        if history >= 2 {
            f.agreement = (c.members.len() as f64 - 1.0) / (history as f64 - 1.0);
        }
        canonical_camera = camera_from_world.compose(&canonical);
    }
    TemporalEstimate {
        features: f,
        consensus_world,
        canonical_camera,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{axis_angle, Symmetry};
    use nalgebra::Vector3;

    fn intrinsics() -> Intrinsics {
        Intrinsics::from_k(&[600.0, 0.0, 320.0, 0.0, 600.0, 240.0, 0.0, 0.0, 1.0]).unwrap()
    }

    fn geometry(symmetries: Vec<Symmetry>) -> ObjectGeometry {
        ObjectGeometry::new(100.0, [-40.0, -30.0, -20.0], [80.0, 60.0, 40.0], symmetries)
    }

    /// The camera looking at the world origin from `deg` around the world's z axis, 600 mm
    /// away (world → camera inverted: camera in the world).
    fn camera_at(deg: f64) -> Pose {
        let yaw = axis_angle(Vector3::z(), deg.to_radians());
        // Camera optical axis (+z) points at the origin from (0, -600, 300) rotated by yaw.
        let eye = yaw * Vector3::new(0.0, -600.0, 300.0);
        let z = (-eye).normalize();
        let x = Vector3::z().cross(&z).normalize();
        let y = z.cross(&x);
        Pose::new(nalgebra::Matrix3::from_columns(&[x, y, z]), eye)
    }

    fn observe(object_world: &Pose, world_from_camera: &Pose, obj_id: u32) -> Observation {
        let pose_camera = world_from_camera.inverse().compose(object_world);
        let g = geometry(vec![]);
        let bbox = projected_box(&g, &pose_camera, &intrinsics()).unwrap();
        Observation {
            obj_id,
            pose_camera,
            bbox_px: bbox,
        }
    }

    #[test]
    fn iou_by_hand() {
        assert_eq!(
            iou([0.0, 0.0, 10.0, 10.0], [5.0, 0.0, 10.0, 10.0]),
            50.0 / 150.0
        );
        assert_eq!(iou([0.0, 0.0, 10.0, 10.0], [20.0, 0.0, 10.0, 10.0]), 0.0);
    }

    #[test]
    fn a_static_object_seen_by_a_moving_camera_stays_one_track_that_agrees() {
        let object = Pose::new(
            axis_angle(Vector3::new(0.2, 1.0, 0.1), 0.7),
            Vector3::new(20.0, -10.0, 0.0),
        );
        let mut tracker = Tracker::new(
            TemporalConfig::default(),
            BTreeMap::from([(5, geometry(vec![]))]),
        );
        for k in 0..8u64 {
            let cam = camera_at(5.0 * k as f64);
            let out = tracker.update(
                k * 100_000_000,
                &cam,
                &intrinsics(),
                &[observe(&object, &cam, 5)],
            );
            let f = out[0].as_ref().unwrap().features;
            assert_eq!((f.track_id, f.history), (1, k as usize));
            if k >= 1 {
                assert!(f.consensus_deg < 1e-6 && f.consensus_mm < 1e-6, "{f:?}");
                assert!(f.previous_deg < 1e-6);
            }
            if k >= 2 {
                assert_eq!(f.agreement, 1.0);
            }
        }
        assert_eq!(tracker.tracks_created(), 1);
    }

    #[test]
    fn a_wrong_estimate_is_far_from_the_consensus_and_does_not_move_it() {
        let object = Pose::new(axis_angle(Vector3::x(), 0.3), Vector3::new(0.0, 0.0, 0.0));
        let mut tracker = Tracker::new(
            TemporalConfig::default(),
            BTreeMap::from([(1, geometry(vec![]))]),
        );
        for k in 0..5u64 {
            let cam = camera_at(4.0 * k as f64);
            tracker.update(
                k * 100_000_000,
                &cam,
                &intrinsics(),
                &[observe(&object, &cam, 1)],
            );
        }
        let cam = camera_at(20.0);
        // Rotated 40° about its own z, same place: the box overlaps, the rotation does not.
        let wrong = object.compose(&Pose::new(
            axis_angle(Vector3::z(), 40f64.to_radians()),
            Vector3::zeros(),
        ));
        let mut o = observe(&wrong, &cam, 1);
        o.bbox_px = observe(&object, &cam, 1).bbox_px;
        let f = tracker.update(500_000_000, &cam, &intrinsics(), &[o])[0]
            .clone()
            .unwrap();
        assert_eq!(f.features.track_id, 1);
        assert!(
            (f.features.consensus_deg - 40.0).abs() < 1e-6,
            "{:?}",
            f.features
        );
        assert!(rotation_error_deg(&f.consensus_world.unwrap().rotation, &object.rotation) < 1e-6);
        // The next correct frame still agrees with the consensus.
        let cam = camera_at(24.0);
        let f = tracker.update(
            600_000_000,
            &cam,
            &intrinsics(),
            &[observe(&object, &cam, 1)],
        )[0]
        .clone()
        .unwrap();
        assert!(f.features.consensus_deg < 1e-6);
        // Six earlier frames, the five correct ones in the consensus group: (5 − 1) / (6 − 1).
        assert!(
            (f.features.agreement - 0.8).abs() < 1e-12,
            "{:?}",
            f.features
        );
    }

    #[test]
    fn two_objects_of_one_class_keep_their_tracks_and_old_tracks_age_out() {
        let a = Pose::new(
            nalgebra::Matrix3::identity(),
            Vector3::new(-150.0, 0.0, 0.0),
        );
        let b = Pose::new(nalgebra::Matrix3::identity(), Vector3::new(150.0, 0.0, 0.0));
        let mut tracker = Tracker::new(
            TemporalConfig::default(),
            BTreeMap::from([(3, geometry(vec![]))]),
        );
        for k in 0..4u64 {
            let cam = camera_at(3.0 * k as f64);
            // Input order swaps every frame: association, not order, keeps the ids.
            let obs = if k % 2 == 0 {
                [observe(&a, &cam, 3), observe(&b, &cam, 3)]
            } else {
                [observe(&b, &cam, 3), observe(&a, &cam, 3)]
            };
            let out = tracker.update(k * 100_000_000, &cam, &intrinsics(), &obs);
            let ids: Vec<u64> = out
                .iter()
                .map(|e| e.as_ref().unwrap().features.track_id)
                .collect();
            assert_eq!(ids, if k % 2 == 0 { vec![1, 2] } else { vec![2, 1] });
        }
        // 1.5 s later (max_age 1 s): both tracks are gone, a new one starts.
        let cam = camera_at(12.0);
        let out = tracker.update(1_800_000_000, &cam, &intrinsics(), &[observe(&a, &cam, 3)]);
        assert_eq!(out[0].as_ref().unwrap().features.track_id, 3);
        assert_eq!(tracker.live_track_ids().len(), 1);
    }

    #[test]
    fn a_far_estimate_joins_the_only_track_of_its_class_but_not_one_of_two() {
        let a = Pose::new(nalgebra::Matrix3::identity(), Vector3::new(0.0, 0.0, 0.0));
        let b = Pose::new(nalgebra::Matrix3::identity(), Vector3::new(0.0, 400.0, 0.0));
        // 150 mm off (1.5 diameters) with a box that neither overlaps nor holds the centre.
        let far = Pose::new(nalgebra::Matrix3::identity(), Vector3::new(150.0, 0.0, 0.0));
        let cam = camera_at(0.0);
        let mut o = observe(&far, &cam, 2);
        o.bbox_px = [0.0, 0.0, 5.0, 5.0];
        let mut one = Tracker::new(
            TemporalConfig::default(),
            BTreeMap::from([(2, geometry(vec![]))]),
        );
        one.update(0, &cam, &intrinsics(), &[observe(&a, &cam, 2)]);
        let e = one.update(100_000_000, &cam, &intrinsics(), &[o])[0]
            .clone()
            .unwrap();
        assert_eq!(e.features.track_id, 1, "the only track of its class");
        let mut two = Tracker::new(
            TemporalConfig::default(),
            BTreeMap::from([(2, geometry(vec![]))]),
        );
        two.update(
            0,
            &cam,
            &intrinsics(),
            &[observe(&a, &cam, 2), observe(&b, &cam, 2)],
        );
        let e = two.update(100_000_000, &cam, &intrinsics(), &[o])[0]
            .clone()
            .unwrap();
        assert_eq!(e.features.track_id, 3, "two tracks of the class: a new one");
    }

    #[test]
    fn a_symmetry_flip_agrees_and_is_re_expressed_like_the_track() {
        let flip = Symmetry {
            rotation: axis_angle(Vector3::z(), std::f64::consts::PI),
            translation_mm: Vector3::zeros(),
        };
        let object = Pose::new(axis_angle(Vector3::y(), 0.4), Vector3::zeros());
        let mut tracker = Tracker::new(
            TemporalConfig::default(),
            BTreeMap::from([(6, geometry(vec![flip]))]),
        );
        for k in 0..3u64 {
            let cam = camera_at(5.0 * k as f64);
            tracker.update(
                k * 100_000_000,
                &cam,
                &intrinsics(),
                &[observe(&object, &cam, 6)],
            );
        }
        let cam = camera_at(15.0);
        let flipped = object.compose(&Pose::new(flip.rotation, Vector3::zeros()));
        let e = tracker.update(
            300_000_000,
            &cam,
            &intrinsics(),
            &[observe(&flipped, &cam, 6)],
        )[0]
        .clone()
        .unwrap();
        assert!(e.features.consensus_deg < 1e-6);
        assert!(e.features.consensus_plain_deg > 179.0);
        let expected = cam.inverse().compose(&object);
        assert!(rotation_error_deg(&e.canonical_camera.rotation, &expected.rotation) < 1e-6);
    }

    #[test]
    fn unknown_objects_get_no_features() {
        let mut tracker = Tracker::new(TemporalConfig::default(), BTreeMap::new());
        let cam = camera_at(0.0);
        let out = tracker.update(
            0,
            &cam,
            &intrinsics(),
            &[observe(&Pose::identity(), &cam, 9)],
        );
        assert_eq!(out, vec![None]);
    }
}
