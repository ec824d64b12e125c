//! The shader registry: every WGSL file of the repository's top-level `shaders/` folder, embedded at compile time.
//! A CPU-only test validates each with naga and checks that the files on disk and this list agree.

/// One compute shader: its file name in `shaders/`, its WGSL source, and its entry point.
#[derive(Clone, Copy, Debug)]
pub struct Shader {
    pub file: &'static str,
    pub source: &'static str,
    pub entry: &'static str,
}

macro_rules! shader {
    ($file:literal) => {
        Shader { file: $file, source: include_str!(concat!("../../../shaders/", $file)), entry: "main" }
    };
}

/// Mapping network layer (EqualLinear with optional PixelNorm and leaky ReLU).
pub const LINEAR: Shader = shader!("linear.wgsl");
/// W+ composition: style mixing and truncation.
pub const COMPOSE: Shader = shader!("compose.wgsl");
/// The styles of all layers at once.
pub const STYLES: Shader = shader!("styles.wgsl");
/// Keep conv (U = 3), pre-demod.
pub const KEEP_CONV: Shader = shader!("keep_conv.wgsl");
/// Convolutional scaler: per-tap products of the transposed conv.
pub const UP_CONV: Shader = shader!("up_conv.wgsl");
/// Blur (scaler) + data demod + bias + leaky ReLU.
pub const DEMOD: Shader = shader!("demod.wgsl");
/// To-motion layer with the upsampled, unpooled skip.
pub const TO_MOTION: Shader = shader!("to_motion.wgsl");

/// Every shader, in registry order.
pub const ALL: &[Shader] = &[LINEAR, COMPOSE, STYLES, KEEP_CONV, UP_CONV, DEMOD, TO_MOTION];
