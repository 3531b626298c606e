"""The refiner's architecture hyper-parameters and tensor shapes, without torch.

Kept apart from :mod:`phgs_cli.refine.model` so that a weights file's config and shapes are
checked (and a hostile one refused) before torch is imported or anything is allocated.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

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
