//! The discriminator's minibatch stddev (`shaders/minibatch_stddev.wgsl`; CPU twin
//! `modi_core::cpu::minibatch_stddev`): h `(B, C, J, T)` → `(B, C + 1, J, T)`, the extra channel holding the mean
//! biased standard deviation over the sample's group (MODEL_FORMAT.md §7).

use crate::GpuGenerator;
use crate::buffers::params_buffer;
use crate::kernels::{Dispatch, Kernel};
use crate::params::StddevParams;

/// The stddev channel of `batch` samples of `n = C·J·T` floats (`plane = J·T`) in groups of `group` (B a multiple
/// of it), from `h` into `y`. Returns the dispatch and its parameter block.
pub(crate) fn dispatch(
    g: &GpuGenerator,
    batch: usize,
    group: usize,
    n: usize,
    plane: usize,
    h: &wgpu::Buffer,
    y: &wgpu::Buffer,
) -> (Dispatch, wgpu::Buffer) {
    let members = batch / group;
    let params =
        StddevParams { batch: batch as u32, members: members as u32, group: group as u32, n: n as u32, plane: plane as u32, ..Default::default() };
    let pb = params_buffer(&g.device, "minibatch_stddev", &params);
    let d = Dispatch {
        label: format!("minibatch_stddev (G = {group})"),
        kernel: Kernel::MinibatchStddev,
        bind: g.bind(Kernel::MinibatchStddev, &[&pb, h, y]),
        groups: (members as u32, 1),
    };
    (d, pb)
}
