"""`MLLMConfig`: which Qwen-VL the encoder wraps, its dimensions, and how prompts are built.

Two sources of a model:
- `model_dir` set: a local Hugging Face directory (real weights, or a tiny model this project
  saved); the dims here are then *expectations* checked against the loaded model's config.
- `model_dir` None: a randomly initialised model built in code from these dims (tiny CPU work);
  `hf_config()` turns them into a transformers `Qwen3VLConfig` / `Qwen2_5_VLConfig`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from mix3d_core.dataclass_dict import DictConfig, require_at_least

ARCHS = ("qwen3_vl", "qwen2_5_vl")
DTYPES = ("float32", "bfloat16", "float16")


@dataclass(frozen=True)
class MLLMConfig(DictConfig):
    """arch:             "qwen3_vl" (default) or "qwen2_5_vl"; for a `model_dir` the loaded
                         config.model_type decides and this is checked against it.
    model_dir:        local HF directory, or None for a random model built from the dims below.
    hidden_size / num_hidden_layers / num_attention_heads / num_key_value_heads / head_dim /
    intermediate_size: text decoder dims (D = hidden_size).
    mrope_section:    split of head_dim/2 rotary frequencies over (t, h, w); sums to head_dim/2.
    vision_*:         vision tower dims; vision_out is always hidden_size (the merger projects).
    patch_size, spatial_merge_size, temporal_patch_size: vision patching; one LLM visual token
                      covers (patch_size * spatial_merge_size)^2 pixels.
    num_position_embeddings: Qwen3-VL learned vision position grid (a square number).
    deepstack_visual_indexes: Qwen3-VL vision layers whose features DeepStack adds to the first
                      LLM layers.
    min_pixels / max_pixels: image-processor pixel limits for a model built in code.
    image_mean / image_std: normalisation for a model built in code.
    system_prompt:    optional system turn placed before the user turn.
    add_generation_prompt: end the prompt with the assistant header (`<|im_start|>assistant\\n`)
                      so the last token is the position the model would answer from.
    tokenizer_vocab_size: BPE vocab size of the offline tokenizer trained in code.
    tokenizer_corpus: extra lines (e.g. task instructions) the offline tokenizer is trained on.
    dtype:            weights/compute dtype of the language model and vision tower.
    seed:             init seed of a model built in code (same seed -> same weights).
    """

    arch: str = "qwen3_vl"
    model_dir: str | None = None
    hidden_size: int = 128
    num_hidden_layers: int = 2
    num_attention_heads: int = 4
    num_key_value_heads: int = 2
    head_dim: int = 32
    intermediate_size: int = 256
    mrope_section: tuple[int, ...] = (8, 4, 4)
    rope_theta: float = 10000.0
    vision_depth: int = 2
    vision_hidden_size: int = 64
    vision_num_heads: int = 2
    vision_intermediate_size: int = 128
    patch_size: int = 16
    spatial_merge_size: int = 2
    temporal_patch_size: int = 2
    num_position_embeddings: int = 64
    deepstack_visual_indexes: tuple[int, ...] = (0,)
    min_pixels: int = 32 * 32
    max_pixels: int = 128 * 128
    image_mean: tuple[float, float, float] = (0.5, 0.5, 0.5)
    image_std: tuple[float, float, float] = (0.5, 0.5, 0.5)
    system_prompt: str | None = None
    add_generation_prompt: bool = True
    tokenizer_vocab_size: int = 512
    tokenizer_corpus: tuple[str, ...] = field(default_factory=tuple)
    dtype: str = "float32"
    seed: int = 0

    def __post_init__(self) -> None:
        if self.arch not in ARCHS:
            raise ValueError(f"MLLMConfig.arch must be one of {ARCHS}, got '{self.arch}'")
        if self.dtype not in DTYPES:
            raise ValueError(f"MLLMConfig.dtype must be one of {DTYPES}, got '{self.dtype}'")
        require_at_least(self, (
            "hidden_size", "num_hidden_layers", "num_attention_heads", "num_key_value_heads",
            "head_dim", "intermediate_size", "vision_depth", "vision_hidden_size",
            "vision_num_heads", "vision_intermediate_size", "patch_size", "spatial_merge_size",
            "temporal_patch_size", "num_position_embeddings", "min_pixels", "max_pixels",
            "tokenizer_vocab_size"))
        if self.num_attention_heads % self.num_key_value_heads:
            raise ValueError(
                f"MLLMConfig.num_attention_heads ({self.num_attention_heads}) must be a multiple "
                f"of num_key_value_heads ({self.num_key_value_heads})"
            )
        if sum(self.mrope_section) * 2 != self.head_dim:
            raise ValueError(
                f"MLLMConfig.mrope_section {self.mrope_section} must sum to head_dim/2 = {self.head_dim // 2}"
            )
        if self.vision_hidden_size % self.vision_num_heads:
            raise ValueError(
                f"MLLMConfig.vision_hidden_size ({self.vision_hidden_size}) must be divisible by "
                f"vision_num_heads ({self.vision_num_heads})"
            )
        if int(self.num_position_embeddings**0.5) ** 2 != self.num_position_embeddings:
            raise ValueError(
                f"MLLMConfig.num_position_embeddings must be a square number, got {self.num_position_embeddings}"
            )
        if any(not 0 <= i < self.vision_depth for i in self.deepstack_visual_indexes):
            raise ValueError(
                f"MLLMConfig.deepstack_visual_indexes {self.deepstack_visual_indexes} must lie in "
                f"[0, vision_depth={self.vision_depth})"
            )
        if self.min_pixels > self.max_pixels:
            raise ValueError(f"MLLMConfig.min_pixels ({self.min_pixels}) > max_pixels ({self.max_pixels})")
        if len(self.image_mean) != 3 or len(self.image_std) != 3 or min(self.image_std) <= 0:
            raise ValueError("MLLMConfig.image_mean/image_std need 3 entries, std > 0")
        if self.model_dir is not None and not str(self.model_dir):
            raise ValueError("MLLMConfig.model_dir must be a non-empty path or None")

    @property
    def token_pixels(self) -> int:
        """Side in pixels of the square one LLM visual token covers."""
        return self.patch_size * self.spatial_merge_size

    @classmethod
    def tiny(cls, arch: str = "qwen3_vl", **overrides: Any) -> "MLLMConfig":
        """2 text layers, D = 128, 2-layer vision tower. Qwen3-VL: 16 px patches -> a 224x224 view
        gives 14x14 patches, merged 2x2 -> 7x7 = 49 visual tokens per view (a 112 px view is
        resized to 128 px -> 16 tokens); a 14x14 learned position grid. Qwen2.5-VL: 14 px patches
        -> a 128x128 view is resized to 112x112 -> 16 visual tokens."""
        if arch == "qwen2_5_vl":
            base = dict(
                arch=arch, patch_size=14, deepstack_visual_indexes=(),
                image_mean=(0.48145466, 0.4578275, 0.40821073),
                image_std=(0.26862954, 0.26130258, 0.27577711),
            )
        else:
            # 224 px views (the tiny policy's size): at most 224 x 224 pixels, so the processor
            # keeps the view's own resolution instead of shrinking it to 128 px (4x4 tokens)
            base = dict(arch=arch, max_pixels=224 * 224, num_position_embeddings=196)
        return cls(**{**base, **overrides})

    @classmethod
    def full(cls, model_dir: str = "models/Qwen3-VL-4B-Instruct", **overrides: Any) -> "MLLMConfig":
        """Qwen3-VL-4B-Instruct (D = 2560, 36 layers) from a local directory; no hub access."""
        base = dict(
            arch="qwen3_vl", model_dir=model_dir, hidden_size=2560, num_hidden_layers=36,
            num_attention_heads=32, num_key_value_heads=8, head_dim=128, intermediate_size=9728,
            mrope_section=(24, 20, 20), rope_theta=5_000_000.0, vision_depth=24,
            vision_hidden_size=1024, vision_num_heads=16, vision_intermediate_size=4096,
            num_position_embeddings=2304, deepstack_visual_indexes=(5, 11, 17),
            min_pixels=64 * 64, max_pixels=256 * 256, dtype="bfloat16",
        )
        return cls(**{**base, **overrides})

    def hf_config(self, vocab_size: int, token_ids: dict[str, int]) -> Any:
        """The transformers config of a model built in code. `token_ids` maps the chat special
        tokens of the offline tokenizer to ids."""
        from transformers import Qwen2_5_VLConfig, Qwen3VLConfig

        text = dict(
            vocab_size=vocab_size, hidden_size=self.hidden_size,
            intermediate_size=self.intermediate_size, num_hidden_layers=self.num_hidden_layers,
            num_attention_heads=self.num_attention_heads,
            num_key_value_heads=self.num_key_value_heads, max_position_embeddings=4096,
            rope_parameters={
                "rope_type": "default", "rope_theta": self.rope_theta,
                "mrope_section": list(self.mrope_section),
            },
            pad_token_id=token_ids["<|endoftext|>"], bos_token_id=token_ids["<|endoftext|>"],
            eos_token_id=token_ids["<|im_end|>"],
        )
        vision = dict(
            depth=self.vision_depth, hidden_size=self.vision_hidden_size,
            intermediate_size=self.vision_intermediate_size, num_heads=self.vision_num_heads,
            patch_size=self.patch_size, spatial_merge_size=self.spatial_merge_size,
            temporal_patch_size=self.temporal_patch_size, out_hidden_size=self.hidden_size,
        )
        ids = dict(
            image_token_id=token_ids["<|image_pad|>"], video_token_id=token_ids["<|video_pad|>"],
            vision_start_token_id=token_ids["<|vision_start|>"],
            vision_end_token_id=token_ids["<|vision_end|>"],
        )
        if self.arch == "qwen3_vl":
            text.update(head_dim=self.head_dim)
            text["rope_parameters"]["mrope_interleaved"] = True
            vision.update(
                num_position_embeddings=self.num_position_embeddings,
                deepstack_visual_indexes=list(self.deepstack_visual_indexes),
            )
            return Qwen3VLConfig(text_config=text, vision_config=vision, **ids)
        # Qwen2.5-VL derives head_dim = hidden / heads and windows its vision attention
        if self.hidden_size // self.num_attention_heads != self.head_dim:
            raise ValueError(
                f"qwen2_5_vl needs head_dim == hidden_size / num_attention_heads "
                f"({self.hidden_size // self.num_attention_heads}), got {self.head_dim}"
            )
        vision.update(window_size=self.patch_size * self.spatial_merge_size * 2,
                      fullatt_block_indexes=[self.vision_depth - 1])
        return Qwen2_5_VLConfig(text_config=text, vision_config=vision, **ids)


__all__ = ["ARCHS", "MLLMConfig"]
