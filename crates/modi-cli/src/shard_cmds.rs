//! Generation beyond one machine (docs/scaling.md): seed ranges `--seeds A..B`, shards `--shard I/N` that cut a
//! range on fixed 256-seed blocks, the seed record `OUT.seeds.json` that `generate --seeds` writes beside its
//! arrays, and `modi merge`, which concatenates shard outputs in seed order with bounded memory.
//!
//! Why blocks: the CPU backend's numbers depend, in the last bits, on which motions share a batch (its kernels
//! and the mapping network's GEMM change path with the batch size; measured up to 1e-4 between a batch of 1 and one
//! of 70). `generate` runs seeds in batches of [`SEED_BLOCK`] counted from the range's first seed, and shards are
//! cut on those block boundaries, so every motion is computed in exactly the same batch whichever way the range
//! is split: the merged shards equal one run over the whole range byte for byte.

use std::io::Read;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use modi::Model;
use modi::npy;
use serde_json::{Value, json};

/// Seeds per batch of a seeded run, counted from the range's first seed; shards are cut on these blocks.
pub const SEED_BLOCK: u64 = 256;
/// Most shards of one range.
pub const MAX_SHARDS: u64 = 1_000_000;
/// Largest seed record read (they are a few hundred bytes).
const MAX_RECORD_BYTES: u64 = 1 << 20;
/// Largest `.npy` header `merge` reads.
const MAX_HEADER_BYTES: usize = 1 << 20;
/// Bytes copied at a time by `merge` (what bounds its memory).
const COPY_BYTES: usize = 4 << 20;

/// A half-open seed range `first..end` (seeds first, first + 1, ..., end - 1).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SeedRange {
    pub first: u64,
    pub end: u64,
}

impl SeedRange {
    pub fn len(self) -> u64 {
        self.end - self.first
    }
}

impl std::fmt::Display for SeedRange {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}..{}", self.first, self.end)
    }
}

/// clap parser of `--seeds A..B` (half-open, non-empty).
pub fn parse_seed_range(s: &str) -> Result<SeedRange, String> {
    let Some((a, b)) = s.split_once("..") else {
        return Err(format!("{s:?} is not a seed range A..B (half-open: seeds A to B-1, e.g. 0..1000 for 1000 motions)"));
    };
    if b.starts_with('=') {
        return Err(format!("{s:?}: inclusive ranges A..=B are not accepted; the range is half-open, write A..B+1"));
    }
    let num = |t: &str, what: &str| t.trim().parse::<u64>().map_err(|e| format!("{s:?}: {what} {t:?} is not a seed in 0..={} ({e})", u64::MAX));
    let (first, end) = (num(a, "first seed")?, num(b, "end")?);
    if end <= first {
        return Err(format!("{s:?} is empty: the range A..B is half-open (seeds A to B-1), so B must be greater than A"));
    }
    Ok(SeedRange { first, end })
}

/// Shard `index` of `count` (0-based).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    pub index: u64,
    pub count: u64,
}

impl Shard {
    pub const WHOLE: Shard = Shard { index: 0, count: 1 };
}

/// clap parser of `--shard I/N` (0 <= I < N <= MAX_SHARDS).
pub fn parse_shard(s: &str) -> Result<Shard, String> {
    let Some((i, n)) = s.split_once('/') else {
        return Err(format!("{s:?} is not a shard I/N (0-based index I of N shards, e.g. 3/8)"));
    };
    let num = |t: &str, what: &str| t.trim().parse::<u64>().map_err(|e| format!("{s:?}: {what} {t:?} is not a number ({e})"));
    let (index, count) = (num(i, "index")?, num(n, "shard count")?);
    if count == 0 || count > MAX_SHARDS {
        return Err(format!("{s:?}: the shard count must be in 1..={MAX_SHARDS}"));
    }
    if index >= count {
        return Err(format!("{s:?}: the index is 0-based, so it must be below the shard count ({index} >= {count})"));
    }
    Ok(Shard { index, count })
}

