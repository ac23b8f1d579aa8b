//! Streaming reader for BOP datasets in LM-O layout.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use image::{GrayImage, RgbImage};

use super::image_io::{read_depth_mm, read_mask, read_rgb, DepthMap};
use super::json::{int_keyed, read_json, Loc};
use super::types::{CameraJson, CameraParams, GtInfo, GtPose, ModelInfo, TestTarget};
use super::BopError;
use crate::camera::Intrinsics;
use crate::geometry::Pose;

/// The 6-digit folder or file stem BOP uses for an id (`000002`).
pub fn scene_dir_name(id: u32) -> String {
    format!("{id:06}")
}

/// What to load besides the colour image and annotations.
#[derive(Debug, Clone, Default)]
pub struct ReadOptions {
    /// Load `depth/<im>.png` into [`BopFrame::depth`].
    pub depth: bool,
    /// Load `mask/` and `mask_visib/` into each [`GtInstance`].
    pub masks: bool,
    /// Only these scenes (all when `None`).
    pub scenes: Option<Vec<u32>>,
}

/// An optional file or folder that was not there.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MissingOptional {
    /// Where it was looked for.
    pub path: PathBuf,
    /// What it is (`scene_gt_info.json`, `depth image`, ...).
    pub what: String,
}

/// The annotation files of one scene.
#[derive(Debug, Clone)]
pub struct SceneAnnotations {
    /// Scene id (the folder name).
    pub scene_id: u32,
    /// The scene folder.
    pub dir: PathBuf,
    /// `scene_camera.json` by image id.
    pub camera: BTreeMap<u32, CameraParams>,
    /// `scene_gt.json` by image id, when present.
    pub gt: Option<BTreeMap<u32, Vec<GtPose>>>,
    /// `scene_gt_info.json` by image id, when present.
    pub gt_info: Option<BTreeMap<u32, Vec<GtInfo>>>,
    /// Optional files of this scene that are absent.
    pub missing: Vec<MissingOptional>,
}

/// One ground-truth object instance of a frame.
#[derive(Debug, Clone)]
pub struct GtInstance {
    /// Index of the instance in the image's `scene_gt.json` list (the `GTID` of mask names).
    pub inst: usize,
    /// BOP object id.
    pub obj_id: u32,
    /// Model → camera pose, mm.
    pub pose: Pose,
    /// Its `scene_gt_info.json` entry, when the file exists.
    pub info: Option<GtInfo>,
    /// `mask/` (whole silhouette in the image), when masks were requested and the file exists.
    pub mask: Option<GrayImage>,
    /// `mask_visib/` (visible part), when masks were requested and the file exists.
    pub mask_visib: Option<GrayImage>,
}

/// One image of a BOP dataset with everything the pipeline needs.
#[derive(Debug, Clone)]
pub struct BopFrame {
    /// Scene id.
    pub scene_id: u32,
    /// Image id within the scene.
    pub im_id: u32,
    /// The colour image (grey datasets are replicated into RGB).
    pub image: RgbImage,
    /// Where the image came from.
    pub image_path: PathBuf,
    /// `cam_K` of this image.
    pub intrinsics: Intrinsics,
    /// `depth_scale`: depth PNG value × this = mm (when the file gives it).
    pub depth_scale: Option<f64>,
    /// World → camera (`cam_R_w2c`, `cam_t_w2c`), when given.
    pub world_to_camera: Option<Pose>,
    /// Ground-truth instances in `scene_gt.json` order (empty when the scene has no GT).
    pub instances: Vec<GtInstance>,
    /// Depth in mm, when requested and present.
    pub depth: Option<DepthMap>,
}

/// A BOP dataset split: the scene folders found, and the dataset-level files.
#[derive(Debug, Clone)]
pub struct BopDataset {
    root: PathBuf,
    split: String,
    split_dir: PathBuf,
    scene_ids: Vec<u32>,
    camera: Option<CameraJson>,
}

impl BopDataset {
    /// Opens `root/<split>` and lists its 6-digit scene folders. Reads `root/camera.json` when
    /// present (its width and height then bind every image).
    ///
    /// # Errors
    /// [`BopError::Io`] when the split folder cannot be listed; JSON errors of `camera.json`.
    pub fn open(root: impl AsRef<Path>, split: &str) -> Result<Self, BopError> {
        let root = root.as_ref().to_path_buf();
        let split_dir = root.join(split);
        let entries = std::fs::read_dir(&split_dir).map_err(|source| BopError::Io {
            path: split_dir.clone(),
            source,
        })?;
        let mut scene_ids = Vec::new();
        for e in entries {
            let e = e.map_err(|source| BopError::Io {
                path: split_dir.clone(),
                source,
            })?;
            let name = e.file_name();
            let Some(name) = name.to_str() else { continue };
            if name.len() == 6 && name.bytes().all(|b| b.is_ascii_digit()) && e.path().is_dir() {
                if let Ok(id) = name.parse() {
                    scene_ids.push(id);
                }
            }
        }
        scene_ids.sort_unstable();
        let camera_path = root.join("camera.json");
        let camera = if camera_path.exists() {
            let v = read_json(&camera_path)?;
            let loc = Loc {
                path: &camera_path,
                entry: "camera".into(),
            };
            Some(CameraJson::from_json(&v, &loc)?)
        } else {
            None
        };
        Ok(Self {
            root,
            split: split.to_string(),
            split_dir,
            scene_ids,
            camera,
        })
    }

