//! The encoder (docs/MODEL_FORMAT.md §6) on three paths: a naive f64 reference written here from the spec's
//! formulas (plain loops, no packing), the CPU backend (`modi_core::cpu::encoder`) and the GPU backend
//! (`skel_conv.wgsl` + `linear.wgsl`), on random models of two skeletons, several batch sizes and all three frame
//! masks; the GPU also with the predictor split into column pieces. The PyTorch parity of the CPU path is in
//! `modi-core/tests/golden_encoder.rs`.
//!
//! Tolerance: max abs error ≤ 1e-4 relative to the reference's largest |W+| value (f32 accumulation over up to a
//! few thousand terms).
#![allow(clippy::needless_range_loop)] // the naive reference indexes like the formulas it spells out

mod common;

use modi_core::Model;
use modi_core::builder::{add_random_encoder, jasper_skeleton, meta_for, random_model};
use modi_core::cpu::CpuGenerator;
use modi_core::encoder::{FrameMask, SkelConvKind};
use modi_core::latent::Backend;
use modi_core::meta::SkeletonMeta;

const SQRT2: f64 = std::f64::consts::SQRT_2;

fn lrelu(v: f64) -> f64 {
    if v < 0.0 { 0.2 * v * SQRT2 } else { v * SQRT2 }
}

/// The encoder straight from MODEL_FORMAT.md §6 in f64: x (B, 4, J, T) → W+ (B, n_latent·D).
fn naive_encode(model: &Model, x: &[f32], batch: usize, mask: FrameMask) -> Vec<f64> {
    let meta = &model.meta;
    let enc = model.encoder.as_ref().unwrap();
    let [c0, j0, t0] = meta.motion_shape();
    // h[b][c][j][t]
    let mut h: Vec<Vec<Vec<Vec<f64>>>> = (0..batch)
        .map(|b| {
            (0..c0)
                .map(|c| {
                    (0..j0)
                        .map(|j| (0..t0).map(|t| if mask.keeps(t, t0) { x[((b * c0 + c) * j0 + j) * t0 + t] as f64 } else { 0.0 }).collect())
                        .collect()
                })
                .collect()
        })
        .collect();
    let blur = |z: &Vec<f64>, n: isize, pad: isize| -> f64 {
        let k = [1.0, 3.0, 3.0, 1.0];
        (0..4)
            .map(|q| {
                let i = n + q - pad;
                if i >= 0 && (i as usize) < z.len() { k[q as usize] / 8.0 * z[i as usize] } else { 0.0 }
            })
            .sum()
    };
    let conv = |h: &Vec<Vec<Vec<Vec<f64>>>>, w: &modi_core::encoder::SkelConvWeights| -> Vec<Vec<Vec<Vec<f64>>>> {
        let s = &w.spec;
        let (u_n, o_n, c_n) = (s.kernel, s.out_channels, s.in_channels);
        let t_out = s.out_frames();
        let mut y = vec![vec![vec![vec![0.0f64; t_out]; s.out_entities]; o_n]; batch];
        for b in 0..batch {
            for (e, &(jo, ji)) in w.edges.iter().enumerate() {
                for u in 0..u_n {
                    for o in 0..o_n {
                        for c in 0..c_n {
                            let wv = w.weight[((e * u_n + u) * o_n + o) * c_n + c] as f64;
                            let z = &h[b][c][ji];
                            for t in 0..t_out {
                                let v = match s.kind {
                                    SkelConvKind::FromMotion | SkelConvKind::Keep => {
                                        let i = t as isize + u as isize - (u_n / 2) as isize;
                                        if i >= 0 && (i as usize) < z.len() { z[i as usize] } else { 0.0 }
                                    }
                                    SkelConvKind::Down => blur(z, (2 * t + u) as isize, 2),
                                    SkelConvKind::Skip => blur(z, (2 * t) as isize, 1),
                                };
                                y[b][o][jo][t] += wv * v;
                            }
                        }
                    }
                }
            }
            if s.has_bias() {
                for o in 0..o_n {
                    for row in y[b][o].iter_mut() {
                        for v in row.iter_mut() {
                            *v = lrelu(*v + w.bias[o] as f64);
                        }
                    }
                }
            }
        }
        y
    };
    let by_name = |n: String| enc.convs.iter().find(|c| c.spec.name == n).unwrap_or_else(|| panic!("no conv {n}"));
    h = conv(&h, by_name("encoder.from_motion".into()));
    for l in (enc.meta.stop_level + 1..meta.levels.len()).rev() {
        // Residual block: (down(keep(h)) + skip(h)) / √2, the skip on the block's input.
        let skip = conv(&h, by_name(format!("encoder.down.{l}.skip")));
        let mut main = h;
        for k in 0..enc.meta.keep_convs {
            main = conv(&main, by_name(format!("encoder.down.{l}.keep.{k}")));
        }
        let mut y = conv(&main, by_name(format!("encoder.down.{l}.conv")));
        for (yb, sb) in y.iter_mut().zip(&skip) {
            for (yo, so) in yb.iter_mut().zip(sb) {
                for (yj, sj) in yo.iter_mut().zip(so) {
                    for (v, r) in yj.iter_mut().zip(sj) {
                        *v = (*v + r) / SQRT2;
                    }
                }
            }
        }
        h = y;
    }
    let [p0, p1] = &enc.predictor;
    let mut out = Vec::new();
    for hb in &h {
        let flat: Vec<f64> = hb.iter().flatten().flatten().copied().collect();
        let hid: Vec<f64> = (0..p0.bias.len())
            .map(|k| lrelu(flat.iter().enumerate().map(|(i, v)| v * p0.weight[k * flat.len() + i] as f64).sum::<f64>() + p0.bias[k] as f64))
            .collect();
        out.extend(
            (0..p1.bias.len()).map(|n| hid.iter().enumerate().map(|(k, v)| v * p1.weight[n * hid.len() + k] as f64).sum::<f64>() + p1.bias[n] as f64),
        );
    }
    out
}