/// The seeds of `shard`: the range's blocks of [`SEED_BLOCK`] seeds (from its first seed; the last one may be
/// shorter) dealt out contiguously, shard i taking blocks floor(i·K/N) .. floor((i+1)·K/N) of K. The N slices
/// cover the range exactly, in order; a shard may be empty when N exceeds K.
pub fn shard_slice(range: SeedRange, shard: Shard) -> SeedRange {
    let len = range.len() as u128;
    let blocks = len.div_ceil(SEED_BLOCK as u128);
    let cut = |i: u64| -> u64 {
        let b = i as u128 * blocks / shard.count as u128;
        range.first + (b * SEED_BLOCK as u128).min(len) as u64
    };
    SeedRange { first: cut(shard.index), end: cut(shard.index + 1) }
}

/// `OUT` with `suffix` in place of its extension (`x.npy` → `x.w.npy`).
pub fn sibling(out: &Path, suffix: &str) -> PathBuf {
    let stem = out.file_stem().map(|s| s.to_string_lossy().to_string()).unwrap_or_default();
    out.with_file_name(format!("{stem}{suffix}"))
}

/// Where a shard of `generate --seeds` writes: `OUT` itself for a whole range, else `OUT`'s name with the shard's
/// seed slice inserted (`parts/gen.npy`, slice 768..1024 → `parts/gen.768-1024.npy`), so the N tasks of a job
/// array can share one command line.
pub fn shard_output(out: &Path, shard: Option<Shard>, slice: SeedRange) -> PathBuf {
    match shard {
        None => out.to_path_buf(),
        Some(_) => {
            let stem = out.file_stem().map(|s| s.to_string_lossy().to_string()).unwrap_or_default();
            let ext = out.extension().map(|e| e.to_string_lossy().to_string()).unwrap_or_else(|| "npy".into());
            out.with_file_name(format!("{stem}.{}-{}.{ext}", slice.first, slice.end))
        }
    }
}

/// FNV-1a, 64 bits: a fingerprint of a model file (to tell shards of different models apart, not a security hash).
pub fn fnv1a64(bytes: &[u8]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
    }
    format!("fnv1a64:{h:016x}")
}

/// Loads `--model` (or the embedded default model) and fingerprints its file bytes.
pub fn load_model_fingerprinted(path: Option<&Path>) -> Result<(Model, String)> {
    match path {
        Some(p) => {
            let bytes = modi::core::io::read_input(p, modi::core::model::MAX_MODEL_FILE_BYTES)
                .with_context(|| format!("loading model {}: cannot read it", p.display()))?;
            let model = Model::from_bytes(&bytes, &p.display().to_string()).with_context(|| format!("loading model {}", p.display()))?;
            Ok((model, fnv1a64(&bytes)))
        }
        None => {
            let model = modi::default_model().context("no --model given and no usable embedded default model")?;
            Ok((model, fnv1a64(modi::default_model_bytes().unwrap_or_default())))
        }
    }
}

/// The seed record `OUT.seeds.json` of a seeded `generate`: which model made which seeds with which settings, and
/// the arrays beside it. `modi merge` reads it; docs/scaling.md describes the fields.
#[derive(Clone, Debug, PartialEq)]
pub struct SeedRecord {
    pub model_name: String,
    pub model_fingerprint: String,
    /// The seeds in this file.
    pub seeds: SeedRange,
    /// The whole range of the run the shard belongs to, and which shard it is.
    pub range: SeedRange,
    pub shard: Shard,
    /// Each array beside the record: the suffix replacing OUT's `.npy` (`.npy`, `.w.npy`, `.sub<L>.npy`) and the
    /// shape of one motion's entry.
    pub arrays: Vec<(String, Vec<usize>)>,
    /// Truncation psi and the mean latent's origin (`computed` or the fingerprint of `--mean-latent`).
    pub truncation: Option<(f32, String)>,
    /// Style mixing: seed `s` is mixed with seed `s + mix_delta` (wrapping), from this W+ row on.
    pub mix: Option<(u64, usize)>,
    /// Backend that ran (information only: merge warns when shards differ).
    pub backend: String,
}

