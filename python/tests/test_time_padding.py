"""The issue-9 time-padding ablation option of the trainer's generator (`nets.Generator(time_padding=...)`): with
"replicate", a keep conv, an up conv (transposed conv + blur) and the to-motion skip upsampling map a signal that is
constant in time to one that is constant in time, edge frames included (the zero padding of the official code
does not: its edge frames see zeros); the interior frames equal the zero-padded ones; such a G cannot be exported."""
import numpy as np
import pytest
import torch

from modi_py import hierarchy as H
from modi_py import nets


def _levels():
    names, parents = H.BANDAI_NAMES, H.BANDAI_PARENTS
    return H.build_hierarchy(parents, [names.index("Foot_L"), names.index("Foot_R")])


@pytest.mark.parametrize("kind", ["keep", "up"])
def test_replicate_padding_keeps_a_constant_signal_constant(kind):
    torch.manual_seed(0)
    lv = _levels()
    conv = nets._keep_conv(6, 5, 3, lv[2].neighbours) if kind == "keep" else nets._up_conv(6, 5, lv[2])
    j_in = lv[2].entities if kind == "keep" else lv[1].entities
    x = torch.randn(2, j_in, 6, 1).expand(2, j_in, 6, 8).contiguous()  # constant over 8 frames
    zero = conv(x)
    conv.time_padding = "replicate"
    rep = conv(x)
    spread_rep = (rep - rep[..., :1]).abs().max().item()
    spread_zero = (zero - zero[..., :1]).abs().max().item()
    interior = (rep[..., 2:-2] - zero[..., 2:-2]).abs().max().item()
    print(f"{kind}: replicate spread over time {spread_rep:.1e}, zeros {spread_zero:.2f}, interior difference {interior:.1e}")
    assert spread_rep < 1e-5 and spread_zero > 1e-2 and interior < 1e-5


def test_generator_option_reaches_every_conv_and_the_skip_and_refuses_export():
    lv = _levels()
    G = nets.Generator(lv, [8, 4, 4, 4, 4], [4, 8, 16, 32, 64], latent=16, n_mlp=2, time_padding="replicate")
    convs = [m for m in G.modules() if isinstance(m, nets.EdgeConv)]
    assert convs and all(m.time_padding == "replicate" for m in convs)
    assert all(m.time_padding == "zeros" for m in nets.Discriminator(lv, [8, 4, 4, 4, 4], [4, 8, 16, 32, 64]).modules()
               if isinstance(m, nets.EdgeConv))
    layer = G.layers["to_motion_2"]
    skip = torch.randn(1, lv[1].entities, 4, 1).expand(1, lv[1].entities, 4, 8).contiguous()
    x = torch.randn(1, lv[2].entities, 4, 16)
    w = torch.randn(1, 16)
    with_skip = layer(x, w, skip) - layer(x, w, None)  # the upsampled, unpooled skip alone
    assert (with_skip - with_skip[..., :1]).abs().max().item() < 1e-5
    with pytest.raises(ValueError, match="time_padding"):
        nets.Generator(lv, [8, 4, 4, 4, 4], [4, 8, 16, 32, 64], latent=16, n_mlp=2, time_padding="reflect")
    from modi_py.train import export_generator
    ck = {"config": {"time_padding": "replicate"}, "data": {}}
    with pytest.raises(SystemExit, match="cannot be exported"):
        export_generator(ck)
    assert np.isfinite(G.synthesis(torch.randn(1, G.n_latent, 16)).detach().numpy()).all()
