//! `modi`: the headless MoDi command line (generate raw motions, inspect and import models, benchmark, export).

/// Like `println!`, but a closed stdout (`modi info | head`) ends the program quietly instead of panicking, and
/// any other write error (a full disk, `> /dev/full`) ends it with exit code 2 and a message, never silently.
macro_rules! outln {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        if let Err(e) = writeln!(std::io::stdout(), $($t)*).and_then(|()| std::io::stdout().flush()) {
            if e.kind() == std::io::ErrorKind::BrokenPipe {
                std::process::exit(0);
            }
            eprintln!("error: cannot write to stdout: {e}");
            std::process::exit(2);
        }
    }};
}

mod bench_cmd;
mod engine_cmds;
mod invert_cmd;
mod motion_cmds;
mod shard_cmds;

/// Most motions one command generates: results are built in memory before they are written (100 000 motions of
/// the official size are 2.4 GB as float32), so larger runs are split over several calls (different --seed).
pub const MAX_MOTIONS: u64 = 100_000;
/// Most motions of `generate --count`, which streams its outputs to disk chunk by chunk (bounded memory).
pub const MAX_STREAMED_MOTIONS: u64 = 1_000_000_000;

/// Checks that seeds `seed .. seed + count` exist (no silent wrap past 2^64 - 1).
pub fn check_seed_range(seed: u64, count: usize) -> anyhow::Result<()> {
    let last = (count as u64).checked_sub(1).and_then(|n| seed.checked_add(n));
    if count > 0 && last.is_none() {
        anyhow::bail!("--seed {seed} with {count} motions runs past the last seed {}", u64::MAX);
    }
    Ok(())
}

/// clap parser of a count in `lo..=hi`: out-of-range values are refused before anything is allocated, with clap's
/// usual message naming the option and the range (exit code 2).
pub fn motions_in(lo: u64, hi: u64) -> clap::builder::RangedU64ValueParser<usize> {
    clap::builder::RangedU64ValueParser::<usize>::new().range(lo..=hi)
}

/// Largest |psi| of `--truncation`: far beyond any useful extrapolation (StyleGAN uses 0..1, sometimes up to 2); a
/// psi of 1e38 once ran and failed later with "generated motion contains NaN or infinity", naming no option.
pub const MAX_ABS_PSI: f32 = 100.0;

/// clap parser of a truncation psi: a finite number in -MAX_ABS_PSI..=MAX_ABS_PSI.
pub fn psi(s: &str) -> Result<f32, String> {
    let v: f32 = s.trim().parse().map_err(|_| format!("{s:?} is not a number"))?;
    if !v.is_finite() || v.abs() > MAX_ABS_PSI {
        return Err(format!("{s} is not a finite number in -{MAX_ABS_PSI}..={MAX_ABS_PSI}"));
    }
    Ok(v)
}

use clap::{Parser, Subcommand};

/// MoDi motion synthesis: sample, inspect and export skeleton-aware generated motion.
#[derive(Parser)]
#[command(name = "modi", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print a model file's architecture and skeleton summary.
    Info(engine_cmds::InfoArgs),
    /// Generate raw normalised motions (B, 4, J, T) as .npy, plus the W+ latents used.
    Generate(engine_cmds::GenerateArgs),
    /// Concatenate the shard outputs of `generate --seeds A..B --shard I/N` in seed order (docs/scaling.md).
    Merge(shard_cmds::MergeArgs),
    /// Encode normalised motions (B, 4, J, T) .npy into W+ latents with the model's encoder (optionally masked).
    Encode(engine_cmds::EncodeArgs),
    /// Score normalised motions (B, 4, J, T) .npy with the model's discriminator: one realism logit per motion.
    Discriminate(engine_cmds::DiscriminateArgs),
    /// Invert a motion (BVH or normalised .npy) through the encoder: W+ = E(x), G(W+), windows stitched, with a report.
    Invert(invert_cmd::InvertArgs),
    /// Convert an official MoDi training checkpoint (torch .pt) into a modi-model file (needs python3 + torch).
    ImportOfficial(engine_cmds::ImportArgs),
    /// Benchmark motions/s of the CPU and GPU backends (and the PyTorch reference) on the official-size network.
    Bench(bench_cmd::BenchArgs),
    /// Sample motions from seeds and write glTF (skinned preview character), BVH or raw .npy.
    Sample(motion_cmds::SampleArgs),
    /// Interpolate between two seeds' latents (or toward the mean latent) in W or W+.
    Interpolate(motion_cmds::InterpolateArgs),
    /// Style mixing: coarse styles from one seed, fine styles from another.
    Mix(motion_cmds::MixArgs),
    /// Convert raw generator output (.npy) or a BVH into glTF, BVH or world joint positions.
    Export(motion_cmds::ExportArgs),
    /// Render a PNG filmstrip / contact sheet of a motion.
    Render(motion_cmds::RenderArgs),
    /// Motion statistics: foot skating, contact agreement, jerk, bone-length drift, quaternion health.
    Stats(motion_cmds::StatsArgs),
}

/// Mesa's Vulkan drivers complain on stderr when `XDG_RUNTIME_DIR` is unset: give them a private folder.
fn ensure_runtime_dir() {
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        let user = std::env::var("USER").unwrap_or_else(|_| "user".into());
        let dir = std::env::temp_dir().join(format!("modi-runtime-{user}"));
        if std::fs::create_dir_all(&dir).is_ok() {
            #[cfg(unix)]
            {
                use std::os::unix::fs::PermissionsExt;
                let _ = std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700));
            }
            // SAFETY: called first thing in main, before any other thread exists.
            unsafe { std::env::set_var("XDG_RUNTIME_DIR", &dir) };
        }
    }
}

/// Ctrl-C / SIGTERM / SIGHUP: remove the temporary files of outputs not yet in place, then exit 130 (the shell's
/// code for an interrupt). Nothing partial is left: targets are only ever replaced by a finished rename.
fn exit_cleanly_on_interrupt() {
    let installed = ctrlc::set_handler(|| {
        let n = modi::core::io::remove_temporary_files();
        match modi::core::io::committed_files() {
            0 => eprintln!("interrupted: removed {n} temporary file(s), no output was written"),
            k => eprintln!("interrupted: removed {n} temporary file(s); {k} file(s) already complete were kept"),
        }
        std::process::exit(130);
    });
    if let Err(e) = installed {
        eprintln!("warning: no interrupt handler ({e}); an interrupted run may leave .NAME.tmp-PID-N files");
    }
}

fn main() -> std::process::ExitCode {
    ensure_runtime_dir();
    exit_cleanly_on_interrupt();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Info(a) => engine_cmds::info(a),
        Command::Generate(a) => engine_cmds::generate(a),
        Command::ImportOfficial(a) => engine_cmds::import_official(a),
        Command::Merge(a) => shard_cmds::merge(a),
        Command::Encode(a) => engine_cmds::encode(a),
        Command::Discriminate(a) => engine_cmds::discriminate(a),
        Command::Invert(a) => invert_cmd::invert(a),
        Command::Bench(a) => bench_cmd::bench(a),
        Command::Sample(a) => motion_cmds::sample(a),
        Command::Interpolate(a) => motion_cmds::interpolate(a),
        Command::Mix(a) => motion_cmds::mix(a),
        Command::Export(a) => motion_cmds::export(a),
        Command::Render(a) => motion_cmds::render(a),
        Command::Stats(a) => motion_cmds::stats(a),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::from(2)
        }
    }
}
