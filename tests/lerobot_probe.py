"""Runs in the lerobot venv: loads a dataset with lerobot's own LeRobotDataset and dumps what it returns.

.venv-lerobot/bin/python tests/lerobot_probe.py DATASET_DIR OUT.npz i,j,k
"""

import sys
import time

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

root, out, which = sys.argv[1], sys.argv[2], [int(x) for x in sys.argv[3].split(",")]
ds = LeRobotDataset("e2data/export", root=root, video_backend="torchcodec")
result = {
    "len": np.array(len(ds)),
    "episodes": np.array(ds.num_episodes),
    "fps": np.array(ds.fps),
    "features": np.array(sorted(ds.features)),
    "cameras": np.array(ds.meta.camera_keys),
}
t0 = time.perf_counter()
for i in which:
    s = ds[i]
    for k, v in s.items():
        if hasattr(v, "numpy"):
            result[f"{i}/{k}"] = v.numpy()
result["seconds"] = np.array(time.perf_counter() - t0)
np.savez(out, **result)
