"""Shared network blocks: an MLP and a convolutional encoder / decoder pair for square images.

Every model in the walkthrough is built from these three pieces:

* ``MLP``: ``Linear -> LayerNorm -> SiLU`` per hidden layer, then a linear head. DreamerV3 uses this
  block for every head (reward, continue, actor, critic) [DV3 Sec. "Implementation"].
* ``ConvEncoder``: stride-2 convolutions of kernel 4, the channel count doubling at each layer,
  until the image is 4x4; then flatten. Each conv is followed by a channel LayerNorm and SiLU.
* ``ConvDecoder``: the mirror image, a linear layer to a 4x4 feature map and transposed
  convolutions back to full size.

Because each layer halves the side exactly, the image side must be a power of two: 16 -> 2 layers,
32 -> 3, 64 -> 4 (the size DreamerV3 and World Models use).

Shapes: leading dimensions pass through, so the encoder maps ``(B, T, C, H, W) -> (B, T, E)`` and
the decoder ``(B, T, F) -> (B, T, C, H, W)`` without the caller reshaping.

References:
    [DV3] Hafner et al., "Mastering Diverse Domains through World Models", arXiv:2301.04104v1.
    [WM] Ha & Schmidhuber, "World Models", arXiv:1803.10122 (the conv VAE, kernel 4 stride 2).

Introduced in: notebooks/00_start_here.ipynb
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

MIN_SIZE, MAX_SIZE = 8, 256


def check_image_size(size: int) -> int:
    """The number of stride-2 layers that bring a ``size``-square image down to 4x4.

    Raises a ValueError naming the size, the allowed ones, and how to resize, for anything that
    is not a power of two between 8 and 256.

    Introduced in: notebooks/00_start_here.ipynb
    """
    ok = isinstance(size, int) and MIN_SIZE <= size <= MAX_SIZE and size & (size - 1) == 0
    if not ok:
        allowed = ", ".join(str(2**k) for k in range(3, 9))
        raise ValueError(
            f"image size {size!r} is not supported: the conv encoder halves the side down to 4x4, "
            f"so it needs a power of two ({allowed}). Resize the observations first, e.g. "
            f"make_env(env_id, size=64) or gymnasium.wrappers.ResizeObservation(env, (64, 64))."
        )
    return size.bit_length() - 3  # log2(size / 4)


class OneHotFeatures(NamedTuple):
    """Model features ``cat(h, flatten(z))`` of a one-hot latent z, kept as h and z's classes.

    ``columns[..., s] = s * V + k_s``: the column of ``flatten(z)`` that holds variable s's 1.
    An ``MLP`` reads it like the features tensor; its first layer then looks the columns up
    (``FeatureLinear``). Only for a z that is exactly one-hot and needs no gradient.

    Introduced in: notebooks/03_dreamer.ipynb
    """

    dense: torch.Tensor  # (..., D): h
    columns: torch.Tensor  # (..., S) long


def one_hot_features(deter: torch.Tensor, stoch: torch.Tensor,
                     dtype: torch.dtype | None = None) -> OneHotFeatures:
    """``OneHotFeatures`` of a state's ``deter (..., D)`` and one-hot ``stoch (..., S, V)``.

    ``dtype``: h converted once here (e.g. to bf16 under autocast) rather than by every head
    that reads it (five per actor-critic update).

    Introduced in: notebooks/03_dreamer.ipynb
    """
    deter = deter if dtype is None else deter.to(dtype)
    S, V = stoch.shape[-2:]
    offsets = V * torch.arange(S, device=stoch.device)  # (S,)
    # k_s = z_s . (0, 1, ..., V-1): exact for a one-hot z, and a matrix-vector product instead of
    # argmax, which took 9x as long (1024 x 16 imagined states of 32 x 32 latents: 18 vs 2 ms)
    classes = stoch.float() @ torch.arange(V, dtype=torch.float32, device=stoch.device)  # (..., S)
    return OneHotFeatures(deter, classes.long() + offsets)


class LookupSum(torch.autograd.Function):
    """``out[m] = sum_s table[columns[m, s]]`` (``embedding_bag(mode="sum")``), whose backward
    adds each output's gradient into the S rows it read, one ``index_add_`` per variable s.

    The same numbers as ``embedding_bag``'s own backward, in float32 whatever the gradient
    arrives in, and 2.3x faster on the CPU (1024 x 16 imagined states, 32 x 32 latents, 256
    units: 25 vs 58 ms for forward and backward). Tested against ``embedding_bag``.

    Shapes: columns ``(M, S)`` long, table ``(R, out)`` -> ``(M, out)``.

    Introduced in: notebooks/03_dreamer.ipynb
    """

    @staticmethod
    def forward(ctx, columns: torch.Tensor, table: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(columns)
        ctx.table_shape = table.shape
        return F.embedding_bag(columns, table, mode="sum")

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        (columns,) = ctx.saved_tensors
        grad = grad.float()
        grad_table = grad.new_zeros(ctx.table_shape)  # (R, out)
        for column in columns.unbind(1):  # S x (M,): variable s adds its M rows in
            grad_table.index_add_(0, column, grad)
        return None, grad_table


class FeatureLinear(nn.Linear):
    """A Linear layer that also reads ``OneHotFeatures``, as a table lookup.

        W [h, z] = W_h h + W_z z = W_h h + sum_s W_z[:, s V + k_s]      (z one-hot)

    With DreamerV3's 32 x 32 latents this turns a product with 1024 columns into 32 added
    columns: the actor-critic's heads read 1024 x 16 imagined states five times per update.

    Introduced in: notebooks/03_dreamer.ipynb
    """

    def forward(self, x):
        if not isinstance(x, OneHotFeatures):
            return super().forward(x)
        D, S = x.dense.shape[-1], x.columns.shape[-1]
        out = x.dense @ self.weight[:, :D].T  # (..., D) -> (..., out)
        # (S*V, out): one row per column of flatten(z); contiguous, or embedding_bag is 25x slower
        table = self.weight[:, D:].T.contiguous()
        picked = LookupSum.apply(x.columns.reshape(-1, S), table)  # (M, out)
        out = out + picked.reshape(out.shape).to(out.dtype)  # in out's dtype (bf16 under autocast)
        return out if self.bias is None else out + self.bias.to(out.dtype)


class MLP(nn.Module):
    """``layers`` hidden layers of ``Linear -> LayerNorm -> SiLU``, then a linear head.

    With ``out_size=None`` there is no head: the module returns the last hidden features. The
    input may also be ``OneHotFeatures`` (see ``FeatureLinear``).

    Shapes: ``(..., in_size) -> (..., out_size)``.

    Introduced in: notebooks/00_start_here.ipynb
    """

    def __init__(self, in_size: int, out_size: int | None, hidden: int = 256, layers: int = 2):
        super().__init__()
        blocks, width = [], in_size
        for _ in range(layers):
            linear = FeatureLinear if not blocks else nn.Linear  # the first reads OneHotFeatures
            blocks += [linear(width, hidden, bias=False), nn.LayerNorm(hidden), nn.SiLU()]
            width = hidden
        if out_size is not None:
            blocks.append((FeatureLinear if not blocks else nn.Linear)(width, out_size))
            width = out_size
        self.net = nn.Sequential(*blocks)
        self.out_size = width

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class ChannelNorm(nn.LayerNorm):
    """LayerNorm over the channels of a ``(N, C, H, W)`` map, each pixel normalised on its own.

    This is how DreamerV3 normalises its conv layers (LayerNorm on the channel axis).

    Introduced in: notebooks/00_start_here.ipynb
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x.permute(0, 2, 3, 1)  # (N, C, H, W) -> (N, H, W, C)
        return super().forward(x).permute(0, 3, 1, 2)  # (N, H, W, C) -> (N, C, H, W)


