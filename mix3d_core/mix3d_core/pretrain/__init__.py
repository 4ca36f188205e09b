"""Pretraining stages that stand in for missing pretrained weights, before policy training.

- `geometry` (`mix3d pretrain-geometry`): the tiny VGGT on multi-view sim renders, with
  `geometry_config` (its typed config), `geometry_data` (renders + ground truth),
  `geometry_losses`, `geometry_eval` and `object_targets` (the object-centric head);
- `grounding` (`mix3d pretrain-mllm`): the tiny MLLM regresses where the task's objects are;
- `schedule`: the step / time budget both loops share. Both build their optimizer and LR schedule
  with the policy trainer's helpers (`mix3d_core.train.optim`).

Nothing is imported here, so `import mix3d_core.pretrain.grounding` loads no VGGT code and the
geometry stage loads no transformers.
"""