impl SeedRecord {
    pub fn to_json(&self) -> String {
        let r = |s: SeedRange| json!({"first": s.first, "end": s.end});
        let v = json!({
            "format": "modi-seeds",
            "version": 1,
            "model": {"name": self.model_name, "fingerprint": self.model_fingerprint},
            "seeds": {"first": self.seeds.first, "end": self.seeds.end, "count": self.seeds.len()},
            "range": r(self.range),
            "shard": {"index": self.shard.index, "count": self.shard.count},
            "arrays": self.arrays.iter().map(|(s, shape)| json!({"suffix": s, "shape": shape})).collect::<Vec<_>>(),
            "truncation": self.truncation.as_ref().map(|(psi, mean)| json!({"psi": psi, "mean_latent": mean})),
            "mix": self.mix.map(|(delta, inject)| json!({"seed_delta": delta, "inject_index": inject})),
            "backend": self.backend,
        });
        serde_json::to_string_pretty(&v).expect("plain JSON") + "\n"
    }

    /// Parses a record; errors name `file` and the field.
    pub fn from_json(text: &str, file: &str) -> Result<Self> {
        let v: Value = serde_json::from_str(text).with_context(|| format!("{file}: not a seed record (invalid JSON)"))?;
        let bad = |what: &str| anyhow::anyhow!("{file}: not a valid seed record of `modi generate --seeds` ({what})");
        if v["format"] != "modi-seeds" {
            return Err(bad("\"format\" is not \"modi-seeds\""));
        }
        if v["version"] != 1 {
            return Err(bad("unsupported \"version\", expected 1"));
        }
        let u = |x: &Value, what: &str| x.as_u64().ok_or_else(|| bad(&format!("{what} is not a non-negative integer")));
        let s = |x: &Value, what: &str| x.as_str().map(str::to_string).ok_or_else(|| bad(&format!("{what} is not a string")));
        let range = |x: &Value, what: &str| -> Result<SeedRange> {
            let (first, end) = (u(&x["first"], &format!("{what}.first"))?, u(&x["end"], &format!("{what}.end"))?);
            if end < first {
                return Err(bad(&format!("{what} ends before it starts")));
            }
            Ok(SeedRange { first, end })
        };
        let seeds = range(&v["seeds"], "seeds")?;
        if u(&v["seeds"]["count"], "seeds.count")? != seeds.len() {
            return Err(bad("seeds.count is not seeds.end - seeds.first"));
        }
        let shard = Shard { index: u(&v["shard"]["index"], "shard.index")?, count: u(&v["shard"]["count"], "shard.count")? };
        if shard.count == 0 || shard.index >= shard.count || shard.count > MAX_SHARDS {
            return Err(bad("shard.index must be below shard.count, which must be in 1..=1000000"));
        }
        let mut arrays = Vec::new();
        for a in v["arrays"].as_array().ok_or_else(|| bad("\"arrays\" is not a list"))? {
            let suffix = s(&a["suffix"], "arrays[].suffix")?;
            if !suffix.ends_with(".npy") || suffix.contains(['/', '\\']) {
                return Err(bad(&format!("array suffix {suffix:?} is not a .npy file name suffix")));
            }
            let shape = a["shape"].as_array().ok_or_else(|| bad("arrays[].shape is not a list"))?;
            let shape: Vec<usize> = shape.iter().map(|d| u(d, "arrays[].shape").map(|d| d as usize)).collect::<Result<_>>()?;
            arrays.push((suffix, shape));
        }
        if arrays.first().map(|(s, _)| s.as_str()) != Some(".npy") {
            return Err(bad("the first array must be the motions, suffix \".npy\""));
        }
        let truncation = match &v["truncation"] {
            Value::Null => None,
            t => {
                let psi = t["psi"].as_f64().ok_or_else(|| bad("truncation.psi is not a number"))? as f32;
                Some((psi, s(&t["mean_latent"], "truncation.mean_latent")?))
            }
        };
        let mix = match &v["mix"] {
            Value::Null => None,
            m => Some((u(&m["seed_delta"], "mix.seed_delta")?, u(&m["inject_index"], "mix.inject_index")? as usize)),
        };
        Ok(SeedRecord {
            model_name: s(&v["model"]["name"], "model.name")?,
            model_fingerprint: s(&v["model"]["fingerprint"], "model.fingerprint")?,
            seeds,
            range: range(&v["range"], "range")?,
            shard,
            arrays,
            truncation,
            mix,
            backend: s(&v["backend"], "backend")?,
        })
    }
}

