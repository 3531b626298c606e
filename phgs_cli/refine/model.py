"""Refiner networks: the image encoder ``phi`` and the per-Gaussian update MLP ``f_theta``.

Per-Gaussian parameters are normalised so one model serves every scene scale: positions in
the source camera frame divided by the scene scale ``s`` (median camera depth), log-scales
minus ``log s``, unit quaternions, the opacity logit and SH DC. Higher SH bands are not
refined; they pass through unchanged.
"""

from __future__ import annotations

import torch
from torch import nn

from phgs_cli.refine.config import (  # noqa: F401 - re-exported: the model's shapes
    DC,
    OPA,
    PARAM_DIM,
    POS,
    ROT,
    SCL,
    STEP_BOUNDS,
    RefinerConfig,
)


class Encoder(nn.Module):
    """VGG-16 up to ``relu1_2``: two 3x3 convolutions to 64 channels with ReLUs.

    Input [B, 3, H, W] in [0, 1]; ImageNet mean/std normalisation as VGG expects, so real
    VGG-16 conv1 weights can be loaded (:meth:`load_vgg_conv1`).
    """

    MEAN = (0.485, 0.456, 0.406)
    STD = (0.229, 0.224, 0.225)

    def __init__(self, channels: int = 64):
        super().__init__()
        self.conv1 = nn.Conv2d(3, channels, 3, padding=1)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1)
        self.register_buffer("mean", torch.tensor(self.MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(self.STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, img: torch.Tensor) -> torch.Tensor:
        x = (img - self.mean) / self.std
        return torch.relu(self.conv2(torch.relu(self.conv1(x))))

    def load_vgg_conv1(self, state: dict[str, torch.Tensor]) -> None:
        """Load torchvision VGG-16 ``features.0`` and ``features.2`` weights and biases."""
        mapping = {
            "conv1.weight": "features.0.weight", "conv1.bias": "features.0.bias",
            "conv2.weight": "features.2.weight", "conv2.bias": "features.2.bias",
        }  # fmt: skip
        missing = [v for v in mapping.values() if v not in state]
        if missing:
            raise KeyError(f"VGG-16 weights lack {', '.join(missing)}")
        self.load_state_dict({k: state[v] for k, v in mapping.items()}, strict=True)


class UpdateMLP(nn.Module):
    """``f_theta``: [local, mean(local)] -> (dG, dZ), two layers, per Gaussian."""

    def __init__(self, cfg: RefinerConfig):
        super().__init__()
        self.fc1 = nn.Linear(2 * cfg.local_dim, cfg.hidden)
        self.fc2 = nn.Linear(cfg.hidden, PARAM_DIM + cfg.feat_dim)
        # Start as the identity update, so an untrained refiner changes nothing.
        nn.init.zeros_(self.fc2.weight)
        nn.init.zeros_(self.fc2.bias)

    def forward(self, local: torch.Tensor, ctx: torch.Tensor | None = None) -> torch.Tensor:
        """[M, D] local features (and the [1, D] mean over all Gaussians, default: of
        ``local``) -> [M, 14 + F] raw updates."""
        # fc1([local, ctx]) with ctx the same row for every Gaussian: its half of the product
        # is one vector, folded into the bias (same function, 40% fewer multiply-adds).
        d = local.shape[1]
        w = self.fc1.weight
        if ctx is None:
            ctx = local.mean(dim=0, keepdim=True)
        bias = self.fc1.bias + ctx @ w[:, d:].T
        return self.fc2(torch.relu(torch.addmm(bias, local, w[:, :d].T)))


class RefinerModel(nn.Module):
    """Encoder + update MLP with the fixed per-step bounds."""

    def __init__(self, cfg: RefinerConfig | None = None):
        super().__init__()
        self.cfg = cfg or RefinerConfig()
        self.encoder = Encoder(self.cfg.feat_dim)
        self.update = UpdateMLP(self.cfg)
        self.register_buffer("bounds", torch.tensor(STEP_BOUNDS), persistent=False)

    def step(
        self, g: torch.Tensor, z: torch.Tensor, e: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One recurrent update.

        Args:
            g: [M, 14] normalised parameters.
            z: [M, F] hidden state.
            e: [M, 3 + F] error feature.

        Returns:
            ``g + L * tanh(dG)`` and ``z + dZ``.
        """
        if not self.cfg.use_hidden_state:
            z = torch.zeros_like(z)
        if not self.cfg.use_error:
            e = torch.zeros_like(e)
        if not torch.is_grad_enabled():
            return self._step_chunked(g, z, e)
        out = self.update(torch.cat([g, z, e], dim=1))
        dg, dz = out[:, :PARAM_DIM], out[:, PARAM_DIM:]
        return g + self.bounds * torch.tanh(dg), z + dz

    def _step_chunked(self, g, z, e, chunk: int = 8192):
        """:meth:`step` at inference, a cache-sized block of Gaussians at a time.

        The same arithmetic on row blocks: no [M, 145] concatenation or [M, 128] hidden
        layer is ever allocated, which on 2 cores halves the time of a Flash3D-size step.
        """
        ctx = torch.cat([g.mean(0), z.mean(0), e.mean(0)])[None]
        g_new, z_new = torch.empty_like(g), torch.empty_like(z)
        for s in range(0, g.shape[0], chunk):
            sl = slice(s, s + chunk)
            out = self.update(torch.cat([g[sl], z[sl], e[sl]], dim=1), ctx)
            torch.addcmul(g[sl], self.bounds, torch.tanh(out[:, :PARAM_DIM]), out=g_new[sl])
            torch.add(z[sl], out[:, PARAM_DIM:], out=z_new[sl])
        return g_new, z_new
