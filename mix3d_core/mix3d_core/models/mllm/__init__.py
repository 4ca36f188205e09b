"""MLLM encoder over transformers Qwen3-VL / Qwen2.5-VL: `MLLMEncoder.encode(images, instructions)`.

`MLLMConfig.tiny()` builds a random model with an offline tokenizer and image processor (no hub);
`MLLMEncoder.from_pretrained(local_dir)` loads real or saved weights from a local directory.
"""
from .config import ARCHS, MLLMConfig
from .encoder import CONFIG_NAME, MLLMEncoder, MLLMOutput
from .inputs import EmbeddedInputs, PromptBuilder, TokenBatch, insert_tokens
from .offline import CHAT_TEMPLATE, SPECIAL_TOKENS, build_image_processor, build_tokenizer

__all__ = [
    "ARCHS",
    "CHAT_TEMPLATE",
    "CONFIG_NAME",
    "EmbeddedInputs",
    "MLLMConfig",
    "MLLMEncoder",
    "MLLMOutput",
    "PromptBuilder",
    "SPECIAL_TOKENS",
    "TokenBatch",
    "build_image_processor",
    "build_tokenizer",
    "insert_tokens",
]