    /// The dataset root.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The split name (`test`, `train`, ...).
    pub fn split(&self) -> &str {
        &self.split
    }

    /// Scene ids found, ascending.
    pub fn scene_ids(&self) -> &[u32] {
        &self.scene_ids
    }

    /// `camera.json`, when present.
    pub fn camera(&self) -> Option<&CameraJson> {
        self.camera.as_ref()
    }

    /// Reads the annotation files of one scene.
    ///
    /// # Errors
    /// [`BopError::MissingFile`] without `scene_camera.json`; JSON errors naming file and field;
    /// [`BopError::Inconsistent`] when `scene_gt.json` names an image `scene_camera.json` lacks or
    /// `scene_gt_info.json` has a different instance count.
    pub fn scene(&self, scene_id: u32) -> Result<SceneAnnotations, BopError> {
        let dir = self.split_dir.join(scene_dir_name(scene_id));
        let mut missing = Vec::new();
        let cam_path = dir.join("scene_camera.json");
        if !cam_path.exists() {
            return Err(BopError::MissingFile {
                path: cam_path,
                what: "scene_camera.json (required)".into(),
            });
        }
        let root = read_json(&cam_path)?;
        let mut camera = BTreeMap::new();
        for (im, v) in int_keyed(&cam_path, &root)? {
            let loc = Loc {
                path: &cam_path,
                entry: format!("image {im}"),
            };
            camera.insert(im, CameraParams::from_json(v, &loc)?);
        }

        let gt_path = dir.join("scene_gt.json");
        let gt = if gt_path.exists() {
            let root = read_json(&gt_path)?;
            let mut gt = BTreeMap::new();
            for (im, v) in int_keyed(&gt_path, &root)? {
                let list = list_of(&gt_path, im, v)?;
                let mut poses = Vec::with_capacity(list.len());
                for (i, e) in list.iter().enumerate() {
                    let loc = Loc {
                        path: &gt_path,
                        entry: format!("image {im}, instance {i}"),
                    };
                    poses.push(GtPose::from_json(e, &loc)?);
                }
                if !camera.contains_key(&im) {
                    return Err(BopError::Inconsistent {
                        path: gt_path,
                        entry: format!("image {im}"),
                        reason: "image is not in scene_camera.json".into(),
                    });
                }
                gt.insert(im, poses);
            }
            Some(gt)
        } else {
            missing.push(MissingOptional {
                path: gt_path,
                what: "scene_gt.json".into(),
            });
            None
        };

        let info_path = dir.join("scene_gt_info.json");
        let gt_info = if info_path.exists() {
            let root = read_json(&info_path)?;
            let mut infos = BTreeMap::new();
            for (im, v) in int_keyed(&info_path, &root)? {
                let list = list_of(&info_path, im, v)?;
                let mut out = Vec::with_capacity(list.len());
                for (i, e) in list.iter().enumerate() {
                    let loc = Loc {
                        path: &info_path,
                        entry: format!("image {im}, instance {i}"),
                    };
                    out.push(GtInfo::from_json(e, &loc)?);
                }
                let n_gt = gt.as_ref().and_then(|g| g.get(&im)).map(Vec::len);
                if let Some(n_gt) = n_gt {
                    if n_gt != out.len() {
                        return Err(BopError::Inconsistent {
                            path: info_path,
                            entry: format!("image {im}"),
                            reason: format!("{} instance(s), scene_gt.json has {n_gt}", out.len()),
                        });
                    }
                }
                infos.insert(im, out);
            }
            Some(infos)
        } else {
            missing.push(MissingOptional {
                path: info_path,
                what: "scene_gt_info.json".into(),
            });
            None
        };

        Ok(SceneAnnotations {
            scene_id,
            dir,
            camera,
            gt,
            gt_info,
            missing,
        })
    }

