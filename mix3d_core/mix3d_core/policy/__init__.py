"""The VLA policy: `VLAPolicy` (compute_loss / sample_actions / encode / denoise), its config and
presets, and checkpoint I/O (`checkpoint`: the one reader of a checkpoint directory)."""
from mix3d_core.processor.normalization import Normalizer

from .checkpoint import load_config, read_training_info, save_policy, training_data_seeds
from .config import PRESETS, PolicyConfig, preset
from .model import VLAPolicy


def load_policy(path, map_location="cpu") -> VLAPolicy:
    """`VLAPolicy.from_pretrained(path, map_location)`."""
    return VLAPolicy.from_pretrained(path, map_location)


__all__ = ["Normalizer", "PRESETS", "PolicyConfig", "VLAPolicy", "load_config", "load_policy",
           "preset", "read_training_info", "save_policy", "training_data_seeds"]
