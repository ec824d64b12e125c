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
    #[command(flatten)]
    pub world: WorldArgs,
}

/// Where exported characters stand.
#[derive(Args, Clone, Copy)]
pub struct WorldArgs {
    /// Floor placement: lowest-foot lifts each clip so its lowest foot joint touches y = 0; raw keeps the decoded
    /// root (hips start at y = 0, feet below the floor).
    #[arg(long, value_enum, default_value_t = GroundArg::LowestFoot)]
    pub ground: GroundArg,
    /// Rest (bind) pose of glTF / BVH skeletons: standing is a T-pose facing +Z with the animation relative to it;
    /// raw keeps the data's offsets with identity rest rotations (for Bandai: bones along local X).
    #[arg(long, value_enum, default_value_t = RestArg::Standing)]
    pub rest: RestArg,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum GroundArg {
    LowestFoot,
    Raw,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum RestArg {
    Standing,
    Raw,
}

impl WorldArgs {
    fn ground(self) -> mm::Ground {
        match self.ground {
            GroundArg::LowestFoot => mm::Ground::LowestFoot,
            GroundArg::Raw => mm::Ground::Raw,
        }
    }
    fn rest(self) -> mm::RestPose {
        match self.rest {
            RestArg::Standing => mm::RestPose::Standing,
            RestArg::Raw => mm::RestPose::Raw,
        }
    }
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
    GltfOptions { name_prefix: w.prefix.clone(), anim_only: w.anim_only, rest: w.world.rest(), ground: w.world.ground(), ..GltfOptions::default() }
}

/// Writes named motions in the chosen format; returns the paths written.
fn write_motions(w: &WriteArgs, meta: &ModelMeta, raw: &[f32], wplus: &[f32], names: &[String], stem: &str) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(&w.out_dir).with_context(|| format!("cannot create output folder {}", w.out_dir.display()))?;
    // every file of the command or none: staged as temporary files, renamed into place at the end
    let mut out = modi::core::io::AtomicBatch::new();
    let written = stage_motions(&mut out, w, meta, raw, wplus, names, stem)?;
    out.commit().with_context(|| format!("cannot move the outputs into {}", w.out_dir.display()))?;
    Ok(written)
}

/// Stages named motions in the chosen format in `out` (the caller commits); returns the paths staged.
fn stage_motions(
    out: &mut modi::core::io::AtomicBatch,
    w: &WriteArgs,
    meta: &ModelMeta,
    raw: &[f32],
    wplus: &[f32],
    names: &[String],
    stem: &str,
) -> Result<Vec<PathBuf>> {
    let b = names.len();
    let mut written = Vec::new();
    if w.format == Format::Npy {
        let [k, j, t] = meta.motion_shape();
        let p = w.out_dir.join(format!("{stem}.npy"));
        npy::stage(out, &p, &[b, k, j, t], raw)?;
        let pw = w.out_dir.join(format!("{stem}.w.npy"));
        npy::stage(out, &pw, &[b, meta.n_latent, meta.latent_dim], wplus)?;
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
                stage_bvh(out, &p, &skeleton, m, w.world)?;
                written.push(p);
            }
        }
        Format::Npy => unreachable!("handled above"),
    }
    Ok(written)
}

fn stage_bvh(out: &mut modi::core::io::AtomicBatch, p: &Path, skeleton: &Skeleton, m: &Motion, world: WorldArgs) -> Result<()> {
    let opts = mm::bvh::BvhWriteOptions { rest: world.rest(), ground: world.ground(), ..Default::default() };
    let text = mm::bvh::bvh_string(skeleton, m, &opts)?;
    out.stage(p, text.as_bytes()).with_context(|| format!("cannot write {}", p.display()))
}

/// Lists the files written on stdout. They are complete and in place by now: a stdout that cannot be written
/// (`> /dev/full`) is a warning here, not a failure of the command (a closed pipe ends quietly, as everywhere).
fn report(written: &[PathBuf]) {
    list_written(written);
    eprintln!("wrote {} file(s)", written.len());
}

