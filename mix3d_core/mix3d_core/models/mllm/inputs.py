"""From (images, instructions) to the tensors a Qwen-VL language model consumes.

`PromptBuilder` turns instructions into chat-formatted token ids with the model's own tokenizer
and chat template, and images into `pixel_values` exactly as the model's Qwen2-VL image processor
lays them out, but in torch: no PIL/uint8 round trip (the processor's PIL backend quantises
floats to uint8 when it resizes), no per-image numpy work, and it stays on the images' device.
A test checks the layout equals the image processor's output.

Why not `Qwen3VLProcessor`: its constructor requires a video processor, and the Qwen-VL video
processors need torchvision, which does not import beside this torch build. The processor's
only other job, expanding each `<|image_pad|>` to one token per merged visual patch and marking
those tokens in `mm_token_type_ids`, is done here in id space (the pad is an atomic special
token, so this equals expanding in text space and re-tokenising).

Padding is on the right: every sample's real tokens start at index 0, so under causal attention
they never see padding, a sample's states do not depend on what it is batched with, and no
attention row is ever fully masked (left padding makes pad queries attend nothing).

`EmbeddedInputs` is what fusion schemes may edit before the decoder runs (input hooks, see
`MLLMEncoder.register_input_hook`); `insert_tokens` adds tokens and keeps the attention mask, the
visual mask and the M-RoPE positions consistent.
"""
from __future__ import annotations

import logging
from collections import OrderedDict
from dataclasses import dataclass, replace
from typing import Callable

import torch
import torch.nn.functional as F
from torch import Tensor

logger = logging.getLogger(__name__)

_CACHE_SIZE = 1024


@dataclass
class TokenBatch:
    """Token-level model inputs of one batch (before embedding)."""

    input_ids: Tensor          # [B, L] long, right-padded
    attention_mask: Tensor     # [B, L] bool, True = real token
    mm_token_type_ids: Tensor  # [B, L] int, 1 = image token
    position_ids: Tensor       # [3, B, L] long M-RoPE (t, h, w) positions
    pixel_values: Tensor       # [B*V*gh*gw, C*T*p*p]
    image_grid_thw: Tensor     # [B*V, 3] long (1, gh, gw) in patches
    num_views: int
    visual_grid: tuple[int, int]  # LLM visual tokens per view, (rows, cols), row-major order


@dataclass
class EmbeddedInputs:
    """Inputs of the text decoder; input hooks may return a modified copy."""

    embeds: Tensor        # [B, L, D] token embeddings with visual features scattered in
    mask: Tensor          # [B, L] bool, True = real token
    position_ids: Tensor  # [3, B, L] long
    visual_mask: Tensor   # [B, L] bool, True = image token
    inserted_mask: Tensor  # [B, L] bool, True = token added by an input hook
    deepstack: list[Tensor] | None  # Qwen3-VL: per early layer [N_visual, D], visual_mask order
    num_views: int
    visual_grid: tuple[int, int]