/// clap help of `modi merge`'s inputs.
#[derive(Args)]
pub struct MergeArgs {
    /// Shard outputs of `generate --seeds` (OUT.npy, each with its OUT.seeds.json beside it), or folders: every
    /// NAME.seeds.json in a folder stands for the shard NAME.npy. In any order: they are sorted by first seed and
    /// must cover their seeds contiguously (no gap, no overlap), from one model with the same settings; shards of
    /// one --seeds range must all be there (missing ones are named).
    #[arg(required = true, value_name = "SHARD")]
    pub inputs: Vec<PathBuf>,
    /// Merged output .npy (B, 4, J, T); beside it OUT.w.npy (and OUT.sub<L>.npy when the shards have them) and the
    /// seed record OUT.seeds.json, all written or none. Equal byte for byte to one `generate --seeds` run over the
    /// same range.
    #[arg(long)]
    pub out: PathBuf,
}

/// One shard found on disk.
struct ShardFile {
    npy: PathBuf,
    record_path: PathBuf,
    record: SeedRecord,
}

/// The shards named by `inputs` (files or folders), in the order given.
fn find_shards(inputs: &[PathBuf]) -> Result<Vec<(PathBuf, PathBuf)>> {
    let mut found = Vec::new();
    for p in inputs {
        if p.is_dir() {
            let mut here: Vec<(PathBuf, PathBuf)> = Vec::new();
            for e in std::fs::read_dir(p).with_context(|| format!("cannot list the folder {}", p.display()))? {
                let e = e.with_context(|| format!("cannot list the folder {}", p.display()))?;
                let name = e.file_name().to_string_lossy().to_string();
                if let Some(stem) = name.strip_suffix(".seeds.json").filter(|s| !s.is_empty() && !s.starts_with('.')) {
                    here.push((p.join(format!("{stem}.npy")), e.path()));
                }
            }
            if here.is_empty() {
                bail!("{}: the folder holds no NAME.seeds.json shard records (outputs of `modi generate --seeds`)", p.display());
            }
            here.sort();
            found.extend(here);
        } else {
            let name = p.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
            let (npy, record) = match name.strip_suffix(".seeds.json") {
                Some(stem) => (p.with_file_name(format!("{stem}.npy")), p.clone()),
                None => (p.clone(), sibling(p, ".seeds.json")),
            };
            if !npy.is_file() {
                bail!("{}: no such shard file", npy.display());
            }
            if !record.is_file() {
                bail!(
                    "{}: no seed record {} beside it; merge takes the outputs of `modi generate --seeds`, which write one",
                    npy.display(),
                    record.display()
                );
            }
            found.push((npy, record));
        }
    }
    Ok(found)
}

/// Opens one array of a shard, checks its header against the record (`rows` entries of `shape`) and its size, and
/// returns the file positioned at its data.
fn open_array(path: &Path, rows: u64, shape: &[usize]) -> Result<(std::fs::File, u64)> {
    let name = path.display().to_string();
    let mut f = std::fs::File::open(path).with_context(|| format!("{name}: cannot open this shard array"))?;
    let meta = f.metadata().with_context(|| format!("{name}: cannot read its size"))?;
    if !meta.is_file() {
        bail!("{name}: is not a regular file");
    }
    let mut first = [0u8; 12];
    let got = f.read(&mut first).with_context(|| format!("cannot read {name}"))?;
    let hlen = npy::header_len(&first[..got], &name)?;
    if hlen > MAX_HEADER_BYTES {
        bail!("{name}: a .npy header of {hlen} bytes, more than the {MAX_HEADER_BYTES} this reader accepts");
    }
    let mut header = first[..got].to_vec();
    header.resize(hlen.max(got), 0);
    if hlen > got {
        f.read_exact(&mut header[got..]).with_context(|| format!("{name}: truncated .npy header"))?;
    }
    let (found, start) = npy::parse_header(&header, &name)?;
    let mut want = vec![rows as usize];
    want.extend_from_slice(shape);
    if found != want {
        bail!("{name}: shape {found:?}, but its seed record says {want:?}");
    }
    let elems = want.iter().try_fold(1u64, |n, &d| n.checked_mul(d as u64)).context("element count overflows")?;
    let data = elems.checked_mul(4).with_context(|| format!("{name}: shape {want:?} overflows"))?;
    if meta.len() != start as u64 + data {
        bail!("{name}: {} bytes, but a .npy of shape {want:?} has {} (truncated or extended file)", meta.len(), start as u64 + data);
    }
    use std::io::Seek as _;
    f.seek(std::io::SeekFrom::Start(start as u64)).with_context(|| format!("cannot read {name}"))?;
    Ok((f, data))
}