    /// `models/models_info.json` by object id.
    ///
    /// # Errors
    /// [`BopError::MissingFile`] or JSON errors naming the object and field.
    pub fn models_info(&self) -> Result<BTreeMap<u32, ModelInfo>, BopError> {
        read_models_info(&self.root.join("models").join("models_info.json"))
    }

    /// `test_targets_bop19.json`, or `None` when the dataset has none.
    ///
    /// # Errors
    /// JSON errors naming the target index and field.
    pub fn test_targets(&self) -> Result<Option<Vec<TestTarget>>, BopError> {
        let path = self.root.join("test_targets_bop19.json");
        if !path.exists() {
            return Ok(None);
        }
        let root = read_json(&path)?;
        let arr = root.as_array().ok_or_else(|| BopError::WrongType {
            path: path.clone(),
            entry: "top level".into(),
            field: "(file)".into(),
            expected: "an array of targets".into(),
            found: "something else".into(),
        })?;
        let mut out = Vec::with_capacity(arr.len());
        for (i, v) in arr.iter().enumerate() {
            let loc = Loc {
                path: &path,
                entry: format!("target {i}"),
            };
            out.push(TestTarget::from_json(v, &loc)?);
        }
        Ok(Some(out))
    }

    /// Streams the frames of the split, scene by scene, image by image (ascending ids), decoding
    /// one image at a time. A scene whose annotation files are broken yields one `Err` and the
    /// stream moves on to the next scene; a broken image yields one `Err` for that frame.
    pub fn frames(&self, options: ReadOptions) -> Frames<'_> {
        let scenes: Vec<u32> = match &options.scenes {
            Some(s) => self
                .scene_ids
                .iter()
                .copied()
                .filter(|id| s.contains(id))
                .collect(),
            None => self.scene_ids.clone(),
        };
        Frames {
            dataset: self,
            options,
            scenes,
            next_scene: 0,
            current: None,
            image_size: self.camera.as_ref().map(|c| (c.width, c.height)),
            missing: Vec::new(),
        }
    }
}

/// Reads a `models_info.json`.
///
/// # Errors
/// [`BopError::MissingFile`] when absent; JSON errors naming the object and field.
pub fn read_models_info(path: &Path) -> Result<BTreeMap<u32, ModelInfo>, BopError> {
    if !path.exists() {
        return Err(BopError::MissingFile {
            path: path.to_path_buf(),
            what: "models_info.json".into(),
        });
    }
    let root = read_json(path)?;
    let mut out = BTreeMap::new();
    for (id, v) in int_keyed(path, &root)? {
        let loc = Loc {
            path,
            entry: format!("object {id}"),
        };
        out.insert(id, ModelInfo::from_json(v, &loc)?);
    }
    Ok(out)
}

fn list_of<'v>(
    path: &Path,
    im: u32,
    v: &'v serde_json::Value,
) -> Result<&'v Vec<serde_json::Value>, BopError> {
    v.as_array().ok_or_else(|| {
        Loc {
            path,
            entry: format!("image {im}"),
        }
        .wrong_type("(instances)", "an array of instances", v)
    })
}

struct CurrentScene {
    ann: SceneAnnotations,
    im_ids: Vec<u32>,
    pos: usize,
    has_depth_dir: bool,
    has_mask_dir: bool,
    has_mask_visib_dir: bool,
}

/// The frame stream of [`BopDataset::frames`].
pub struct Frames<'a> {
    dataset: &'a BopDataset,
    options: ReadOptions,
    scenes: Vec<u32>,
    next_scene: usize,
    current: Option<CurrentScene>,
    image_size: Option<(u32, u32)>,
    missing: Vec<MissingOptional>,
}

