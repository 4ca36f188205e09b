"""VGGT (official facebook/VGGT-1B key names), local loading, preprocessing and geometry features."""
from .aggregator import IMAGENET_MEAN, IMAGENET_STD, Aggregator
from .camera_head import CameraHead
from .dpt_head import DPTHead
from .features import GeometryEncoder, geometry_features
from .layers import RotaryPositionEmbedding2D
from .loader import load_vggt, read_state_dict, save_vggt
from .preprocess import preprocess_images, resize_images, resized_shape
from .vggt import VGGT, VGGTConfig

__all__ = [
    "VGGT",
    "VGGTConfig",
    "Aggregator",
    "CameraHead",
    "DPTHead",
    "RotaryPositionEmbedding2D",
    "GeometryEncoder",
    "geometry_features",
    "load_vggt",
    "save_vggt",
    "read_state_dict",
    "preprocess_images",
    "resize_images",
    "resized_shape",
    "IMAGENET_MEAN",
    "IMAGENET_STD",
]
