# Tiny preset: trains on 2 CPU cores in minutes. The paper's learning rates (MLLM 1e-5, expert +
# fusion 1e-4) are for a pretrained Qwen3-VL and 60k steps; the tiny MLLM starts from random
# weights and runs a few hundred steps, so both LRs are scaled up 30x and 10x, keeping the
# paper's 1:10 ratio between the MLLM and the expert + fusion.
preset: tiny
fusion: gated
batch_size: 8
max_steps: 200
lr_mllm: 3.0e-4
lr_expert: 1.0e-3
weight_decay: 0.01
betas: [0.9, 0.95]
warmup_steps: 20
min_lr_ratio: 0.1
grad_clip: 1.0
precision: auto
val_fraction: 0.2
val_every: 25
val_batches: 4
log_every: 5
save_every: 100
num_workers: 2
prefetch_factor: 4
