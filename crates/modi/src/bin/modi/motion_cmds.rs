//! Motion subcommands: `sample`, `interpolate`, `mix`, `export`, `render`, `stats`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use modi::motion::{self as mm, Clip, GltfFormat, GltfOptions, Motion, Skeleton};
use modi::npy;
use modi::{Latents, Mix, ModelMeta, Request, Truncation};

use crate::engine_cmds::{BackendArg, load_model, open_generator};

/// Output formats of generated motions.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Format {
    Glb,
    Gltf,
    Bvh,
    /// Raw normalised generator output (B, 4, J, T) plus the W+ used.
    Npy,
}

/// Options shared by the commands that write motions.
#[derive(Args, Clone)]
pub struct WriteArgs {
    #[arg(long, value_enum, default_value_t = Format::Glb)]
    pub format: Format,
    /// Output folder (created if missing).
    #[arg(long, default_value = "modi-out")]
    pub out_dir: PathBuf,
    /// glTF: nodes and animation only (no preview mesh), for retargeting onto your rig.
    #[arg(long)]
    pub anim_only: bool,
    /// glTF: prefix for node names, e.g. "mixamorig:".
    #[arg(long, default_value = "")]
    pub prefix: String,
    /// glTF: all motions in one file, one animation each.
    #[arg(long)]
    pub one_file: bool,
}

#[derive(Args, Clone)]
pub struct ModelArgs {
    /// Model file; the embedded default model when omitted.
    #[arg(long)]
    pub model: Option<PathBuf>,
    #[arg(long, value_enum, default_value_t = BackendArg::Auto)]
    pub backend: BackendArg,
}

fn gltf_options(w: &WriteArgs) -> GltfOptions {
    GltfOptions { name_prefix: w.prefix.clone(), anim_only: w.anim_only, ..GltfOptions::default() }
}

/// Writes named motions in the chosen format; returns the paths written.
fn write_motions(w: &WriteArgs, meta: &ModelMeta, raw: &[f32], wplus: &[f32], names: &[String], stem: &str) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(&w.out_dir).with_context(|| format!("cannot create output folder {}", w.out_dir.display()))?;
    let b = names.len();
    let mut written = Vec::new();
    // every file of the command or none: staged as temporary files, renamed into place at the end
    let mut out = modi::core::io::AtomicBatch::new();
    if w.format == Format::Npy {
        let [k, j, t] = meta.motion_shape();
        let p = w.out_dir.join(format!("{stem}.npy"));
        npy::stage(&mut out, &p, &[b, k, j, t], raw)?;
        let pw = w.out_dir.join(format!("{stem}.w.npy"));
        npy::stage(&mut out, &pw, &[b, meta.n_latent, meta.latent_dim], wplus)?;
        out.commit().with_context(|| format!("cannot move the outputs into {}", w.out_dir.display()))?;
        written.extend([p, pw]);
        return Ok(written);
    }
    let (skeleton, motions) = mm::decode(meta, raw, b)?;
    match w.format {
        Format::Glb | Format::Gltf => {
            let ext = if w.format == Format::Glb { "glb" } else { "gltf" };
            let fmt = if w.format == Format::Glb { GltfFormat::Glb } else { GltfFormat::Gltf };
            let opts = gltf_options(w);
            let mut write = |p: &Path, clips: &[Clip]| -> Result<()> {
                let bytes = mm::gltf_bytes(&skeleton, clips, &opts, fmt)?;
                out.stage(p, &bytes).with_context(|| format!("cannot write {}", p.display()))
            };
            if w.one_file {
                let clips: Vec<Clip> = names.iter().zip(&motions).map(|(n, m)| Clip { name: n, motion: m }).collect();
                let p = w.out_dir.join(format!("{stem}.{ext}"));
                write(&p, &clips)?;
                written.push(p);
            } else {
                for (n, m) in names.iter().zip(&motions) {
                    let p = w.out_dir.join(format!("{n}.{ext}"));
                    write(&p, &[Clip { name: n, motion: m }])?;
                    written.push(p);
                }
            }
        }
        Format::Bvh => {
            for (n, m) in names.iter().zip(&motions) {
                let p = w.out_dir.join(format!("{n}.bvh"));
                stage_bvh(&mut out, &p, &skeleton, m)?;
                written.push(p);
            }
        }
        Format::Npy => unreachable!("handled above"),
    }
    out.commit().with_context(|| format!("cannot move the outputs into {}", w.out_dir.display()))?;
    Ok(written)
}

