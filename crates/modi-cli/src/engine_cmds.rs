//! Engine subcommands: `info`, `generate`, `encode`, `import-official`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use modi::npy;
use modi::{BackendChoice, FrameMask, Generator, Latents, Mix, Model, Request, Truncation};

/// Backend flag.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum BackendArg {
    /// GPU if available, else CPU.
    Auto,
    Gpu,
    Cpu,
    /// CPU with f16 weights (opt-in: batches of up to 4 read half the weight bytes, about 25 % faster at B = 1
    /// where those bound the time; 1.3e-3 relative error; needs AVX-512, or AVX2 with F16C).
    CpuF16,
}

impl From<BackendArg> for BackendChoice {
    fn from(b: BackendArg) -> Self {
        match b {
            BackendArg::Auto => BackendChoice::Auto,
            BackendArg::Gpu => BackendChoice::Gpu,
            BackendArg::Cpu => BackendChoice::Cpu,
            BackendArg::CpuF16 => BackendChoice::CpuF16,
        }
    }
}

/// Loads `--model`, or the embedded default model when omitted.
pub fn load_model(path: Option<&Path>) -> Result<Model> {
    match path {
        Some(p) => Model::load(p).with_context(|| format!("loading model {}", p.display())),
        None => modi::default_model().context("no --model given and no usable embedded default model"),
    }
}

/// Opens a generator and tells the user on stderr which backend runs.
pub fn open_generator(model: Model, backend: BackendArg) -> Result<Generator> {
    let g = Generator::new(model, backend.into())?;
    match g.fallback_reason() {
        Some(why) => eprintln!("backend: {} (no GPU: {why})", g.backend_name()),
        None => eprintln!("backend: {}", g.backend_name()),
    }
    Ok(g)
}

#[derive(Args)]
pub struct InfoArgs {
    /// Model file (.safetensors); the embedded default model when omitted.
    pub model: Option<PathBuf>,
}

pub fn info(a: InfoArgs) -> Result<()> {
    let model = load_model(a.model.as_deref())?;
    let m = &model.meta;
    outln!("model: {} (format {} v{})", if m.name.is_empty() { "(unnamed)" } else { &m.name }, m.format, m.version);
    outln!("parameters: {} ({:.1} MB as f32)", model.parameter_count(), model.parameter_count() as f64 * 4.0 / 1e6);
    outln!("latent: {} (mapping: PixelNorm + {} EqualLinear), W+ rows: {}", m.latent_dim, m.mapping_layers, m.n_latent);
    outln!(
        "time padding: {}",
        match m.time_padding() {
            modi::core::meta::TimePadding::Zeros => "zeros (the official code)",
            modi::core::meta::TimePadding::Replicate => "replicate (edge frames; `train --time-padding replicate`)",
        }
    );
    let [k, j, t] = m.motion_shape();
    outln!(
        "output: ({k}, {j}, {t}) per motion = {} joints + global position + {} foot contacts, {} frames at {} fps ({:.2} s)",
        m.skeleton.joint_names.len(),
        m.skeleton.foot_joints.len(),
        t,
        m.skeleton.fps,
        t as f32 / m.skeleton.fps
    );
    outln!("levels (coarse -> fine):");
    outln!("  {:>5} {:>8} {:>6} {:>8} {:>9}  skeletal parents", "level", "channels", "frames", "entities", "neighbour");
    for (l, lv) in m.levels.iter().enumerate() {
        let edges: usize = lv.topology.neighbours.iter().map(Vec::len).sum();
        outln!("  {:>5} {:>8} {:>6} {:>8} {:>9}  {:?}", l, lv.channels, lv.frames, lv.topology.entities, edges, lv.topology.skeletal_parents);
    }
    outln!("layers:");
    for l in &model.layers {
        let s = &l.spec;
        outln!(
            "  {:<12} {:<9} level {} {:>4} -> {:<4} U={} edges={:<3} W+ row {}",
            s.name,
            format!("{:?}", s.kind),
            s.level,
            s.in_channels,
            s.out_channels,
            s.kernel,
            l.edges.len(),
            s.latent_row
        );
    }
    let sk = &m.skeleton;
    outln!("skeleton: {} joints, offsets in {}, up axis {}, feet {:?}", sk.joint_names.len(), sk.offset_unit, sk.up_axis, sk.foot_joints);
    for (i, n) in sk.joint_names.iter().enumerate() {
        let o = sk.offsets[i];
        outln!("  {:>2} {:<16} parent {:>2}  offset ({:.3}, {:.3}, {:.3})", i, n, sk.parents[i], o[0], o[1], o[2]);
    }
    if !m.provenance.is_empty() {
        outln!("provenance:");
        for (k, v) in &m.provenance {
            outln!("  {k}: {}", v.as_str().map(str::to_string).unwrap_or_else(|| v.to_string()));
        }
    }
    Ok(())
}

