//! `modi invert`: a user's motion (BVH, or a normalised .npy on the model's skeleton) through the model's encoder
//! and back: `W+ = E(x)`, `G(W+)`, with a report (the library: `modi::invert`).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use modi::invert::{self, MapOptions};
use modi::motion::{self as mm, Clip, GltfFormat, GltfOptions};
use modi::npy;

use crate::engine_cmds::{BackendArg, load_model, open_generator};
use crate::motion_cmds::{GroundArg, RestArg, UnitArg, UpArg, WorldArgs, refuse_overwriting_input};

/// Formats of the stitched reconstruction.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum InvertFormat {
    /// `<stem>.recon.glb`: skinned preview character.
    Glb,
    /// `<stem>.recon.bvh`.
    Bvh,
    /// `<stem>.recon_stitched.npy`: the stitched normalised clip (1, 4, J, N).
    Npy,
}

#[derive(Args)]
pub struct InvertArgs {
    /// Model file with an encoder; the embedded default model when omitted.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// The motion: a .bvh or a .glb with an animation (any skeleton: mapped onto the model's by joint names /
    /// humanoid roles; a .glb is sampled at the model's fps in its scene space, metres, +Y up), or a normalised
    /// (1, 4, J, N) / (4, J, N) float32 .npy on the model's skeleton at its fps (any N >= 1).
    #[arg(long)]
    pub input: PathBuf,
    /// JSON object {"model joint": "file joint"} overriding the automatic pairing of a .bvh / .glb input.
    #[arg(long)]
    pub map: Option<PathBuf>,
    /// Output folder (created if missing): STEM.wplus.npy, STEM.target.npy, STEM.recon.npy, the reconstruction
    /// in --format and STEM.invert.json.
    #[arg(long)]
    pub out_dir: PathBuf,
    /// Format of the stitched reconstruction.
    #[arg(long, value_enum, default_value_t = InvertFormat::Glb)]
    pub format: InvertFormat,
    /// .glb input: the animation to read, by name or index (default: the first; the file's list is printed).
    #[arg(long, value_name = "NAME|INDEX")]
    pub animation: Option<String>,
    /// Frame rate of the .bvh input, overriding its Frame Time (official MoDi BVHs are 30 fps but claim 24).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=10_000))]
    pub fps: Option<u32>,
    /// Frames between window starts (1..=T; default T / 2).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=65_536))]
    pub hop: Option<u32>,
    /// Length unit of the input (auto: a .bvh's is guessed from its rest pose's size and printed; a .glb is in metres).
    #[arg(long, value_enum, default_value_t = UnitArg::Auto)]
    pub unit: UnitArg,
    /// Up axis of the input (auto: a .bvh's is guessed and printed; a .glb is +Y up).
    #[arg(long, value_enum, default_value_t = UpArg::Auto)]
    pub up: UpArg,
    /// Where the encoder and the generator run (auto: a hardware GPU if there is one, else the CPU).
    #[arg(long, value_enum, default_value_t = BackendArg::Auto)]
    pub backend: BackendArg,
    #[command(flatten)]
    pub world: WorldArgs,
}

fn read_map(p: &Path) -> Result<HashMap<String, String>> {
    let bytes = modi::core::io::read_input(p, 16 << 20).with_context(|| format!("cannot read the map {}", p.display()))?;
    let v: serde_json::Value = serde_json::from_slice(&bytes).with_context(|| format!("{}: not valid JSON", p.display()))?;
    let Some(obj) = v.as_object() else { bail!("{}: expected a JSON object {{\"model joint\": \"file joint\"}}", p.display()) };
    obj.iter()
        .map(|(k, v)| match v.as_str() {
            Some(s) => Ok((k.clone(), s.to_string())),
            None => bail!("{}: the value of {k:?} must be a joint name (a string)", p.display()),
        })
        .collect()
}