/// A 9-joint skeleton: a spine with one arm and two legs.
fn custom_skeleton() -> SkeletonMeta {
    let mut s = jasper_skeleton();
    s.joint_names = ["Root", "Spine", "Chest", "Arm", "Hand", "LUp", "LFoot", "RUp", "RFoot"].iter().map(|n| n.to_string()).collect();
    s.parents = vec![-1, 0, 1, 2, 3, 0, 5, 0, 7];
    s.offsets = vec![[0.0; 3]; 9];
    s.foot_joints = vec!["LFoot".into(), "RFoot".into()];
    s
}

fn model(skeleton: SkeletonMeta, gen_channels: &[usize], enc_channels: Vec<usize>, latent: usize, hidden: usize, seed: u64) -> Model {
    let mut m = random_model(meta_for(skeleton, gen_channels, 4, latent).unwrap(), seed);
    add_random_encoder(&mut m, enc_channels, 1, hidden, seed + 1);
    m
}

fn max_err(got: &[f32], want: &[f64]) -> (f64, f64) {
    assert_eq!(got.len(), want.len());
    let scale = want.iter().fold(0.0f64, |a, v| a.max(v.abs())).max(1.0);
    let e = got.iter().zip(want).fold(0.0f64, |a, (g, w)| a.max((*g as f64 - w).abs()));
    (e / scale, scale)
}

#[test]
fn encoder_cpu_and_gpu_equal_the_naive_reference() {
    let cases = [
        ("jasper", model(jasper_skeleton(), &[16, 8, 8, 8, 4], vec![16, 12, 8, 6, 5], 32, 24, 11)),
        ("custom 9-joint", {
            let s = custom_skeleton();
            let feet = [6usize, 8];
            let levels = modi_core::build_hierarchy(&s.parents, &feet).unwrap().len();
            let ch: Vec<usize> = (0..levels).map(|l| 8 + 2 * l).collect();
            model(s, &ch, ch.iter().map(|c| c + 1).collect(), 16, 10, 21)
        }),
    ];
    for (name, m) in &cases {
        let mut cpu = CpuGenerator::new(m.clone());
        let mut gpu = common::generator(m);
        let [c, j, t] = m.meta.motion_shape();
        for (batch, mask) in [(1, FrameMask::None), (5, FrameMask::Prefix(t / 4)), (3, FrameMask::Inbetween(t / 4))] {
            let x = common::normals(batch as u64 * 7 + 3, batch * c * j * t);
            let want = naive_encode(m, &x, batch, mask);
            let got = cpu.encode(&x, batch, mask).unwrap();
            let (e, scale) = max_err(&got, &want);
            println!("{name} B={batch} {}: CPU vs naive f64 max abs {e:.2e} (relative to |W+| max {scale:.2})", mask.label());
            assert!(e <= 1e-4, "{name} CPU error {e}");
            if let Some(g) = gpu.as_mut() {
                // Both workgroup sizes of the kernels with a WORKGROUP override (16 on CPU adapters, 64 on GPUs).
                for wg in modi_gpu::shaders::WORKGROUP_SIZES {
                    g.set_workgroup_size(wg).unwrap();
                    let got = g.encode(&x, batch, mask).unwrap();
                    let (e, _) = max_err(&got, &want);
                    println!("{name} B={batch} {} workgroup {wg}: GPU vs naive f64 max abs {e:.2e}", mask.label());
                    assert!(e <= 1e-4, "{name} GPU error {e} (workgroup {wg})");
                }
            }
        }
        // Masked frames do not matter: changing them leaves W+ unchanged.
        let mut x = common::normals(99, 2 * c * j * t);
        let a = cpu.encode(&x, 2, FrameMask::Prefix(4)).unwrap();
        for (k, v) in x.iter_mut().enumerate() {
            if k % t >= 4 {
                *v += 5.0;
            }
        }
        assert_eq!(a, cpu.encode(&x, 2, FrameMask::Prefix(4)).unwrap(), "{name}: a masked frame leaked into W+");
    }
}

