"""The VLA policy: `VLAPolicy` (compute_loss / sample_actions / encode / denoise), its config and
presets, state/action normalisation, and checkpoint I/O."""
from .checkpoint import load_config, load_policy, save_policy
from .config import PRESETS, PolicyConfig, preset
from .model import VLAPolicy
from .normalization import Normalizer

__all__ = ["Normalizer", "PRESETS", "PolicyConfig", "VLAPolicy", "load_config", "load_policy",
           "preset", "save_policy"]