pub fn invert(a: InvertArgs) -> Result<()> {
    let kind = invert::MotionFile::of(&a.input)?;
    let file = a.input.display().to_string();
    if !a.input.is_file() {
        bail!("{file}: no such file");
    }
    let model = load_model(a.model.as_deref())?;
    if model.encoder.is_none() {
        bail!(
            "{}: this model has no encoder (docs/MODEL_FORMAT.md §6); import one with `modi import-official --encoder E.pt` or train one",
            a.model.as_deref().map_or("the default model".into(), |p| p.display().to_string())
        );
    }
    let meta = model.meta.clone();
    let t = meta.motion_shape()[2];
    if let Some(h) = a.hop
        && h as usize > t
    {
        bail!("--hop {h}: at most the model's window of {t} frames");
    }
    let stem = a.input.file_stem().map(|s| s.to_string_lossy().to_string()).unwrap_or_else(|| "motion".into());
    let d = &a.out_dir;
    let recon_name = match a.format {
        InvertFormat::Glb => format!("{stem}.recon.glb"),
        InvertFormat::Bvh => format!("{stem}.recon.bvh"),
        InvertFormat::Npy => format!("{stem}.recon_stitched.npy"),
    };
    let outputs: Vec<PathBuf> =
        [format!("{stem}.wplus.npy"), format!("{stem}.target.npy"), format!("{stem}.recon.npy"), recon_name, format!("{stem}.invert.json")]
            .iter()
            .map(|n| d.join(n))
            .collect();
    for o in &outputs {
        refuse_overwriting_input(&a.input, o)?;
        if let Some(m) = &a.map {
            refuse_overwriting_input(m, o)?;
        }
    }
    // the input, mapped onto the model's skeleton at its fps
    if a.map.is_some() && kind == invert::MotionFile::Npy {
        bail!("--map applies to .bvh / .glb input; {file} is already on the model's skeleton");
    }
    if a.animation.is_some() && kind != invert::MotionFile::Glb {
        bail!("--animation applies to .glb input; {file} is not a .glb");
    }
    let opts = MapOptions {
        map: match &a.map {
            Some(p) => read_map(p)?,
            None => HashMap::new(),
        },
        unit: a.unit.into(),
        up: a.up.into(),
        fps: a.fps.map(f64::from),
        animation: a.animation.clone(),
    };
    let (motion, mapping) = invert::motion_from_file(&meta, &a.input, &opts)?;
    for line in mapping.iter().flat_map(|m| &m.messages) {
        eprintln!("{line}");
    }
    let mut g = open_generator(model, a.backend)?;
    let nw = invert::window_starts(motion.frames.max(t), t, a.hop.map_or((t / 2).max(1), |h| h as usize)).len();
    let bar = (nw > invert::WINDOW_BATCH).then(|| indicatif::ProgressBar::new(nw as u64));
    let inv = invert::invert(&mut g, &motion, a.hop.map(|h| h as usize), &mut |done, _| {
        if let Some(b) = &bar {
            b.set_position(done as u64);
        }
    })
    .with_context(|| format!("inverting {file}"))?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    if let Some(n) = inv.padded_from {
        eprintln!("{file}: {n} frames are fewer than the model's window of {t}: padded to {t} by repeating the last frame");
    }
    // outputs: every file or none
    std::fs::create_dir_all(d).with_context(|| format!("cannot create output folder {}", d.display()))?;
    let [k, j, _] = meta.motion_shape();
    let nw = inv.windows();
    let mut out = modi::core::io::AtomicBatch::new();
    npy::stage(&mut out, &outputs[0], &[nw, meta.n_latent, meta.latent_dim], &inv.wplus)?;
    npy::stage(&mut out, &outputs[1], &[nw, k, j, t], &inv.target)?;
    npy::stage(&mut out, &outputs[2], &[nw, k, j, t], &inv.recon)?;
    let (skeleton, recon_motion) = invert::decode_stitched(&meta, &inv.recon_stitched, inv.frames)?;
    let ground = match a.world.ground {
        GroundArg::LowestFoot => mm::Ground::LowestFoot,
        GroundArg::Raw => mm::Ground::Raw,
    };
    let rest = match a.world.rest {
        RestArg::Standing => mm::RestPose::Standing,
        RestArg::Raw => mm::RestPose::Raw,
    };
    match a.format {
        InvertFormat::Npy => npy::stage(&mut out, &outputs[3], &[1, k, j, inv.frames], &inv.recon_stitched)?,
        InvertFormat::Glb => {
            let opts = GltfOptions { rest, ground, ..GltfOptions::default() };
            let name = format!("{stem}_recon");
            let bytes = mm::gltf_bytes(&skeleton, &[Clip { name: &name, motion: &recon_motion }], &opts, GltfFormat::Glb)?;
            out.stage(&outputs[3], &bytes).with_context(|| format!("cannot write {}", outputs[3].display()))?;
        }
        InvertFormat::Bvh => {
            let opts = mm::bvh::BvhWriteOptions { rest, ground, ..Default::default() };
            let text = mm::bvh::bvh_string(&skeleton, &recon_motion, &opts)?;
            out.stage(&outputs[3], text.as_bytes()).with_context(|| format!("cannot write {}", outputs[3].display()))?;
        }
    }
    let mut report = invert::report_json(&meta, &inv, mapping.as_ref());
    report["input"] = serde_json::json!(file);
    report["backend"] = serde_json::json!(g.backend_name());
    let text = serde_json::to_string_pretty(&report)? + "\n";
    out.stage(&outputs[4], text.as_bytes()).with_context(|| format!("cannot write {}", outputs[4].display()))?;
    out.commit().with_context(|| format!("cannot move the outputs into {}", d.display()))?;
    let l2: Vec<String> = inv.window_l2.iter().map(|v| format!("{v:.3}")).collect();
    eprintln!(
        "inverted {file}: {} frames in {nw} window(s) of {t} (hop {}), normalised L2 per window [{}], mean joint error {:.1} mm",
        inv.frames,
        inv.hop,
        l2.join(", "),
        inv.mean_error_mm()
    );
    crate::motion_cmds::list_written(&outputs);
    Ok(())
}
