"""Which scene features let the DiT action expert plan where to go? Open-loop, on demo frames.

The privileged-ceiling expert (`bench_privileged_ceiling.py`: the same DiT and flow matching, on
a few tokens made from scene facts) is trained here on three feature sets of the same frames:

- `privileged`: the true initial x/y/z and yaw of the source and target, plus the task one-hot;
- `object_head`: what the policy's object tokens read, the frozen VGGT object head's per-view
  soft-argmax (u, v), spread, peak and log area of all 8 objects in this frame (from the feature
  cache), plus the task one-hot;
- `object_head_xy` (with `--lift-scenes DIR`): the same soft-argmax of the primary view lifted to
  table x/y per object, by a quadratic least-squares map fitted on the probe's labelled scenes
  (`bench_token_probe.py`'s scene cache; `token_probe.fit_object_readout`), plus the task one-hot:
  the head's information in the privileged features' coordinates;
- `blind`: the task one-hot only (knows the task distribution, not the scene).

Scored like `bench_open_loop.py`: at the first frame of held-out episodes (the trainer's
validation split), the distance between the planned and the demonstrated first gripper step.
If `object_head` comes close to `privileged`, the object tokens carry what the expert needs in a
form it can learn at this budget, and a policy that stays near `blind` loses it on the way.

    python benchmarks/bench_feature_ceiling.py --data runs/demos_v2 --vggt runs/vggt_v4 \
        --train-episodes 600 --steps 3000 --out runs/feature_ceiling.json

Not a product feature: the sim is read for object poses, which a real robot does not have.
"""
from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_open_loop  # noqa: E402
import bench_privileged_ceiling  # noqa: E402
import bench_token_probe  # noqa: E402
from report_json import emit  # noqa: E402


def fit_lift(vggt: str, scenes: Path) -> dict:
    """Per object, a quadratic map from the primary view's soft-argmax to table x/y, fitted on the
    probe's 1,500 training scenes (either role: the labels name the source and the target)."""
    from mix3d_core.eval.token_probe import fit_object_readout

    probe = bench_token_probe
    train = probe.scene_set(1500, probe.TRAIN_SEED_BASE, ("primary", "wrist"), scenes, 1, False)
    uv = probe.object_uv(vggt, train, [0, 1], 224, 16)  # [N, O, 2]
    return fit_object_readout(uv, train["task_ids"], train["labels"], probe.task_roles(probe.object_names(vggt)))


def lifted_xy(maps: dict, uv: np.ndarray) -> np.ndarray:
    """[n, O, 2] soft-argmax -> [n, O * 2] table x/y; an object's source map where it has one."""
    from mix3d_core.eval.token_probe import quadratic_features

    out = []
    for o in range(uv.shape[1]):
        w = maps.get((0, o), maps.get((1, o)))
        if w is None:
            raise KeyError(f"no readout map for object {o}: it is neither a source nor a target of any task")
        out.append(quadratic_features(uv[:, o]) @ w)
    return np.concatenate(out, 1).astype(np.float32)


def cache_policy(vggt: str):
    """The tiny gated policy the VGGT cache was built for (the hash names the shards) and that
    hash; its object tokens hold the VGGT checkpoint's head."""
    from mix3d_core.data import feature_cache
    from mix3d_core.policy import PolicyConfig, VLAPolicy

    policy = VLAPolicy(PolicyConfig.tiny(vggt_path=vggt, fusion="gated"))
    return policy, feature_cache.feature_hash(policy, "vggt")[0]


def load_frames(bags: list[Path], policy, digest: str, horizon: int, lift: dict | None = None) -> dict:
    """Per frame: state S, action window A + mask M, and the feature sets; `first` marks each
    episode's first frame. `policy, digest` from `cache_policy`."""
    from sim_bridge.config import SimConfig
    from sim_bridge.env import SimEnv
    from sim_bridge.tasks import TASKS

    from mix3d_core.data import feature_cache
    from mix3d_core.data.dataset import BagDataset, DatasetConfig
    from mix3d_core.models.object_tokens import heatmap_summary
    from mix3d_core.train.run import data_provenance

    cfg, head, grid = policy.config, policy.geo_objects.head, policy.geo_objects.grid
    seeds = {e["bag"]: e["seed"] for e in data_provenance([str(b.parent) for b in bags[:1]])["episodes"]}
    ds = BagDataset(bags, DatasetConfig(camera_names=cfg.camera_names, image_size=(cfg.image_size,) * 2,
                                        chunk_len=horizon))
    env = SimEnv(SimConfig(render=False))
    out = {k: [] for k in ("S", "A", "M", "privileged", "object_head", "object_head_xy", "blind", "first")}
    from safetensors import safe_open

    for e, ep in enumerate(tqdm(ds.episodes, desc="frames", unit="episode")):
        env.reset(ep.task, seeds[ep.bag.name])
        priv = bench_privileged_ceiling.scene_features(env)  # [18]
        onehot = priv[-len(TASKS):]
        shard = feature_cache.cache_dir(feature_cache.cache_root(ep.bag), "vggt", digest) / f"{ep.bag.name}.safetensors"
        if not feature_cache.shard_ok(shard, digest, ep):
            raise SystemExit(f"{shard}: no VGGT feature shard for {cfg.vggt_path}; build it with `mix3d cache-features`")
        with safe_open(str(shard), "pt") as f:
            geo = f.get_slice("geo")[: len(ep)].float()  # [n, V*P, 2C]
        with torch.no_grad():
            mask, centre = head(geo.reshape(len(ep), cfg.num_views, grid * grid, -1))
            summ = heatmap_summary(centre, mask, grid)  # [n, V, O, 5]
        xy = lifted_xy(lift, summ[:, 0, :, :2].numpy()) if lift is not None else np.zeros((len(ep), 0), np.float32)
        summ = summ.reshape(len(ep), -1).numpy()  # [n, V*O*5]
        for t in range(len(ep)):
            a, m = ds.action_window(e, t)
            out["S"].append(ep.state[t]), out["A"].append(a), out["M"].append(m)
            out["privileged"].append(priv), out["blind"].append(onehot)
            out["object_head"].append(np.concatenate([summ[t], onehot]).astype(np.float32))
            out["object_head_xy"].append(np.concatenate([xy[t], onehot]).astype(np.float32))
            out["first"].append(t == 0)
    env.close()
    return {k: torch.from_numpy(np.stack(v)) for k, v in out.items()}