#[derive(Args)]
pub struct GenerateArgs {
    /// Model file; the embedded default model when omitted.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// First seed of the project RNG (z for seeds N..N+count-1).
    #[arg(long, group = "source")]
    pub seed: Option<u64>,
    /// Number of motions with --seed (at most crate::MAX_STREAMED_MOTIONS; written in chunks of 256, so memory
    /// stays bounded whatever the count: disk space is the limit, ~28 KB per default-model motion with its W+).
    #[arg(long, default_value_t = 1, value_parser = crate::motions_in(1, crate::MAX_STREAMED_MOTIONS), conflicts_with = "seeds")]
    pub count: usize,
    /// Seed range A..B, half-open: seeds A, A+1, ..., B-1 (`--seeds 0..1000` = `--seed 0 --count 1000`, the same
    /// numbers), at most 10^9 seeds; also writes the seed record OUT.seeds.json (model fingerprint, seeds, shapes,
    /// settings) that `modi merge` reads. Empty ranges (B <= A), A..=B and seeds past 2^64-1 are refused.
    #[arg(long, group = "source", value_parser = crate::shard_cmds::parse_seed_range)]
    pub seeds: Option<crate::shard_cmds::SeedRange>,
    /// With --seeds: only shard I of N (0 <= I < N <= 10^6), a contiguous slice of the range cut on blocks of 256
    /// seeds from A (shard I takes blocks floor(I*K/N)..floor((I+1)*K/N) of the K blocks; with N > K some shards are
    /// empty and write empty arrays). Each motion is computed in the same 256-seed batch as in one run over the
    /// range, so `modi merge` of the N shards equals that run byte for byte (same backend and CPU type). The shard
    /// writes OUT's name with its slice inserted, so one command line serves every task of a job array:
    /// --out parts/gen.npy --shard 3/8 writes parts/gen.<first>-<end>.npy, .w.npy and .seeds.json (docs/scaling.md).
    #[arg(long, requires = "seeds", value_parser = crate::shard_cmds::parse_shard)]
    pub shard: Option<crate::shard_cmds::Shard>,
    /// z latents (B, latent) float32 .npy.
    #[arg(long, group = "source")]
    pub z: Option<PathBuf>,
    /// w latents (B, latent) float32 .npy (skips the mapping network).
    #[arg(long, group = "source")]
    pub w: Option<PathBuf>,
    /// W+ latents (B, n_latent, latent) float32 .npy.
    #[arg(long, group = "source")]
    pub wplus: Option<PathBuf>,
    /// Truncation psi (1 = none).
    #[arg(long, allow_negative_numbers = true, value_parser = crate::psi)]
    pub truncation: Option<f32>,
    /// Mean latent (latent,) or (1, latent) .npy for truncation; default: computed from 4096 project-RNG samples.
    #[arg(long, requires = "truncation")]
    pub mean_latent: Option<PathBuf>,
    /// Style mixing: second latents from seeds N2.. (rows from the inject index on; with --seeds A..B, seed A+k is
    /// mixed with seed N2+k in every shard).
    #[arg(long, group = "mix")]
    pub mix_seed: Option<u64>,
    /// Style mixing: second z latents (B, latent) .npy (not with --seeds: use --mix-seed).
    #[arg(long, group = "mix", conflicts_with = "seeds")]
    pub mix_z: Option<PathBuf>,
    /// First W+ row taken from the mixing latent (1..n_latent-1); default: n_latent / 2.
    #[arg(long)]
    pub inject_index: Option<usize>,
    /// Also write every level's to-motion output as OUT.sub<L>.npy.
    #[arg(long)]
    pub sub_motions: bool,
    #[arg(long, value_enum, default_value_t = BackendArg::Auto)]
    pub backend: BackendArg,
    /// Output .npy (B, 4, J, T); the W+ used goes to OUT.w.npy.
    #[arg(long)]
    pub out: PathBuf,
}