pub fn merge(a: MergeArgs) -> Result<()> {
    if a.out.extension().is_none_or(|e| e != "npy") {
        bail!("--out {}: the merged output must be named NAME.npy (NAME.w.npy and NAME.seeds.json go beside it)", a.out.display());
    }
    let mut shards = Vec::new();
    for (npy, record_path) in find_shards(&a.inputs)? {
        let text = modi::core::io::read_input(&record_path, MAX_RECORD_BYTES).with_context(|| format!("cannot read {}", record_path.display()))?;
        let text = String::from_utf8(text).map_err(|_| anyhow::anyhow!("{}: not UTF-8 text", record_path.display()))?;
        let record = SeedRecord::from_json(&text, &record_path.display().to_string())?;
        if record.seeds != shard_slice(record.range, record.shard) {
            bail!(
                "{}: seeds {} are not shard {}/{} of the range {} (that is {}): the record was edited or belongs to another file",
                record_path.display(),
                record.seeds,
                record.shard.index,
                record.shard.count,
                record.range,
                shard_slice(record.range, record.shard)
            );
        }
        shards.push(ShardFile { npy, record_path, record });
    }
    // one model, one shape, one set of settings
    let (first_npy, first_record_path, r0) = (shards[0].npy.clone(), shards[0].record_path.clone(), shards[0].record.clone());
    for s in &shards[1..] {
        let r = &s.record;
        let what = if r.model_fingerprint != r0.model_fingerprint {
            Some(format!(
                "model {:?} ({}), but {} comes from model {:?} ({})",
                r.model_name,
                r.model_fingerprint,
                first_npy.display(),
                r0.model_name,
                r0.model_fingerprint
            ))
        } else if r.arrays != r0.arrays {
            Some(format!("arrays {:?}, but {} has {:?}", r.arrays, first_npy.display(), r0.arrays))
        } else if r.truncation != r0.truncation {
            Some(format!("truncation {}, but {} has {}", truncation_label(&r.truncation), first_npy.display(), truncation_label(&r0.truncation)))
        } else if r.mix != r0.mix {
            Some(format!("style mixing {}, but {} has {}", mix_label(r.mix), first_npy.display(), mix_label(r0.mix)))
        } else {
            None
        };
        if let Some(what) = what {
            bail!("{}: cannot be merged with {}: it was generated with {what}", s.npy.display(), first_npy.display());
        }
    }
    let backends: std::collections::BTreeSet<&str> = shards.iter().map(|s| s.record.backend.as_str()).collect();
    if backends.len() > 1 {
        eprintln!(
            "warning: the shards report different backends ({}): a GPU and the CPU, or CPUs with different kernel sets (avx512, avx2, portable), agree within the backends' tolerance, not bit for bit (thread counts do not matter)",
            backends.into_iter().collect::<Vec<_>>().join(", ")
        );
    }
    // contiguous in seed order (empty shards hold no seeds and take no place)
    shards.sort_by_key(|s| (s.record.seeds.first, s.record.seeds.end));
    let full: Vec<&ShardFile> = shards.iter().filter(|s| s.record.seeds.len() > 0).collect();
    if full.is_empty() {
        bail!("{}: every shard given is empty (no seeds): nothing to merge", first_npy.display());
    }
    for w in full.windows(2) {
        let (p, n) = (&w[0].record.seeds, &w[1].record.seeds);
        if n.first > p.end {
            bail!(
                "seeds {}..{} are missing: {} ends at seed {} and {} starts at seed {} (a shard is missing)",
                p.end,
                n.first,
                w[0].npy.display(),
                p.end,
                w[1].npy.display(),
                n.first
            );
        }
        if n.first < p.end {
            bail!(
                "{} (seeds {p}) and {} (seeds {n}) overlap at seeds {}..{}: each seed must come from one shard",
                w[0].npy.display(),
                w[1].npy.display(),
                n.first,
                p.end.min(n.end)
            );
        }
    }
    let seeds = SeedRange { first: full[0].record.seeds.first, end: full[full.len() - 1].record.seeds.end };
    // shards of one run (same range, same shard count) must all be there
    let (range0, count0) = (r0.range, r0.shard.count);
    if shards.iter().all(|s| s.record.range == range0 && s.record.shard.count == count0) && seeds != range0 {
        let have: std::collections::BTreeSet<u64> = shards.iter().map(|s| s.record.shard.index).collect();
        let missing: Vec<String> = (0..count0)
            .filter(|i| !have.contains(i) && shard_slice(range0, Shard { index: *i, count: count0 }).len() > 0)
            .take(20)
            .map(|i| format!("{i}/{count0} (seeds {})", shard_slice(range0, Shard { index: i, count: count0 })))
            .collect();
        bail!(
            "the shards given cover seeds {seeds} of their range {range0}: missing shard(s) {} (from {})",
            missing.join(", "),
            first_record_path.display()
        );
    }
    // the outputs: never one of the inputs, in an existing folder, all or none
    let out_paths: Vec<PathBuf> = r0.arrays.iter().map(|(suffix, _)| sibling(&a.out, suffix)).collect();
    let record_out = sibling(&a.out, ".seeds.json");
    for s in &shards {
        for (suffix, _) in &s.record.arrays {
            let input = sibling(&s.npy, suffix);
            for o in out_paths.iter().chain([&record_out]) {
                crate::motion_cmds::refuse_overwriting_input(&input, o)?;
            }
        }
        for o in out_paths.iter().chain([&record_out]) {
            crate::motion_cmds::refuse_overwriting_input(&s.record_path, o)?;
        }
    }
    let dir = a.out.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    if !dir.is_dir() {
        bail!("cannot write {}: folder {} does not exist", a.out.display(), dir.display());
    }
    // check every array of every shard before writing anything
    let mut opened: Vec<Vec<(std::fs::File, u64, PathBuf)>> = Vec::new();
    for s in &full {
        let mut files = Vec::new();
        for (suffix, shape) in &s.record.arrays {
            let p = sibling(&s.npy, suffix);
            let (f, n) = open_array(&p, s.record.seeds.len(), shape)?;
            files.push((f, n, p));
        }
        opened.push(files);
    }
    let total = seeds.len() as usize;
    let mut out = modi::core::io::AtomicBatch::new();
    let mut ids = Vec::new();
    for ((_, shape), p) in r0.arrays.iter().zip(&out_paths) {
        let mut full_shape = vec![total];
        full_shape.extend_from_slice(shape);
        ids.push(npy::stage_stream(&mut out, p, &full_shape)?);
    }
    let mut buf = vec![0u8; COPY_BYTES];
    for files in &mut opened {
        for ((f, n, p), (id, out_p)) in files.iter_mut().zip(ids.iter().zip(&out_paths)) {
            let mut left = *n;
            let mut at = 0u64;
            while left > 0 {
                let take = (left as usize).min(COPY_BYTES);
                f.read_exact(&mut buf[..take]).with_context(|| format!("cannot read {} (did it change meanwhile?)", p.display()))?;
                if let Some(i) = buf[..take].chunks_exact(4).position(|b| !f32::from_le_bytes([b[0], b[1], b[2], b[3]]).is_finite()) {
                    bail!("{}: a NaN or infinite value at flat index {}", p.display(), at / 4 + i as u64);
                }
                out.append(*id, &buf[..take]).with_context(|| format!("cannot write {}", out_p.display()))?;
                left -= take as u64;
                at += take as u64;
            }
        }
    }
    let merged = SeedRecord { seeds, range: seeds, shard: Shard::WHOLE, backend: backends_label(&shards), ..r0 };
    out.stage(&record_out, merged.to_json().as_bytes()).with_context(|| format!("cannot write {}", record_out.display()))?;
    out.commit().with_context(|| format!("cannot move the outputs of {} into place", a.out.display()))?;
    for p in out_paths.iter().chain([&record_out]) {
        outln!("{}", p.display());
    }
    eprintln!("merged {} shard(s), seeds {seeds} ({total} motions), into {}", shards.len(), a.out.display());
    Ok(())
}