def insert_tokens(inp: EmbeddedInputs, tokens: Tensor, where: str = "end") -> tuple[EmbeddedInputs, Tensor]:
    """Insert `tokens [B, K, D]` into every sample, at its start or right after its last real
    token ("end"; with right padding that is index len_b). The inserted tokens are real
    (attention mask True), not visual, and take text-like M-RoPE positions that continue from
    the tokens before them (all three axes equal, as Qwen-VL places text); tokens after them
    shift by K. -> (new inputs [B, L+K, ...], index [B, K] of the inserted tokens)."""
    if where not in ("start", "end"):
        raise ValueError(f"insert_tokens: where must be 'start' or 'end', got '{where}'")
    b, length, d = inp.embeds.shape
    if tokens.dim() != 3 or tokens.shape[0] != b or tokens.shape[2] != d:
        raise ValueError(f"insert_tokens: tokens must be [{b}, K, {d}], got {tuple(tokens.shape)}")
    k = tokens.shape[1]
    dev = inp.embeds.device
    lengths = inp.mask.sum(1)  # [B]
    at = torch.zeros_like(lengths) if where == "start" else lengths  # [B]
    j = torch.arange(length + k, device=dev).unsqueeze(0)  # [1, L+K]
    is_new = (j >= at[:, None]) & (j < at[:, None] + k)  # [B, L+K]
    src = torch.where(j < at[:, None], j, j - k).clamp(0, length - 1)  # [B, L+K]
    slot = (j - at[:, None]).clamp(0, k - 1)  # [B, L+K]

    def take(x: Tensor) -> Tensor:  # x [B, L, ...] -> [B, L+K, ...] from the old positions
        idx = src.view(b, length + k, *([1] * (x.dim() - 2))).expand(b, length + k, *x.shape[2:])
        return x.gather(1, idx)

    new_tok = tokens.gather(1, slot.unsqueeze(-1).expand(b, length + k, d))  # [B, L+K, D]
    embeds = torch.where(is_new.unsqueeze(-1), new_tok.to(inp.embeds.dtype), take(inp.embeds))
    mask = take(inp.mask) | is_new
    visual = take(inp.visual_mask) & ~is_new
    inserted = take(inp.inserted_mask) | is_new

    pos = inp.position_ids  # [3, B, L]
    before = (torch.arange(length, device=dev)[None] < at[:, None]) & inp.mask  # [B, L]
    base = torch.where(before[None], pos, torch.zeros_like(pos)).amax(dim=(0, 2)) + 1  # [B]
    base = torch.where(at > 0, base, torch.zeros_like(base))
    old = pos.gather(2, src.unsqueeze(0).expand(3, b, length + k))  # [3, B, L+K]
    shifted = torch.where((j >= at[:, None] + k)[None], old + k, old)
    new_pos = (base[:, None] + slot).unsqueeze(0).expand(3, b, length + k)  # [3, B, L+K]
    positions = torch.where(is_new[None], new_pos, shifted)
    index = at[:, None] + torch.arange(k, device=dev)[None]  # [B, K]
    out = replace(inp, embeds=embeds, mask=mask, position_ids=positions, visual_mask=visual,
                  inserted_mask=inserted)
    return out, index


