//! The shader registry: every WGSL file of the repository's top-level `shaders/` folder, embedded at compile time
//! (through the crate's `shaders` link to that folder, so the files travel with the package): the hand-written
//! kernels, the generated conv variants of `shaders/generated/` (`cargo xtask codegen`) and the app's viewport
//! shader (`shaders/app/`, used by modi-app). A CPU-only test validates each with naga and checks that the files on
//! disk and this list agree.

/// One compute shader: its path below `shaders/`, its WGSL source, and its entry point.
#[derive(Clone, Copy, Debug)]
pub struct Shader {
    pub file: &'static str,
    pub source: &'static str,
    pub entry: &'static str,
}

macro_rules! shader {
    ($file:literal) => {
        Shader { file: $file, source: include_str!(concat!("../shaders/", $file)), entry: "main" }
    };
}

/// A render shader (vertex + fragment entry point pairs) of the app, registered so it is validated with the kernels.
#[derive(Clone, Copy, Debug)]
pub struct RenderShader {
    pub file: &'static str,
    pub source: &'static str,
    /// (vertex, fragment) entry points, one pair per pipeline.
    pub pipelines: &'static [(&'static str, &'static str)],
}

/// The app's 3D viewport: instanced capsules, lines (floor grid, trajectory) and the blit of the offscreen target.
pub const APP_VIEWPORT: RenderShader = RenderShader {
    file: "app/viewport.wgsl",
    source: include_str!("../shaders/app/viewport.wgsl"),
    pipelines: &[("vs_capsule", "fs_capsule"), ("vs_line", "fs_line"), ("vs_blit", "fs_blit")],
};

/// Every render shader, in registry order.
pub const RENDER: &[RenderShader] = &[APP_VIEWPORT];

/// Mapping network layer (EqualLinear with optional PixelNorm and leaky ReLU); also conv1 as `s · K`: blocks of
/// 4 rows.
pub const LINEAR: Shader = shader!("linear.wgsl");
/// The same file's one-row entry point (batch 1).
pub const LINEAR_ROW: Shader = Shader { entry: "row", ..LINEAR };
/// The same file's one-row entry point with x in a 64 KiB uniform block.
pub const LINEAR_ROW_UNIFORM: Shader = Shader { entry: "row_uniform", ..LINEAR };

/// The values modi-gpu gives the `override WORKGROUP: u32 = 64u;` of the kernels that declare it: on CPU adapters,
/// on GPUs (`kernels::workgroup_size`).
pub const WORKGROUP_SIZES: [u32; 2] = [16, 64];

/// Further entry points of registered files (validated with them; [`ALL`] lists each file once).
pub const MORE_ENTRIES: &[Shader] = &[LINEAR_ROW, LINEAR_ROW_UNIFORM, STYLES_ONE];
/// W+ composition: style mixing and truncation.
pub const COMPOSE: Shader = shader!("compose.wgsl");
/// The styles of all layers at once.
pub const STYLES: Shader = shader!("styles.wgsl");
/// The same file's batch-1 entry point.
pub const STYLES_ONE: Shader = Shader { entry: "one", ..STYLES };
/// A register-blocked conv kernel (generated into `shaders/generated/` by `cargo xtask codegen`, xtask/src/codegen.rs).
#[derive(Clone, Copy, Debug)]
pub struct ConvVariant {
    pub shader: Shader,
    /// Convolutional scaler (`up_conv_*`) rather than keep conv (`keep_conv_*`).
    pub up: bool,
    /// Frames computed per invocation.
    pub frames: usize,
    /// Output channels computed per invocation.
    pub channels: usize,
}

macro_rules! conv {
    ($file:literal, $up:expr, $tb:expr, $ob:expr) => {
        ConvVariant { shader: shader!($file), up: $up, frames: $tb, channels: $ob }
    };
}

/// Keep conv (U = 3, pre-demod) and scaler (per-tap transposed conv) kernels, by frames × channels per invocation.
pub const CONV: [ConvVariant; 21] = [
    conv!("generated/keep_conv_t4_o4.wgsl", false, 4, 4),
    conv!("generated/keep_conv_t8_o4.wgsl", false, 8, 4),
    conv!("generated/keep_conv_t16_o4.wgsl", false, 16, 4),
    conv!("generated/keep_conv_t8_o8.wgsl", false, 8, 8),
    conv!("generated/keep_conv_t16_o8.wgsl", false, 16, 8),
    conv!("generated/keep_conv_t8_o16.wgsl", false, 8, 16),
    conv!("generated/keep_conv_t16_o16.wgsl", false, 16, 16),
    conv!("generated/up_conv_t4_o4.wgsl", true, 4, 4),
    conv!("generated/up_conv_t8_o4.wgsl", true, 8, 4),
    conv!("generated/up_conv_t16_o4.wgsl", true, 16, 4),
    conv!("generated/up_conv_t4_o8.wgsl", true, 4, 8),
    conv!("generated/up_conv_t8_o8.wgsl", true, 8, 8),
    conv!("generated/up_conv_t16_o8.wgsl", true, 16, 8),
    conv!("generated/up_conv_t4_o16.wgsl", true, 4, 16),
    conv!("generated/up_conv_t8_o16.wgsl", true, 8, 16),
    conv!("generated/up_conv_t16_o16.wgsl", true, 16, 16),
    conv!("generated/keep_conv_t8_o32.wgsl", false, 8, 32),
    conv!("generated/keep_conv_t16_o32.wgsl", false, 16, 32),
    conv!("generated/up_conv_t4_o32.wgsl", true, 4, 32),
    conv!("generated/up_conv_t8_o32.wgsl", true, 8, 32),
    conv!("generated/up_conv_t16_o32.wgsl", true, 16, 32),
];

/// Blur (scaler) + data demod + bias + leaky ReLU.
pub const DEMOD: Shader = shader!("demod.wgsl");
/// To-motion layer with the upsampled, unpooled skip.
pub const TO_MOTION: Shader = shader!("to_motion.wgsl");

/// The encoder's plain skeletal conv (keep, from-motion, blur + stride-2 down conv, 1×1 skip; fused epilogue).
pub const SKEL_CONV: Shader = shader!("skel_conv.wgsl");

/// The discriminator's minibatch-stddev channel (one workgroup per group member, fixed-order reduction).
pub const MINIBATCH_STDDEV: Shader = shader!("minibatch_stddev.wgsl");

/// Every shader, in registry order.
pub const ALL: &[Shader] = &[
    LINEAR,
    SKEL_CONV,
    MINIBATCH_STDDEV,
    COMPOSE,
    STYLES,
    DEMOD,
    TO_MOTION,
    CONV[0].shader,
    CONV[1].shader,
    CONV[2].shader,
    CONV[3].shader,
    CONV[4].shader,
    CONV[5].shader,
    CONV[6].shader,
    CONV[7].shader,
    CONV[8].shader,
    CONV[9].shader,
    CONV[10].shader,
    CONV[11].shader,
    CONV[12].shader,
    CONV[13].shader,
    CONV[14].shader,
    CONV[15].shader,
    CONV[16].shader,
    CONV[17].shader,
    CONV[18].shader,
    CONV[19].shader,
    CONV[20].shader,
];