/// The paths of [`report`], one a line on stdout, without the count.
pub fn list_written(written: &[PathBuf]) {
    use std::io::Write as _;
    let mut stdout = std::io::stdout().lock();
    for p in written {
        match writeln!(stdout, "{}", p.display()).and_then(|()| stdout.flush()) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => break,
            Err(e) => {
                eprintln!("warning: cannot list the written files on stdout: {e}");
                break;
            }
        }
    }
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
    /// Seed range A..B, half-open (seeds A..B-1), instead of --seed/--count: one file per seed, modi_<seed>.<ext>
    /// (glb, gltf or bvh), so the shards of a range write disjoint files and merging them is copying their folders
    /// together. Generated and written in batches of 256 seeds (memory bounded); at most crate::MAX_MOTIONS seeds
    /// per call (split larger ranges with --shard). With --no-idle the idle seeds of the range are left out (no
    /// substitutes). For .npy output use `modi generate --seeds`.
    #[arg(long, value_parser = crate::shard_cmds::parse_seed_range, conflicts_with_all = ["count", "seed", "crowd", "one_file"])]
    pub seeds: Option<crate::shard_cmds::SeedRange>,
    /// With --seeds: only shard I of N (0 <= I < N), the same contiguous slice `generate --seeds --shard` takes
    /// (blocks of 256 seeds from A; docs/scaling.md); the shards' files together are exactly one run's.
    #[arg(long, requires = "seeds", value_parser = crate::shard_cmds::parse_shard)]
    pub shard: Option<crate::shard_cmds::Shard>,
    /// Truncation psi toward the mean latent (1 = none).
    #[arg(long, allow_negative_numbers = true, value_parser = crate::psi)]
    pub truncation: Option<f32>,
    /// Keep only motions that move (official --no_idle: std of the root-velocity norm > 0.7, normalised units);
    /// tries up to 5x as many seeds.
    #[arg(long)]
    pub no_idle: bool,
    /// Also write one crowd scene with this many different characters on a grid (crowd.glb; 1..=1024).
    #[arg(long, value_parser = crate::motions_in(1, 1024))]
    pub crowd: Option<usize>,
}

