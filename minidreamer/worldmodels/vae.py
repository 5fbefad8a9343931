"""V, the vision model of World Models: a convolutional variational autoencoder.

V squeezes each 64x64 frame into a small latent vector z (Z numbers) that the memory model M then
learns to predict. It is trained alone, on frames from random play, to reconstruct its input
[WM Sec. 2.1]:

    encoder   x -> (mu, log sigma^2)          four stride-2 convs, then two linear heads
    sample    z = mu + sigma * eps,  eps ~ N(0, I)        (the reparameterisation trick)
    decoder   z -> x_hat                       a linear layer, then four transposed convs

    loss = ||x - x_hat||^2  +  max(KL[q(z|x) || N(0, I)],  kl_tolerance * Z)

The squared error is summed over pixels (values in [0, 1]) and the KL over the Z dimensions, as in
the paper's code. The ``max`` is the paper's "KL tolerance", a form of free bits: once the KL falls
below ``kl_tolerance`` nats per dimension it stops being pushed down, so V keeps detail in z
rather than trading it for a perfect prior match.

Unlike the DreamerV3 blocks in ``nn.py`` (LayerNorm, SiLU, any power-of-two size), this is the
paper's own network, ReLU and no normalisation, and it only takes 64x64 frames.

References:
    [WM] Ha & Schmidhuber, "World Models", 2018, arXiv:1803.10122 (Appendix A.1: the VAE).
    [VAE] Kingma & Welling, "Auto-Encoding Variational Bayes", 2013, arXiv:1312.6114.

Introduced in: notebooks/01_world_models.ipynb
"""

from __future__ import annotations

import dataclasses

import torch
from torch import nn

SIZE = 64  # the only frame side this network takes [WM A.1]


@dataclasses.dataclass(frozen=True)
class VAEConfig:
    """V's sizes and optimiser settings.

    Introduced in: notebooks/01_world_models.ipynb
    """

    z_size: int = 64  # Z; [WM] uses 64 for Doom, 32 for CarRacing
    depth: int = 32  # channels of the first conv, doubling per layer; [WM] 32
    kl_tolerance: float = 0.5  # free nats per dimension; [WM] 0.5
    lr: float = 1e-4  # Adam; [WM code] 1e-4
    batch_size: int = 100  # frames per update; [WM code] 100

    def __post_init__(self):
        for name in ("z_size", "depth", "batch_size"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"VAEConfig.{name} must be a positive int, got {value!r}")