class PromptBuilder:
    """Chat prompts + pixel values for a Qwen-VL, from its tokenizer and image processor.

    rope_index(input_ids [1, L], mm_token_type_ids [1, L], image_grid_thw [V, 3]) -> [3, 1, L]
    is the model's own M-RoPE position function; results are cached per (instruction, views,
    grid) because control loops repeat the same instruction every step."""

    def __init__(self, tokenizer, image_processor, image_token_id: int,
                 rope_index: Callable[[Tensor, Tensor, Tensor], Tensor], *,
                 system_prompt: str | None = None, add_generation_prompt: bool = True) -> None:
        if getattr(tokenizer, "chat_template", None) is None:
            raise ValueError("MLLM tokenizer has no chat template (chat_template.jinja / tokenizer_config.json)")
        if tokenizer.pad_token_id is None:
            raise ValueError("MLLM tokenizer has no pad token")
        self.tokenizer = tokenizer
        self.image_processor = image_processor
        self.image_token_id = int(image_token_id)
        self.rope_index = rope_index
        self.system_prompt = system_prompt
        self.add_generation_prompt = add_generation_prompt
        ip = image_processor
        self.patch = int(ip.patch_size)
        self.merge = int(ip.merge_size)
        self.temporal = int(ip.temporal_patch_size)
        size = ip.size
        get = (lambda k: size[k]) if isinstance(size, dict) else (lambda k: getattr(size, k))
        self.min_pixels, self.max_pixels = int(get("shortest_edge")), int(get("longest_edge"))
        self.mean = torch.tensor(ip.image_mean, dtype=torch.float32).view(1, 3, 1, 1)
        self.std = torch.tensor(ip.image_std, dtype=torch.float32).view(1, 3, 1, 1)
        self._cache: OrderedDict[tuple, tuple[Tensor, Tensor]] = OrderedDict()

    def target_size(self, height: int, width: int) -> tuple[int, int]:
        """The (H, W) the image processor resizes a view to (its `smart_resize`)."""
        from transformers.models.qwen2_vl.image_processing_pil_qwen2_vl import smart_resize

        return smart_resize(height, width, factor=self.patch * self.merge,
                            min_pixels=self.min_pixels, max_pixels=self.max_pixels)

    def pixel_values(self, images: Tensor) -> tuple[Tensor, Tensor]:
        """images [N, 3, H, W] float in [0, 1] -> (pixel_values [N*gh*gw, 3*T*p*p], grid [N, 3])
        in the image processor's patch order (merge-blocks row-major, then the 2x2 inside)."""
        n, c, h, w = images.shape
        th, tw = self.target_size(h, w)
        x = images.float()
        if (th, tw) != (h, w):
            # bicubic like the processor, with antialias for downscaling, in float (no uint8)
            x = F.interpolate(x, size=(th, tw), mode="bicubic", antialias=True, align_corners=False).clamp(0, 1)
        x = (x - self.mean.to(x.device)) / self.std.to(x.device)  # [N, 3, th, tw]
        p, m, t = self.patch, self.merge, self.temporal
        gh, gw = th // p, tw // p
        x = x.reshape(n, c, gh // m, m, p, gw // m, m, p).permute(0, 2, 5, 3, 6, 1, 4, 7)
        # [N, gh/m, gw/m, m, m, C, p, p]; a still image repeats along the temporal patch axis
        x = x.unsqueeze(6).expand(n, gh // m, gw // m, m, m, c, t, p, p)
        pv = x.reshape(n * gh * gw, c * t * p * p)  # [N*gh*gw, C*T*p*p]
        grid = torch.tensor([[1, gh, gw]], dtype=torch.long, device=images.device).expand(n, 3)
        return pv, grid.contiguous()

    def chat_ids(self, instruction: str, num_views: int) -> list[int]:
        """Token ids of the chat prompt with one (unexpanded) `<|image_pad|>` per view."""
        content = [{"type": "image"} for _ in range(num_views)] + [{"type": "text", "text": instruction}]
        messages = [{"role": "user", "content": content}]
        if self.system_prompt:
            messages.insert(0, {"role": "system", "content": self.system_prompt})
        text = self.tokenizer.apply_chat_template(
            messages, tokenize=False, add_generation_prompt=self.add_generation_prompt)
        ids = self.tokenizer(text, add_special_tokens=False)["input_ids"]
        found = sum(1 for i in ids if i == self.image_token_id)
        if found != num_views:
            raise ValueError(
                f"chat template produced {found} <|image_pad|> runs for {num_views} views "
                f"(instruction {instruction!r}); the template must emit one per image entry")
        return ids

    def prompt(self, instruction: str, num_views: int, grid: tuple[int, int, int]) -> tuple[Tensor, Tensor]:
        """-> (input_ids [L], position_ids [3, L]) of one sample, image pads expanded."""
        key = (instruction, num_views, grid)
        hit = self._cache.get(key)
        if hit is not None:
            self._cache.move_to_end(key)
            return hit
        per_image = grid[0] * grid[1] * grid[2] // self.merge**2
        ids: list[int] = []
        for i in self.chat_ids(instruction, num_views):
            ids.extend([i] * per_image if i == self.image_token_id else [i])
        input_ids = torch.tensor(ids, dtype=torch.long)
        mm = (input_ids == self.image_token_id).int()
        grids = torch.tensor([grid] * num_views, dtype=torch.long)
        pos = self.rope_index(input_ids[None], mm[None], grids)[:, 0]  # [3, L]
        self._cache[key] = (input_ids, pos)
        if len(self._cache) > _CACHE_SIZE:
            self._cache.popitem(last=False)
        return input_ids, pos

    def __call__(self, images: Tensor, instructions: list[str]) -> TokenBatch:
        if images.dim() != 5 or images.shape[2] != 3:
            raise ValueError(f"images must be [B, V, 3, H, W], got {tuple(images.shape)}")
        b, v = images.shape[:2]
        if isinstance(instructions, str) or len(instructions) != b:
            raise ValueError(f"instructions must be a list of {b} strings, got {instructions!r}")
        if not images.is_floating_point():
            raise ValueError(f"images must be float in [0, 1], got dtype {images.dtype}")
        pv, grid = self.pixel_values(images.flatten(0, 1))
        g = tuple(int(x) for x in grid[0].tolist())
        prompts = [self.prompt(str(s), v, g) for s in instructions]
        length = max(len(ids) for ids, _ in prompts)
        dev = images.device
        input_ids = torch.full((b, length), int(self.tokenizer.pad_token_id), dtype=torch.long)
        mask = torch.zeros(b, length, dtype=torch.bool)
        pos = torch.zeros(3, b, length, dtype=torch.long)
        for i, (ids, p) in enumerate(prompts):
            input_ids[i, : len(ids)] = ids
            mask[i, : len(ids)] = True
            pos[:, i, : len(ids)] = p
        input_ids, mask, pos = input_ids.to(dev), mask.to(dev), pos.to(dev)
        mm = ((input_ids == self.image_token_id) & mask).int()
        rows, cols = g[1] // self.merge, g[2] // self.merge
        return TokenBatch(input_ids, mask, mm, pos, pv, grid, v, (rows, cols))


__all__ = ["EmbeddedInputs", "PromptBuilder", "TokenBatch", "insert_tokens"]
