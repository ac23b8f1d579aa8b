//! `metapose synth`: renders a BOP-format testbed of occluded tabletop scenes (see
//! `metapose::synth`), then prints the occlusion histogram beside LM-O's.

use std::path::PathBuf;

/// Arguments of `metapose synth` (the contract in DESIGN.md).
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Dataset root to write (scenes go to DIR/<split>/, models to DIR/models/).
    #[arg(long)]
    out: PathBuf,
    /// Split name: `train` for the keypoint network, `test` for the protocol.
    #[arg(long, default_value = "test")]
    split: String,
    /// Number of scenes.
    #[arg(long, default_value_t = 50)]
    scenes: u32,
    /// Images per scene.
    #[arg(long, default_value_t = 25)]
    images_per_scene: u32,
    /// Seed (use different seeds for train and test).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Make occlusion harder: 0 = LM-O's histogram; 1 ≈ 45 % of instances over 60 % occluded.
    #[arg(long, default_value_t = 0.0)]
    occlusion_shift: f64,
    /// Folder with models_info.json, obj_XXXXXX.ply and objects.yaml.
    #[arg(long, default_value = "models")]
    models: PathBuf,
    /// Id of the first scene (to extend a split, or to split a run across machines).
    #[arg(long, default_value_t = 0)]
    first_scene: u32,
    /// Cameras probed per image to steer the occlusion histogram (1 = none).
    #[arg(long, default_value_t = 6)]
    view_candidates: u32,
    /// Fraction of images with motion blur.
    #[arg(long, default_value_t = 0.15)]
    motion_blur: f64,
    /// PNG writer threads.
    #[arg(long, default_value_t = 2)]
    writer_threads: usize,
    /// After the run, write a contact sheet of the split (12 images, masks overlaid) here.
    #[arg(long)]
    contact_sheet: Option<PathBuf>,
    /// Only write the contact sheet of an existing dataset at --out (no rendering).
    #[arg(long)]
    sheet_only: bool,
    /// Each scene's images are consecutive frames of one smooth camera motion (orbit, approach
    /// or hand-held, 15 frames/s) around static objects; no occlusion control.
    #[arg(long)]
    sequence: bool,
}

/// Runs `metapose synth`.
///
/// # Errors
/// Whatever the generator reports (models, renderer, files).
#[cfg(feature = "render")]
pub fn run(args: Args) -> anyhow::Result<()> {
    use metapose::synth::{self, histogram, SynthConfig};
    let mut cfg = SynthConfig::new(&args.out);
    cfg.split = args.split;
    cfg.scenes = args.scenes;
    cfg.images_per_scene = args.images_per_scene;
    cfg.seed = args.seed;
    cfg.occlusion_shift = args.occlusion_shift;
    cfg.models_dir = args.models;
    cfg.first_scene_id = args.first_scene;
    cfg.view_candidates = args.view_candidates;
    cfg.motion_blur_fraction = args.motion_blur;
    cfg.writer_threads = args.writer_threads;
    cfg.sequence = args.sequence;
    if args.sheet_only {
        let sheet = args
            .contact_sheet
            .ok_or_else(|| anyhow::anyhow!("--sheet-only needs --contact-sheet PNG"))?;
        synth::contact::contact_sheet(&cfg.out_dir, &cfg.split, &sheet, 12)?;
        println!("contact sheet: {}", sheet.display());
        return Ok(());
    }
    let report = synth::generate(&cfg)?;
    let h = report.histogram;
    println!(
        "{} images, {} instances ({} truncated) in {:.1} s: {:.1} images/s",
        report.images,
        report.instances,
        report.truncated_instances,
        report.seconds,
        report.images_per_second
    );
    print!("{}", h.markdown(&report.target_fractions));
    let _ = histogram::LMO_FRACTIONS;
    if let Some(sheet) = args.contact_sheet {
        synth::contact::contact_sheet(&cfg.out_dir, &cfg.split, &sheet, 12)?;
        println!("contact sheet: {}", sheet.display());
    }
    Ok(())
}

/// Without the `render` feature there is no renderer to synthesise with.
///
/// # Errors
/// Always.
#[cfg(not(feature = "render"))]
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("metapose was built without the `render` feature; rebuild with it to synthesise")
}