class ConvEncoder(nn.Module):
    """Images to feature vectors: stride-2 convs of kernel 4 down to 4x4, then flatten.

    Channels go ``depth, 2*depth, 4*depth, ...``; the output size is ``out_size``. ``norm``:
    each conv followed by a ``ChannelNorm`` [DV3], or by nothing (the conv then has a bias).

    Shapes: ``(..., C, H, W) float -> (..., E)`` with ``E = depth * 2**(layers-1) * 16``.

    Introduced in: notebooks/00_start_here.ipynb
    """

    def __init__(self, channels: int, size: int, depth: int = 32, norm: bool = True):
        super().__init__()
        layers = check_image_size(size)
        blocks, width = [], channels
        for i in range(layers):
            out = depth * 2**i
            blocks += [nn.Conv2d(width, out, 4, stride=2, padding=1, bias=not norm),
                       ChannelNorm(out) if norm else nn.Identity(), nn.SiLU()]
            width = out
        self.net = nn.Sequential(*blocks, nn.Flatten())
        self.in_shape = (channels, size, size)
        self.out_size = width * 4 * 4

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        lead = x.shape[:-3]
        if tuple(x.shape[-3:]) != self.in_shape:
            raise ValueError(f"ConvEncoder expects images of shape (..., {self.in_shape}), "
                             f"got {tuple(x.shape)}")
        x = x.reshape(-1, *self.in_shape)  # (..., C, H, W) -> (N, C, H, W)
        return self.net(x).reshape(*lead, self.out_size)  # (N, E) -> (..., E)


