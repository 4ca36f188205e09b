# Full preset = the paper's recipe (section 5): VGGT-1B frozen + Qwen3-VL-4B + 16-layer DiT,
# AdamW, MLLM LR 1e-5, action expert + fusion LR 1e-4, cosine schedule with linear warm-up,
# 60,000 steps, per-device batch 16 (global 128 on 8 GPUs), bf16, DeepSpeed ZeRO-2 optional
# (`--set distributed=deepspeed --set deepspeed_config=docs/deepspeed_zero2.json`).
preset: full
fusion: gated
batch_size: 16
max_steps: 60000
lr_mllm: 1.0e-5
lr_expert: 1.0e-4
weight_decay: 0.01
betas: [0.9, 0.95]
warmup_steps: 1000
min_lr_ratio: 0.0
grad_clip: 1.0
precision: auto
val_fraction: 0.05
val_every: 2000
val_batches: 50
log_every: 50
save_every: 5000
num_workers: 8
prefetch_factor: 4
