"""`MLLMEncoder`: Qwen3-VL / Qwen2.5-VL (transformers) as an encoder of (views, instruction).

The forward runs the model's own pieces in the order of `Qwen3VLModel.forward` (a test checks
the result equals that forward): vision tower (`get_image_features`) -> token embeddings with the
visual features scattered into the `<|image_pad|>` slots -> input hooks (fusion schemes that add
or change input tokens) -> text decoder (`language_model`) with M-RoPE positions and, for
Qwen3-VL, DeepStack features. Splitting it this way lets schemes edit `inputs_embeds` (and the
mask / positions with them) without touching transformers' source.

Access points for fusion schemes:
- `decoder_layers`   nn.ModuleList of text decoder layers; each returns its hidden states
                     `[B, L, D]` as a plain tensor, so a forward hook may return a changed one.
- `input_embeddings` the token embedding nn.Embedding (`[vocab, D]`).
- `vision_encoder`   the vision tower; its forward output's `pooler_output` is the merged visual
                     tokens of all B*V views concatenated, `[B*V*n, D]` (n = tokens per view,
                     row-major over `MLLMOutput.visual_grid`); a forward hook may replace it.
- `register_input_hook(fn)` fn(EmbeddedInputs) -> EmbeddedInputs | None, run before the
                     decoder; returns a handle whose `.remove()` undoes it.

`layers` (num_layers = N): the last N entries of transformers' `hidden_states`, i.e. the outputs
of decoder layers num_hidden_layers-N+1 .. num_hidden_layers; the last one is after the final
RMSNorm and equals `hidden`.
"""
from __future__ import annotations

import json
import logging
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor, nn
from torch.utils.hooks import RemovableHandle

from .config import MLLMConfig
from .inputs import EmbeddedInputs, PromptBuilder, TokenBatch
from .offline import build_image_processor, build_tokenizer, special_token_ids

logger = logging.getLogger(__name__)

CONFIG_NAME = "mix3d_mllm.json"
_DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}


@dataclass
class MLLMOutput:
    hidden: Tensor             # [B, L, D] last layer (after the final norm)
    layers: list[Tensor]       # last N layers, each [B, L, D]; layers[-1] is hidden
    mask: Tensor               # [B, L] bool, True = real token
    visual_mask: Tensor        # [B, L] bool, True = image token
    inserted_mask: Tensor      # [B, L] bool, True = token added by an input hook
    num_views: int
    visual_grid: tuple[int, int]  # visual tokens per view (rows, cols)


def model_classes() -> dict:
    """transformers' model class of each architecture. The first call imports transformers'
    modeling code: ~6 s after torch on an idle 2-core machine, most of an encoder stage's start-up.
    Importing `transformers.models.qwen3_vl.modeling_qwen3_vl` directly instead measured 6.3 s
    against 6.65 s (4 runs each, within their spread): Python still runs `transformers/__init__`
    (1.4 s) and `transformers/models/__init__` (1.8 s: it scans every model directory for its
    exports) on the way, and the module's own imports (integrations -> torch._dynamo, masking,
    loss utilities; 4 s) are the same."""
    from transformers import Qwen2_5_VLForConditionalGeneration, Qwen3VLForConditionalGeneration

    return {"qwen3_vl": Qwen3VLForConditionalGeneration, "qwen2_5_vl": Qwen2_5_VLForConditionalGeneration}