# The kernel tap of a stride-2, kernel-4, padding-1 transposed conv that output phase a (the row
# 2m + a) takes from input row m + d - 1, d = 0, 1, 2, in a kernel zero-padded by one on each side.
_PHASE_TAPS = torch.tensor([[4, 2, 0], [5, 3, 1]])  # (phase a, offset d) -> padded kernel index


class SubpixelConvTranspose2d(nn.ConvTranspose2d):
    """``ConvTranspose2d(kernel 4, stride 2, padding 1)`` computed as a 3x3 conv + pixel shuffle.

    Each output pixel ``(2m + a, 2n + b)`` of the transposed conv reads a 2x2 patch of inputs
    around ``(m, n)`` through its own four kernel taps. So the same map is one ordinary conv of
    kernel 3 with ``4 * C_out`` outputs, one per phase ``(a, b)``, whose results are interleaved
    by ``pixel_shuffle`` ("sub-pixel convolution", Shi et al. 2016, arXiv:1609.05158). Same
    parameters, same numbers (to float rounding). It is here for speed only: on CPU, PyTorch's
    transposed conv with one output channel is slow (notebook 03's decoder: the 8 -> 1 layer at
    32x32 took 14.7 ms forward and backward, this 6.7 ms). For many output channels the
    transposed conv is faster, so the decoder uses this for its last layer only.

    Introduced in: notebooks/03_dreamer.ipynb
    """

    def __init__(self, in_channels: int, out_channels: int, bias: bool = True):
        super().__init__(in_channels, out_channels, 4, stride=2, padding=1, bias=bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        taps = _PHASE_TAPS.to(x.device)
        w = F.pad(self.weight, (1, 1, 1, 1))  # (C_in, C_out, 6, 6)
        w = w[:, :, taps][..., taps]  # (C_in, C_out, a, dy, b, dx)
        w = w.permute(1, 2, 4, 0, 3, 5).reshape(-1, self.in_channels, 3, 3)  # (C_out*4, C_in, 3, 3)
        bias = None if self.bias is None else self.bias.repeat_interleave(4)
        return F.pixel_shuffle(F.conv2d(x, w, bias, padding=1), 2)  # (N, C_out, 2H, 2W)


class ConvDecoder(nn.Module):
    """Feature vectors to images: a linear layer to a 4x4 map, then stride-2 transposed convs.

    The last layer has no norm or activation: it outputs the mean image (the loss is an MSE).
    ``norm``: the other layers followed by a ``ChannelNorm`` [DV3], or by nothing (with a bias).

    Shapes: ``(..., F) -> (..., C, H, W)``.

    Introduced in: notebooks/00_start_here.ipynb
    """

    def __init__(self, in_size: int, channels: int, size: int, depth: int = 32,
                 norm: bool = True):
        super().__init__()
        layers = check_image_size(size)
        width = depth * 2 ** (layers - 1)
        self.linear = nn.Linear(in_size, width * 4 * 4)
        blocks = []
        for i in reversed(range(layers)):
            last = i == 0
            out = channels if last else depth * 2 ** (i - 1)
            if last:  # the same layer as the others, computed faster (see its docstring)
                blocks.append(SubpixelConvTranspose2d(width, out))
            else:
                blocks.append(nn.ConvTranspose2d(width, out, 4, stride=2, padding=1,
                                                 bias=not norm))
            if not last:
                blocks += [ChannelNorm(out) if norm else nn.Identity(), nn.SiLU()]
            width = out
        self.net = nn.Sequential(*blocks)
        self.start = depth * 2 ** (layers - 1)
        self.out_shape = (channels, size, size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        lead = x.shape[:-1]
        x = self.linear(x.reshape(-1, x.shape[-1]))  # (N, F) -> (N, 16 * C0)
        x = x.reshape(-1, self.start, 4, 4)  # (N, 16 * C0) -> (N, C0, 4, 4)
        return self.net(x).reshape(*lead, *self.out_shape)  # (N, C, H, W) -> (..., C, H, W)
