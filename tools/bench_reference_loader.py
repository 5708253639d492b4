#!/usr/bin/env python3
"""Reference side of `pi0 dataset bench`: LeRobot's own dataset + torch DataLoader, frames/s.

    python tools/bench_reference_loader.py DATASET_DIR --batch 32 --steps 20 --workers 2

Loads the dataset with LeRobot 0.6.1 (`lerobot[dataset]`), asks for 50-step action chunks
(delta_timestamps at the dataset fps, as π0 training does), shuffles, and times batches after
one warm-up batch. Prints one JSON line.
"""
import argparse
import json
import os
import time

os.environ.setdefault("HF_HUB_OFFLINE", "1")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("root")
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--horizon", type=int, default=50, help="action chunk length; 0 = single frames")
    args = ap.parse_args()
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    torch.set_num_threads(2)
    meta_fps = json.load(open(os.path.join(args.root, "meta/info.json")))["fps"]
    delta = {"action": [i / meta_fps for i in range(args.horizon)]} if args.horizon else None
    ds = LeRobotDataset("local/bench", root=args.root, delta_timestamps=delta)
    loader = torch.utils.data.DataLoader(
        ds, batch_size=args.batch, shuffle=True, num_workers=args.workers, drop_last=True,
        persistent_workers=args.workers > 0, generator=torch.Generator().manual_seed(0),
    )
    frames, timed = 0, None
    while frames < args.steps * args.batch:
        for i, batch in enumerate(loader):
            if timed is None:
                timed = time.perf_counter()  # after the first (warm-up) batch
                continue
            frames += batch["action"].shape[0]
            if frames >= args.steps * args.batch:
                break
    secs = time.perf_counter() - timed
    print(json.dumps({"impl": "lerobot-0.6.1", "frames_per_s": frames / secs, "batch": args.batch,
                      "steps": args.steps, "workers": args.workers, "horizon": args.horizon}))


if __name__ == "__main__":
    main()
