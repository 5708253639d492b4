#!/usr/bin/env python3
"""Rewrites a LeRobot v3.0 dataset (images in parquet) in the v2.1 layout, for reader tests.

    python tools/make_v21_from_v30.py ../shared/fixtures/lerobot-v30-tiny tests/data/lerobot-v21-tiny

v2.1 layout: one `data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet` per
episode, `meta/info.json` (codebase_version v2.1, `data_path` template, `total_chunks`),
`meta/episodes.jsonl` ({episode_index, tasks, length}), `meta/tasks.jsonl`
({task_index, task}) and `meta/episodes_stats.jsonl` (per-episode stats from the v3.0
episode metadata). Frame data is copied unchanged. Needs pyarrow.
"""
import json
import os
import shutil
import sys

import pyarrow.compute as pc
import pyarrow.parquet as pq


def main(src, dst):
    shutil.rmtree(dst, ignore_errors=True)
    os.makedirs(os.path.join(dst, "meta"))
    info = json.load(open(os.path.join(src, "meta/info.json")))
    chunks_size = info.get("chunks_size", 1000)
    episodes = []
    for root, _, files in sorted(os.walk(os.path.join(src, "meta/episodes"))):
        for f in sorted(files):
            if f.endswith(".parquet"):
                episodes += pq.read_table(os.path.join(root, f)).to_pylist()
    episodes.sort(key=lambda e: e["episode_index"])
    tables = {}
    with open(os.path.join(dst, "meta/episodes.jsonl"), "w") as eps, open(
        os.path.join(dst, "meta/episodes_stats.jsonl"), "w"
    ) as eps_stats:
        for ep in episodes:
            index = ep["episode_index"]
            data_file = info["data_path"].format(chunk_index=ep["data/chunk_index"], file_index=ep["data/file_index"])
            if data_file not in tables:
                tables[data_file] = pq.read_table(os.path.join(src, data_file))
            table = tables[data_file]
            part = table.filter(pc.equal(table["episode_index"], index))
            out = os.path.join(dst, f"data/chunk-{index // chunks_size:03d}/episode_{index:06d}.parquet")
            os.makedirs(os.path.dirname(out), exist_ok=True)
            pq.write_table(part, out)
            eps.write(json.dumps({"episode_index": index, "tasks": ep["tasks"], "length": ep["length"]}) + "\n")
            stats = {}
            for key, value in ep.items():
                if key.startswith("stats/"):
                    _, feature, stat = key.split("/")
                    stats.setdefault(feature, {})[stat] = value
            eps_stats.write(json.dumps({"episode_index": index, "stats": stats}) + "\n")
    tasks = pq.read_table(os.path.join(src, "meta/tasks.parquet")).to_pylist()
    with open(os.path.join(dst, "meta/tasks.jsonl"), "w") as f:
        for t in sorted(tasks, key=lambda t: t["task_index"]):
            f.write(json.dumps({"task_index": t["task_index"], "task": t.get("task") or t.get("__index_level_0__")}) + "\n")
    info["codebase_version"] = "v2.1"
    info["data_path"] = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
    info["total_chunks"] = (len(episodes) + chunks_size - 1) // chunks_size
    for key in ("data_files_size_in_mb", "video_files_size_in_mb"):
        info.pop(key, None)
    json.dump(info, open(os.path.join(dst, "meta/info.json"), "w"), indent=4)
    shutil.copy(os.path.join(src, "meta/stats.json"), os.path.join(dst, "meta/stats.json"))
    print("wrote", dst)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
