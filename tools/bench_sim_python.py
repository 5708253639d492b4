#!/usr/bin/env python3
"""Python LIBERO's side of `pi0 sim bench`: environment steps per second of one task, with two
256x256 cameras rendered every step (OffScreenRenderEnv, what openpi's evaluation uses) and with
no cameras at all (ControlEnv without an offscreen renderer), on the same action sequence as
the Rust benchmark. Prints one JSON line.

Run with the export venv:  MUJOCO_GL=egl ~/.cache/pi0-sim/venv/bin/python tools/bench_sim_python.py \
    --suite libero_goal --task 0 --steps 100
"""
import argparse
import json
import math
import os
import sys
import time

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from libero_export import setup_process  # noqa: E402  (non-interactive LIBERO config)


def actions(n):
    for i in range(n):
        f = math.sin(i * 0.37)
        yield [0.3 * f, -0.3 * f, 0.2 * f, 0.0, 0.0, 0.1 * f, -1.0 if i % 40 < 20 else 1.0]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", default="libero_goal")
    ap.add_argument("--task", type=int, default=0)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--image-size", type=int, default=256)
    a = ap.parse_args()
    setup_process(os.path.join(os.path.expanduser("~"), ".cache", "pi0-sim", "exports"))
    from libero.libero import benchmark, get_libero_path
    from libero.libero.envs import OffScreenRenderEnv
    from libero.libero.envs.env_wrapper import ControlEnv

    bm = benchmark.get_benchmark_dict()[a.suite]()
    task = bm.get_task(a.task)
    bddl = os.path.join(get_libero_path("bddl_files"), task.problem_folder, task.bddl_file)
    init = bm.get_task_init_states(a.task)[0]
    out = {"suite": a.suite, "task": a.task, "steps": a.steps, "image_size": a.image_size, "results": {}}
    for render in (False, True):
        t0 = time.time()
        if render:
            env = OffScreenRenderEnv(bddl_file_name=bddl, camera_heights=a.image_size, camera_widths=a.image_size)
        else:
            env = ControlEnv(bddl_file_name=bddl, has_renderer=False, has_offscreen_renderer=False,
                             use_camera_obs=False)
        env.seed(0)
        env.reset()
        env.set_init_state(init)
        setup = time.time() - t0
        t1 = time.time()
        for act in actions(a.steps):
            env.step(act)
        busy = time.time() - t1
        env.close()
        out["results"]["with_cameras" if render else "no_cameras"] = {
            "steps_per_s": a.steps / busy, "setup_s": setup}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