fn stage_bvh(out: &mut modi::core::io::AtomicBatch, p: &Path, skeleton: &Skeleton, m: &Motion) -> Result<()> {
    let text = mm::bvh::bvh_string(skeleton, m, &mm::bvh::BvhWriteOptions::default())?;
    out.stage(p, text.as_bytes()).with_context(|| format!("cannot write {}", p.display()))
}

fn report(written: &[PathBuf]) {
    for p in written {
        outln!("{}", p.display());
    }
    eprintln!("wrote {} file(s)", written.len());
}

#[derive(Args)]
pub struct SampleArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    #[command(flatten)]
    pub write: WriteArgs,
    /// Number of motions (at most crate::MAX_MOTIONS per call).
    #[arg(long, default_value_t = 4, value_parser = crate::motions_in(1, crate::MAX_MOTIONS))]
    pub count: usize,
    /// First seed (motion k uses seed + k, or the k-th active seed with --no-idle).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Truncation psi toward the mean latent (1 = none).
    #[arg(long)]
    pub truncation: Option<f32>,
    /// Keep only motions that move (official --no_idle: std of the root-velocity norm > 0.7, normalised units);
    /// tries up to 5x as many seeds.
    #[arg(long)]
    pub no_idle: bool,
    /// Also write one crowd scene with this many different characters on a grid (crowd.glb; 1..=1024).
    #[arg(long, value_parser = crate::motions_in(1, 1024))]
    pub crowd: Option<usize>,
}

/// Generates motions for seeds in chunks with a progress bar; returns (raw, wplus, seeds).
fn generate_seeds(g: &mut modi::Generator, seeds: &[u64], truncation: &Option<Truncation>) -> Result<(Vec<f32>, Vec<f32>)> {
    let bar = indicatif::ProgressBar::new(seeds.len() as u64);
    bar.set_style(indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} motions {elapsed}").expect("template"));
    let (mut raw, mut wplus) = (Vec::new(), Vec::new());
    let d = g.model_meta().latent_dim;
    for chunk in seeds.chunks(64) {
        let z: Vec<f32> = chunk.iter().flat_map(|&s| modi::rng::normal_z(s, d)).collect();
        let out = g.generate(&Request { latents: Latents::Z { z, mix: None }, batch: chunk.len(), truncation: truncation.clone(), sub_motions: false })?;
        raw.extend(out.motion);
        wplus.extend(out.wplus);
        bar.inc(chunk.len() as u64);
    }
    bar.finish_and_clear();
    Ok((raw, wplus))
}

fn truncation_for(g: &mut modi::Generator, psi: Option<f32>) -> Result<Option<Truncation>> {
    Ok(match psi {
        Some(psi) => Some(Truncation { psi, mean: g.mean_latent()? }),
        None => None,
    })
}

