"""Refiner networks: the image encoder ``phi`` and the per-Gaussian update MLP ``f_theta``.

Per-Gaussian parameters are normalised so one model serves every scene scale: positions in
the source camera frame divided by the scene scale ``s`` (median camera depth), log-scales
minus ``log s``, unit quaternions, the opacity logit and SH DC. Higher SH bands are not
refined; they pass through unchanged.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import torch
from torch import nn

# G: position (3), opacity logit (1), log-scale (3), quaternion (4), SH DC (3).
PARAM_DIM = 14
POS, OPA, SCL, ROT, DC = slice(0, 3), slice(3, 4), slice(4, 7), slice(7, 11), slice(11, 14)
# Per-step bounds L (paper Sec. 3.2 / App.): 0.5 opacity logit, 0.2 log-scale, 0.1 the rest.
STEP_BOUNDS = [0.1] * 3 + [0.5] + [0.2] * 3 + [0.1] * 4 + [0.1] * 3


# Far above any refiner worth running on a per-Gaussian budget (the bundled one: 64 / 128),
# low enough that a file claiming more is refused before its model is built.
MAX_SIZES = {"feat_dim": 512, "hidden": 8192}


@dataclass(frozen=True)
class RefinerConfig:
    """Architecture hyper-parameters (stored in the weights' metadata)."""

    feat_dim: int = 64  # encoder channels = hidden-state size (VGG-16 relu1_2 has 64)
    hidden: int = 128  # width of f_theta's hidden layer
    use_hidden_state: bool = True  # ablation: Z fixed to 0
    use_error: bool = True  # ablation: E fixed to 0

    def to_dict(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_dict(d) -> RefinerConfig:
        """A config from untrusted JSON (weights metadata, a checkpoint).

        Raises:
            ValueError: not an object, an unknown key, a size that is not an integer in
                ``1..MAX_SIZES[key]``, or a switch that is not true / false.
        """
        if not isinstance(d, dict):
            raise ValueError("config is not a JSON object")
        known = {f.name for f in fields(RefinerConfig)}
        unknown = sorted(str(k) for k in d if k not in known)
        if unknown:
            raise ValueError(f"unknown config key(s) {', '.join(unknown)}")
        for key, top in MAX_SIZES.items():
            v = d.get(key, getattr(RefinerConfig, key))
            if type(v) is not int or not 1 <= v <= top:
                raise ValueError(f"config {key} must be an integer in 1..{top}, got {v!r}")
        for key in ("use_hidden_state", "use_error"):
            if type(d.get(key, True)) is not bool:
                raise ValueError(f"config {key} must be true or false, got {d[key]!r}")
        return RefinerConfig(**d)

    def state_shapes(self) -> dict[str, list[int]]:
        """The shape of every tensor of :class:`RefinerModel`'s state dict, without building it
        (so a file's shapes can be checked before anything is allocated)."""
        f, h, out = self.feat_dim, self.hidden, PARAM_DIM + self.feat_dim
        return {
            "encoder.conv1.weight": [f, 3, 3, 3], "encoder.conv1.bias": [f],
            "encoder.conv2.weight": [f, f, 3, 3], "encoder.conv2.bias": [f],
            "update.fc1.weight": [h, 2 * self.local_dim], "update.fc1.bias": [h],
            "update.fc2.weight": [out, h], "update.fc2.bias": [out],
        }  # fmt: skip

    @property
    def local_dim(self) -> int:
        return PARAM_DIM + self.feat_dim + (3 + self.feat_dim)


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
