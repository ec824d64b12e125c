//! Typed parameter blocks (`buffers::params_buffer`, bound at group 0 binding 0): one `#[repr(C)]` Pod struct per kernel, field for field the WGSL `Params` struct of its
//! shader (same names, same order, same offsets; checked against naga's reflection of every shader in the
//! registry by the test below), and named constants for the flag and mode values the shaders test.
//!
//! | struct | shaders |
//! |---|---|
//! | [`ConvParams`] | `keep_conv_t*_o*.wgsl`, `up_conv_t*_o*.wgsl` |
//! | [`DemodParams`] | `demod.wgsl` |
//! | [`ToMotionParams`] | `to_motion.wgsl` |
//! | [`LinearParams`] | `linear.wgsl` |
//! | [`ComposeParams`] | `compose.wgsl` |
//! | [`StylesParams`] | `styles.wgsl` |
//! | [`SkelConvParams`] | `skel_conv.wgsl` |
//! | [`StddevParams`] | `minibatch_stddev.wgsl` |

/// Declares a Pod parameter struct and its field layout `(name, byte offset)` for the reflection test.
macro_rules! params {
    ($(#[$m:meta])* $name:ident { $($(#[$fm:meta])* $field:ident : $ty:ty),* $(,)? }) => {
        $(#[$m])*
        #[repr(C)]
        #[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
        pub(crate) struct $name {
            $($(#[$fm])* pub $field: $ty,)*
        }

        impl $name {
            /// `(field name, byte offset)` in declaration order.
            #[cfg(test)]
            pub(crate) fn layout() -> Vec<(&'static str, usize)> {
                vec![$((stringify!($field), std::mem::offset_of!($name, $field)),)*]
            }
        }
    };
}

params!(
    /// `keep_conv_t*_o*.wgsl` / `up_conv_t*_o*.wgsl`: a modulated skeletal conv over the sparse edge list.
    ConvParams {
        /// Input channels.
        c: u32,
        /// Output channels / 4.
        o4: u32,
        /// Output entities.
        j_out: u32,
        /// Input entities.
        j_in: u32,
        /// Frames of the input (= of the output for a keep conv).
        t: u32,
        /// `t / TB` (frame blocks of the variant).
        tblocks: u32,
        /// Floats between motions of x (0: the constant input, shared by all motions).
        x_bstride: u32,
        /// Floats between motions of the styles.
        s_stride: u32,
        /// This layer's first style column.
        s_offset: u32,
        /// 1: the model's time padding replicates the edge frames (keep convs read it; up taps are pointwise in
        /// time, their padding is applied by `demod.wgsl`).
        replicate: u32,
        _p1: u32,
        _p2: u32,
    }
);

params!(
    /// `demod.wgsl`: blur (up convs), data demodulation, bias, leaky ReLU.
    DemodParams {
        /// Channels (padded to a multiple of 4).
        o: u32,
        /// Entities.
        j: u32,
        /// Output frames.
        t: u32,
        /// [`DEMOD_KEEP`] or [`DEMOD_UP`].
        mode: u32,
        /// [`DEMOD_RAW`] or [`DEMOD_FULL`], plus [`DEMOD_REPLICATE`] for a replicate-padding up conv.
        flags: u32,
        batch: u32,
        /// Channels `>= o_real` are padding (zero weights), written as exact zeros.
        o_real: u32,
        _p2: u32,
    }
);

/// `DemodParams::mode`: the input is a keep conv's output `(B, O, J, T)`.
pub(crate) const DEMOD_KEEP: u32 = 0;
/// `DemodParams::mode`: the input is an up conv's phases `(B, 3, O, J, T/2)`, blurred on the fly.
pub(crate) const DEMOD_UP: u32 = 1;
/// `DemodParams::flags`: write the pre-demodulation tensor itself (parity tests of the conv alone).
pub(crate) const DEMOD_RAW: u32 = 0;
/// `DemodParams::flags`: demodulate, add the bias, leaky ReLU · √2.
pub(crate) const DEMOD_FULL: u32 = 1;
/// `DemodParams::flags` bit: the up conv's transposed conv also reads the edge frames' taps one step beyond each
/// end (the model's replicate time padding).
pub(crate) const DEMOD_REPLICATE: u32 = 2;

params!(
    /// `to_motion.wgsl`: the modulated 1×1 to-motion conv (no demodulation) with the upsampled, unpooled skip.
    ToMotionParams {
        /// Input channels.
        c: u32,
        /// Entities.
        j: u32,
        /// Frames.
        t: u32,
        /// `t / 4`.
        t4: u32,
        s_stride: u32,
        s_offset: u32,
        /// 1: add the previous level's motion (upsampled, unpooled).
        has_skip: u32,
        /// Coarse entities of the skip.
        jc: u32,
        /// Coarse frames of the skip (`t / 2`).
        tc: u32,
        /// 1: the skip's upsampling reads the edge frames outside the clip (the model's replicate time padding).
        replicate: u32,
        _p1: u32,
        _p2: u32,
    }
);

params!(
    /// `linear.wgsl`: `y = act(x · Wᵀ + b)` (a mapping or predictor layer; conv1's `s · K`).
    LinearParams {
        rows: u32,
        k: u32,
        n: u32,
        /// [`LINEAR_PIXELNORM`] | [`LINEAR_LRELU`] | [`LINEAR_TO_TEXTURE`].
        flags: u32,
        /// vec4s between rows of x (0: k / 4).
        x_stride4: u32,
        /// vec4s before row 0 of x.
        x_offset4: u32,
        /// vec4s between rows of y (0: n / 4); lets column pieces of one layer share an output.
        y_stride4: u32,
        /// vec4s before column 0 of y.
        y_offset4: u32,
    }
);

/// `LinearParams::flags`: PixelNorm of each row of x first.
pub(crate) const LINEAR_PIXELNORM: u32 = 1;
/// `LinearParams::flags`: leaky ReLU · √2 after the bias.
pub(crate) const LINEAR_LRELU: u32 = 2;
/// `LinearParams::flags`: write y to the activation texture of binding 5 instead of the buffer of binding 4.
pub(crate) const LINEAR_TO_TEXTURE: u32 = 4;

params!(
    /// `compose.wgsl`: W+ from w rows (style mixing at `inject`) or a given W+, then truncation.
    ComposeParams {
        batch: u32,
        n_latent: u32,
        d4: u32,
        /// [`COMPOSE_FROM_W`] or [`COMPOSE_FROM_WPLUS`].
        mode: u32,
        /// First W+ row taken from the mixing latent (`n_latent`: no mixing).
        inject: u32,
        /// 1: `w' = mean + psi · (w − mean)`.
        truncate: u32,
        psi: f32,
        _pad: u32,
    }
);

/// `ComposeParams::mode`: the source holds w rows `(2B, d)` (first latent, then the mixing latent).
pub(crate) const COMPOSE_FROM_W: u32 = 0;
/// `ComposeParams::mode`: the source is a full W+ `(B, n_latent, d)`.
pub(crate) const COMPOSE_FROM_WPLUS: u32 = 1;

params!(
    /// `styles.wgsl`: every layer's style `s = A · W+[row] + b` in one dispatch.
    StylesParams {
        batch: u32,
        n_latent: u32,
        d4: u32,
        /// Style columns / 4 (all layers).
        s4: u32,
    }
);

params!(
    /// `skel_conv.wgsl`: the encoder's (and discriminator's) plain skeletal conv.
    SkelConvParams {
        c: u32,
        o: u32,
        /// `o` rounded up to a multiple of 4.
        o4: u32,
        j_in: u32,
        j_out: u32,
        t_in: u32,
        t_out: u32,
        /// Kernel width (3, or 1).
        u: u32,
        /// 0 keep / from-motion, 1 down (blur pad 2 + stride 2), 2 skip (blur pad 1 + stride 2).
        mode: u32,
        /// [`FLAG_BIAS_LRELU`] | [`FLAG_RESIDUAL`].
        flags: u32,
        /// Offset of the per-edge input entities in `table`.
        edge_base: u32,
        _pad: u32,
    }
);

params!(
    /// `minibatch_stddev.wgsl`: the discriminator's minibatch-stddev channel.
    StddevParams {
        /// B.
        batch: u32,
        /// Group members M = B / G (one workgroup each).
        members: u32,
        /// Group size G.
        group: u32,
        /// Floats per sample C·J·T.
        n: u32,
        /// Floats per channel J·T.
        plane: u32,
        _pad0: u32,
        _pad1: u32,
        _pad2: u32,
    }
);

/// `SkelConvParams::flags`: add the bias and apply leaky ReLU · √2.
pub(crate) const FLAG_BIAS_LRELU: u32 = 1;
/// `SkelConvParams::flags`: `(y + res) / √2`.
pub(crate) const FLAG_RESIDUAL: u32 = 2;

/// Parameters of mapping layer `k` for `rows` rows of size `d` (PixelNorm on layer 0, leaky ReLU everywhere).
pub(crate) fn mapping_params(rows: usize, d: usize, k: usize) -> LinearParams {
    LinearParams {
        rows: rows as u32,
        k: d as u32,
        n: d as u32,
        flags: if k == 0 { LINEAR_PIXELNORM | LINEAR_LRELU } else { LINEAR_LRELU },
        x_stride4: (d / 4) as u32,
        ..Default::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `(name, byte offset)` of the members of the parameter struct bound at group 0 binding 0 (a read-only storage
    /// binding, see `buffers::params_buffer`), and its size.
    fn wgsl_params(source: &str, file: &str) -> (Vec<(String, usize)>, usize) {
        let module = naga::front::wgsl::parse_str(source).unwrap_or_else(|e| panic!("{file}: {}", e.emit_to_string(source)));
        let var = module
            .global_variables
            .iter()
            .map(|(_, v)| v)
            .find(|v| v.binding.as_ref().is_some_and(|b| (b.group, b.binding) == (0, 0)))
            .unwrap_or_else(|| panic!("{file}: nothing bound at group 0 binding 0"));
        assert!(
            matches!(var.space, naga::AddressSpace::Storage { access } if !access.contains(naga::StorageAccess::STORE)),
            "{file}: the parameters are a read-only storage binding, found {:?}",
            var.space
        );
        match &module.types[var.ty].inner {
            naga::TypeInner::Struct { members, span } => {
                (members.iter().map(|m| (m.name.clone().unwrap_or_default(), m.offset as usize)).collect(), *span as usize)
            }
            other => panic!("{file}: the parameters are not a struct: {other:?}"),
        }
    }

    #[test]
    fn every_params_struct_matches_its_wgsl_struct() {
        let rust = |stem: &str| -> Option<(Vec<(&'static str, usize)>, usize)> {
            Some(if stem.starts_with("keep_conv_") || stem.starts_with("up_conv_") {
                (ConvParams::layout(), size_of::<ConvParams>())
            } else {
                match stem {
                    "demod" => (DemodParams::layout(), size_of::<DemodParams>()),
                    "to_motion" => (ToMotionParams::layout(), size_of::<ToMotionParams>()),
                    "linear" => (LinearParams::layout(), size_of::<LinearParams>()),
                    "compose" => (ComposeParams::layout(), size_of::<ComposeParams>()),
                    "styles" => (StylesParams::layout(), size_of::<StylesParams>()),
                    "skel_conv" => (SkelConvParams::layout(), size_of::<SkelConvParams>()),
                    "minibatch_stddev" => (StddevParams::layout(), size_of::<StddevParams>()),
                    _ => return None,
                }
            })
        };
        let mut checked = Vec::new();
        for s in crate::shaders::ALL {
            let stem = s.file.trim_start_matches("generated/").trim_end_matches(".wgsl");
            let Some((fields, size)) = rust(stem) else { panic!("{}: no typed parameter struct in params.rs", s.file) };
            let (wgsl, span) = wgsl_params(s.source, s.file);
            let wgsl: Vec<(&str, usize)> = wgsl.iter().map(|(n, o)| (n.as_str(), *o)).collect();
            assert_eq!(fields, wgsl, "{}: Rust fields (name, offset) vs the WGSL Params", s.file);
            assert_eq!(size, span, "{}: struct size", s.file);
            assert!(size.is_multiple_of(16), "{}: parameter blocks are whole vec4s ({size} bytes)", s.file);
            checked.push(s.file);
        }
        assert!(checked.len() >= 7, "checked {checked:?}");
        println!("{} shaders' Params checked against their Rust structs", checked.len());
    }

    #[test]
    fn mapping_flags_are_the_ones_the_shader_tests() {
        // linear.wgsl: bit 0 PixelNorm, bit 1 leaky ReLU (the values the untyped code used: 3 and 2)
        assert_eq!(mapping_params(4, 8, 0).flags, 3);
        assert_eq!(mapping_params(4, 8, 1).flags, 2);
        let src = crate::shaders::LINEAR.source;
        assert!(src.contains("(p.flags & 1u)") && src.contains("(p.flags & 2u)"), "linear.wgsl tests flag bits 1 and 2");
    }
}