/// Generates motions for seeds with a progress bar, in the same batches as `generate --seeds` (blocks of
/// `shard_cmds::SEED_BLOCK` from the first seed, so a seed's motion is the same number for number from either
/// command); returns (raw, wplus).
fn generate_seeds(g: &mut modi::Generator, seeds: &[u64], truncation: &Option<Truncation>) -> Result<(Vec<f32>, Vec<f32>)> {
    let bar = indicatif::ProgressBar::new(seeds.len() as u64);
    bar.set_style(indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} motions {elapsed}").expect("template"));
    let (mut raw, mut wplus) = (Vec::new(), Vec::new());
    let d = g.model_meta().latent_dim;
    for chunk in seeds.chunks(crate::shard_cmds::SEED_BLOCK as usize) {
        let z: Vec<f32> = chunk.iter().flat_map(|&s| modi::rng::normal_z(s, d)).collect();
        let out =
            g.generate(&Request { latents: Latents::Z { z, mix: None }, batch: chunk.len(), truncation: truncation.clone(), sub_motions: false })?;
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

/// `sample --seeds A..B [--shard I/N]`: the slice's motions in 256-seed batches, each batch's files staged at once
/// (memory holds one batch), all renamed into place at the end (the shard's files all or none).
fn sample_range(a: &SampleArgs, range: crate::shard_cmds::SeedRange) -> Result<()> {
    use crate::shard_cmds::{SEED_BLOCK, Shard, shard_slice};
    if a.write.format == Format::Npy {
        bail!(
            "--seeds with --format npy: use `modi generate --seeds {range} [--shard I/N] --out NAME.npy`, which streams the same arrays with the seed record `modi merge` reads"
        );
    }
    let shard = a.shard.unwrap_or(Shard::WHOLE);
    let slice = shard_slice(range, shard);
    if slice.len() > crate::MAX_MOTIONS {
        bail!(
            "--seeds {range}: {} seeds in one call, more than {}; split the range with --shard I/N, N >= {}",
            slice.len(),
            crate::MAX_MOTIONS,
            range.len().div_ceil(crate::MAX_MOTIONS)
        );
    }
    let model = load_model(a.model.model.as_deref())?;
    let meta = model.meta.clone();
    let mut g = open_generator(model, a.model.backend)?;
    let truncation = truncation_for(&mut g, a.truncation)?;
    let (per, row, d) = (meta.motion_shape().iter().product::<usize>(), meta.n_latent * meta.latent_dim, meta.latent_dim);
    std::fs::create_dir_all(&a.write.out_dir).with_context(|| format!("cannot create output folder {}", a.write.out_dir.display()))?;
    let mut out = modi::core::io::AtomicBatch::new();
    let (mut written, mut idle) = (Vec::new(), 0u64);
    let bar = indicatif::ProgressBar::new(slice.len());
    // batches of 256 counted from A, as `generate --seeds`: the same numbers however the range is split
    let mut start = slice.first;
    while start < slice.end {
        let n = (slice.end - start).min(SEED_BLOCK) as usize;
        let z = modi::rng::z_for_seeds(start, n, d);
        let res = g.generate(&Request { latents: Latents::Z { z, mix: None }, batch: n, truncation: truncation.clone(), sub_motions: false })?;
        let keep: Vec<usize> = (0..n).filter(|&i| !a.no_idle || mm_is_active(&meta, &res.motion[i * per..(i + 1) * per])).collect();
        idle += (n - keep.len()) as u64;
        let pick = |v: &[f32], w: usize| -> Vec<f32> { keep.iter().flat_map(|&i| v[i * w..(i + 1) * w].iter().copied()).collect() };
        let names: Vec<String> = keep.iter().map(|&i| format!("modi_{}", start + i as u64)).collect();
        if !names.is_empty() {
            written.extend(stage_motions(&mut out, &a.write, &meta, &pick(&res.motion, per), &pick(&res.wplus, row), &names, "samples")?);
        }
        bar.inc(n as u64);
        start += n as u64;
    }
    bar.finish_and_clear();
    out.commit().with_context(|| format!("cannot move the outputs into {}", a.write.out_dir.display()))?;
    report(&written);
    if a.shard.is_some() {
        eprintln!("shard {}/{} of --seeds {range}: seeds {slice}", shard.index, shard.count);
    }
    if a.no_idle {
        eprintln!("--no-idle: left out {idle} idle seed(s) of {}", slice.len());
    }
    Ok(())
}

pub fn sample(a: SampleArgs) -> Result<()> {
    if let Some(range) = a.seeds {
        return sample_range(&a, range);
    }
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
    if a.crowd.is_none() {
        report(&write_motions(&a.write, &meta, &pick(&raw, per, main), &pick(&wplus, row, main), &names, "samples")?);
        return Ok(());
    }
    // the crowd scene is staged in the same batch as the clips: all of them or none (a full disk while writing
    // crowd.glb once left the clips behind)
    std::fs::create_dir_all(&a.write.out_dir).with_context(|| format!("cannot create output folder {}", a.write.out_dir.display()))?;
    let mut out = modi::core::io::AtomicBatch::new();
    let mut written = stage_motions(&mut out, &a.write, &meta, &pick(&raw, per, main), &pick(&wplus, row, main), &names, "samples")?;
    let (skeleton, motions) = mm::decode(&meta, &pick(&raw, per, crowd), crowd.len())?;
    let p = a.write.out_dir.join("crowd.glb");
    let bytes = mm::crowd_gltf_bytes(&skeleton, &motions, "crowd", &gltf_options(&a.write), GltfFormat::Glb)?;
    out.stage(&p, &bytes).with_context(|| format!("cannot write {}", p.display()))?;
    written.push(p);
    out.commit().with_context(|| format!("cannot move the outputs into {}", a.write.out_dir.display()))?;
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
        [1, rr, dd] | [rr, dd] if *rr == r && *dd == d => {
            crate::engine_cmds::check_latent_values(p, "W+", &a.data)?;
            Ok(a.data[..r * d].to_vec())
        }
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
    #[arg(long, allow_negative_numbers = true, value_parser = crate::psi)]
    pub truncation: Option<f32>,
}

pub fn mix(a: MixArgs) -> Result<()> {
    let model = load_model(a.model.model.as_deref())?;
    let meta = model.meta.clone();
    let mut g = open_generator(model, a.model.backend)?;
    let truncation = truncation_for(&mut g, a.truncation)?;
    let d = meta.latent_dim;
    let req = Request {
        latents: Latents::Z {
            z: modi::rng::normal_z(a.coarse, d),
            mix: Some(Mix { other: modi::rng::normal_z(a.fine, d), inject_index: a.inject_index }),
        },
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
    /// World joint positions (B, T, J, 3) in metres, .npy, and beside it OUT.joints.json: the joint names of the
    /// J axis in order, their parents, fps, unit and up axis.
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
    /// Output format.
    #[arg(long, value_enum)]
    pub format: ExportFormat,
    /// Output file (for bvh with B > 1: NAME_k.bvh).
    #[arg(long)]
    pub out: PathBuf,
    /// glTF: nodes and animation only (no preview mesh).
    #[arg(long)]
    pub anim_only: bool,
    /// glTF: prefix for node names, e.g. "mixamorig:".
    #[arg(long, default_value = "")]
    pub prefix: String,
    /// Put the motion on this character (.glb with a skin): writes the character with the motion added as
    /// animations; joints are paired by humanoid roles (Mixamo, VRM, Unity, Unreal, Bandai, CMU names and generic
    /// chains), the pairing is printed. Needs --format glb.
    #[arg(long)]
    pub rig: Option<PathBuf>,
    /// With --rig: JSON object {"rig joint": "motion joint or role (e.g. leftUpperArm)" | null} overriding the
    /// automatic pairing (null leaves a rig joint at rest).
    #[arg(long, requires = "rig")]
    pub map: Option<PathBuf>,
    /// With --rig: remove the character's own animations (default: keep them beside the new ones).
    #[arg(long, requires = "rig")]
    pub drop_animations: bool,
    #[command(flatten)]
    pub world: WorldArgs,
    #[command(flatten)]
    pub bvh: BvhInputArgs,
}

/// Length unit of a BVH input (`--unit`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum UnitArg {
    /// Guess from the rest pose's size (m, cm or mm when that gives 0.4 to 2.7 m, else the closest to 1.7 m of
    /// those and the CMU unit; inches are never guessed); the choice is printed.
    Auto,
    M,
    Cm,
    Mm,
    In,
}

impl From<UnitArg> for mm::bvh::BvhUnit {
    fn from(u: UnitArg) -> Self {
        use mm::bvh::BvhUnit as U;
        match u {
            UnitArg::Auto => U::AutoHumanoid,
            UnitArg::M => U::Metres,
            UnitArg::Cm => U::Centimetres,
            UnitArg::Mm => U::Millimetres,
            UnitArg::In => U::Inches,
        }
    }
}

/// Up axis of a BVH input (`--up`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum UpArg {
    /// Z when the joints span further along Z than along Y (median over the clip); the choice is printed.
    Auto,
    Y,
    /// Stand the character up: rotate -90° about X (+Z up becomes +Y up, facing -Y becomes facing +Z).
    Z,
}

impl From<UpArg> for mm::bvh::BvhUp {
    fn from(u: UpArg) -> Self {
        match u {
            UpArg::Auto => mm::bvh::BvhUp::Auto,
            UpArg::Y => mm::bvh::BvhUp::Y,
            UpArg::Z => mm::bvh::BvhUp::Z,
        }
    }
}

/// How a .bvh input is read (`export`, `render`, `stats`; flattened into their options).
#[derive(Args, Clone, Debug)]
pub struct BvhInputArgs {
    /// BVH input: foot joint names (for contact labels and floor placement), comma separated (default: the target
    /// skeleton's feet).
    #[arg(long, value_delimiter = ',')]
    pub feet: Vec<String>,
    /// BVH input: length unit of the file (auto guesses from the rest pose's size and prints the choice).
    #[arg(long, value_enum, default_value_t = UnitArg::Auto)]
    pub unit: UnitArg,
    /// BVH input: up axis of the file; z files are stood up (-90° about X) to +Y up (auto prints the choice).
    #[arg(long, value_enum, default_value_t = UpArg::Auto)]
    pub up: UpArg,
}

/// Reads motions from a raw .npy (with a model) or a .bvh.
///
/// A .bvh keeps every joint in file order (`bvh::bvh_convert`); what was guessed (unit, up axis) or dropped is
/// printed on stderr. One mapping is made, and printed, because it is exact: the zero-offset dummies that the
/// official layout and `bvh_string` add at branching joints are dropped again, onto a MoDi skeleton whose joints
/// the file holds (the --model's, else the official 20-joint one or the embedded default model's; in its order)
/// or else onto the file's joints without its `Parent_Child` dummies. A mapping that would move or lose joints
/// is never made here; the message says so.
fn read_motions(input: &Path, model: Option<&Path>, how: &BvhInputArgs) -> Result<(Skeleton, Vec<Motion>)> {
    let is_bvh = input.extension().and_then(|e| e.to_str()).is_some_and(|e| e.eq_ignore_ascii_case("bvh"));
    // conversion errors say what is wrong with the content; prefix them with the file they came from
    let named = |e: mm::MotionError| anyhow::anyhow!("{}: {e}", input.display());
    if is_bvh {
        let bvh = mm::bvh::Bvh::read(input)?;
        let file = input.display().to_string();
        let opts = mm::bvh::BvhImportOptions { feet: how.feet.to_vec(), unit: how.unit.into(), up: how.up.into(), ..Default::default() };
        let full = mm::bvh::bvh_convert(&bvh, &opts).map_err(named)?;
        for line in full.report.messages(&file) {
            eprintln!("{line}");
        }
        let n = full.skeleton.len();
        // MoDi skeletons to map back onto when exact: the --model's, else the official one and the default model's
        // (joints, feet unless --feet, description)
        let mut targets: Vec<(Vec<String>, Vec<String>, String)> = Vec::new();
        match model {
            Some(p) => {
                let sk = load_model(Some(p))?.meta.skeleton;
                targets.push((sk.joint_names, sk.foot_joints, format!("the skeleton of model {}", p.display())));
            }
            None => {
                let j = Skeleton::jasper();
                let feet = j.foot_joints.iter().map(|&f| j.joint_names[f].clone()).collect();
                targets.push((j.joint_names, feet, "the official MoDi skeleton".into()));
                if let Ok(m) = modi::default_model() {
                    let sk = m.meta.skeleton;
                    targets.push((sk.joint_names, sk.foot_joints, "the default model's skeleton".into()));
                }
            }
        }
        // a writer's dummy: a zero-offset joint named `Parent_Child` (or `Parent_Child.001`) above its one child
        let is_dummy = |name: &String| {
            let Some(j) = bvh.joint_index(name) else { return false };
            let (jt, kids) = (&bvh.joints[j], bvh.joints.iter().filter(|c| c.parent == Some(j)).collect::<Vec<_>>());
            let (Some(p), [c]) = (jt.parent, kids.as_slice()) else { return false };
            let base = format!("{}_{}", bvh.joints[p].name, c.name);
            jt.offset == glam::DVec3::ZERO && (*name == base || name.strip_prefix(&base).is_some_and(|r| r.starts_with('.')))
        };
        let without: Vec<String> = full.skeleton.joint_names.iter().filter(|j| !is_dummy(j)).cloned().collect();
        targets.push((without, Vec::new(), "the file's joints without its zero-offset Parent_Child dummies".into()));
        for (names, feet, what) in targets {
            if names.len() >= n || !names.iter().all(|j| bvh.joint_index(j).is_some()) {
                continue;
            }
            // the target skeleton's feet (contact labels, floor placement) unless --feet names others
            let opts = mm::bvh::BvhImportOptions { feet: if how.feet.is_empty() { feet } else { how.feet.to_vec() }, ..opts.clone() };
            match mm::bvh::select_joints(&bvh, &names, &opts) {
                Ok((sk, m, rep)) if rep.is_lossless() => {
                    eprintln!(
                        "{file}: mapped onto {what} ({} joints, feet {}): dropped {} zero-offset joint(s) ({}), max position change {:.1e} m",
                        sk.len(),
                        opts.feet.join(", "),
                        rep.dropped.len(),
                        rep.dropped.join(", "),
                        rep.max_position_change_m
                    );
                    return Ok((sk, vec![m]));
                }
                Ok((_, _, rep)) => eprintln!(
                    "{file}: holds the {} joints of {what}, but mapping onto them would lose {} joint position(s) and move joints by up to {:.2e} m (at {}): not mapped",
                    names.len(),
                    rep.lost.len(),
                    rep.max_position_change_m,
                    rep.worst_joint
                ),
                Err(e) => eprintln!("{file}: not mapped onto {what}: {e}"),
            }
        }
        if full.report.dropped.is_empty() {
            eprintln!("{file}: kept all {n} joints in file order");
        }
        return Ok((full.skeleton, vec![full.motion]));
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
    // `--out /` or `--out dir/` once wrote motion_K.bvh into that folder: --out names a file
    if a.out.file_name().is_none() || a.out.as_os_str().as_encoded_bytes().ends_with(b"/") || a.out.is_dir() {
        bail!("--out {}: names a folder, not an output file", a.out.display());
    }
    refuse_overwriting_input(&a.input, &a.out)?;
    let (skeleton, motions) = read_motions(&a.input, a.model.as_deref(), &a.bvh)?;
    let stem = a.out.file_stem().map(|s| s.to_string_lossy().to_string()).unwrap_or_else(|| "motion".into());
    if let Some(rig) = &a.rig {
        return export_onto_rig(&a, rig, &skeleton, &motions, &stem);
    }
    match a.format {
        ExportFormat::Glb | ExportFormat::Gltf => {
            let fmt = if a.format == ExportFormat::Glb { GltfFormat::Glb } else { GltfFormat::Gltf };
            let names: Vec<String> = (0..motions.len()).map(|k| format!("{stem}_{k}")).collect();
            let clips: Vec<Clip> = names.iter().zip(&motions).map(|(n, m)| Clip { name: n, motion: m }).collect();
            let opts = GltfOptions {
                name_prefix: a.prefix.clone(),
                anim_only: a.anim_only,
                rest: a.world.rest(),
                ground: a.world.ground(),
                ..Default::default()
            };
            let bytes = mm::gltf_bytes(&skeleton, &clips, &opts, fmt)?;
            modi::core::io::write_atomic(&a.out, &bytes).with_context(|| format!("cannot write {}", a.out.display()))?;
            report(std::slice::from_ref(&a.out));
        }
        ExportFormat::Bvh => {
            let mut written = Vec::new();
            let mut out = modi::core::io::AtomicBatch::new();
            for (k, m) in motions.iter().enumerate() {
                let p = if motions.len() == 1 { a.out.clone() } else { a.out.with_file_name(format!("{stem}_{k}.bvh")) };
                refuse_overwriting_input(&a.input, &p)?;
                stage_bvh(&mut out, &p, &skeleton, m, a.world)?;
                written.push(p);
            }
            out.commit().with_context(|| format!("cannot move the outputs of {} into place", a.out.display()))?;
            report(&written);
        }
        ExportFormat::Positions => {
            let t = motions[0].frames;
            let j = skeleton.joint_names.len();
            let mut data = Vec::with_capacity(motions.len() * t * j * 3);
            let refs: Vec<&Motion> = motions.iter().collect();
            let (skeleton, motions) = mm::pose::to_world(&skeleton, &refs, mm::RestPose::Raw, a.world.ground())?;
            for m in &motions {
                for p in mm::fk_positions(&skeleton, m)? {
                    data.extend_from_slice(&p.to_array());
                }
            }
            // OUT.joints.json names the joint axis: {"joints": [names], "parents": [index, -1 for the root],
            // "fps": f, "unit": "m", "up": "+Y", "shape": [B, T, J, 3]}; both files are written or neither
            let names_path = a.out.with_extension("joints.json");
            refuse_overwriting_input(&a.input, &names_path)?;
            let names = serde_json::json!({
                "joints": skeleton.joint_names,
                "parents": skeleton.parents,
                "fps": skeleton.fps,
                "unit": "m",
                "up": "+Y",
                "shape": [motions.len(), t, j, 3],
            });
            let text = serde_json::to_string_pretty(&names)? + "\n";
            let mut out = modi::core::io::AtomicBatch::new();
            npy::stage(&mut out, &a.out, &[motions.len(), t, j, 3], &data)?;
            out.stage(&names_path, text.as_bytes()).with_context(|| format!("cannot write {}", names_path.display()))?;
            out.commit().with_context(|| format!("cannot move {} and {} into place", a.out.display(), names_path.display()))?;
            report(&[a.out.clone(), names_path]);
        }
    }
    Ok(())
}

/// `export --rig`: the motions as animations of the user's character.
fn export_onto_rig(a: &ExportArgs, rig: &Path, skeleton: &Skeleton, motions: &[Motion], stem: &str) -> Result<()> {
    if a.format != ExportFormat::Glb {
        bail!("--rig writes the character as a .glb: use --format glb");
    }
    refuse_overwriting_input(rig, &a.out)?;
    let bytes =
        modi::core::io::read_input(rig, mm::retarget::MAX_RIG_FILE_BYTES).with_context(|| format!("cannot read the rig {}", rig.display()))?;
    let mut opts = mm::retarget::RetargetOptions { drop_existing_animations: a.drop_animations, ..Default::default() };
    if let Some(map) = &a.map {
        let text = modi::core::io::read_input(map, 16 << 20).with_context(|| format!("cannot read the map {}", map.display()))?;
        let text = String::from_utf8(text).map_err(|_| anyhow::anyhow!("{}: not UTF-8 text", map.display()))?;
        opts.map = mm::retarget::parse_map(&text, &map.display().to_string())?;
    }
    let names: Vec<String> = (0..motions.len()).map(|k| format!("{stem}_{k}")).collect();
    let clips: Vec<Clip> = names.iter().zip(motions).map(|(n, m)| Clip { name: n, motion: m }).collect();
    let (out, summary) = mm::retarget::retarget_glb(&bytes, &rig.display().to_string(), skeleton, &clips, &opts)?;
    for line in summary.lines() {
        eprintln!("{line}");
    }
    modi::core::io::write_atomic(&a.out, &out).with_context(|| format!("cannot write {}", a.out.display()))?;
    report(std::slice::from_ref(&a.out));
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
    #[arg(long, default_value_t = 30.0, allow_negative_numbers = true)]
    pub azimuth: f32,
    /// Camera elevation, degrees.
    #[arg(long, default_value_t = 15.0, allow_negative_numbers = true)]
    pub elevation: f32,
    #[command(flatten)]
    pub bvh: BvhInputArgs,
}

pub fn render(a: RenderArgs) -> Result<()> {
    let (skeleton, motions) = match &a.input {
        Some(p) => read_motions(p, a.model.model.as_deref(), &a.bvh)?,
        None => {
            let model = load_model(a.model.model.as_deref())?;
            let meta = model.meta.clone();
            let mut g = open_generator(model, a.model.backend)?;
            let out = g.sample_seeds(a.seed, 1, None)?;
            mm::decode(&meta, &out.motion, 1)?
        }
    };
    let opts =
        mm::render::RenderOptions { panels: a.panels, columns: a.columns, azimuth_deg: a.azimuth, elevation_deg: a.elevation, ..Default::default() };
    mm::render::render_png(&a.out, &skeleton, &motions[0], &opts)?;
    report(std::slice::from_ref(&a.out));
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
    #[command(flatten)]
    pub bvh: BvhInputArgs,
}

pub fn stats(a: StatsArgs) -> Result<()> {
    let (skeleton, motions) = match (&a.file, a.sample) {
        (Some(p), None) => read_motions(p, a.model.model.as_deref(), &a.bvh)?,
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
        opts.foot_height_m,
        opts.foot_speed_mps
    );
    outln!(
        "{:>5} {:>10} {:>10} {:>12} {:>12} {:>10} {:>10}",
        "clip",
        "foot-skate",
        "contact-ok",
        "jerk m/s^3",
        "bone-drift m",
        "non-unit q",
        "sign-flips"
    );
    // means over the clips that have a value: "n/a" (no feet known) and "-" (too short for jerk) are not zeros
    let (mut skate, mut contact, mut jerks) = (0.0f64, Vec::new(), Vec::new());
    for (i, m) in motions.iter().enumerate() {
        let s = mm::stats::motion_stats(&skeleton, m, &opts)?;
        let ca = s.contact_agreement.map(|v| format!("{v:.3}")).unwrap_or_else(|| "n/a".into());
        let jerk = s.mean_jerk_mps3.map(|v| format!("{v:.2}")).unwrap_or_else(|| "-".into());
        outln!(
            "{i:>5} {:>10.3} {ca:>10} {jerk:>12} {:>12.2e} {:>10} {:>10}",
            s.foot_skating_ratio,
            s.bone_length_drift_m,
            s.non_unit_quats,
            s.quat_sign_flips
        );
        skate += s.foot_skating_ratio as f64;
        contact.extend(s.contact_agreement.map(f64::from));
        jerks.extend(s.mean_jerk_mps3.map(f64::from));
    }
    let mean = |v: &[f64], digits: usize| {
        if v.is_empty() { "n/a".to_string() } else { format!("{:.digits$}", v.iter().sum::<f64>() / v.len() as f64) }
    };
    let contact_mean = if contact.is_empty() { "n/a (no feet known; give --feet)".to_string() } else { mean(&contact, 3) };
    outln!(
        "mean: foot-skate {:.3}, contact agreement {contact_mean}, jerk {} m/s^3 over {} clip(s)",
        skate / motions.len() as f64,
        mean(&jerks, 2),
        motions.len()
    );
    Ok(())
}