fn sibling(out: &Path, suffix: &str) -> PathBuf {
    let stem = out.file_stem().map(|s| s.to_string_lossy().to_string()).unwrap_or_default();
    out.with_file_name(format!("{stem}{suffix}"))
}

/// Reads a latent .npy whose shape must be (B, d) (or (d) for one row); returns (rows, values).
fn read_latents(path: &Path, d: usize, what: &str) -> Result<(usize, Vec<f32>)> {
    let a = npy::read(path)?;
    let rows = match a.shape.as_slice() {
        [n, k] if *k == d && *n > 0 => *n,
        [k] if *k == d => 1,
        s => bail!("{}: {what} must have shape (B, {d}), found {s:?}", path.display()),
    };
    check_latent_values(path, what, &a.data)?;
    Ok((rows, a.data))
}

/// Refuses a latent file holding a value beyond ±`MAX_ABS_LATENT` (it would overflow the network), naming the file.
pub fn check_latent_values(path: &Path, what: &str, data: &[f32]) -> Result<()> {
    let limit = modi::core::latent::MAX_ABS_LATENT;
    if let Some(i) = data.iter().position(|v| v.abs() > limit) {
        bail!("{}: {what} value {:e} at index {i} is beyond ±{limit:e} (latents are of order 1: is this a latent file?)", path.display(), data[i]);
    }
    Ok(())
}

