"""Tiny Qwen3-VL encode latency (2 views of 128x128, B=1) vs the baseline path: the Qwen2-VL
image processor (PIL backend) + tokenising the expanded chat text + `Qwen3VLModel.forward`.
Prints one JSON object."""
from __future__ import annotations

import json
import time

import torch

from mix3d_core.models.mllm import MLLMConfig, MLLMEncoder


def _ms(fn, reps: int = 20) -> float:
    fn()
    t = time.perf_counter()
    for _ in range(reps):
        fn()
    return (time.perf_counter() - t) / reps * 1e3


def main() -> None:
    torch.set_num_threads(1)
    enc = MLLMEncoder.from_config(MLLMConfig.tiny())
    images = torch.rand(1, 2, 3, 128, 128)
    text = ["put the red block into the blue bowl"]

    def ours():
        with torch.no_grad():
            enc.encode(images, text)

    def baseline():
        ip = enc.image_processor(images=[im.numpy() for im in images[0]], do_rescale=False,
                                 do_convert_rgb=False, return_tensors="pt")
        n = int(ip["image_grid_thw"][0].prod()) // 4
        chat = enc.tokenizer.apply_chat_template(
            [{"role": "user", "content": [{"type": "image"}] * 2 + [{"type": "text", "text": text[0]}]}],
            tokenize=False, add_generation_prompt=True).replace("<|image_pad|>", "<|image_pad|>" * n)
        tok = enc.tokenizer([chat], return_tensors="pt")
        mm = (tok["input_ids"] == enc.image_token_id).int()
        with torch.no_grad():
            enc.model.model(input_ids=tok["input_ids"], attention_mask=tok["attention_mask"],
                            pixel_values=ip["pixel_values"], image_grid_thw=ip["image_grid_thw"],
                            mm_token_type_ids=mm)

    t_ours, t_base = _ms(ours), _ms(baseline)
    print(json.dumps({"encode_ms": round(t_ours, 2), "baseline_processor_forward_ms": round(t_base, 2),
                      "speedup": round(t_base / t_ours, 2), "views": 2, "batch": 1, "threads": 1}))


if __name__ == "__main__":
    main()