fn truncation_label(t: &Option<(f32, String)>) -> String {
    match t {
        None => "none".into(),
        Some((psi, mean)) => format!("psi {psi} (mean latent: {mean})"),
    }
}

fn mix_label(m: Option<(u64, usize)>) -> String {
    match m {
        None => "none".into(),
        Some((delta, inject)) => format!("seed s with seed s + {} (wrapping) from W+ row {inject}", delta as i64),
    }
}

fn backends_label(shards: &[ShardFile]) -> String {
    let set: std::collections::BTreeSet<&str> = shards.iter().map(|s| s.record.backend.as_str()).collect();
    set.into_iter().collect::<Vec<_>>().join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_cover_the_range_on_block_boundaries() {
        for (first, len) in [(0u64, 1u64), (5, 1284), (7, 256), (u64::MAX - 1000, 1000), (3, 10_000)] {
            let range = SeedRange { first, end: first + len };
            for n in [1u64, 2, 3, 7, 64, 1000] {
                let mut at = range.first;
                for i in 0..n {
                    let s = shard_slice(range, Shard { index: i, count: n });
                    assert_eq!(s.first, at, "{range} {i}/{n}");
                    assert!(s.end >= s.first);
                    if s.end != range.end {
                        assert_eq!((s.end - range.first) % SEED_BLOCK, 0, "{range} {i}/{n}: {s}");
                    }
                    at = s.end;
                }
                assert_eq!(at, range.end, "{range} /{n}");
            }
        }
        // the example of docs/scaling.md
        let s = shard_slice(SeedRange { first: 0, end: 1_000_000 }, Shard { index: 3, count: 8 });
        assert_eq!(s, SeedRange { first: 375_040, end: 499_968 });
    }

    #[test]
    fn range_and_shard_syntax() {
        assert_eq!(parse_seed_range("3..10"), Ok(SeedRange { first: 3, end: 10 }));
        for bad in ["5..5", "9..3", "1..=5", "0..18446744073709551616", "-1..4", "4", "a..b", ""] {
            assert!(parse_seed_range(bad).is_err(), "{bad}");
        }
        assert_eq!(parse_shard("2/3"), Ok(Shard { index: 2, count: 3 }));
        for bad in ["3/3", "0/0", "1", "a/b", "-1/3", "0/1000001"] {
            assert!(parse_shard(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn record_round_trips() {
        let r = SeedRecord {
            model_name: "m".into(),
            model_fingerprint: fnv1a64(b"abc"),
            seeds: SeedRange { first: 256, end: 300 },
            range: SeedRange { first: 0, end: 300 },
            shard: Shard { index: 1, count: 2 },
            arrays: vec![(".npy".into(), vec![4, 23, 64]), (".w.npy".into(), vec![14, 32])],
            truncation: Some((0.7, "computed".into())),
            mix: Some((u64::MAX, 5)),
            backend: "cpu".into(),
        };
        assert_eq!(SeedRecord::from_json(&r.to_json(), "r").unwrap(), r);
        assert_eq!(fnv1a64(b""), "fnv1a64:cbf29ce484222325");
        assert!(SeedRecord::from_json("{}", "x.seeds.json").unwrap_err().to_string().starts_with("x.seeds.json"));
    }
}