pub fn generate(mut a: GenerateArgs) -> Result<()> {
    // --seeds A..B [--shard I/N]: this run's slice of the range, and where it writes
    let seeded = match a.seeds {
        Some(range) => {
            if a.out.extension().is_none_or(|e| e != "npy") {
                bail!("--out {}: with --seeds the output must be named NAME.npy (NAME.w.npy and NAME.seeds.json go beside it)", a.out.display());
            }
            if range.len() > crate::MAX_STREAMED_MOTIONS {
                bail!("--seeds {range}: {} seeds, more than the {} one range may hold", range.len(), crate::MAX_STREAMED_MOTIONS);
            }
            let slice = crate::shard_cmds::shard_slice(range, a.shard.unwrap_or(crate::shard_cmds::Shard::WHOLE));
            a.out = crate::shard_cmds::shard_output(&a.out, a.shard, slice);
            Some((range, slice))
        }
        None => None,
    };
    let record_path = sibling(&a.out, ".seeds.json");
    for input in [&a.z, &a.w, &a.wplus, &a.mix_z, &a.mean_latent].into_iter().flatten() {
        for output in [a.out.clone(), sibling(&a.out, ".w.npy"), record_path.clone()] {
            crate::motion_cmds::refuse_overwriting_input(input, &output)?;
        }
    }
    let (model, fingerprint) = match seeded {
        Some(_) => crate::shard_cmds::load_model_fingerprinted(a.model.as_deref())?,
        None => (load_model(a.model.as_deref())?, String::new()),
    };
    let model_name = model.meta.name.clone();
    let (d, n_latent) = (model.meta.latent_dim, model.meta.n_latent);
    let [k, j, t] = model.meta.motion_shape();
    let n_levels = model.meta.levels.len();
    let level_shapes: Vec<[usize; 3]> = model.meta.levels.iter().map(|l| [4, l.topology.entities, l.frames]).collect();
    let mut g = open_generator(model, a.backend)?;
    // Latents come from files (held in memory, bounded by the .npy size limit) or from seeds (drawn per chunk, so
    // memory stays bounded for any --count: the outputs are streamed to disk chunk by chunk).
    let (batch, first) = if let Some(p) = &a.z {
        let (b, z) = read_latents(p, d, "z")?;
        (b, Some(Latents::Z { z, mix: None }))
    } else if let Some(p) = &a.w {
        let (b, w) = read_latents(p, d, "w")?;
        (b, Some(Latents::W { w, mix: None }))
    } else if let Some(p) = &a.wplus {
        let arr = npy::read(p)?;
        match arr.shape.as_slice() {
            [b, r, k] if *r == n_latent && *k == d && *b > 0 => {
                check_latent_values(p, "W+", &arr.data)?;
                (*b, Some(Latents::WPlus(arr.data)))
            }
            s => bail!("{}: W+ must have shape (B, {n_latent}, {d}), found {s:?}", p.display()),
        }
    } else if let Some((_, slice)) = seeded {
        (slice.len() as usize, None)
    } else {
        if a.count == 0 {
            bail!("--count must be at least 1");
        }
        (a.count, None)
    };
    let seed = match seeded {
        Some((_, slice)) => slice.first,
        None => a.seed.unwrap_or(0),
    };
    if first.is_none() {
        crate::check_seed_range(seed, batch)?;
    }
    // with --seeds, seed A+k mixes with --mix-seed + k whichever shard computes it
    let mix_seed = match (a.mix_seed, seeded) {
        (Some(s), Some((range, slice))) => {
            crate::check_seed_range(s, range.len() as usize)?;
            Some(s + (slice.first - range.first))
        }
        (s, _) => s,
    };
    if let Some(s) = mix_seed {
        crate::check_seed_range(s, batch)?;
    }
    let mix_rows = match &a.mix_z {
        Some(p) => {
            let (b, z2) = read_latents(p, d, "mixing z")?;
            if b != batch {
                bail!("{}: {b} mixing latents for {batch} motions", p.display());
            }
            Some(z2)
        }
        None => None,
    };
    if matches!(first, Some(Latents::WPlus(_))) && (mix_seed.is_some() || mix_rows.is_some()) {
        bail!("style mixing needs --seed, --z or --w, not --wplus");
    }
    let inject_index = a.inject_index.unwrap_or(n_latent / 2);
    let truncation = match a.truncation {
        None => None,
        Some(psi) => {
            let mean = match &a.mean_latent {
                Some(p) => read_latents(p, d, "mean latent")?.1.get(..d).map(<[f32]>::to_vec).context("mean latent")?,
                None => g.mean_latent()?,
            };
            Some(Truncation { psi, mean })
        }
    };
    // the seed record of a --seeds run (docs/scaling.md): what `modi merge` checks before concatenating shards
    let record = match seeded {
        None => None,
        Some((range, slice)) => {
            let mut arrays = vec![(".npy".to_string(), vec![k, j, t]), (".w.npy".to_string(), vec![n_latent, d])];
            if a.sub_motions {
                arrays.extend(level_shapes.iter().enumerate().map(|(l, s)| (format!(".sub{l}.npy"), s.to_vec())));
            }
            let mean_origin = match &a.mean_latent {
                Some(p) => crate::shard_cmds::fnv1a64(
                    &modi::core::io::read_input(p, npy::MAX_NPY_FILE_BYTES).with_context(|| format!("cannot read {}", p.display()))?,
                ),
                None => "computed".to_string(),
            };
            Some(crate::shard_cmds::SeedRecord {
                model_name,
                model_fingerprint: fingerprint,
                seeds: slice,
                range,
                shard: a.shard.unwrap_or(crate::shard_cmds::Shard::WHOLE),
                arrays,
                truncation: truncation.as_ref().map(|t| (t.psi, mean_origin)),
                mix: a.mix_seed.map(|s| (s.wrapping_sub(range.first), inject_index)),
                backend: g.backend_name(),
            })
        }
    };
    // Probe the output paths before the work.
    for p in [a.out.clone(), sibling(&a.out, ".w.npy"), record_path.clone()] {
        let dir = p.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
        if !dir.is_dir() {
            bail!("cannot write {}: folder {} does not exist", p.display(), dir.display());
        }
    }
    // all outputs or none (a failure on OUT.w.npy must not leave OUT.npy behind); streamed in chunks
    let mut out = modi::core::io::AtomicBatch::new();
    let motion_path = a.out.clone();
    let wplus_path = sibling(&a.out, ".w.npy");
    let motion_id = npy::stage_stream(&mut out, &motion_path, &[batch, k, j, t])?;
    let wplus_id = npy::stage_stream(&mut out, &wplus_path, &[batch, n_latent, d])?;
    let mut sub_ids = Vec::new();
    if a.sub_motions {
        for (l, [kk, jl, tl]) in level_shapes.iter().enumerate().take(n_levels) {
            let p = sibling(&a.out, &format!(".sub{l}.npy"));
            sub_ids.push((npy::stage_stream(&mut out, &p, &[batch, *kk, *jl, *tl])?, p));
        }
    }
    let bar = (batch > 256).then(|| indicatif::ProgressBar::new(batch as u64));
    // batches of 256 from the first seed: shards start on these boundaries (shard_cmds::SEED_BLOCK), so a motion's
    // batch, and with it its numbers, is the same however a --seeds range is split
    let chunk = crate::shard_cmds::SEED_BLOCK as usize;
    let started = Instant::now();
    for start in (0..batch).step_by(chunk) {
        let n = chunk.min(batch - start);
        let rows = |v: &Vec<f32>, w: usize| v[start * w..(start + n) * w].to_vec();
        let mix_other = match (&mix_rows, mix_seed) {
            (Some(z2), _) => Some(rows(z2, d)),
            (None, Some(s)) => Some(g.z_for_seeds(s + start as u64, n)),
            (None, None) => None,
        };
        let part = match &first {
            None => Latents::Z { z: g.z_for_seeds(seed + start as u64, n), mix: mix_other.map(|other| Mix { other, inject_index }) },
            Some(Latents::Z { z, .. }) => Latents::Z { z: rows(z, d), mix: mix_other.map(|other| Mix { other, inject_index }) },
            Some(Latents::W { w, .. }) => {
                // A seed-drawn or loaded mixing latent is a z: map it so both styles live in W.
                let mix = match mix_other {
                    Some(z2) => Some(Mix { other: g.map(&z2, n)?, inject_index }),
                    None => None,
                };
                Latents::W { w: rows(w, d), mix }
            }
            Some(Latents::WPlus(wp)) => Latents::WPlus(rows(wp, n_latent * d)),
        };
        let res = g.generate(&Request { latents: part, batch: n, truncation: truncation.clone(), sub_motions: a.sub_motions })?;
        npy::append(&mut out, motion_id, &motion_path, &res.motion)?;
        npy::append(&mut out, wplus_id, &wplus_path, &res.wplus)?;
        for ((id, p), s) in sub_ids.iter().zip(&res.sub_motions) {
            npy::append(&mut out, *id, p, s)?;
        }
        if let Some(b) = &bar {
            b.inc(n as u64);
        }
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    if let Some(r) = &record {
        out.stage(&record_path, r.to_json().as_bytes()).with_context(|| format!("cannot write {}", record_path.display()))?;
        if batch == 0 {
            eprintln!(
                "shard {}/{} of --seeds {} holds no seeds (the range has fewer 256-seed blocks than shards): writing empty arrays",
                r.shard.index, r.shard.count, r.range
            );
        }
    }
    out.commit().with_context(|| format!("cannot move the outputs of {} into place", a.out.display()))?;
    eprintln!("wrote {} motions ({k}, {j}, {t}) to {} in {:.1} ms", batch, a.out.display(), started.elapsed().as_secs_f64() * 1e3);
    if let Some(r) = &record {
        // a shard's file names depend on its slice: tell the job script which files it wrote
        for (suffix, _) in &r.arrays {
            outln!("{}", sibling(&a.out, suffix).display());
        }
        outln!("{}", record_path.display());
    }
    Ok(())
}

#[derive(Args)]
pub struct EncodeArgs {
    /// Model file with an encoder; the embedded default model when omitted.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Normalised motions (B, 4, J, T) float32 .npy, the layout `generate` writes.
    #[arg(long)]
    pub input: PathBuf,
    /// Keep only frames 0..K-1 (prefix completion); the rest are zeroed in normalised space.
    #[arg(long, group = "mask", value_parser = clap::value_parser!(u32).range(1..=65_536))]
    pub prefix: Option<u32>,
    /// Keep only the first and last K frames (in-betweening); the frames between are zeroed.
    #[arg(long, group = "mask", value_parser = clap::value_parser!(u32).range(1..=32_768))]
    pub inbetween: Option<u32>,
    #[arg(long, value_enum, default_value_t = BackendArg::Auto)]
    pub backend: BackendArg,
    /// Output W+ (B, n_latent, latent) float32 .npy (feed it to `generate --wplus`).
    #[arg(long)]
    pub out: PathBuf,
}

pub fn encode(a: EncodeArgs) -> Result<()> {
    crate::motion_cmds::refuse_overwriting_input(&a.input, &a.out)?;
    let model = load_model(a.model.as_deref())?;
    if model.encoder.is_none() {
        bail!(
            "{}: this model has no encoder (docs/MODEL_FORMAT.md §6); import one with `modi import-official --encoder E.pt` or train one with `python3 -m modi_py.train_encoder`",
            a.model.as_deref().map_or("the default model".into(), |p| p.display().to_string())
        );
    }
    let (d, n_latent) = (model.meta.latent_dim, model.meta.n_latent);
    let [k, j, t] = model.meta.motion_shape();
    let arr = npy::read(&a.input)?;
    let batch = match arr.shape.as_slice() {
        [b, kk, jj, tt] if (*kk, *jj, *tt) == (k, j, t) && *b > 0 => *b,
        s => bail!("{}: the motions must have shape (B, {k}, {j}, {t}) (normalised, as `generate` writes), found {s:?}", a.input.display()),
    };
    let mask = match (a.prefix, a.inbetween) {
        (Some(p), _) => FrameMask::Prefix(p as usize),
        (_, Some(b)) => FrameMask::Inbetween(b as usize),
        _ => FrameMask::None,
    };
    let dir = a.out.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    if !dir.is_dir() {
        bail!("cannot write {}: folder {} does not exist", a.out.display(), dir.display());
    }
    let mut g = open_generator(model, a.backend)?;
    let started = Instant::now();
    let bar = (batch > 256).then(|| indicatif::ProgressBar::new(batch as u64));
    let per = k * j * t;
    let mut wplus = Vec::with_capacity(batch * n_latent * d);
    for start in (0..batch).step_by(256) {
        let n = (batch - start).min(256);
        wplus.extend(g.encode(&arr.data[start * per..(start + n) * per], n, mask).with_context(|| format!("encoding {}", a.input.display()))?);
        if let Some(b) = &bar {
            b.inc(n as u64);
        }
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    npy::write(&a.out, &[batch, n_latent, d], &wplus)?;
    eprintln!(
        "encoded {batch} motions (mask {}) to W+ {} on {} in {:.1} ms",
        mask.label(),
        a.out.display(),
        g.backend_name(),
        started.elapsed().as_secs_f64() * 1e3
    );
    Ok(())
}

#[derive(Args)]
pub struct DiscriminateArgs {
    /// Model file with a discriminator (docs/MODEL_FORMAT.md §7, e.g. from `python3 -m modi_py.export_model
    /// --discriminator`); the embedded default model when omitted.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Normalised motions (B, 4, J, T) float32 .npy, the layout `generate` writes.
    #[arg(long)]
    pub input: PathBuf,
    /// Motions scored together per call (they share the minibatch-stddev channel): at most the model's stddev group
    /// or a multiple of it. Default: the stddev group (4), so every call is one group.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=65_536))]
    pub batch: Option<u32>,
    #[arg(long, value_enum, default_value_t = BackendArg::Auto)]
    pub backend: BackendArg,
    /// Output logits (B,) float32 .npy; only the summary is printed when omitted.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

pub fn discriminate(a: DiscriminateArgs) -> Result<()> {
    if let Some(out) = &a.out {
        crate::motion_cmds::refuse_overwriting_input(&a.input, out)?;
        let dir = out.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
        if !dir.is_dir() {
            bail!("cannot write {}: folder {} does not exist", out.display(), dir.display());
        }
    }
    let model = load_model(a.model.as_deref())?;
    let model_name = a.model.as_deref().map_or("the default model".into(), |p| p.display().to_string());
    let Some(group) = model.meta.discriminator.as_ref().map(|d| d.stddev_group) else {
        bail!(
            "{model_name}: this model has no discriminator (docs/MODEL_FORMAT.md §7); export one with \
             `python3 -m modi_py.export_model --ckpt training/checkpoint.pt --discriminator --out M.safetensors`"
        );
    };
    let [k, j, t] = model.meta.motion_shape();
    let arr = npy::read(&a.input)?;
    let total = match arr.shape.as_slice() {
        [b, kk, jj, tt] if (*kk, *jj, *tt) == (k, j, t) && *b > 0 => *b,
        s => bail!("{}: the motions must have shape (B, {k}, {j}, {t}) (normalised, as `generate` writes), found {s:?}", a.input.display()),
    };
    let batch = a.batch.map_or(group, |b| b as usize);
    if batch > group && !batch.is_multiple_of(group) {
        bail!(
            "--batch {batch}: the discriminator scores motions in minibatch-stddev groups of {group}; use at most {group} or a multiple of {group}"
        );
    }
    let rest = total % batch;
    if rest > group && !rest.is_multiple_of(group) {
        bail!(
            "{}: {total} motions leave a last call of {rest} with --batch {batch}, which does not split into stddev groups of {group}; \
             choose --batch so that the remainder is at most {group} or a multiple of it",
            a.input.display()
        );
    }
    let mut g = open_generator(model, a.backend)?;
    let started = Instant::now();
    let bar = (total > 4096).then(|| indicatif::ProgressBar::new(total as u64));
    let per = k * j * t;
    let mut logits = Vec::with_capacity(total);
    for start in (0..total).step_by(batch) {
        let n = (total - start).min(batch);
        logits.extend(g.discriminate(&arr.data[start * per..(start + n) * per], n).with_context(|| format!("scoring {}", a.input.display()))?);
        if let Some(b) = &bar {
            b.inc(n as u64);
        }
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    if let Some(out) = &a.out {
        npy::write(out, &[total], &logits)?;
    }
    let mean = logits.iter().map(|&v| v as f64).sum::<f64>() / total as f64;
    let sd = (logits.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / total as f64).sqrt();
    let (lo, hi) = logits.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &v| (lo.min(v), hi.max(v)));
    println!("logits of {total} motions (calls of {batch}): mean {mean:.4}, std {sd:.4}, min {lo:.4}, max {hi:.4}");
    eprintln!(
        "scored {total} motions of {} on {} in {:.1} ms{}",
        a.input.display(),
        g.backend_name(),
        started.elapsed().as_secs_f64() * 1e3,
        a.out.as_ref().map_or(String::new(), |o| format!(", logits in {}", o.display()))
    );
    Ok(())
}

#[derive(Args)]
pub struct ImportArgs {
    /// Official checkpoint (torch.save dict with g_ema, args, mean_joints, std_joints).
    #[arg(long)]
    pub ckpt: PathBuf,
    /// The official edge_rot_data.npy (element 0 gives names, parents, offsets).
    #[arg(long)]
    pub data: PathBuf,
    /// Output model file.
    #[arg(long)]
    pub out: PathBuf,
    /// Official encoder checkpoint (train_encoder.py: {'e', 'e_optim', 'args'}) to store with the generator.
    #[arg(long)]
    pub encoder: Option<PathBuf>,
    /// Also store the checkpoint's discriminator (its `d` state dict) as the discriminator section (format v3).
    #[arg(long)]
    pub discriminator: bool,
    /// Frames per second to record (the official data is 30 fps; its BVHs claim 24).
    #[arg(long, default_value_t = 30.0)]
    pub fps: f32,
    /// Python interpreter with torch and numpy.
    #[arg(long, default_value = "python3")]
    pub python: String,
}

/// The self-contained converter (stdlib + torch + numpy), embedded so the installed binary needs no source tree.
const IMPORT_SCRIPT: &str = include_str!("../../../python/modi_py/import_official.py");

pub fn import_official(a: ImportArgs) -> Result<()> {
    for (flag, p) in [("--ckpt", Some(&a.ckpt)), ("--data", Some(&a.data)), ("--encoder", a.encoder.as_ref())] {
        let Some(p) = p else { continue };
        if !p.is_file() {
            bail!("{flag} {}: no such file", p.display());
        }
    }
    let dir = tempfile::tempdir().context("creating a temporary folder for the converter")?;
    let script = dir.path().join("import_official.py");
    std::fs::write(&script, IMPORT_SCRIPT).context("writing the converter script")?;
    let mut cmd = std::process::Command::new(&a.python);
    cmd.arg(&script).arg("--ckpt").arg(&a.ckpt).arg("--data").arg(&a.data).arg("--out").arg(&a.out).args(["--fps", &a.fps.to_string()]);
    if let Some(e) = &a.encoder {
        cmd.arg("--encoder").arg(e);
    }
    if a.discriminator {
        cmd.arg("--discriminator");
    }
    let status = cmd.status().map_err(|e| {
        anyhow::anyhow!("cannot run {:?} ({e}): the importer needs Python 3 with torch and numpy (pip install torch numpy)", a.python)
    })?;
    if !status.success() {
        bail!("the converter failed (exit {}); nothing was written to {}", status.code().unwrap_or(-1), a.out.display());
    }
    // Validate what Python wrote with the Rust loader before declaring success.
    let model = Model::load(&a.out).with_context(|| format!("the converted file {} does not load", a.out.display()))?;
    eprintln!(
        "imported {} ({} parameters, {} joints) into {}",
        a.ckpt.display(),
        model.parameter_count(),
        model.meta.skeleton.joint_names.len(),
        a.out.display()
    );
    if let Some(e) = &model.encoder {
        eprintln!(
            "with the encoder of {} ({} parameters, predictor hidden {})",
            a.encoder.as_deref().unwrap_or(Path::new("?")).display(),
            e.parameter_count(),
            e.meta.hidden
        );
    }
    if let Some(d) = &model.discriminator {
        eprintln!("with the checkpoint's discriminator ({} parameters, stddev group {})", d.parameter_count(), d.meta.stddev_group);
    }
    Ok(())
}