pub fn sample(a: SampleArgs) -> Result<()> {
    if a.count == 0 {
        bail!("--count must be at least 1");
    }
    let model = load_model(a.model.model.as_deref())?;
    let meta = model.meta.clone();
    let mut g = open_generator(model, a.model.backend)?;
    let truncation = truncation_for(&mut g, a.truncation)?;
    let per = meta.motion_shape().iter().product::<usize>();
    let row = meta.n_latent * meta.latent_dim;
    let want = a.count + a.crowd.unwrap_or(0);
    let tries = if a.no_idle { want * 5 } else { want };
    crate::check_seed_range(a.seed, tries)?;
    let seeds: Vec<u64> = (0..tries as u64).map(|k| a.seed + k).collect();
    let (raw, wplus) = generate_seeds(&mut g, &seeds, &truncation)?;
    let keep: Vec<usize> = (0..tries).filter(|&i| !a.no_idle || mm_is_active(&meta, &raw[i * per..(i + 1) * per])).take(want).collect();
    if keep.len() < want {
        bail!("--no-idle: only {} of {tries} seeds gave moving motions, {want} needed", keep.len());
    }
    let pick = |v: &[f32], w: usize, idx: &[usize]| -> Vec<f32> { idx.iter().flat_map(|&i| v[i * w..(i + 1) * w].iter().copied()).collect() };
    let (main, crowd) = keep.split_at(a.count);
    let names: Vec<String> = main.iter().map(|&i| format!("modi_{}", seeds[i])).collect();
    let mut written = write_motions(&a.write, &meta, &pick(&raw, per, main), &pick(&wplus, row, main), &names, "samples")?;
    if a.crowd.is_some() {
        let (skeleton, motions) = mm::decode(&meta, &pick(&raw, per, crowd), crowd.len())?;
        let p = a.write.out_dir.join("crowd.glb");
        mm::write_crowd_gltf(&p, &skeleton, &motions, "crowd", &gltf_options(&a.write))?;
        written.push(p);
    }
    report(&written);
    Ok(())
}

fn mm_is_active(meta: &ModelMeta, motion: &[f32]) -> bool {
    mm::is_active(meta, motion, 0.7)
}

/// Latent space for interpolation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Space {
    W,
    Wplus,
}

#[derive(Args)]
pub struct InterpolateArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    #[command(flatten)]
    pub write: WriteArgs,
    /// Seed of latent A.
    #[arg(long, required_unless_present = "from_wplus", conflicts_with = "from_wplus")]
    pub from: Option<u64>,
    /// Seed of latent B; omit to walk toward the mean latent.
    #[arg(long)]
    pub to: Option<u64>,
    /// Number of motions along the path, A and B included (2..=10000).
    #[arg(long, default_value_t = 5, value_parser = crate::motions_in(2, 10_000))]
    pub steps: usize,
    /// Interpolate in W (the mapped 512-d latent) or row-wise in W+ (identical for seed latents; differs for
    /// --from-wplus/--to-wplus files).
    #[arg(long, value_enum, default_value_t = Space::W)]
    pub space: Space,
    /// W+ file (1, n_latent, d) for A instead of --from (needs --space wplus).
    #[arg(long)]
    pub from_wplus: Option<PathBuf>,
    /// W+ file (1, n_latent, d) for B.
    #[arg(long)]
    pub to_wplus: Option<PathBuf>,
}

fn read_one_wplus(p: &Path, meta: &ModelMeta) -> Result<Vec<f32>> {
    let a = npy::read(p)?;
    let (r, d) = (meta.n_latent, meta.latent_dim);
    match a.shape.as_slice() {
        [1, rr, dd] | [rr, dd] if *rr == r && *dd == d => Ok(a.data[..r * d].to_vec()),
        s => bail!("{}: expected a W+ of shape (1, {r}, {d}), found {s:?}", p.display()),
    }
}