def first_step_cm(model, data: dict, feats: str, seed: int) -> float:
    f = data["first"]
    cfg = model.expert.cfg
    noise = torch.randn((int(f.sum()), cfg.horizon, cfg.action_dim), generator=torch.Generator().manual_seed(seed))
    a = model.sample(data["S"][f].float(), data[feats][f].float(), noise)  # [N, T, d_a]
    return float(100 * (a[:, 0, :3] - data["A"][f][:, 0, :3].float()).norm(dim=-1).mean())


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="demo bags with a VGGT feature cache")
    ap.add_argument("--vggt", required=True, help="the VGGT checkpoint (with its object head) the cache was built with")
    ap.add_argument("--train-episodes", type=int, default=600)
    ap.add_argument("--val-fraction", type=float, default=0.05, help="as the policy's training run")
    ap.add_argument("--split-seed", type=int, default=0, help="as the policy's training run")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--features", nargs="+", default=["privileged", "object_head", "blind"])
    ap.add_argument("--lift-scenes", type=Path, default=None,
                    help="bench_token_probe's scene cache: fit the object_head_xy lift on its training scenes")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--note", default="")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    from mix3d_core.models.action_expert import ActionExpertConfig

    train_bags, val_bags = bench_open_loop.split_bags(args.data, args.val_fraction, args.split_seed)
    rng = np.random.default_rng(0)
    train_bags = [train_bags[i] for i in sorted(rng.choice(len(train_bags), min(args.train_episodes, len(train_bags)),
                                                           replace=False))]
    t0 = time.perf_counter()
    horizon = ActionExpertConfig.tiny().horizon
    if "object_head_xy" in args.features and args.lift_scenes is None:
        ap.error("--features object_head_xy needs --lift-scenes")
    lift = fit_lift(args.vggt, args.lift_scenes) if args.lift_scenes else None
    policy, digest = cache_policy(args.vggt)
    tr, va = (load_frames(b, policy, digest, horizon, lift) for b in (train_bags, val_bags))
    mean_first = tr["A"][tr["first"]][:, 0, :3].float().mean(0)
    results = {"mean_action": {"val_first_step_cm": float(100 * (va["A"][va["first"]][:, 0, :3].float() - mean_first)
                                                         .norm(dim=-1).mean())}}
    for feats in args.features:
        data = {"S": tr["S"], "A": tr["A"], "M": tr["M"], "F": tr[feats]}
        model, losses = bench_privileged_ceiling.train(data, args.steps, args.batch, args.lr, 0.0)
        results[feats] = {"features": int(tr[feats].shape[1]), "final_loss": float(np.mean(losses[-100:])),
                          "train_first_step_cm": first_step_cm(model, tr, feats, 0),
                          "val_first_step_cm": first_step_cm(model, va, feats, 0)}
        print(feats, results[feats], flush=True)
    results = {k: {kk: round(vv, 3) if isinstance(vv, float) else vv for kk, vv in v.items()} for k, v in results.items()}
    out = {"benchmark": "feature_ceiling",
           "question": "first planned gripper step vs the demonstration's (cm), by the features the expert is given",
           "baseline": "mean_action: the mean first demonstrated step of the training episodes; blind: task only",
           "train_episodes": len(train_bags), "val_episodes": len(val_bags), "steps": args.steps,
           "batch": args.batch, "results": results, "wall_s": round(time.perf_counter() - t0, 1),
           "note": args.note, "command": "python benchmarks/bench_feature_ceiling.py " + shlex.join(argv)}
    emit(out, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
