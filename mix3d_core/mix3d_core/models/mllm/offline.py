"""Tokenizer + image processor for a Qwen-VL built in code, made entirely offline.

The tokenizer is a byte-level BPE trained here (the `tokenizers` library) on robot-manipulation
phrases plus any extra lines from `MLLMConfig.tokenizer_corpus`. Byte-level means every string
encodes (no unknown tokens), so an instruction outside the corpus only costs more tokens. The
Qwen chat special tokens are atomic added tokens, and the chat template renders the same layout
as Qwen-VL's own template (`<|im_start|>user\\n<|vision_start|><|image_pad|><|vision_end|>...`).
"""
from __future__ import annotations

import logging

from .config import MLLMConfig

logger = logging.getLogger(__name__)

SPECIAL_TOKENS = (
    "<|endoftext|>", "<|im_start|>", "<|im_end|>", "<|vision_start|>", "<|vision_end|>",
    "<|image_pad|>", "<|video_pad|>",
)

# Qwen-style chat template: content is a string or a list of {"type": "image"} / {"type": "text"}
CHAT_TEMPLATE = (
    "{% for message in messages %}<|im_start|>{{ message['role'] }}\n"
    "{% if message['content'] is string %}{{ message['content'] }}"
    "{% else %}{% for c in message['content'] %}"
    "{% if c['type'] == 'image' %}<|vision_start|><|image_pad|><|vision_end|>"
    "{% elif c['type'] == 'text' %}{{ c['text'] }}{% endif %}"
    "{% endfor %}{% endif %}<|im_end|>\n{% endfor %}"
    "{% if add_generation_prompt %}<|im_start|>assistant\n{% endif %}"
)

_OBJECTS = ("cube", "block", "bowl", "plate", "cup", "drawer", "lid", "towel", "pot", "spoon",
            "carrot", "eggplant", "basket", "box", "table", "shelf", "sink", "tray")
_COLOURS = ("red", "green", "blue", "yellow", "white", "black", "orange", "purple")
_VERBS = ("pick up", "put", "place", "push", "pull", "open", "close", "stack", "move", "lift",
          "slide", "turn", "flip", "wipe", "grasp", "drop", "take")
_RELATIONS = ("on", "in", "into", "onto", "next to", "left of", "right of", "behind", "in front of",
              "on top of", "inside", "from", "to", "the", "and", "it", "then")


def base_corpus() -> list[str]:
    """Manipulation phrases covering the usual vocabulary of tabletop instructions."""
    lines = ["system user assistant You are a helpful robot assistant.",
             "What action should the robot take to complete the task?"]
    for v in _VERBS:
        for i, o in enumerate(_OBJECTS):
            c = _COLOURS[i % len(_COLOURS)]
            r = _RELATIONS[i % len(_RELATIONS)]
            o2 = _OBJECTS[(i + 5) % len(_OBJECTS)]
            lines.append(f"{v} the {c} {o} {r} the {o2}.")
            lines.append(f"{v.capitalize()} the {o}")
    return lines


def build_tokenizer(cfg: MLLMConfig):
    """-> transformers fast tokenizer (right padding, pad = <|endoftext|>) with the chat template."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
    from transformers import PreTrainedTokenizerFast

    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(
        vocab_size=cfg.tokenizer_vocab_size, special_tokens=list(SPECIAL_TOKENS),
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(), show_progress=False,
    )
    tok.train_from_iterator(base_corpus() + list(cfg.tokenizer_corpus), trainer=trainer)
    fast = PreTrainedTokenizerFast(
        tokenizer_object=tok, eos_token="<|im_end|>", pad_token="<|endoftext|>",
        padding_side="right", chat_template=CHAT_TEMPLATE,
    )
    logger.debug("offline tokenizer: %d tokens", len(fast))
    return fast


def build_image_processor(cfg: MLLMConfig):
    """The Qwen2-VL image processor (PIL backend: torchvision does not import beside this torch;
    Qwen3-VL and Qwen2.5-VL both use this processor class) with the config's pixel limits."""
    from transformers import Qwen2VLImageProcessorPil

    return Qwen2VLImageProcessorPil(
        patch_size=cfg.patch_size, merge_size=cfg.spatial_merge_size,
        temporal_patch_size=cfg.temporal_patch_size, min_pixels=cfg.min_pixels,
        max_pixels=cfg.max_pixels, image_mean=list(cfg.image_mean), image_std=list(cfg.image_std),
    )


def special_token_ids(tokenizer) -> dict[str, int]:
    ids = {}
    for t in SPECIAL_TOKENS:
        i = tokenizer.convert_tokens_to_ids(t)
        if i is None or i == tokenizer.unk_token_id:
            raise ValueError(f"tokenizer has no special token {t}")
        ids[t] = int(i)
    return ids


__all__ = ["CHAT_TEMPLATE", "SPECIAL_TOKENS", "base_corpus", "build_image_processor",
           "build_tokenizer", "special_token_ids"]
