preset: tiny
data:
- runs/demos_v11
- runs/demos_v12p
- runs/demos_v13d
out: runs/v15_gated
policy:
  expert:
    action_dim: 7
    state_dim: 8
    horizon: 16
    hidden_dim: 128
    num_layers: 4
    num_heads: 4
    cond_dim: 128
    mlp_ratio: 4.0
    extra_cross_attn: true
    num_inference_steps: 4
    tau_alpha: 1.5
    tau_beta: 1.0
    tau_sampling: groot
    noise_scale: 1.0
    execute_steps: null
    fold_cross_attention: true
  fusion: gated
  style: groot
  sparse_k: 0
  fusion_heads: 4
  align_weight: 0.5
  fusion_layer_index: null
  vggt:
    img_size: 224
    patch_size: 14
    embed_dim: 64
    depth: 2
    num_heads: 4
    mlp_ratio: 4.0
    num_register_tokens: 4
    patch_embed: conv
    qk_norm: true
    rope_freq: 100.0
    init_values: 0.01
    aa_order:
    - frame
    - global
    aa_block_size: 1
    enable_camera: true
    enable_depth: true
    enable_point: true
    camera_trunk_depth: 1
    camera_num_heads: 4
    camera_mlp_ratio: 4.0
    dpt_features: 32
    dpt_out_channels:
    - 32
    - 64
    - 128
    - 128
    dpt_intermediate_layer_idx:
    - 0
    - 0
    - 1
    - 1
    dpt_head_features_2: 16
  vggt_path: runs/v9_ship/checkpoints/mix3d_tiny_gated
  vggt_trainable: false
  mllm:
    arch: qwen3_vl
    model_dir: runs/v9_ship/checkpoints/mix3d_tiny_gated/mllm
    hidden_size: 128
    num_hidden_layers: 2
    num_attention_heads: 4
    num_key_value_heads: 2
    head_dim: 32
    intermediate_size: 256
    mrope_section:
    - 8
    - 4
    - 4
    rope_theta: 10000.0
    vision_depth: 2
    vision_hidden_size: 64
    vision_num_heads: 2
    vision_intermediate_size: 128
    patch_size: 16
    spatial_merge_size: 2
    temporal_patch_size: 2
    num_position_embeddings: 196
    deepstack_visual_indexes:
    - 0
    min_pixels: 1024
    max_pixels: 50176
    image_mean:
    - 0.5
    - 0.5
    - 0.5
    image_std:
    - 0.5
    - 0.5
    - 0.5
    system_prompt: null
    add_generation_prompt: true
    tokenizer_vocab_size: 512
    tokenizer_corpus: []
    dtype: float32
    seed: 0
  camera_names:
  - primary
  - wrist
  image_size: 224
  action_names:
  - ee_x
  - ee_y
  - ee_z
  - ee_roll
  - ee_pitch
  - ee_yaw
  - gripper
  control_dt: 0.2
  geo_corruption: none
  norm_mode: mean_std
  geo_position: sincos
  geo_objects: 8
  geo_objects_context: extra
  geo_objects_semantic: true
  geo_objects_lift: true
  geo_objects_shape: true
  preset: tiny
batch_size: 16
max_steps: 10000
schedule_steps: 0
time_budget_min: 60.0
lr_mllm: 0.0003
lr_expert: 0.0003
weight_decay: 0.01
betas:
- 0.9
- 0.95
eps: 1.0e-08
warmup_steps: 500
min_lr_ratio: 0.1
grad_clip: 1.0
precision: fp32
seed: 0
init_from: runs/v14_gated
val_fraction: 0.05
val_every: 1000
val_batches: 8
log_every: 5
save_every: 500
num_workers: 1
prefetch_factor: 4
freeze_mllm: true
feature_cache: true
rebuild_feature_cache: false
distributed: auto
deepspeed_config: ''
ddp_find_unused: true
