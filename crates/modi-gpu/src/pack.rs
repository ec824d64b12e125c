//! Repacking a [`modi_core::Model`] into the layouts the WGSL kernels read (done once, on the CPU, at construction).
//!
//! - mapping layer k: `Wt (d_in, d_out)` (transposed), bias `(d_out)`;
//! - styles of all layers: `Mt (d, S)` with layer l in columns `[offset_l, offset_l + C_l)`, bias `(S)`, and the W+ row
//!   of each 4-column block `(S/4)`;
//! - keep / up conv: `W[e][c][u][o]` with edges grouped by output entity, and a table `[J_out + 1]` of edge starts
//!   followed by the input entity of each edge;
//! - to-motion: `W[j][c][k]` (k the 4 motion channels), and the unpool table `[J + 1]` of starts followed by
//!   (coarse entity, weight as f32 bits) pairs.
//!
//! Channel counts are padded up to multiples of 4 (the kernels' vector width) with zero weights, zero styles and a
//! zero constant; the demod kernel writes exact zeros for padded output channels, so padding never changes a value.

use modi_core::Model;
use modi_core::meta::{LayerKind, MOTION_CHANNELS};

use crate::GpuError;

/// One layer, repacked.
#[derive(Clone, Debug)]
pub(crate) struct PackedLayer {
    pub name: String,
    pub kind: LayerKind,
    /// Level of the output.
    pub level: usize,
    /// Input and output channels, padded to multiples of 4 (the model's own counts are `c_real`, `o_real`).
    pub c: usize,
    pub o: usize,
    pub c_real: usize,
    pub o_real: usize,
    pub j_out: usize,
    pub j_in: usize,
    /// Frames of the output and of the input.
    pub t_out: usize,
    pub t_in: usize,
    /// First column of this layer's style in the concatenated styles `(B, S)`.
    pub s_offset: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
    pub table: Vec<u32>,
}

/// The whole model, repacked.
#[derive(Clone, Debug)]
pub(crate) struct PackedModel {
    pub d: usize,
    pub n_latent: usize,
    /// Per mapping layer: (Wt (d, d), bias (d)).
    pub mapping: Vec<(Vec<f32>, Vec<f32>)>,
    /// Channels per level, padded to multiples of 4.
    pub level_channels: Vec<usize>,
    /// Total style columns S.
    pub s_total: usize,
    pub styles_mt: Vec<f32>,
    pub styles_bias: Vec<f32>,
    pub styles_rows: Vec<u32>,
    pub layers: Vec<PackedLayer>,
    /// The first conv (keep, level 0) applied to the constant input, per input channel:
    /// `K[c][(o·J + j)·T + t] = Σ_{e=(j,i)} Σ_u W[e,u,o,c] · const[c,i,t+u−1]`, so that conv1's pre-demod output is
    /// `s (B, C) · K (C, O·J·T)` (accumulated in f64; channels padded).
    pub conv1_k: Vec<f32>,
}

/// [`PackedModel::conv1_k`]: [`Model::constant_response`] `(C, O, J, T)` with channels padded, `(C_pad, O_pad·J·T)`.
fn constant_conv(model: &Model) -> Vec<f32> {
    let spec = &model.layers[0].spec;
    let l0 = &model.meta.levels[0];
    let (c_n, o_n) = (spec.in_channels, spec.out_channels);
    let (c_p, o_p) = (pad4(c_n), pad4(o_n));
    let jt = l0.topology.entities * l0.frames;
    let k = model.constant_response();
    let mut out = vec![0.0f32; c_p * o_p * jt];
    for c in 0..c_n {
        for o in 0..o_n {
            let src = &k[(c * o_n + o) * jt..][..jt];
            out[(c * o_p + o) * jt..][..jt].iter_mut().zip(src).for_each(|(d, &v)| *d = v as f32);
        }
    }
    out
}

fn check4(problems: &mut Vec<String>, what: String, v: usize) {
    if v == 0 || !v.is_multiple_of(4) {
        problems.push(format!("{what} is {v}, the GPU kernels need a positive multiple of 4"));
    }
}

/// `v` rounded up to a multiple of 4.
pub(crate) fn pad4(v: usize) -> usize {
    v.div_ceil(4) * 4
}

/// Checks the model fits the kernels' blocking (frame counts and latent size multiples of 4).
pub(crate) fn check_supported(model: &Model) -> Result<(), GpuError> {
    let meta = &model.meta;
    let mut problems = Vec::new();
    check4(&mut problems, "latent_dim".into(), meta.latent_dim);
    for (l, level) in meta.levels.iter().enumerate() {
        check4(&mut problems, format!("levels[{l}].frames"), level.frames);
    }
    for spec in meta.layer_specs() {
        let want = if spec.kind == LayerKind::ToMotion { 1 } else { 3 };
        if spec.kernel != want {
            problems.push(format!("layer {}: temporal kernel {} (expected {want})", spec.name, spec.kernel));
        }
    }
    if problems.is_empty() { Ok(()) } else { Err(GpuError::Unsupported(problems.join("; "))) }
}