pub fn interpolate(a: InterpolateArgs) -> Result<()> {
    if a.steps < 2 {
        bail!("--steps must be at least 2");
    }
    if a.space == Space::W && (a.from_wplus.is_some() || a.to_wplus.is_some()) {
        bail!("--from-wplus/--to-wplus hold W+ latents: interpolate them with --space wplus");
    }
    // Seed latents are one w broadcast to every row, so W interpolation is row-wise W+ interpolation of them.
    let model = load_model(a.model.model.as_deref())?;
    let meta = model.meta.clone();
    let (d, r) = (meta.latent_dim, meta.n_latent);
    let mut g = open_generator(model, a.model.backend)?;
    let broadcast = |w: &[f32]| -> Vec<f32> { (0..r).flat_map(|_| w.iter().copied()).collect() };
    let wa = match &a.from_wplus {
        Some(p) => read_one_wplus(p, &meta)?,
        None => broadcast(&g.map(&modi::rng::normal_z(a.from.unwrap_or(0), d), 1)?),
    };
    let (wb, b_name) = match (&a.to_wplus, a.to) {
        (Some(p), _) => (read_one_wplus(p, &meta)?, "file".to_string()),
        (None, Some(s)) => (broadcast(&g.map(&modi::rng::normal_z(s, d), 1)?), s.to_string()),
        (None, None) => (broadcast(&g.mean_latent()?), "mean".to_string()),
    };
    let mut wplus = Vec::with_capacity(a.steps * r * d);
    for k in 0..a.steps {
        let t = k as f32 / (a.steps - 1) as f32;
        wplus.extend(modi::core::latent::lerp(&wa, &wb, t));
    }
    let out = g.generate(&Request { latents: Latents::WPlus(wplus), batch: a.steps, truncation: None, sub_motions: false })?;
    let a_name = a.from.map(|s| s.to_string()).unwrap_or_else(|| "file".to_string());
    let names: Vec<String> = (0..a.steps).map(|k| format!("interp_{a_name}-{b_name}_{k:02}")).collect();
    report(&write_motions(&a.write, &meta, &out.motion, &out.wplus, &names, &format!("interp_{a_name}-{b_name}"))?);
    Ok(())
}

#[derive(Args)]
pub struct MixArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    #[command(flatten)]
    pub write: WriteArgs,
    /// Seed of the coarse styles (W+ rows before the inject index).
    #[arg(long)]
    pub coarse: u64,
    /// Seed of the fine styles (rows from the inject index on).
    #[arg(long)]
    pub fine: u64,
    /// First W+ row taken from --fine (1..n_latent-1).
    #[arg(long, default_value_t = 7)]
    pub inject_index: usize,
    #[arg(long)]
    pub truncation: Option<f32>,
}

pub fn mix(a: MixArgs) -> Result<()> {
    let model = load_model(a.model.model.as_deref())?;
    let meta = model.meta.clone();
    let mut g = open_generator(model, a.model.backend)?;
    let truncation = truncation_for(&mut g, a.truncation)?;
    let d = meta.latent_dim;
    let req = Request {
        latents: Latents::Z { z: modi::rng::normal_z(a.coarse, d), mix: Some(Mix { other: modi::rng::normal_z(a.fine, d), inject_index: a.inject_index }) },
        batch: 1,
        truncation,
        sub_motions: false,
    };
    let out = g.generate(&req)?;
    let name = format!("mix_{}-{}_at{}", a.coarse, a.fine, a.inject_index);
    report(&write_motions(&a.write, &meta, &out.motion, &out.wplus, std::slice::from_ref(&name), &name)?);
    Ok(())
}

/// Formats of `export`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ExportFormat {
    Glb,
    Gltf,
    Bvh,
    /// World joint positions (B, T, J, 3) in metres, .npy.
    Positions,
}

#[derive(Args)]
pub struct ExportArgs {
    /// Model file (needed for raw .npy input; optional for .bvh input).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Raw generator output (B, 4, J, T) .npy, or a .bvh file.
    #[arg(long)]
    pub input: PathBuf,
    #[arg(long, value_enum)]
    pub format: ExportFormat,
    /// Output file (for bvh with B > 1: NAME_k.bvh).
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long)]
    pub anim_only: bool,
    #[arg(long, default_value = "")]
    pub prefix: String,
    /// BVH input: foot joint names (for contact labels), comma separated.
    #[arg(long, value_delimiter = ',')]
    pub feet: Vec<String>,
}