class VAE(nn.Module):
    """The [WM] conv VAE for ``(C, 64, 64)`` frames.

    Shapes: ``encode (..., C, 64, 64) uint8 or float -> mu, logvar (..., Z)``;
    ``decode (..., Z) -> (..., C, 64, 64)`` in [0, 1].

    Introduced in: notebooks/01_world_models.ipynb
    """

    def __init__(self, config: VAEConfig, channels: int = 3):
        super().__init__()
        self.config, self.channels = config, channels
        d = config.depth
        # [WM A.1] encoder: conv 4x4 stride 2, ReLU: 64 -> 31 -> 14 -> 6 -> 2 (no padding)
        self.encoder = nn.Sequential(
            nn.Conv2d(channels, d, 4, 2), nn.ReLU(), nn.Conv2d(d, 2 * d, 4, 2), nn.ReLU(),
            nn.Conv2d(2 * d, 4 * d, 4, 2), nn.ReLU(), nn.Conv2d(4 * d, 8 * d, 4, 2), nn.ReLU(),
            nn.Flatten())
        flat = 8 * d * 2 * 2
        self.mu = nn.Linear(flat, config.z_size)
        self.logvar = nn.Linear(flat, config.z_size)
        # [WM A.1] decoder: z -> 1x1x(32d) -> deconv 5, 5, 6, 6 stride 2: 1 -> 5 -> 13 -> 30 -> 64
        self.project = nn.Linear(config.z_size, 32 * d)
        self.decoder = nn.Sequential(
            nn.ConvTranspose2d(32 * d, 4 * d, 5, 2), nn.ReLU(),
            nn.ConvTranspose2d(4 * d, 2 * d, 5, 2), nn.ReLU(),
            nn.ConvTranspose2d(2 * d, d, 6, 2), nn.ReLU(),
            nn.ConvTranspose2d(d, channels, 6, 2), nn.Sigmoid())

    def _check(self, x: torch.Tensor):
        if x.shape[-3:] != (self.channels, SIZE, SIZE):
            raise ValueError(f"the World Models VAE takes frames of shape "
                             f"({self.channels}, {SIZE}, {SIZE}), got {tuple(x.shape[-3:])}; "
                             f"make the env with make_env(env_id, size={SIZE}, grey=False)")

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(mu, logvar)`` of q(z | x); uint8 frames are scaled to [0, 1] here."""
        self._check(x)
        lead = x.shape[:-3]
        x = x.reshape(-1, *x.shape[-3:])  # (..., C, 64, 64) -> (N, C, 64, 64)
        if x.dtype == torch.uint8:
            x = x.float() / 255.0
        h = self.encoder(x)  # (N, 8d*2*2)
        # NOTE(precision): mu and log sigma^2 in float32 (bf16 under autocast otherwise): the KL
        # and the sample z are computed from them
        return (self.mu(h).float().reshape(*lead, -1),
                self.logvar(h).float().reshape(*lead, -1))

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """Mean frame in [0, 1] for each latent."""
        lead = z.shape[:-1]
        h = self.project(z.reshape(-1, z.shape[-1]))  # (N, Z) -> (N, 32d)
        x = self.decoder(h[:, :, None, None])  # (N, 32d, 1, 1) -> (N, C, 64, 64)
        return x.float().reshape(*lead, *x.shape[1:])  # float32: the squared error sums 12k pixels


def sample_latent(mu: torch.Tensor, logvar: torch.Tensor,
                  generator: torch.Generator | None = None) -> torch.Tensor:
    """The reparameterisation trick: ``z = mu + exp(logvar / 2) * eps``.

    Introduced in: notebooks/01_world_models.ipynb
    """
    eps = torch.randn(mu.shape, generator=generator, device=mu.device, dtype=mu.dtype)
    return mu + torch.exp(0.5 * logvar) * eps


def gaussian_kl(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """KL[N(mu, sigma^2) || N(0, 1)] summed over the last dimension.

    Shapes: ``(..., Z) -> (...)``.

    Introduced in: notebooks/01_world_models.ipynb
    """
    # [VAE App. B] KL = -1/2 sum(1 + log sigma^2 - mu^2 - sigma^2)
    return -0.5 * (1 + logvar - mu.pow(2) - logvar.exp()).sum(-1)


@dataclasses.dataclass
class VAELoss:
    """The loss and its two terms, each a mean over the batch.

    Introduced in: notebooks/01_world_models.ipynb
    """

    loss: torch.Tensor
    recon: torch.Tensor  # summed squared error per frame
    kl: torch.Tensor  # KL per frame, before the tolerance floor


def vae_loss(model: VAE, frames: torch.Tensor) -> VAELoss:
    """[WM] loss of a batch of frames: squared error plus the KL floored at the tolerance.

    Shapes: ``frames (N, C, 64, 64)`` uint8.

    Introduced in: notebooks/01_world_models.ipynb
    """
    x = frames.float() / 255.0 if frames.dtype == torch.uint8 else frames
    mu, logvar = model.encode(x)
    x_hat = model.decode(sample_latent(mu, logvar))
    recon = (x - x_hat).pow(2).sum((-3, -2, -1))  # (N,)
    kl = gaussian_kl(mu, logvar)  # (N,)
    # [WM code] loss = E[recon] + E[max(KL, kl_tolerance * Z)]
    floor = model.config.kl_tolerance * model.config.z_size
    loss = recon.mean() + torch.clamp(kl, min=floor).mean()
    return VAELoss(loss, recon.mean().detach(), kl.mean().detach())
