import pytest
import torch

from minidreamer.blocks import nn
from minidreamer.blocks.nn import MLP, ConvDecoder, ConvEncoder, check_image_size, one_hot_features


@pytest.mark.parametrize("size,layers", [(8, 1), (16, 2), (32, 3), (64, 4), (128, 5)])
def test_layers_down_to_4x4(size, layers):
    assert check_image_size(size) == layers


@pytest.mark.parametrize("size", [16, 32, 64])
@pytest.mark.parametrize("channels", [1, 3])
def test_encoder_decoder_shapes(size, channels):
    enc = ConvEncoder(channels, size, depth=8)
    dec = ConvDecoder(enc.out_size, channels, size, depth=8)
    x = torch.rand(2, 5, channels, size, size)  # (B, T, C, H, W)
    e = enc(x)
    assert e.shape == (2, 5, 8 * 2 ** (check_image_size(size) - 1) * 16)
    y = dec(e)
    assert y.shape == x.shape
    y.pow(2).mean().backward()  # gradients reach the first conv
    assert enc.net[0].weight.grad.abs().sum() > 0


def test_without_conv_norm_the_layers_have_biases_and_no_channel_norm():
    from minidreamer.blocks.nn import ChannelNorm

    for norm in (True, False):
        enc = ConvEncoder(3, 32, depth=4, norm=norm)
        dec = ConvDecoder(enc.out_size, 3, 32, depth=4, norm=norm)
        norms = [m for m in [*enc.modules(), *dec.modules()] if isinstance(m, ChannelNorm)]
        assert len(norms) == (5 if norm else 0)  # 3 encoder layers, 2 of the decoder's 3
        assert (enc.net[0].bias is None) == norm
        x = torch.rand(2, 3, 32, 32)
        assert dec(enc(x)).shape == x.shape


@pytest.mark.parametrize("bad", [0, 4, 50, 48, 512, 32.0, "32"])
def test_bad_sizes_name_the_size_and_the_fix(bad):
    with pytest.raises(ValueError, match=rf"image size {bad!r}.*power of two.*ResizeObservation"):
        ConvEncoder(1, bad)


def test_encoder_rejects_wrong_image_shape():
    enc = ConvEncoder(1, 32, depth=4)
    with pytest.raises(ValueError, match=r"\(1, 32, 32\).*\(2, 3, 32, 32\)"):
        enc(torch.zeros(2, 3, 32, 32))


def test_mlp_layernorm_silu_and_head():
    mlp = MLP(7, 3, hidden=16, layers=2)
    kinds = [type(m).__name__ for m in mlp.net]
    assert kinds == ["FeatureLinear", "LayerNorm", "SiLU", "Linear", "LayerNorm", "SiLU", "Linear"]
    assert isinstance(mlp.net[0], torch.nn.Linear)  # a Linear that also reads OneHotFeatures
    assert mlp(torch.zeros(4, 6, 7)).shape == (4, 6, 3)
    features = MLP(7, None, hidden=16, layers=1)
    assert features.out_size == 16 and features(torch.zeros(2, 7)).shape == (2, 16)


def test_decoder_can_fit_a_single_image():
    # A behavioural check: the decoder can represent an image with a sharp dot (a few pixels).
    torch.manual_seed(0)
    target = torch.zeros(1, 1, 16, 16)
    target[..., 5:7, 9:11] = 1.0
    dec = ConvDecoder(4, 1, 16, depth=8)
    opt = torch.optim.Adam(dec.parameters(), lr=3e-3)
    z = torch.ones(1, 4)
    for _ in range(300):
        loss = (dec(z) - target).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 1e-3


def test_an_mlp_reads_one_hot_features_as_it_reads_the_features_tensor():
    torch.manual_seed(0)
    mlp = MLP(16 + 4 * 8, 5, hidden=32, layers=2)
    deter = torch.randn(3, 7, 16)
    stoch = torch.nn.functional.one_hot(torch.randint(0, 8, (3, 7, 4)), 8).float()  # (..., S, V)
    dense = mlp(torch.cat([deter, stoch.flatten(-2)], -1))
    lookup = mlp(one_hot_features(deter, stoch))
    assert torch.allclose(dense, lookup, atol=1e-5)
    grads = []
    for out in (dense, lookup):
        mlp.zero_grad()
        out.square().sum().backward(retain_graph=True)
        grads.append([p.grad.clone() for p in mlp.parameters()])
    for a, b in zip(*grads):
        assert torch.allclose(a, b, atol=1e-4)


@pytest.mark.parametrize("channels_in, channels_out, side", [(8, 1, 16), (4, 3, 8)])
def test_subpixel_layer_is_the_transposed_conv_it_replaces(channels_in, channels_out, side):
    torch.manual_seed(0)
    fast = nn.SubpixelConvTranspose2d(channels_in, channels_out)
    plain = torch.nn.ConvTranspose2d(channels_in, channels_out, 4, stride=2, padding=1)
    plain.load_state_dict(fast.state_dict())  # the same parameters under the same names
    x = torch.randn(5, channels_in, side, side, requires_grad=True)
    g = torch.randn(5, channels_out, 2 * side, 2 * side)
    outs, grads = [], []
    for layer in (fast, plain):
        x.grad = None
        layer.zero_grad()
        y = layer(x)
        y.backward(g)
        outs.append(y.detach())
        grads.append([x.grad.clone(), layer.weight.grad.clone(), layer.bias.grad.clone()])
    assert outs[0].shape == (5, channels_out, 2 * side, 2 * side)
    torch.testing.assert_close(outs[0], outs[1], atol=1e-5, rtol=1e-5)
    for a, b in zip(*grads):
        torch.testing.assert_close(a, b, atol=1e-4, rtol=1e-4)


def test_lookup_sum_equals_embedding_bag_in_outputs_and_gradients():
    import torch.nn.functional as F
    torch.manual_seed(0)
    S, V, M, out = 3, 4, 50, 6
    columns = torch.randint(0, V, (M, S)) + V * torch.arange(S)
    table = torch.randn(S * V, out, requires_grad=True)
    grad = torch.randn(M, out)
    ref_out = F.embedding_bag(columns, table, mode="sum")
    (ref_grad,) = torch.autograd.grad(ref_out, table, grad)
    fast_out = nn.LookupSum.apply(columns, table)
    (fast_grad,) = torch.autograd.grad(fast_out, table, grad)
    assert torch.equal(fast_out, ref_out)
    assert torch.allclose(fast_grad, ref_grad, atol=1e-6)
    # a bf16 gradient (autocast's) is summed in float32 into the float32 table
    (bf16_grad,) = torch.autograd.grad(nn.LookupSum.apply(columns, table), table,
                                       grad.bfloat16())
    assert bf16_grad.dtype == torch.float32
    assert torch.allclose(bf16_grad, ref_grad, atol=0.05)


def test_one_hot_features_classes_are_the_argmax():
    torch.manual_seed(0)
    k = torch.randint(0, 5, (7, 3, 4))
    stoch = torch.nn.functional.one_hot(k, 5).float()  # (7, 3, S=4, V=5)
    feat = one_hot_features(torch.randn(7, 3, 2), stoch, torch.bfloat16)
    assert torch.equal(feat.columns, stoch.argmax(-1) + 5 * torch.arange(4))
    assert feat.dense.dtype == torch.bfloat16