/// Reads motions from a raw .npy (with a model) or a .bvh.
fn read_motions(input: &Path, model: Option<&Path>, feet: &[String]) -> Result<(Skeleton, Vec<Motion>)> {
    let is_bvh = input.extension().and_then(|e| e.to_str()).is_some_and(|e| e.eq_ignore_ascii_case("bvh"));
    // conversion errors say what is wrong with the content; prefix them with the file they came from
    let named = |e: mm::MotionError| anyhow::anyhow!("{}: {e}", input.display());
    if is_bvh {
        let bvh = mm::bvh::Bvh::read(input)?;
        let opts = mm::bvh::BvhImportOptions { feet: feet.to_vec(), ..Default::default() };
        let (sk, m) = mm::bvh::bvh_to_motion(&bvh, &opts).map_err(named)?;
        return Ok((sk, vec![m]));
    }
    let model = load_model(model)?;
    let arr = npy::read(input)?;
    let [k, j, t] = model.meta.motion_shape();
    match arr.shape.as_slice() {
        [b, kk, jj, tt] if *kk == k && *jj == j && *tt == t && *b > 0 => Ok(mm::decode(&model.meta, &arr.data, *b).map_err(named)?),
        s => bail!("{}: expected raw motions of shape (B, {k}, {j}, {t}) for this model, found {s:?}", input.display()),
    }
}

/// Refuses a command whose `output` is its `input` (the same file under any spelling or link).
pub fn refuse_overwriting_input(input: &Path, output: &Path) -> Result<()> {
    if modi::core::io::same_file(input, output) {
        bail!("{}: is both an input and an output ({}); choose another --out", input.display(), output.display());
    }
    Ok(())
}

pub fn export(a: ExportArgs) -> Result<()> {
    refuse_overwriting_input(&a.input, &a.out)?;
    let (skeleton, motions) = read_motions(&a.input, a.model.as_deref(), &a.feet)?;
    let stem = a.out.file_stem().map(|s| s.to_string_lossy().to_string()).unwrap_or_else(|| "motion".into());
    match a.format {
        ExportFormat::Glb | ExportFormat::Gltf => {
            let fmt = if a.format == ExportFormat::Glb { GltfFormat::Glb } else { GltfFormat::Gltf };
            let names: Vec<String> = (0..motions.len()).map(|k| format!("{stem}_{k}")).collect();
            let clips: Vec<Clip> = names.iter().zip(&motions).map(|(n, m)| Clip { name: n, motion: m }).collect();
            let opts = GltfOptions { name_prefix: a.prefix.clone(), anim_only: a.anim_only, ..Default::default() };
            let bytes = mm::gltf_bytes(&skeleton, &clips, &opts, fmt)?;
            modi::core::io::write_atomic(&a.out, &bytes).with_context(|| format!("cannot write {}", a.out.display()))?;
            report(&[a.out.clone()]);
        }
        ExportFormat::Bvh => {
            let mut written = Vec::new();
            let mut out = modi::core::io::AtomicBatch::new();
            for (k, m) in motions.iter().enumerate() {
                let p = if motions.len() == 1 { a.out.clone() } else { a.out.with_file_name(format!("{stem}_{k}.bvh")) };
                refuse_overwriting_input(&a.input, &p)?;
                stage_bvh(&mut out, &p, &skeleton, m)?;
                written.push(p);
            }
            out.commit().with_context(|| format!("cannot move the outputs of {} into place", a.out.display()))?;
            report(&written);
        }
        ExportFormat::Positions => {
            let t = motions[0].frames;
            let j = skeleton.joint_names.len();
            let mut data = Vec::with_capacity(motions.len() * t * j * 3);
            for m in &motions {
                for p in mm::fk_positions(&skeleton, m)? {
                    data.extend_from_slice(&p.to_array());
                }
            }
            npy::write(&a.out, &[motions.len(), t, j, 3], &data)?;
            report(&[a.out.clone()]);
        }
    }
    Ok(())
}

#[derive(Args)]
pub struct RenderArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    /// Raw (B, 4, J, T) .npy or .bvh to render (the first motion); default: generate from --seed.
    #[arg(long)]
    pub input: Option<PathBuf>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output PNG.
    #[arg(long)]
    pub out: PathBuf,
    /// Frames shown.
    #[arg(long, default_value_t = 8)]
    pub panels: usize,
    /// Panels per row.
    #[arg(long, default_value_t = 8)]
    pub columns: usize,
    /// Camera azimuth around +Y, degrees.
    #[arg(long, default_value_t = 30.0)]
    pub azimuth: f32,
    /// Camera elevation, degrees.
    #[arg(long, default_value_t = 15.0)]
    pub elevation: f32,
}