#[test]
fn gpu_predictor_split_into_column_pieces_is_exact() {
    let m = model(jasper_skeleton(), &[16, 8, 8, 8, 4], vec![16, 12, 8, 6, 5], 32, 24, 31);
    let Some(mut gpu) = common::generator(&m) else { return };
    let [c, j, t] = m.meta.motion_shape();
    let x = common::normals(5, 6 * c * j * t);
    let whole = gpu.encode(&x, 6, FrameMask::None).unwrap();
    assert_eq!(gpu.encoder_pieces().unwrap(), [1, 1]);
    // 7680 bytes = 4 columns of the first layer (K = 480 floats): 6 pieces of it, 6 of the second (K = 24).
    gpu.set_encoder_piece_bytes(7680);
    let pieces = gpu.encoder_pieces().unwrap();
    assert!(pieces[0] > 1 && pieces[1] > 1, "expected several pieces, got {pieces:?}");
    let split = gpu.encode(&x, 6, FrameMask::None).unwrap();
    let e = whole.iter().zip(&split).fold(0.0f32, |a, (p, q)| a.max((p - q).abs()));
    println!("predictor in {pieces:?} column pieces vs one piece: max abs {e:.2e}");
    assert!(e <= 1e-6, "split predictor differs by {e}");
}

#[test]
fn encode_refuses_bad_requests() {
    let m = model(jasper_skeleton(), &[16, 8, 8, 8, 4], vec![16, 12, 8, 6, 5], 32, 24, 41);
    let mut cpu = CpuGenerator::new(m.clone());
    let [c, j, t] = m.meta.motion_shape();
    let x = vec![0.0f32; c * j * t];
    let msg = |r: Result<Vec<f32>, modi_core::latent::GenerateError>| r.unwrap_err().to_string();
    assert!(msg(cpu.encode(&x[1..], 1, FrameMask::None)).contains(&format!("expected {} values", c * j * t)));
    assert!(msg(cpu.encode(&x, 1, FrameMask::Prefix(0))).contains("does not fit"));
    assert!(msg(cpu.encode(&x, 1, FrameMask::Inbetween(t / 2 + 1))).contains("does not fit"));
    let mut bad = x.clone();
    bad[7] = f32::NAN;
    assert!(msg(cpu.encode(&bad, 1, FrameMask::None)).contains("NaN"));
    let mut plain = m.clone();
    plain.encoder = None;
    plain.meta.encoder = None;
    assert!(msg(CpuGenerator::new(plain).encode(&x, 1, FrameMask::None)).contains("no encoder"));
}

/// The GPU encoder against the PyTorch goldens of the official-layout reference (float64), all three masks.
#[test]
fn gpu_encoder_matches_pytorch_goldens() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/golden");
    for (model_file, golden_file) in
        [("model_small_encoder.safetensors", "encode_small.safetensors"), ("model_bandai_tiny_encoder.safetensors", "encode_bandai_tiny.safetensors")]
    {
        let m = Model::load(dir.join(model_file)).unwrap();
        let Some(mut gpu) = common::generator(&m) else { return };
        let bytes = std::fs::read(dir.join(golden_file)).unwrap();
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let get = |n: &str| -> Vec<f32> { st.tensor(n).unwrap().data().chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect() };
        let x = get("input");
        let [c, j, t] = m.meta.motion_shape();
        let batch = x.len() / (c * j * t);
        for (mask, key) in [(FrameMask::None, "wplus"), (FrameMask::Prefix(16), "wplus_prefix16"), (FrameMask::Inbetween(16), "wplus_inbetween16")] {
            let want: Vec<f64> = get(key).iter().map(|&v| v as f64).collect();
            let (e, scale) = max_err(&gpu.encode(&x, batch, mask).unwrap(), &want);
            println!("{golden_file} {key}: GPU vs PyTorch max abs {e:.2e} relative to scale {scale:.2}");
            assert!(e <= 1e-4, "{golden_file} {key}: {e}");
        }
    }
}
