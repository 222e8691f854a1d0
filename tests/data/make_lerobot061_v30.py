"""How tests/data/lerobot061_v30 was made: with lerobot 0.6.1's own writer (not SIEVE's).

It is kept so the reader is checked against a dataset the upstream writer produced (AV1
video in one shared mp4, pandas-written tasks.parquet, lerobot's episodes table with
stats columns). Needs lerobot 0.6.1 (Python >= 3.12 and torchvision); not run by the tests.

    python tests/data/make_lerobot061_v30.py tests/data/lerobot061_v30

Content: 4 episodes of 15, 20, 25, 30 frames at 10 fps; tasks alternate "reach", "push";
state (6,) and action (4,) drawn from numpy.random.default_rng(0), state then action for
each frame in order; camera frame t of episode ep is flat grey (40 + 6 t + 23 ep) % 200.
"""

import sys

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

root = sys.argv[1]
feats = {
    "observation.state": {"dtype": "float32", "shape": (6,), "names": None},
    "action": {"dtype": "float32", "shape": (4,), "names": None},
    "observation.images.main": {
        "dtype": "video",
        "shape": (64, 64, 3),
        "names": ["height", "width", "channels"],
    },
}
ds = LeRobotDataset.create("local/lrmade", fps=10, features=feats, root=root, use_videos=True)
rng = np.random.default_rng(0)
for ep in range(4):
    n = 15 + 5 * ep
    for t in range(n):
        img = np.full((64, 64, 3), (40 + 6 * t + 23 * ep) % 200, np.uint8)
        ds.add_frame(
            {
                "observation.state": rng.normal(size=6).astype(np.float32),
                "action": rng.normal(size=4).astype(np.float32),
                "observation.images.main": img,
                "task": ["reach", "push"][ep % 2],
            }
        )
    ds.save_episode()
ds.finalize()
print("lerobot wrote", root)