impl Frames<'_> {
    /// Optional files and folders found missing so far (scene files, depth, masks).
    pub fn missing_optional(&self) -> &[MissingOptional] {
        &self.missing
    }

    fn note_missing(&mut self, path: PathBuf, what: &str) {
        tracing::debug!(path = %path.display(), what, "optional BOP file missing");
        self.missing.push(MissingOptional {
            path,
            what: what.to_string(),
        });
    }

    fn open_next_scene(&mut self) -> Option<Result<(), BopError>> {
        let scene_id = *self.scenes.get(self.next_scene)?;
        self.next_scene += 1;
        let ann = match self.dataset.scene(scene_id) {
            Ok(a) => a,
            Err(e) => return Some(Err(e)),
        };
        for m in &ann.missing {
            tracing::warn!(path = %m.path.display(), "optional BOP file missing: {}", m.what);
        }
        self.missing.extend(ann.missing.iter().cloned());
        let has_depth_dir = ann.dir.join("depth").is_dir();
        let has_mask_dir = ann.dir.join("mask").is_dir();
        let has_mask_visib_dir = ann.dir.join("mask_visib").is_dir();
        if self.options.depth && !has_depth_dir {
            self.note_missing(ann.dir.join("depth"), "depth folder");
        }
        if self.options.masks && !has_mask_dir {
            self.note_missing(ann.dir.join("mask"), "mask folder");
        }
        if self.options.masks && !has_mask_visib_dir {
            self.note_missing(ann.dir.join("mask_visib"), "mask_visib folder");
        }
        let im_ids = ann.camera.keys().copied().collect();
        self.current = Some(CurrentScene {
            ann,
            im_ids,
            pos: 0,
            has_depth_dir,
            has_mask_dir,
            has_mask_visib_dir,
        });
        Some(Ok(()))
    }

    fn load_frame(&mut self, im_id: u32) -> Result<BopFrame, BopError> {
        let Some(cur) = self.current.as_ref() else {
            unreachable!("load_frame without a scene")
        };
        let dir = cur.ann.dir.clone();
        let scene_id = cur.ann.scene_id;
        let cam = cur.ann.camera[&im_id].clone();
        let cam_path = dir.join("scene_camera.json");
        let loc = Loc {
            path: &cam_path,
            entry: format!("image {im_id}"),
        };
        let intrinsics = cam.intrinsics(&loc)?;
        let stem = scene_dir_name(im_id);
        let candidates = [
            dir.join("rgb").join(format!("{stem}.png")),
            dir.join("rgb").join(format!("{stem}.jpg")),
            dir.join("gray").join(format!("{stem}.png")),
            dir.join("gray").join(format!("{stem}.jpg")),
        ];
        let Some(image_path) = candidates.iter().find(|p| p.exists()).cloned() else {
            return Err(BopError::MissingFile {
                path: dir.join("rgb").join(format!("{stem}.png")),
                what: format!("image {im_id} (rgb/ or gray/, .png or .jpg)"),
            });
        };
        let image = read_rgb(&image_path, self.image_size)?;
        let size = (image.width(), image.height());
        if self.image_size.is_none() {
            self.image_size = Some(size);
        }

        let gts: Vec<GtPose> = cur
            .ann
            .gt
            .as_ref()
            .and_then(|g| g.get(&im_id))
            .cloned()
            .unwrap_or_default();
        let infos: Option<Vec<GtInfo>> = cur
            .ann
            .gt_info
            .as_ref()
            .and_then(|g| g.get(&im_id))
            .cloned();
        let (has_depth_dir, has_mask_dir, has_mask_visib_dir) =
            (cur.has_depth_dir, cur.has_mask_dir, cur.has_mask_visib_dir);

        let depth = if self.options.depth && has_depth_dir {
            let path = dir.join("depth").join(format!("{stem}.png"));
            if path.exists() {
                let scale = cam
                    .depth_scale
                    .or(self.dataset.camera.as_ref().map(|c| c.depth_scale))
                    .ok_or_else(|| loc.missing("depth_scale"))?;
                Some(read_depth_mm(&path, scale, Some(size))?)
            } else {
                self.note_missing(path, "depth image");
                None
            }
        } else {
            None
        };

        let mut instances = Vec::with_capacity(gts.len());
        for (inst, g) in gts.iter().enumerate() {
            let mut mask = None;
            let mut mask_visib = None;
            if self.options.masks {
                let name = format!("{stem}_{inst:06}.png");
                if has_mask_dir {
                    let p = dir.join("mask").join(&name);
                    if p.exists() {
                        mask = Some(read_mask(&p, Some(size))?);
                    } else {
                        self.note_missing(p, "mask");
                    }
                }
                if has_mask_visib_dir {
                    let p = dir.join("mask_visib").join(&name);
                    if p.exists() {
                        mask_visib = Some(read_mask(&p, Some(size))?);
                    } else {
                        self.note_missing(p, "mask_visib");
                    }
                }
            }
            instances.push(GtInstance {
                inst,
                obj_id: g.obj_id,
                pose: g.pose(),
                info: infos.as_ref().and_then(|i| i.get(inst)).cloned(),
                mask,
                mask_visib,
            });
        }

        Ok(BopFrame {
            scene_id,
            im_id,
            image,
            image_path,
            intrinsics,
            depth_scale: cam.depth_scale,
            world_to_camera: cam.world_to_camera(),
            instances,
            depth,
        })
    }
}

impl Iterator for Frames<'_> {
    type Item = Result<BopFrame, BopError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some(cur) = self.current.as_mut() {
                if let Some(&im_id) = cur.im_ids.get(cur.pos) {
                    cur.pos += 1;
                    return Some(self.load_frame(im_id));
                }
                self.current = None;
            }
            match self.open_next_scene()? {
                Ok(()) => continue,
                Err(e) => return Some(Err(e)),
            }
        }
    }
}