/// Repacks the model (call [`check_supported`] first).
pub(crate) fn pack(model: &Model) -> PackedModel {
    let meta = &model.meta;
    let d = meta.latent_dim;
    let mapping = model
        .mapping
        .iter()
        .map(|m| {
            let mut wt = vec![0.0f32; d * d];
            for o in 0..d {
                for k in 0..d {
                    wt[k * d + o] = m.weight[o * d + k];
                }
            }
            (wt, m.bias.clone())
        })
        .collect();

    let s_total: usize = model.layers.iter().map(|l| pad4(l.spec.in_channels)).sum();
    let mut styles_mt = vec![0.0f32; d * s_total];
    let mut styles_bias = vec![0.0f32; s_total];
    let mut styles_rows = vec![0u32; s_total / 4];
    let mut layers = Vec::with_capacity(model.layers.len());
    let mut offset = 0usize;
    for lw in &model.layers {
        let spec = &lw.spec;
        let c_n = spec.in_channels;
        for c in 0..c_n {
            for k in 0..d {
                styles_mt[k * s_total + offset + c] = lw.modulation_weight[c * d + k];
            }
            styles_bias[offset + c] = lw.modulation_bias[c];
        }
        let (c_p, o_p) = (pad4(c_n), pad4(spec.out_channels));
        styles_rows[offset / 4..(offset + c_p) / 4].fill(spec.latent_row as u32);
        let out_level = &meta.levels[spec.level];
        let in_level = if spec.kind == LayerKind::Up { &meta.levels[spec.level - 1] } else { out_level };
        let (j_out, j_in) = (out_level.topology.entities, in_level.topology.entities);
        let (u_n, o_n) = (spec.kernel, spec.out_channels);
        let block = u_n * o_n * c_n;
        let (weight, table) = match spec.kind {
            LayerKind::Keep | LayerKind::Up => {
                let mut starts = Vec::with_capacity(j_out + 1);
                let mut inputs = Vec::with_capacity(lw.edges.len());
                let mut weight = vec![0.0f32; lw.edges.len() * c_p * u_n * o_p];
                for j in 0..j_out {
                    starts.push(inputs.len() as u32);
                    for (e, &(jo, ji)) in lw.edges.iter().enumerate() {
                        if jo != j {
                            continue;
                        }
                        let el = inputs.len();
                        inputs.push(ji as u32);
                        for c in 0..c_n {
                            for u in 0..u_n {
                                for o in 0..o_n {
                                    weight[((el * c_p + c) * u_n + u) * o_p + o] = lw.weight[e * block + (u * o_n + o) * c_n + c];
                                }
                            }
                        }
                    }
                }
                starts.push(inputs.len() as u32);
                starts.extend(inputs);
                (weight, starts)
            }
            LayerKind::ToMotion => {
                let mut weight = vec![0.0f32; j_out * c_p * MOTION_CHANNELS];
                for (e, &(j, _)) in lw.edges.iter().enumerate() {
                    for k in 0..MOTION_CHANNELS {
                        for c in 0..c_n {
                            weight[(j * c_p + c) * MOTION_CHANNELS + k] = lw.weight[e * block + k * c_n + c];
                        }
                    }
                }
                let mut table = Vec::new();
                if spec.level > 0 {
                    let unpool = meta.unpool(spec.level);
                    let mut pairs = Vec::with_capacity(2 * unpool.len());
                    for f in 0..j_out {
                        table.push((pairs.len() / 2) as u32);
                        for &(ff, c, wgt) in &unpool {
                            if ff == f {
                                pairs.push(c as u32);
                                pairs.push(wgt.to_bits());
                            }
                        }
                    }
                    table.push((pairs.len() / 2) as u32);
                    table.extend(pairs);
                } else {
                    table = vec![0u32; j_out + 1];
                }
                (weight, table)
            }
        };
        layers.push(PackedLayer {
            name: spec.name.clone(),
            kind: spec.kind,
            level: spec.level,
            c: c_p,
            o: o_p,
            c_real: c_n,
            o_real: o_n,
            j_out,
            j_in,
            t_out: out_level.frames,
            t_in: in_level.frames,
            s_offset: offset,
            weight,
            bias: {
                let mut b = lw.bias.clone();
                b.resize(o_p, 0.0);
                b
            },
            table,
        });
        offset += c_p;
    }
    let conv1_k = constant_conv(model);
    PackedModel {
        conv1_k,
        level_channels: meta.levels.iter().map(|l| pad4(l.channels)).collect(),
        d,
        n_latent: meta.n_latent,
        mapping,
        s_total,
        styles_mt,
        styles_bias,
        styles_rows,
        layers,
    }
}