pub fn render(a: RenderArgs) -> Result<()> {
    let (skeleton, motions) = match &a.input {
        Some(p) => read_motions(p, a.model.model.as_deref(), &[])?,
        None => {
            let model = load_model(a.model.model.as_deref())?;
            let meta = model.meta.clone();
            let mut g = open_generator(model, a.model.backend)?;
            let out = g.sample_seeds(a.seed, 1, None)?;
            mm::decode(&meta, &out.motion, 1)?
        }
    };
    let opts = mm::render::RenderOptions { panels: a.panels, columns: a.columns, azimuth_deg: a.azimuth, elevation_deg: a.elevation, ..Default::default() };
    mm::render::render_png(&a.out, &skeleton, &motions[0], &opts)?;
    report(&[a.out.clone()]);
    Ok(())
}

#[derive(Args)]
pub struct StatsArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    /// Raw (B, 4, J, T) .npy or .bvh; omit with --sample.
    pub file: Option<PathBuf>,
    /// Generate this many motions (seeds 0..N) and report their statistics (at most crate::MAX_MOTIONS).
    #[arg(long, value_parser = crate::motions_in(1, crate::MAX_MOTIONS))]
    pub sample: Option<usize>,
    /// Feet (for .bvh input), comma separated.
    #[arg(long, value_delimiter = ',')]
    pub feet: Vec<String>,
}

pub fn stats(a: StatsArgs) -> Result<()> {
    let (skeleton, motions) = match (&a.file, a.sample) {
        (Some(p), None) => read_motions(p, a.model.model.as_deref(), &a.feet)?,
        (None, Some(n)) if n > 0 => {
            let model = load_model(a.model.model.as_deref())?;
            let meta = model.meta.clone();
            let mut g = open_generator(model, a.model.backend)?;
            let seeds: Vec<u64> = (0..n as u64).collect();
            let (raw, _) = generate_seeds(&mut g, &seeds, &None)?;
            mm::decode(&meta, &raw, n)?
        }
        _ => bail!("give either a FILE or --sample N (N > 0)"),
    };
    let opts = mm::stats::StatsOptions::default();
    outln!(
        "thresholds: foot low below {} m above ground (lowest foot of the clip), skating faster than {} m/s horizontally",
        opts.foot_height_m, opts.foot_speed_mps
    );
    outln!("{:>5} {:>10} {:>10} {:>12} {:>12} {:>10} {:>10}", "clip", "foot-skate", "contact-ok", "jerk m/s^3", "bone-drift m", "non-unit q", "sign-flips");
    let mut sums = [0.0f64; 3];
    for (i, m) in motions.iter().enumerate() {
        let s = mm::stats::motion_stats(&skeleton, m, &opts)?;
        let ca = s.contact_agreement.map(|v| format!("{v:.3}")).unwrap_or_else(|| "-".into());
        let jerk = s.mean_jerk_mps3.map(|v| format!("{v:.2}")).unwrap_or_else(|| "-".into());
        outln!("{i:>5} {:>10.3} {ca:>10} {jerk:>12} {:>12.2e} {:>10} {:>10}", s.foot_skating_ratio, s.bone_length_drift_m, s.non_unit_quats, s.quat_sign_flips);
        sums[0] += s.foot_skating_ratio as f64;
        sums[1] += s.contact_agreement.unwrap_or(0.0) as f64;
        sums[2] += s.mean_jerk_mps3.unwrap_or(0.0) as f64;
    }
    let n = motions.len() as f64;
    outln!("mean: foot-skate {:.3}, contact agreement {:.3}, jerk {:.2} m/s^3 over {} clip(s)", sums[0] / n, sums[1] / n, sums[2] / n, motions.len());
    Ok(())
}