class MLLMEncoder(nn.Module):
    def __init__(self, model: nn.Module, tokenizer, image_processor, config: MLLMConfig) -> None:
        super().__init__()
        arch = model.config.model_type
        if arch not in model_classes():
            raise ValueError(f"MLLMEncoder supports {sorted(model_classes())}, got model_type '{arch}'")
        self.model = model
        self.config = config
        self.arch = arch
        self.tokenizer = tokenizer
        self.image_processor = image_processor
        self.image_token_id = int(model.config.image_token_id)
        self.prompts = PromptBuilder(
            tokenizer, image_processor, self.image_token_id, self._rope_index,
            system_prompt=config.system_prompt, add_generation_prompt=config.add_generation_prompt)
        self._input_hooks: OrderedDict[int, object] = OrderedDict()

    # ------------------------------------------------------------------ construction / I/O
    @classmethod
    def from_config(cls, config: MLLMConfig) -> "MLLMEncoder":
        """A random model built in code (config.model_dir None) or the model in model_dir."""
        if config.model_dir is not None:
            return cls.from_pretrained(config.model_dir, config=config)
        tokenizer = build_tokenizer(config)
        image_processor = build_image_processor(config)
        hf = config.hf_config(len(tokenizer), special_token_ids(tokenizer))
        with torch.random.fork_rng():
            torch.manual_seed(config.seed)
            model = model_classes()[config.arch](hf)
        model = model.to(_DTYPES[config.dtype]).eval()
        return cls(model, tokenizer, image_processor, config)

    @classmethod
    def from_pretrained(cls, local_dir: str | Path, config: MLLMConfig | None = None) -> "MLLMEncoder":
        """Load model + tokenizer + image processor from a local directory (never the hub)."""
        from transformers import AutoConfig, AutoImageProcessor, AutoTokenizer

        path = Path(local_dir)
        if not path.is_dir() or not (path / "config.json").is_file():
            raise FileNotFoundError(
                f"MLLM directory '{path}' does not exist or has no config.json; put a Qwen3-VL / "
                f"Qwen2.5-VL checkpoint there (no hub downloads are made)")
        if config is None:
            saved = path / CONFIG_NAME
            config = (MLLMConfig.from_dict(json.loads(saved.read_text())) if saved.is_file()
                      else MLLMConfig(model_dir=str(path)))
        hf = AutoConfig.from_pretrained(path, local_files_only=True)
        classes = model_classes()
        if hf.model_type not in classes:
            raise ValueError(f"MLLM directory '{path}': model_type '{hf.model_type}' is not one of {sorted(classes)}")
        model = classes[hf.model_type].from_pretrained(
            path, local_files_only=True, dtype=_DTYPES[config.dtype]).eval()
        tokenizer = AutoTokenizer.from_pretrained(path, local_files_only=True)
        tokenizer.padding_side = "right"
        if tokenizer.chat_template is None:
            tokenizer.chat_template = _read_chat_template(path)
        image_processor = AutoImageProcessor.from_pretrained(path, local_files_only=True)
        enc = cls(model, tokenizer, image_processor, config)
        enc._check_dims()
        return enc

    def save_pretrained(self, out_dir: str | Path) -> None:
        """safetensors weights + config + tokenizer + image processor, loadable offline."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        self.model.save_pretrained(out)
        self.tokenizer.save_pretrained(out)
        self.image_processor.save_pretrained(out)
        cfg = self.config.to_dict() | {"model_dir": None}
        (out / CONFIG_NAME).write_text(json.dumps(cfg, indent=2))

    def _check_dims(self) -> None:
        if self.config.model_dir is None:
            return
        if self.hidden_size != self.config.hidden_size:
            raise ValueError(
                f"MLLM at '{self.config.model_dir}' has hidden_size {self.hidden_size}, the config "
                f"expects {self.config.hidden_size}")
        if self.arch != self.config.arch:
            logger.warning("MLLM at '%s' is %s, config said %s", self.config.model_dir, self.arch, self.config.arch)

    # ------------------------------------------------------------------ access points
    @property
    def text_config(self):
        return self.model.config.text_config

    @property
    def hidden_size(self) -> int:
        return int(self.text_config.hidden_size)

    @property
    def num_hidden_layers(self) -> int:
        return int(self.text_config.num_hidden_layers)

    @property
    def language_model(self) -> nn.Module:
        return self.model.model.language_model

    @property
    def decoder_layers(self) -> nn.ModuleList:
        return self.language_model.layers

    @property
    def input_embeddings(self) -> nn.Embedding:
        return self.language_model.embed_tokens

    @property
    def vision_encoder(self) -> nn.Module:
        return self.model.model.visual

    def register_input_hook(self, fn) -> RemovableHandle:
        handle = RemovableHandle(self._input_hooks)
        self._input_hooks[handle.id] = fn
        return handle

    # ------------------------------------------------------------------ forward
    def _rope_index(self, input_ids: Tensor, mm_token_type_ids: Tensor, image_grid_thw: Tensor) -> Tensor:
        pos, _ = self.model.model.get_rope_index(
            input_ids, mm_token_type_ids=mm_token_type_ids, image_grid_thw=image_grid_thw)
        return pos  # [3, 1, L]

    def prepare(self, images: Tensor, instructions: list[str]) -> TokenBatch:
        return self.prompts(images.to(self.model.device), list(instructions))

    def embed(self, batch: TokenBatch) -> EmbeddedInputs:
        """Token embeddings with visual features in the image slots (+ DeepStack features)."""
        m = self.model.model
        dtype = self.input_embeddings.weight.dtype
        vis = m.get_image_features(batch.pixel_values.to(dtype), batch.image_grid_thw, return_dict=True)
        image_embeds = torch.cat(vis.pooler_output, dim=0).to(dtype)  # [B*V*n, D]
        embeds = self.input_embeddings(batch.input_ids)  # [B, L, D]
        visual = batch.input_ids == self.image_token_id  # [B, L]
        if int(visual.sum()) != image_embeds.shape[0]:
            raise ValueError(f"{int(visual.sum())} image tokens but {image_embeds.shape[0]} visual features")
        embeds = embeds.masked_scatter(visual.unsqueeze(-1), image_embeds)
        deepstack = None
        if getattr(vis, "deepstack_features", None):
            deepstack = [torch.cat(f, dim=0).to(dtype) for f in vis.deepstack_features]
        return EmbeddedInputs(embeds, batch.attention_mask, batch.position_ids, visual,
                              torch.zeros_like(visual), deepstack, batch.num_views, batch.visual_grid)

    def run_decoder(self, inp: EmbeddedInputs, num_layers: int = 1) -> MLLMOutput:
        if not 1 <= num_layers <= self.num_hidden_layers:
            raise ValueError(f"num_layers must be in [1, {self.num_hidden_layers}], got {num_layers}")
        kwargs = {}
        if inp.deepstack is not None:
            kwargs = dict(visual_pos_masks=inp.visual_mask, deepstack_visual_embeds=inp.deepstack)
        out = self.language_model(
            inputs_embeds=inp.embeds, attention_mask=inp.mask.long(), position_ids=inp.position_ids,
            use_cache=False, output_hidden_states=num_layers > 1, **kwargs)
        hidden = out.last_hidden_state  # [B, L, D]
        layers = [hidden] if num_layers == 1 else list(out.hidden_states[-num_layers:-1]) + [hidden]
        return MLLMOutput(hidden, layers, inp.mask, inp.visual_mask, inp.inserted_mask,
                          inp.num_views, inp.visual_grid)

    def encode(self, images: Tensor, instructions: list[str], num_layers: int = 1) -> MLLMOutput:
        """images [B, V, 3, H, W] float in [0, 1], one instruction per sample -> MLLMOutput."""
        inp = self.embed(self.prepare(images, instructions))
        for fn in list(self._input_hooks.values()):
            new = fn(inp)
            if new is not None:
                inp = new
        return self.run_decoder(inp, num_layers)

    forward = encode


def _read_chat_template(path: Path) -> str:
    jinja, js = path / "chat_template.jinja", path / "chat_template.json"
    if jinja.is_file():
        return jinja.read_text()
    if js.is_file():
        return json.loads(js.read_text())["chat_template"]
    raise FileNotFoundError(f"MLLM directory '{path}' has no chat template (tokenizer_config.json, "
                            f"chat_template.jinja or chat_template.json)")


__all__ = ["CONFIG_NAME", "MLLMEncoder", "MLLMOutput"]
